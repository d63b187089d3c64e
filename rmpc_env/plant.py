"""Nonlinear single-track plant of the ego vehicle (the "real" car the controllers drive).

The plant is deliberately *not* the controllers' linear model (:mod:`rmpc_env.model`):

- dynamic single-track (bicycle) model, state ``[x, y, psi, vy, r, delta]`` (m, m, rad, m/s,
  rad/s, rad) in the world frame of highway-env (``x`` along the road, ``psi`` from ``+x``
  towards ``+y``), at the longitudinal (body-frame) speed ``vx``: constant, or driven by a
  longitudinal acceleration ``ax`` held over each :meth:`SingleTrackPlant.step`
  (:meth:`SingleTrackPlant.set_longitudinal_acceleration`; ``dvx = ax``, exogenous: the lateral
  equations below hold at a time-varying ``vx``); while ``ax != 0`` each tyre's peak lateral force
  is derated by the friction ellipse, ``mu Fz sqrt(1 - (ax / (mu g))^2)`` (the longitudinal force
  shared by the axles in proportion to their static loads; no load transfer);
- nonlinear Fiala (brush) tyre per tyre, cornering stiffness ``C`` (N/rad per tyre, the
  paper's ``Cf``/``Cr``), peak force ``mu * Fz`` with the static axle load ``Fz``;
- steering actuator with an angle limit and a rate limit, commanded either by the
  steering rate (integrated, rate clipped to ``rate_max``) or by the steering angle (a
  rate-limited first-order servo, :func:`servo_angle`);
- classic RK4 at ``integration_hz`` (>= 100 Hz), compiled with numba (bit for bit the
  floating-point operations of its Python source, see the compiled kernels below).

Equations (``Fyf``, ``Fyr`` axle forces = 2 x tyre force)::

    alpha_f = delta - atan2(vy + lf r, vx)          alpha_r = -atan2(vy - lr r, vx)
    dx   = vx cos psi - vy sin psi                  dy   = vx sin psi + vy cos psi
    dpsi = r
    dvy  = (Fyf cos delta + Fyr) / m - vx r         dr   = (lf Fyf cos delta - lr Fyr) / Iz
    ddelta = steering rate (after the actuator limits; angle mode: the servo of servo_angle)
    dvx  = ax (held over a step; vx at the RK4 stages is vx + ax t, exact)

Linearized at straight driving this is exactly the Rajamani model of
:func:`rmpc_env.model.error_dynamics` (checked in ``tests/test_model.py``).
"""

from __future__ import annotations

import math

import numpy as np

from rmpc_env._jit import compiled
from rmpc_env.limits import SteeringLimits
from rmpc_env.model import DEFAULT_SPEED_MPS, VehicleParams
from rmpc_env.spec import ACTION_TYPES, GRAVITY_MPS2, TYRES

__all__ = [
    "DEFAULT_SERVO_TIME_CONSTANT_S",
    "SingleTrackPlant",
    "fiala_sliding_slip",
    "fiala_tyre_force",
    "friction_share",
    "linear_tyre_force",
    "servo_angle",
]

DEFAULT_SERVO_TIME_CONSTANT_S = 0.03
"""Time constant ``tau`` (s) of the steering-angle servo: small-signal bandwidth
``1 / (2 pi tau)`` = 5.3 Hz, a fast electric power steering / steer-by-wire angle loop,
below the 10 Hz Nyquist frequency of the 20 Hz control loop."""


def friction_share(lateral_acceleration_mps2: float, road_mu: float) -> float:
    """Share of the road's friction limit a lateral acceleration uses (-): ``|a_y| / (road_mu g)``, 1 at the limit."""
    return abs(float(lateral_acceleration_mps2)) / (float(road_mu) * GRAVITY_MPS2)


def fiala_sliding_slip(stiffness: float, mu_fz: float) -> float:
    """``tan`` of the slip angle from which the Fiala tyre slides fully, ``3 mu Fz / C`` (-):
    beyond it :func:`fiala_tyre_force` stays at ``mu Fz``.

    :param stiffness: cornering stiffness of the tyre (N/rad)
    :param mu_fz: peak force ``mu * Fz`` (N), > 0
    """
    return 3.0 * mu_fz / stiffness


def fiala_tyre_force(alpha: float, stiffness: float, mu_fz: float) -> float:
    """Lateral force of one tyre, Fiala brush model (N).

    ``Fy = C z - C^2 z|z| / (3 mu Fz) + C^3 z^3 / (27 (mu Fz)^2)`` with ``z = tan(alpha)``
    below full sliding (``|z| < 3 mu Fz / C``), ``mu Fz sign(alpha)`` beyond it.

    :param alpha: slip angle (rad), positive gives a positive force
    :param stiffness: cornering stiffness of the tyre (N/rad)
    :param mu_fz: peak force ``mu * Fz`` (N), > 0
    """
    z = math.tan(alpha)
    z_slide = fiala_sliding_slip(stiffness, mu_fz)
    if z >= z_slide:
        return mu_fz
    if z <= -z_slide:
        return -mu_fz
    cz = stiffness * z
    return cz - cz * abs(cz) / (3.0 * mu_fz) + cz * cz * cz / (27.0 * mu_fz * mu_fz)


@compiled
def servo_angle(delta0: float, target: float, tau: float, rate_max: float, t: float) -> float:
    """Angle of the steering servo ``t`` seconds after ``delta0``, exact solution of
    ``d delta/dt = clip((target - delta) / tau, -rate_max, rate_max)`` with a held ``target``.

    While ``|target - delta| > tau * rate_max`` the servo moves at ``rate_max`` (a straight
    line); inside that band it is the first-order lag ``target - e exp(-t / tau)``. The
    motion is monotone towards ``target`` and never passes it (no overshoot), so an angle
    target inside the angle limit keeps the angle inside it. ``tau = 0`` is a pure rate
    limiter (it reaches ``target`` at ``rate_max`` and stays there).

    :param delta0: angle at ``t = 0`` (rad)
    :param target: commanded angle (rad), held
    :param tau: time constant (s), >= 0
    :param rate_max: rate limit (rad/s), > 0
    :param t: elapsed time (s), >= 0
    """
    e0 = target - delta0
    band = tau * rate_max
    magnitude = abs(e0)
    if magnitude > band:
        t_sat = (magnitude - band) / rate_max  # time spent at the rate limit
        if t <= t_sat:
            return delta0 + math.copysign(rate_max * t, e0)
        if tau == 0.0:
            return target
        return target - math.copysign(band, e0) * math.exp(-(t - t_sat) / tau)
    if tau == 0.0:
        return target
    return target - e0 * math.exp(-t / tau)


def linear_tyre_force(alpha: float, stiffness: float, mu_fz: float) -> float:
    """Linear tyre ``C * alpha`` (N), no saturation (``mu_fz`` ignored); for tests and ablations."""
    return stiffness * alpha


# ------------------------------------------------------------------ compiled kernels
# The plant's inner loop, compiled by numba (:func:`rmpc_env._jit.compiled`): the bits of its
# Python source (tested equal, and the env's trajectories are checked bit for bit against a
# reference). ``_max``/``_min`` are Python's ``max(a, b)``/``min(a, b)`` (the first argument on a tie).


@compiled
def _max(a: float, b: float) -> float:
    return b if b > a else a


@compiled
def _min(a: float, b: float) -> float:
    return b if b < a else a


@compiled
def _fiala_axle_force(cz: float, slide: float, peak: float, cube: float) -> float:
    """Axle force (2 tyres) of the Fiala tyre from ``cz = C tan(alpha)`` and ``slide = 3 mu Fz``,
    ``peak = 2 mu Fz``, ``cube = 27 (mu Fz)^2``: :func:`fiala_tyre_force` times 2, same operations."""
    if cz >= slide:
        return peak
    if cz <= -slide:
        return -peak
    return 2.0 * (cz - cz * abs(cz) / slide + cz * cz * cz / cube)


@compiled
def _single_track_derivative(
    psi: float, vy: float, r: float, delta: float,
    vx: float, lf: float, lr: float, m: float, Iz: float, Cf: float, Cr: float, fz_f: float, fz_r: float,
    fiala: bool,
) -> tuple[float, float, float, float, float]:  # fmt: skip
    """``(dx, dy, dpsi, dvy, dr)`` of the single-track model (module docstring), with the Fiala
    tyre (``fiala``, peak ``fz_f``/``fz_r`` = ``mu Fz`` per tyre) or the linear tyre."""
    if fiala:
        fyf = _fiala_axle_force(Cf * math.tan(delta - math.atan2(vy + lf * r, vx)), 3.0 * fz_f, 2.0 * fz_f, 27.0 * fz_f * fz_f)
        fyr = _fiala_axle_force(Cr * math.tan(-math.atan2(vy - lr * r, vx)), 3.0 * fz_r, 2.0 * fz_r, 27.0 * fz_r * fz_r)
    else:
        fyf = 2.0 * Cf * (delta - math.atan2(vy + lf * r, vx))
        fyr = 2.0 * Cr * -math.atan2(vy - lr * r, vx)
    c, s = math.cos(psi), math.sin(psi)
    fyf_c = fyf * math.cos(delta)
    return vx * c - vy * s, vx * s + vy * c, r, (fyf_c + fyr) / m - vx * r, (lf * fyf_c - lr * fyr) / Iz


@compiled
def _integrate(
    x: float, y: float, psi: float, vy: float, r: float, delta: float,
    command: float, duration_s: float, n_sub: int, angle_mode: bool,
    rate_max: float, angle_max: float, tau: float,
    vx: float, lf: float, lr: float, m: float, Iz: float, Cf: float, Cr: float, fz_f: float, fz_r: float,
    fiala: bool, ax: float,
) -> tuple[float, float, float, float, float, float, float, bool, bool]:  # fmt: skip
    """``n_sub`` RK4 sub-steps over ``duration_s`` with the actuator of
    :meth:`SingleTrackPlant.step` and the held longitudinal acceleration ``ax`` (m/s^2): the state at
    the end, ``vx`` at the end, then the rate and angle saturation flags."""
    h = duration_s / n_sub
    hh = 0.5 * h
    h6 = h / 6.0
    band = tau * rate_max
    eps = 1e-12
    rate_saturated = False
    angle_saturated = False
    target = 0.0
    if angle_mode:
        target = _min(_max(command, -angle_max), angle_max)
        angle_saturated = target != command
    for _ in range(n_sub):
        if angle_mode:
            if abs(target - delta) > band:
                rate_saturated = True
            delta_half = servo_angle(delta, target, tau, rate_max, hh)
            delta_end = servo_angle(delta, target, tau, rate_max, h)
            rate = (delta_end - delta) / h
        else:
            rate = command
            if rate > rate_max:
                rate, rate_saturated = rate_max, True
            elif rate < -rate_max:
                rate, rate_saturated = -rate_max, True
            # keep the angle inside its limits at the end of the sub-step
            if delta + rate * h > angle_max:
                rate = (angle_max - delta) / h
                if command > eps:
                    angle_saturated = True
            elif delta + rate * h < -angle_max:
                rate = (-angle_max - delta) / h
                if command < -eps:
                    angle_saturated = True
            delta_half = delta + hh * rate
            delta_end = delta + h * rate
        # classic RK4 (the delta stage is the exact actuator angle above, not integrated)
        # vx at the stages: exact for the held ax (ax = 0 leaves vx's bits unchanged)
        vx_half = vx + ax * hh
        vx_end = vx + ax * h
        a0, a1, a2, a3, a4 = _single_track_derivative(psi, vy, r, delta, vx, lf, lr, m, Iz, Cf, Cr, fz_f, fz_r, fiala)
        b0, b1, b2, b3, b4 = _single_track_derivative(
            psi + hh * a2, vy + hh * a3, r + hh * a4, delta_half, vx_half, lf, lr, m, Iz, Cf, Cr, fz_f, fz_r, fiala
        )
        c0, c1, c2, c3, c4 = _single_track_derivative(
            psi + hh * b2, vy + hh * b3, r + hh * b4, delta_half, vx_half, lf, lr, m, Iz, Cf, Cr, fz_f, fz_r, fiala
        )
        d0, d1, d2, d3, d4 = _single_track_derivative(
            psi + h * c2, vy + h * c3, r + h * c4, delta_end, vx_end, lf, lr, m, Iz, Cf, Cr, fz_f, fz_r, fiala
        )
        x += h6 * (a0 + 2.0 * b0 + 2.0 * c0 + d0)
        y += h6 * (a1 + 2.0 * b1 + 2.0 * c1 + d1)
        psi += h6 * (a2 + 2.0 * b2 + 2.0 * c2 + d2)
        vy += h6 * (a3 + 2.0 * b3 + 2.0 * c3 + d3)
        r += h6 * (a4 + 2.0 * b4 + 2.0 * c4 + d4)
        vx = vx_end
        # exact clamp against round-off
        delta = _min(_max(delta_end, -angle_max), angle_max)
    return x, y, psi, vy, r, delta, vx, rate_saturated, angle_saturated


class SingleTrackPlant:
    """Nonlinear dynamic single-track vehicle with a steering actuator, at a constant longitudinal speed
    or one driven by :meth:`set_longitudinal_acceleration` (the module docstring).

    :param params: vehicle parameters; ``Cf``, ``Cr`` are the nominal stiffnesses (per tyre);
        ``None``: :class:`VehicleParams` defaults
    :param speed_mps: initial longitudinal (body-frame) speed ``vx`` (m/s), > 0; constant while the
        longitudinal acceleration is 0 (the default)
    :param road_mu: road adhesion coefficient ``mu`` in (0, 1.2]
    :param limits: steering angle and rate limits; ``None``: :class:`SteeringLimits` defaults
    :param integration_hz: RK4 rate (Hz), >= 100
    :param tyre: one of :data:`rmpc_env.spec.TYRES`: ``"fiala"`` (default, saturating at ``mu Fz``) or ``"linear"``
    :param servo_time_constant_s: time constant ``tau`` (s) of the steering-angle servo
        (:func:`servo_angle`), in ``[0, 1]``; bandwidth ``1 / (2 pi tau)``; used in
        ``"steering_angle"`` mode only
    """

    def __init__(
        self,
        params: VehicleParams | None = None,
        speed_mps: float = DEFAULT_SPEED_MPS,
        road_mu: float = 1.0,
        limits: SteeringLimits | None = None,
        integration_hz: float = 200.0,
        tyre: str = "fiala",
        servo_time_constant_s: float = DEFAULT_SERVO_TIME_CONSTANT_S,
    ) -> None:
        params = VehicleParams() if params is None else params
        limits = SteeringLimits() if limits is None else limits
        if not isinstance(params, VehicleParams):
            raise ValueError(f"params must be a VehicleParams, got {type(params).__name__}")
        if not isinstance(limits, SteeringLimits):
            raise ValueError(f"limits must be a SteeringLimits, got {type(limits).__name__}")
        speed_mps = float(speed_mps)
        if not (math.isfinite(speed_mps) and speed_mps > 0.0):
            raise ValueError(f"speed_mps must be finite and > 0 m/s, got {speed_mps!r}")
        road_mu = float(road_mu)
        if not (0.0 < road_mu <= 1.2):
            raise ValueError(f"road_mu must be in (0, 1.2], got {road_mu!r}")
        integration_hz = float(integration_hz)
        if not (math.isfinite(integration_hz) and integration_hz >= 100.0):
            raise ValueError(f"integration_hz must be >= 100 Hz, got {integration_hz!r}")
        if tyre not in TYRES:
            raise ValueError(f"tyre must be one of {TYRES}, got {tyre!r}")
        servo_time_constant_s = float(servo_time_constant_s)
        if not (0.0 <= servo_time_constant_s <= 1.0):
            raise ValueError(f"servo_time_constant_s must be in [0, 1] s, got {servo_time_constant_s!r}")
        self.servo_time_constant_s = servo_time_constant_s
        self.params = params
        self.speed_mps = speed_mps
        self.road_mu = road_mu
        self.limits = limits
        self.integration_hz = integration_hz
        self.tyre = tyre
        self._fiala = tyre == "fiala"
        wheelbase = params.lf + params.lr
        # static load per tyre (N): half of each axle's share of the weight
        self.Fz_front = 0.5 * params.m * GRAVITY_MPS2 * params.lr / wheelbase
        self.Fz_rear = 0.5 * params.m * GRAVITY_MPS2 * params.lf / wheelbase
        self.Cf = params.Cf
        self.Cr = params.Cr
        self.longitudinal_acceleration_mps2 = 0.0
        """The held longitudinal acceleration ``ax`` (m/s^2) of the next :meth:`step` calls."""
        self._s = [0.0] * 6  # x, y, psi, vy, r, delta

    # ------------------------------------------------------------------ state
    def reset(self, state: np.ndarray | None = None) -> None:
        """Set the state ``[x, y, psi, vy, r, delta]`` (6,); ``None`` = all zeros.

        The steering angle is clipped to the actuator's angle limit.
        """
        if state is None:
            self._s = [0.0] * 6
            return
        values = np.asarray(state, dtype=float).reshape(-1)
        if values.shape != (6,) or not np.all(np.isfinite(values)):
            raise ValueError(f"state must be 6 finite numbers [x, y, psi, vy, r, delta], got {state!r}")
        s = [float(v) for v in values]
        s[5] = min(max(s[5], -self.limits.angle_max_rad), self.limits.angle_max_rad)
        self._s = s

    @property
    def state(self) -> np.ndarray:
        """``[x, y, psi, vy, r, delta]`` (6,), a copy."""
        return np.array(self._s)

    @property
    def state_tuple(self) -> tuple[float, ...]:
        """``(x, y, psi, vy, r, delta)`` as Python floats (m, m, rad, m/s, rad/s, rad).

        The same values as :attr:`state` without a numpy copy, for per-frame readers
        (the ego vehicle, the env's observation, reward and info).
        """
        return tuple(self._s)

    def set_pose(self, x: float, y: float, psi: float) -> None:
        """Set the pose ``(x, y, psi)`` (m, m, rad), keeping ``vy``, ``r`` and ``delta`` (a curved road's path frame)."""
        pose = [float(x), float(y), float(psi)]
        if not all(math.isfinite(v) for v in pose):
            raise ValueError(f"pose must be 3 finite numbers (x, y, psi), got {(x, y, psi)!r}")
        self._s[0:3] = pose

    def set_stiffness(self, Cf: float, Cr: float) -> None:
        """Set the true cornering stiffnesses (N/rad per tyre), both > 0."""
        Cf, Cr = float(Cf), float(Cr)
        if not (math.isfinite(Cf) and Cf > 0.0 and math.isfinite(Cr) and Cr > 0.0):
            raise ValueError(f"cornering stiffnesses must be finite and > 0 N/rad, got Cf={Cf!r}, Cr={Cr!r}")
        self.Cf, self.Cr = Cf, Cr

    def set_road_mu(self, road_mu: float) -> None:
        """Set the road adhesion coefficient ``mu`` in (0, 1.2]."""
        road_mu = float(road_mu)
        if not (0.0 < road_mu <= 1.2):
            raise ValueError(f"road_mu must be in (0, 1.2], got {road_mu!r}")
        self.road_mu = road_mu

    def set_longitudinal_acceleration(self, ax_mps2: float) -> None:
        """Hold the longitudinal acceleration ``ax`` (m/s^2) over the next :meth:`step` calls.

        ``|ax|`` must stay below the adhesion ``mu g``: the friction ellipse then leaves each tyre
        ``sqrt(1 - (ax / (mu g))^2)`` of its peak lateral force (module docstring).

        :raises ValueError: ``ax`` not finite, or ``|ax| >= road_mu * g``
        """
        ax = float(ax_mps2)
        limit = self.road_mu * GRAVITY_MPS2
        if not (math.isfinite(ax) and abs(ax) < limit):
            raise ValueError(
                f"longitudinal acceleration must be finite with |ax| < road_mu * g = {limit:.4g} m/s^2, got {ax_mps2!r}"
            )
        self.longitudinal_acceleration_mps2 = ax

    def lateral_force_share(self) -> float:
        """Share of the peak lateral tyre force the held longitudinal acceleration leaves (-), in (0, 1]:
        ``sqrt(1 - (ax / (mu g))^2)``, exactly 1 at ``ax = 0``."""
        ax = self.longitudinal_acceleration_mps2
        if ax == 0.0:
            return 1.0
        return math.sqrt(1.0 - (ax / (self.road_mu * GRAVITY_MPS2)) ** 2)

    # -------------------------------------------------------------- dynamics
    def _constants(self) -> tuple[float, float, float, float, float, float, float, float, float]:
        """``(vx, lf, lr, m, Iz, Cf, Cr, mu Fz_front, mu Fz_rear)``: the arguments of
        :func:`_single_track_derivative` and :func:`_integrate` after the state (the peak forces
        derated by :meth:`lateral_force_share` while ``ax != 0``)."""
        p = self.params
        fz_f, fz_r = self.road_mu * self.Fz_front, self.road_mu * self.Fz_rear
        if self.longitudinal_acceleration_mps2 != 0.0:
            share = self.lateral_force_share()
            fz_f, fz_r = fz_f * share, fz_r * share
        return (
            float(self.speed_mps), float(p.lf), float(p.lr), float(p.m), float(p.Iz), float(self.Cf), float(self.Cr),
            float(fz_f), float(fz_r),
        )  # fmt: skip

    def derivatives(self, state: np.ndarray, steering_rate: float) -> np.ndarray:
        """Time derivative of the state (6,) for a given steering rate (rad/s), no limits applied.

        :param state: ``[x, y, psi, vy, r, delta]`` (6,)
        :param steering_rate: ``d delta / dt`` (rad/s)
        """
        _x, _y, psi, vy, r, delta = (float(v) for v in np.asarray(state, dtype=float).reshape(6))
        d = _single_track_derivative(psi, vy, r, delta, *self._constants(), self._fiala)
        return np.array([*d, float(steering_rate)])

    def lateral_acceleration(self) -> float:
        """Lateral acceleration ``dvy + vx r`` of the current state (m/s^2)."""
        _x, _y, psi, vy, r, delta = self._s
        d = _single_track_derivative(psi, vy, r, delta, *self._constants(), self._fiala)
        return d[3] + self.speed_mps * r

    def slip_ratios(self) -> tuple[float, float]:
        """Front and rear ``|tan(alpha)|`` over :func:`fiala_sliding_slip` at the current state,
        stiffness and adhesion (-): >= 1 means the tyre slides fully (whichever tyre model runs)."""
        _, _, _, vy, r, delta = self._s
        p, vx = self.params, self.speed_mps
        front = abs(math.tan(delta - math.atan2(vy + p.lf * r, vx)))
        rear = abs(math.tan(-math.atan2(vy - p.lr * r, vx)))
        return (
            front / fiala_sliding_slip(self.Cf, self.road_mu * self.Fz_front),
            rear / fiala_sliding_slip(self.Cr, self.road_mu * self.Fz_rear),
        )

    def step(self, command: float, duration_s: float, mode: str = "steering_rate") -> dict:
        """Integrate the plant over ``duration_s`` with a held command.

        ``"steering_rate"``: the rate is clipped to ``rate_max`` and the angle stays inside
        ``[-angle_max, angle_max]`` (at a sub-step that would cross the limit the rate is
        reduced so that the angle reaches it exactly); the angle is piecewise linear.

        ``"steering_angle"``: the target ``clip(command, -angle_max, angle_max)`` is tracked
        by the rate-limited first-order servo of :func:`servo_angle` (time constant
        :attr:`servo_time_constant_s`), evaluated exactly at the RK4 stage times.

        :param command: steering rate (rad/s) or steering angle (rad), per ``mode``
        :param duration_s: integration time (s), > 0
        :param mode: ``"steering_rate"`` or ``"steering_angle"``
        :return: dict with ``steering_rate_applied`` (mean rate over ``duration_s``, rad/s),
            ``servo_rate_saturated`` (the actuator moved at ``rate_max`` at some sub-step:
            the rate clip in rate mode, the servo's rate limit in angle mode) and
            ``servo_angle_saturated`` (the angle limit stopped the actuator at some
            sub-step: rate mode with the command pushing outwards, or an angle command
            beyond the limit). These are the actuator's internal saturations; what a
            command asked for over a control period is judged by the env (its ``info``).
        """
        command = float(command)
        duration_s = float(duration_s)
        if not math.isfinite(command):
            raise ValueError(f"steering command must be finite, got {command!r}")
        if not (math.isfinite(duration_s) and duration_s > 0.0):
            raise ValueError(f"duration_s must be finite and > 0 s, got {duration_s!r}")
        if mode not in ACTION_TYPES:
            raise ValueError(f"mode must be one of {ACTION_TYPES}, got {mode!r}")
        n_sub = max(1, math.ceil(duration_s * self.integration_hz - 1e-9))
        ax = self.longitudinal_acceleration_mps2
        if not self.speed_mps + ax * duration_s > 0.0:
            raise ValueError(
                f"the held longitudinal acceleration {ax:g} m/s^2 stops the plant within the step "
                f"(vx = {self.speed_mps:g} m/s, {duration_s:g} s); the single-track model needs vx > 0"
            )
        x, y, psi, vy, r, delta = self._s
        delta_start = delta
        limits = self.limits
        *state, vx, rate_saturated, angle_saturated = _integrate(
            x, y, psi, vy, r, delta, command, duration_s, n_sub, mode == "steering_angle",
            float(limits.rate_max_radps), float(limits.angle_max_rad), self.servo_time_constant_s,
            *self._constants(), self._fiala, float(ax),
        )  # fmt: skip
        self._s = state
        self.speed_mps = vx
        delta = state[5]
        return {
            "steering_rate_applied": (delta - delta_start) / duration_s,
            "servo_rate_saturated": rate_saturated,
            "servo_angle_saturated": angle_saturated,
        }

"""A Kalman filter of the ego's lateral state with the sensor and actuator delays compensated by prediction.

The model is the tracking-error model of :func:`rmpc_env.model.error_dynamics` (nominal stiffness, the
env's speed) taken against the road's axis, ``y_ref = 0``, ``psi_ref = 0``: a reference the planner never
moves, so the estimate does not jump when the planner replans (the error against the plan is computed from
the estimate afterwards, :func:`controllers.planning.tracking_error`). Its state is extended with the
steering angle:

    z = [y, dy/dt, psi, dpsi/dt, delta]          (m, m/s, rad, rad/s, rad)

with input the commanded steering rate (``action_type="steering_rate"``: ``d delta/dt = rate``) or the
commanded angle (``"steering_angle"``: the first-order servo ``d delta/dt = (u - delta) / tau``, or
``delta = u`` at ``tau = 0``), discretized exactly (:func:`rmpc_env.model.discretize`). The measurement
is ``[y, vy, psi, r, delta]`` of ``obs["ego"]`` with ``vy = dy/dt - vx psi``; its covariance ``R`` is the
configured sensor noise (``info["control"]``, a standard deviation below :data:`STD_FLOOR` taken as it, so
that the filter is defined with exact sensors). The process noise ``Q`` is a piecewise-constant white
lateral acceleration, yaw acceleration and steering rate (:class:`KalmanTuning`), standing for what the
nominal linear model leaves out (the stiffness box, the nonlinear tyre, the actuator's limits).

Delays (whole control periods, :mod:`rmpc_env.sensors`): the observation of step ``k`` measures
``z(k - d)``; the command issued at step ``k`` acts from step ``k + m``. The filter keeps the estimate of
``z(k - d)`` and updates it with the measurement; it then propagates it open loop to ``k + m`` with the
inputs the plant applied and will apply (the commands issued ``m`` periods before each step, zero before the
episode), so that the controller acts on the state at which its command takes effect. The ego's ``x`` is
moved by ``vx (d + m) Ts``, the observed road users at their measured velocities, and the time since the
V2X warning by ``(d + m) Ts``.

The model is the straight road's: an observation of a curved road (``obs["road_curvature"]``: an arc or a
CommonRoad scene) is refused at :meth:`LateralKalmanEstimator.reset`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from rmpc_env.model import VehicleParams, discretize, error_dynamics
from rmpc_env.settings import ControlSettings, speed_departure
from rmpc_env.spec import OBJECT_FEATURES, ROAD_CURVATURE_KEY, V2X, Ego, Obj, v2x_warning_on

__all__ = [
    "STD_FLOOR",
    "KalmanFilter",
    "KalmanTuning",
    "LateralKalmanEstimator",
    "lateral_model",
    "measurement_model",
    "steady_state_covariance",
]

STD_FLOOR: float = 1e-6
"""Smallest measurement standard deviation of the filter (SI units): an exact sensor is taken as this precise."""


@dataclass(frozen=True)
class KalmanTuning:
    """Process noise of the filter: standard deviations of accelerations held over a control period.

    Chosen a priori, not tuned on episodes: about 20 % (the stiffness box ``kappa = 1.2``) of a lane
    change's peak lateral acceleration (2-3 m/s^2) and yaw acceleration (1-2 rad/s^2).

    :param lateral_acceleration_mps2: unmodelled lateral acceleration ``d2y/dt2`` (m/s^2)
    :param yaw_acceleration_radps2: unmodelled yaw acceleration (rad/s^2)
    :param steering_rate_radps: unmodelled steering rate (rad/s): the actuator's rate and angle limits
    """

    lateral_acceleration_mps2: float = 0.5
    yaw_acceleration_radps2: float = 0.3
    steering_rate_radps: float = 0.01

    def __post_init__(self) -> None:
        for name in ("lateral_acceleration_mps2", "yaw_acceleration_radps2", "steering_rate_radps"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0.0):
                raise ValueError(f"KalmanTuning.{name} must be a finite number > 0, got {value!r}")


def lateral_model(
    settings: ControlSettings, input_kind: str, params: VehicleParams | None = None, tuning: KalmanTuning | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The discrete model ``z(k+1) = A z(k) + B u(k) + w(k)``, ``cov(w) = Q`` (module docstring).

    :param settings: the env's ``info["control"]`` (control period, speed, servo time constant)
    :param input_kind: ``"steering_increment"`` (input: steering rate, rad/s) or ``"steering_angle"`` (rad)
    :param params: vehicle parameters (default: nominal)
    :param tuning: the process noise (default :class:`KalmanTuning`)
    :return: ``A`` (5, 5), ``B`` (5, 1), ``Q`` (5, 5)
    """
    params = params or VehicleParams()
    tuning = tuning or KalmanTuning()
    Ts = settings.control_period_s
    A4, B4, _ = error_dynamics(params, settings.speed_mps)
    G = np.zeros((5, 3))
    G[1, 0] = G[3, 1] = G[4, 2] = 1.0  # accelerations of dy/dt, dpsi/dt and the steering angle
    Ac = np.zeros((5, 5))
    Ac[:4, :4] = A4
    Ac[:4, 4:] = B4
    Bc = np.zeros((5, 1))
    tau = settings.steering_servo_time_constant_s
    if input_kind == "steering_angle" and tau == 0.0:
        Ad4, Bd4, Gd4 = discretize(A4, B4, G[:4, :2], Ts)
        A = np.zeros((5, 5))
        A[:4, :4] = Ad4
        B = np.vstack([Bd4, [[1.0]]])  # delta(k+1) = u(k): the angle is applied within the period
        Gd = np.zeros((5, 3))
        Gd[:4, :2] = Gd4
        Gd[4, 2] = Ts
    else:
        if input_kind == "steering_angle":
            Ac[4, 4] = -1.0 / tau
            Bc[4, 0] = 1.0 / tau
        elif input_kind == "steering_increment":
            Bc[4, 0] = 1.0
        else:
            raise ValueError(f"input_kind must be 'steering_increment' or 'steering_angle', got {input_kind!r}")
        A, B, Gd = discretize(Ac, Bc, G, Ts)
    stds = np.array([tuning.lateral_acceleration_mps2, tuning.yaw_acceleration_radps2, tuning.steering_rate_radps])
    Q = Gd @ np.diag(stds**2) @ Gd.T
    return A, B, Q


def measurement_model(settings: ControlSettings) -> tuple[np.ndarray, np.ndarray]:
    """``y = C z + v``, ``cov(v) = R``: the measured ``[y, vy, psi, r, delta]`` of the state ``z``.

    :return: ``C`` (5, 5), ``R`` (5, 5) diagonal from the configured noise (floored at :data:`STD_FLOOR`)
    """
    C = np.eye(5)
    C[1, 2] = -settings.speed_mps  # vy = dy/dt - vx psi
    noise = settings.sensor_noise
    stds = np.array(
        [noise.position_m, noise.lateral_speed_mps, noise.heading_rad, noise.yaw_rate_radps, noise.steering_angle_rad]
    )
    return C, np.diag(np.maximum(stds, STD_FLOOR) ** 2)


def steady_state_covariance(A: np.ndarray, C: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """The filter's steady-state prior covariance: the solution ``P`` of the discrete algebraic Riccati
    equation ``P = A P A' - A P C' (C P C' + R)^-1 C P A' + Q`` (``scipy.linalg.solve_discrete_are``).

    :raises ValueError: the solution is not symmetric positive semi-definite or does not satisfy the equation
    """
    P = scipy.linalg.solve_discrete_are(A.T, C.T, Q, R)
    S = C @ P @ C.T + R
    residual = A @ P @ A.T - A @ P @ C.T @ np.linalg.solve(S, C @ P @ A.T) + Q - P
    scale = max(1.0, float(np.max(np.abs(P))))
    if not np.allclose(P, P.T, atol=1e-9 * scale) or np.min(np.linalg.eigvalsh(0.5 * (P + P.T))) < -1e-9 * scale:
        raise ValueError("solve_discrete_are returned a covariance that is not symmetric positive semi-definite")
    if np.max(np.abs(residual)) > 1e-8 * scale:
        raise ValueError(f"the Riccati solution does not satisfy the equation (residual {np.max(np.abs(residual)):.3g})")
    return P


class KalmanFilter:
    """The linear Kalman filter of ``x(k+1) = A x(k) + B u(k) + w``, ``y = C x + v`` (covariances ``Q``, ``R``).

    :param A: (n, n)
    :param B: (n, m)
    :param C: (p, n)
    :param Q: (n, n) process noise covariance
    :param R: (p, p) measurement noise covariance, positive definite
    """

    def __init__(self, A: np.ndarray, B: np.ndarray, C: np.ndarray, Q: np.ndarray, R: np.ndarray) -> None:
        self.A, self.B, self.C, self.Q, self.R = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (A, B, C, Q, R))
        n = self.A.shape[0]
        self.x = np.zeros(n)
        """The estimate (n,)."""
        self.P = np.eye(n)
        """Its covariance (n, n)."""

    def initialize(self, x: np.ndarray, P: np.ndarray) -> None:
        """Set the estimate and its covariance."""
        self.x = np.asarray(x, dtype=float).copy()
        self.P = np.asarray(P, dtype=float).copy()

    def predict(self, u: np.ndarray | float) -> None:
        """Time update with the input ``u`` applied over the period."""
        self.x = self.A @ self.x + self.B @ np.atleast_1d(np.asarray(u, dtype=float))
        self.P = self.A @ self.P @ self.A.T + self.Q

    def update(self, y: np.ndarray) -> None:
        """Measurement update with ``y`` (p,) (Joseph form, so ``P`` stays symmetric positive semi-definite)."""
        S = self.C @ self.P @ self.C.T + self.R
        K = np.linalg.solve(S, self.C @ self.P).T
        self.x = self.x + K @ (np.asarray(y, dtype=float) - self.C @ self.x)
        I_KC = np.eye(self.A.shape[0]) - K @ self.C
        self.P = I_KC @ self.P @ I_KC.T + K @ self.R @ K.T


class LateralKalmanEstimator:
    """The policies' ``estimator="kalman"``: the filter of the module docstring on the env's observation.

    :param settings: the env's ``info["control"]`` (noise, delays, control period, speed, limits)
    :param input_kind: the tracker's ``"steering_increment"`` (the policy commands a rate) or ``"steering_angle"``
    :param tuning: the process noise
    """

    def __init__(self, settings: ControlSettings, input_kind: str, tuning: KalmanTuning | None = None) -> None:
        self.settings = settings
        self.input_kind = input_kind
        A, B, Q = lateral_model(settings, input_kind, tuning=tuning)
        C, R = measurement_model(settings)
        self.filter = KalmanFilter(A, B, C, Q, R)
        from controllers.estimation.objects import ObjectTracker

        self.objects = ObjectTracker(settings)
        """The road users' tracks (:class:`~controllers.estimation.objects.ObjectTracker`)."""
        self._filtered_objects: np.ndarray | None = None
        self.sensor_delay = settings.sensor_delay_steps
        self.actuator_delay = settings.actuator_delay_steps
        self._commands: list[float] = []
        self._step = 0
        self._at_reset = False
        self.last_estimate: np.ndarray | None = None
        """The last estimated ``obs["ego"]`` (7,), float64."""

    def _applied(self, j: int) -> float:
        """The input the plant applies at step ``j``: the command issued ``m`` steps before, zero before the episode."""
        i = j - self.actuator_delay
        return self._commands[i] if 0 <= i < len(self._commands) else 0.0

    def _measurement(self, ego: np.ndarray) -> np.ndarray:
        return ego[[Ego.Y, Ego.VY, Ego.PSI, Ego.R, Ego.DELTA]].astype(float)

    def reset(self, obs: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Start an episode from its first observation; returns the estimated observation.

        :raises ValueError: the observation is of a curved road (it has ``obs["road_curvature"]``)
        """
        if ROAD_CURVATURE_KEY in obs:
            raise ValueError(
                f"estimator='kalman' does not support a curved road (the observation has {ROAD_CURVATURE_KEY!r}: "
                "road_curvature != 0 or scenario='commonroad'): its model is the straight road's; "
                "supported: a straight road (road_curvature=0), or estimator=None"
            )
        self._commands = []
        self._step = 0
        self._at_reset = True
        C, R = self.filter.C, self.filter.R
        C_inv = np.linalg.inv(C)
        y = self._measurement(np.asarray(obs["ego"]))
        self.filter.initialize(C_inv @ y, C_inv @ R @ C_inv.T + self.filter.Q)
        self.objects.reset()
        self._filter_objects(obs)
        return self._predicted(obs)

    def _filter_objects(self, obs: Mapping[str, np.ndarray]) -> None:
        ego = np.asarray(obs["ego"], dtype=float)
        self._filtered_objects = self.objects.update(np.asarray(obs["objects"]), ego[[Ego.X, Ego.Y]])

    def estimate(self, obs: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The estimated observation of this step: the first call after :meth:`reset` is of the reset's
        observation (the policy's first ``act``), each further call of the next step's."""
        if self.last_estimate is None:  # never reset: this is the first observation
            self.reset(obs)
        if self._at_reset:
            self._at_reset = False
            return self._predicted(obs)
        self._check_speed(obs)
        self._step += 1
        k_meas = self._step - self.sensor_delay  # the step the measurement is of
        self.filter.predict(self._applied(k_meas - 1))
        self.filter.update(self._measurement(np.asarray(obs["ego"])))
        self._filter_objects(obs)
        return self._predicted(obs)

    def _check_speed(self, obs: Mapping[str, np.ndarray]) -> None:
        """Refuse an ego whose speed left the one the filter's model is designed at.

        :raises ValueError: ``obs["ego"]``'s ``vx`` differs from ``settings.speed_mps`` by more than
            :data:`rmpc_env.settings.SPEED_TOLERANCE_MPS` (an ego under ``ego_speed_control="idm"``)
        """
        off = speed_departure(obs, self.settings.speed_mps)
        if off is not None:
            raise ValueError(
                f"estimator='kalman' models the ego at its constant speed {self.settings.speed_mps:g} m/s, but it drives "
                f"at {off[1]:.3g} m/s (ego_speed_control='idm' varies it); supported: ego_speed_control='constant', or "
                "estimator=None"
            )

    def command(self, value: float) -> None:
        """Record the command issued at this step (rad/s, or rad for ``"steering_angle"``), as the plant will apply it."""
        self._commands.append(float(value))

    def _predicted(self, obs: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The observation with the ego's state propagated from the measurement's step to ``k + m``."""
        limits = self.settings.steering_limits
        z = self.filter.x.copy()
        start = self._step - self.sensor_delay
        for j in range(start, self._step + self.actuator_delay):
            z = self.filter.A @ z + self.filter.B[:, 0] * self._applied(j)
            z[4] = float(np.clip(z[4], -limits.angle_max_rad, limits.angle_max_rad))
        horizon_s = (self.sensor_delay + self.actuator_delay) * self.settings.control_period_s
        measured = np.asarray(obs["ego"], dtype=float)
        vx = measured[Ego.VX]
        ego = measured.copy()
        ego[Ego.X] = measured[Ego.X] + vx * horizon_s
        ego[Ego.Y], ego[Ego.PSI], ego[Ego.R], ego[Ego.DELTA] = z[0], z[2], z[3], z[4]
        ego[Ego.VY] = z[1] - vx * z[2]
        self.last_estimate = ego
        out = dict(obs)
        out["ego"] = ego.astype(np.asarray(obs["ego"]).dtype)
        objects = np.asarray(obs["objects"])
        assert self._filtered_objects is not None
        rows = self._filtered_objects.reshape(-1, len(OBJECT_FEATURES)).copy()
        present = rows[:, Obj.PRESENT] > 0.0
        # world position of each road user, moved at its velocity, relative to the estimated ego
        rows[present, Obj.DX] += measured[Ego.X] + rows[present, Obj.VX] * horizon_s - ego[Ego.X]
        rows[present, Obj.DY] += measured[Ego.Y] + rows[present, Obj.VY] * horizon_s - ego[Ego.Y]
        if horizon_s > 0.0:
            v2x = np.asarray(obs["v2x"], dtype=float).copy()
            if v2x_warning_on(v2x):
                v2x[V2X.TIME_SINCE_WARNING] += horizon_s
            out["v2x"] = v2x.astype(np.asarray(obs["v2x"]).dtype)
        out["objects"] = rows.reshape(objects.shape).astype(objects.dtype)
        return out

"""Hierarchical policies: the APF planner (upper layer) + an RMPC/LQR tracker (lower layer).

``controllers.make(name, **options)`` builds a :class:`HierarchicalPolicy` for ``offline``,
``offset-offline``, ``offline-no-am``, ``online``, ``lqr`` and ``nominal-mpc``. At each control step it

1. lets the :class:`~controllers.planning.APFPlanner` replan (>= 10 Hz, and at once on a V2X
   warning or a newly visible pedestrian),
2. computes the Rajamani error state against the plan (:func:`controllers.planning.tracking_error`)
   and builds the tracker's state: ``[e_y, de_y, e_psi, de_psi, delta_prev, psi_dot_ref]``
   (augmented trackers, ``delta_prev`` = ``obs["ego"][Ego.DELTA]``) or ``[e_y, de_y, e_psi, de_psi]``
   (``offline-no-am``),
3. turns the tracker's output into the env's normalized action: ``Delta u / Ts /
   steering_rate_max`` (``action_type="steering_rate"``) or ``delta_f / steering_angle_max``
   (``action_type="steering_angle"``, ``offline-no-am``), clipped to ``[-1, 1]``.

The policy reads the observation, the road adhesion included
(``obs["v2x"][V2X.ROAD_MU_ESTIMATE]``, read at every step; the planner bounds its lateral
acceleration by it, so single and vector use agree), and, at :meth:`HierarchicalPolicy.reset`,
the env's ``info["control"]`` (a :class:`~rmpc_env.settings.ControlSettings`, read by
:func:`~rmpc_env.settings.control_settings_of`; the env docstring's Info section). It is designed
for those settings: the tracker for the control period
``control_period_s``, the steering limits and the speed ``speed_mps``
(:class:`~controllers.rmpc.trackers.TrackerDesign`; one tracker per design is built and kept
in this process, the offline tables are also cached on disk; the table policies
:data:`SCHEDULED_TRACKERS` take the table of the speed cell holding ``speed_mps``,
:mod:`controllers.rmpc.speed_schedule`), the planner for the control
period (its horizon kept at ``n_traj * Ts`` = 2 s by default). ``reset`` raises
``ValueError`` naming the setting and what is supported when the policy cannot serve it:

- no ``info["control"]`` (an old caller, or ``info=None``): nothing to design for; a bad one
  (a value of the wrong type or out of range, naming the key);
- an ``info`` of another env than ``obs``: its ``speed_mps`` or ``observation_objects`` contradict
  the observation's ego speed or object rows (:meth:`~rmpc_env.settings.ControlSettings.check_observation`);
- ``observation_mode`` other than ``"physical"``: the planner and tracker read SI units;
- ``action_type``: the augmented trackers command the steering rate, ``offline-no-am`` the
  angle (:attr:`HierarchicalPolicy.action_type`);
- ``speed_mps`` outside :data:`SPEED_RANGE_MPS`, the range the offline tables are scheduled
  over (the docs' Results page gives the benchmark's success per speed);
- a setting that contradicts a design fixed at construction (``Ts=``, ``limits=``, a
  ``speed_mps`` tracker option, a ready ``tracker=`` or ``planner=``);
- ``nominal-mpc``: a control period whose 2.5 s horizon falls outside
  :data:`~controllers.rmpc.nominal_mpc.HORIZON_STEPS_RANGE` (the tracker's build raises).

:meth:`HierarchicalPolicy.act` before any ``reset`` raises ``RuntimeError``; so does an
observation of an episode's first step (the ego at ``x = 0`` with zero heading, lateral
velocity, yaw rate and steering, and no V2X warning: :func:`is_first_step`) after the policy
has acted in an episode, since it needs the new episode's ``reset(obs, info)``. With sensor noise
or a sensor delay (``info["control"]``, :mod:`rmpc_env.sensors`) no observation tells an episode's
first step: the check is off, and a vector env's restarts need ``episode_start`` flags (SB3 passes them).

``estimator="kalman"`` (:mod:`controllers.estimation`): the planner and the tracker act on the
estimated observation (the ego's lateral state filtered, and with the delays, everything predicted to
the step at which the command acts); the diagnostics add ``xi_measured`` (the error of the raw
measurement against the same plan) and ``ego_estimate``.

Vector envs: :meth:`HierarchicalPolicy.reset` also takes a batch (the vector env's
``reset()`` output, ``infos`` as ``gymnasium.vector`` gives them) and then keeps one
independent copy of itself per sub-env (:meth:`HierarchicalPolicy.clone`), each reset with
its sub-env's info; :meth:`HierarchicalPolicy.predict` acts on a batch of observations
(leading axis = sub-env). A copy restarts (with its sub-env's last reset info: an autoreset
keeps the sub-env's configuration) when the observation is an episode's first step, so the
actions are those of a correctly reset single env under both of gymnasium's autoreset modes
(``NEXT_STEP``, the default, where the step after the end returns the reset observation, and
``SAME_STEP``); ``episode_start`` flags (SB3 passes them) also restart the copies they mark.
:class:`PolicyBatch` does the same for any list of policies.

Bound to an env (``controllers.make(name, env=env)``, :meth:`HierarchicalPolicy.bind`), the policy
needs no ``reset``: :meth:`HierarchicalPolicy.predict` resets itself (one copy per sub-env) on its
first call and restarts a copy at each episode start with the settings the env holds for the new
episode (:class:`~controllers.binding.EnvBinding`), which is what stable-baselines3's
``evaluate_policy(policy, vec_env)`` needs. An unbound policy's first ``predict`` without a
``reset`` raises ``RuntimeError`` saying how to bind it.
"""

from __future__ import annotations

import copy
import itertools
import time
from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any, cast

import numpy as np

from controllers.base import (
    DEFAULT_DESIGN,
    DESIGNED_TRACKERS,
    INPUT_KINDS,
    TRACKER_NAMES,
    Policy,
    PolicyDiagnostics,
    Tracker,
    design_label,
)
from controllers.binding import BindablePolicy, EnvBinding, episode_starts, is_first_step, split_batch, starts_new_episode
from controllers.planning import APFPlanner, PlannerConfig, Trajectory, plan_error, validate_observation
from controllers.rmpc.designs import design_options
from controllers.rmpc.speed_schedule import SPEED_GRID_MPS, speed_cell
from rmpc_env.limits import SteeringLimits
from rmpc_env.model import DEFAULT_SPEED_MPS
from rmpc_env.settings import DEFAULT_CONTROL, SPEED_TOLERANCE_MPS, ControlSettings, control_settings_of
from rmpc_env.spec import ACTION_TYPES, OBSERVATION_MODES, Ego

__all__ = [
    "SCHEDULED_TRACKERS",
    "SERVO_TIME_CONSTANT_MAX_S",
    "SPEED_RANGE_MPS",
    "HierarchicalPolicy",
    "PolicyBatch",
    "is_first_step",
    "split_batch",
]

SPEED_RANGE_MPS: tuple[float, float] = (SPEED_GRID_MPS[0], SPEED_GRID_MPS[-1])
"""Ego speeds (m/s, inclusive) the hierarchical policies accept: the range of the offline tables' speed
schedule (:data:`~controllers.rmpc.speed_schedule.SPEED_GRID_MPS`, 6.25-35 m/s); the docs' Results page gives
the benchmark's success per speed (every episode of its sweep, 10-30 m/s, `mu` 1 and 0.5) and on the recorded
CommonRoad scenes (9.65 and 28.27 m/s)."""

SCHEDULED_TRACKERS: tuple[str, ...] = ("offline", "offset-offline", "offline-no-am")
"""The policies whose offline table is designed for the speed cell of the env's speed
(:func:`~controllers.rmpc.speed_schedule.speed_cell`), unless a ``speed_cell_mps`` tracker option is given."""

SERVO_TIME_CONSTANT_MAX_S: float = 0.03
"""Largest steering-servo time constant (s) the angle-commanding ``offline-no-am`` is validated for: the
env's default; its design treats the commanded angle as applied within the control period."""

_DEFAULT_HORIZON_S = PlannerConfig.n_traj * PlannerConfig.Ts  # the planner's default horizon (s)
_TRACKERS: dict[tuple[str, str], Tracker] = {}
"""One tracker per ``(name, design)`` built in this process; policies take deep copies."""


def _cached_tracker(name: str, options: Mapping[str, Any]) -> Tracker:
    """A fresh copy of the tracker ``name`` for the design ``options`` (built once per process)."""
    from controllers.rmpc.trackers import make_tracker

    key = (name, repr(sorted(options.items())))
    if key not in _TRACKERS:
        _TRACKERS[key] = make_tracker(name, **options)
    return copy.deepcopy(_TRACKERS[key])


_PLANNER_KEYS = frozenset(PlannerConfig.__dataclass_fields__)


def _is_batch(obs: Mapping[str, np.ndarray]) -> bool:
    if not isinstance(obs, Mapping) or "ego" not in obs:
        raise ValueError("observation must be the env's Dict observation (keys ego, objects, road, v2x)")
    ndim = np.asarray(obs["ego"]).ndim
    if ndim not in (1, 2):
        raise ValueError(f"observation['ego'] must have shape (7,) or (n_envs, 7), got {np.asarray(obs['ego']).shape}")
    return ndim == 2


class HierarchicalPolicy(BindablePolicy):
    """APF planner + the tracker ``name`` acting on RmpcLaneChange-v0 (see the module docstring).

    The constructor builds the tracker for the default env's settings
    (:data:`~rmpc_env.settings.DEFAULT_CONTROL`: ``Ts`` = 0.05 s, the default steering limits, 15 m/s)
    or the ones given; :meth:`reset` rebuilds it for the env's
    ``info["control"]`` when they differ.

    :param name: tracker name, one of ``controllers.TRACKER_NAMES``
    :param design: ``"project"`` (default) or ``"paper"`` (:mod:`controllers.rmpc.designs`); trackers without
        designs (:data:`~controllers.base.DESIGNED_TRACKERS`) take the default only
    :param tracker: a ready tracker to use instead of ``controllers.make_tracker(name, ...)``;
        it is declared designed for ``Ts`` and ``limits`` (and for its ``design``, if it has one)
        and a reset on an env with other settings raises ``ValueError``
    :param planner: a ready :class:`APFPlanner` (default: built from the planner options); a
        reset on an env with another control period raises ``ValueError``
    :param limits: steering limits of the design; given, the env's ``steering_angle_max`` /
        ``steering_rate_max`` must equal them (default: the env's)
    :param Ts: control period of the design (s); given, the env's ``1 / policy_frequency`` must
        equal it (default: the env's)
    :param tracker_options: keyword arguments of ``make_tracker``
    :param estimator: what the planner and tracker act on: ``"none"`` (the observation as measured) or
        ``"kalman"`` (:mod:`controllers.estimation`: a Kalman filter of the ego's lateral state, tuned from the
        env's configured sensor noise, with the sensor and actuator delays compensated by prediction)
    :param estimator_options: fields of :class:`~controllers.estimation.KalmanTuning` (``"kalman"`` only)
    :param options: :class:`~controllers.planning.PlannerConfig` fields (e.g. ``n_traj=40``,
        ``road_mu=0.3`` overrides the observation's adhesion estimate); any other key is passed to ``make_tracker``
    """

    def __init__(
        self,
        name: str,
        *,
        design: str = DEFAULT_DESIGN,
        tracker: Tracker | None = None,
        planner: APFPlanner | None = None,
        limits: SteeringLimits | None = None,
        Ts: float | None = None,
        tracker_options: Mapping[str, Any] | None = None,
        estimator: str = "none",
        estimator_options: Mapping[str, Any] | None = None,
        **options: Any,
    ) -> None:
        from controllers.estimation import check_estimator

        self.estimator = estimator
        """``"none"`` or ``"kalman"`` (:data:`controllers.estimation.ESTIMATORS`)."""
        self._estimator_tuning = check_estimator(estimator, estimator_options)
        self._estimator: Any = None
        if name not in TRACKER_NAMES:
            raise ValueError(f"unknown hierarchical policy {name!r}; valid: {', '.join(TRACKER_NAMES)}")
        if Ts is not None and not (np.isfinite(Ts) and Ts > 0):
            raise ValueError(f"Ts must be finite and > 0 s, got {Ts!r}")
        designed = design_options(name, design)
        if tracker is not None and design != DEFAULT_DESIGN:
            raise ValueError(f"design={design!r} builds its own tracker; give either tracker= or design=, not both")
        self.name = name
        self.design: str | None = design if name in DESIGNED_TRACKERS else None
        """The tracker's design (``None``: a tracker with one design)."""
        self.label = design_label(name, self.design)
        """The controller's label in records and reports (``offline``, ``offline@paper``)."""
        self.Ts = DEFAULT_CONTROL.control_period_s if Ts is None else float(Ts)
        self.limits = limits or DEFAULT_CONTROL.steering_limits
        planner_options = {k: v for k, v in options.items() if k in _PLANNER_KEYS}
        extra_tracker_options = {k: v for k, v in options.items() if k not in _PLANNER_KEYS}
        if planner is not None and planner_options:
            raise ValueError(f"give either planner= or planner options, not both (got {sorted(planner_options)})")
        # what the caller fixed; the rest follows the env at reset
        self._pinned_ts = Ts is not None or planner is not None or tracker is not None
        self._pinned_limits = limits is not None or tracker is not None
        self._planner_given = planner is not None
        self._planner_options = planner_options
        self._tracker_given = tracker is not None
        self.planner = planner or APFPlanner(Ts=self.Ts, **planner_options)
        if tracker is None:
            self._tracker_options: dict[str, Any] = {**designed, **dict(tracker_options or {}), **extra_tracker_options}
            self._pinned_speed = "speed_mps" in self._tracker_options
            tracker = _cached_tracker(name, self._design_options(self.Ts, self.limits, None))
        elif extra_tracker_options or tracker_options:
            raise ValueError(f"give either tracker= or tracker options, not both (got {sorted(extra_tracker_options)})")
        else:
            self._tracker_options = {}
            self._pinned_speed = False
        kind = getattr(tracker, "input_kind", None)
        if kind not in INPUT_KINDS:
            raise ValueError(f"tracker.input_kind must be 'steering_increment' or 'steering_angle', got {kind!r}")
        if not isinstance(tracker, Tracker):
            raise ValueError(
                f"tracker {type(tracker).__name__} is not a controllers.base.Tracker "
                "(needs model, input_kind, diagnostics, control(xi) and reset())"
            )
        self.tracker: Tracker = tracker
        self.input_kind: str = kind
        self.action_type: str = "steering_angle" if kind == "steering_angle" else "steering_rate"
        """The env config ``action_type`` this policy commands (the only one it accepts)."""
        self.settings: ControlSettings | None = None
        """The env's ``info["control"]`` of the last :meth:`reset` (``None`` before)."""
        self.diagnostics: PolicyDiagnostics = {}
        self._info: dict[str, Any] | None = None
        self._copies: list[HierarchicalPolicy] | None = None
        self._binding: EnvBinding | None = None
        self._steps = 0

    # ------------------------------------------------------------------ design

    def _design_options(self, Ts: float, limits: SteeringLimits, speed_mps: float | None) -> dict[str, Any]:
        """The tracker options of the design for these settings (``speed_mps=None``: the default speed).

        A table policy (:data:`SCHEDULED_TRACKERS`) gets the speed cell of its design speed when
        that speed is in the schedule's range (``speed_cell_mps``, unless given as an option).
        """
        options = {"Ts": Ts, "limits": limits, **self._tracker_options}
        if speed_mps is not None and not self._pinned_speed:
            options["speed_mps"] = speed_mps
        speed = float(options.get("speed_mps", DEFAULT_SPEED_MPS))
        cell = options.get("speed_cell_mps")
        if cell is not None:
            cell = options["speed_cell_mps"] = tuple(cell)  # the design's form: a list would not equal it at the next reset
            if "speed_mps" not in options and not cell[0] <= speed <= cell[1]:
                options["speed_mps"] = float(cell[0])  # before any reset: a speed of the given cell
        lo, hi = SPEED_RANGE_MPS
        if self.name in SCHEDULED_TRACKERS and "speed_cell_mps" not in options and lo <= speed <= hi:
            options["speed_cell_mps"] = speed_cell(speed)
        return options

    def _schedule(self, speed_mps: float) -> None:
        """Re-design the tracker for the ego's current speed ``speed_mps`` (m/s) when its design does not serve it.

        A design serves the speeds of its ``speed_cell_mps``, or, designed at one speed (the episode's start
        speed), that speed alone. Out of it, the tracker becomes the design for the cell of ``speed_mps``
        (:func:`~controllers.rmpc.speed_schedule.speed_cell`; at the cell's middle speed, robust over the cell
        where the design is robust; built once per process, :func:`_cached_tracker`), reset.

        :raises ValueError: ``speed_mps`` outside :data:`SPEED_RANGE_MPS`, or a design fixed at construction
            (``tracker=`` or a ``speed_mps`` tracker option) that does not serve it
        """
        design = getattr(self.tracker, "design", None)
        if design is None or _serves(design, speed_mps):
            return
        lo, hi = SPEED_RANGE_MPS
        if not (lo <= speed_mps <= hi):
            raise ValueError(
                f"the ego's speed {speed_mps:.4g} m/s left the range {self.name!r} is validated for: {lo:g}-{hi:g} m/s "
                "(controllers.hierarchical.SPEED_RANGE_MPS)"
            )
        if self._tracker_given or self._pinned_speed:
            raise ValueError(
                f"the ego's speed {speed_mps:.4g} m/s is outside the design of this {self.name!r} policy "
                f"(speed_mps={design.speed_mps:g}, speed_cell_mps={design.speed_cell_mps}, fixed by tracker= or the "
                "speed_mps tracker option); build the policy without them to follow the ego's speed"
            )
        self.tracker = _cached_tracker(self.name, self._cell_design_options(speed_cell(speed_mps)))
        self.tracker.reset()

    def prepare_speeds(self, low_mps: float, high_mps: float) -> None:
        """Build now the tracker designs :meth:`act` re-schedules to while the ego's speed stays in
        ``[low_mps, high_mps]`` (m/s, clipped to :data:`SPEED_RANGE_MPS`): one per speed cell, kept in this process,
        so that a speed change in the episode costs a look-up, not a table load and certificate check.

        :raises RuntimeError: before :meth:`reset`
        :raises ValueError: ``low_mps > high_mps``
        :raises controllers.rmpc.lmi.LMIError: a cell's table does not certify
        """
        if self.settings is None:
            raise RuntimeError(f"{self.name!r} policy: call reset(obs, info) before prepare_speeds()")
        if not low_mps <= high_mps:
            raise ValueError(f"prepare_speeds needs low_mps <= high_mps, got {low_mps!r} > {high_mps!r}")
        design = getattr(self.tracker, "design", None)
        if design is None or self._tracker_given or self._pinned_speed:
            return  # a fixed design: nothing to schedule
        lo, hi = max(low_mps, SPEED_RANGE_MPS[0]), min(high_mps, SPEED_RANGE_MPS[1])
        for cell in itertools.pairwise(SPEED_GRID_MPS):
            if cell[1] < lo or cell[0] > hi or _serves(design, 0.5 * (cell[0] + cell[1])):
                continue
            _cached_tracker(self.name, self._cell_design_options(cell))

    def _cell_design_options(self, cell: tuple[float, float]) -> dict[str, Any]:
        """The tracker options of the design for the speed cell ``cell`` (m/s): at its middle speed, over the cell."""
        return {**self._design_options(self.Ts, self.limits, 0.5 * (cell[0] + cell[1])), "speed_cell_mps": cell}

    def _fit(self, settings: ControlSettings) -> None:
        """Design the planner and tracker for the env's ``settings`` or raise ``ValueError``."""
        action_type = settings.action_type
        if action_type != self.action_type:
            supported = self.action_type
            raise ValueError(
                f"action_type={action_type!r} is not supported by {self.name!r}: it commands the "
                f"{'steering angle' if supported == 'steering_angle' else 'steering rate'}; supported: "
                f"action_type={supported!r} (valid env values: {', '.join(ACTION_TYPES)})"
            )
        servo_tau = settings.steering_servo_time_constant_s
        if action_type == "steering_angle" and servo_tau > SERVO_TIME_CONSTANT_MAX_S:
            raise ValueError(
                f"steering_servo_time_constant_s={servo_tau:g} s is not supported by {self.name!r}: its design takes "
                f"the commanded angle as applied within the control period; supported: <= {SERVO_TIME_CONSTANT_MAX_S:g} s "
                "(controllers.hierarchical.SERVO_TIME_CONSTANT_MAX_S, the validated default)"
            )
        speed = settings.speed_mps
        lo, hi = SPEED_RANGE_MPS
        if not (lo <= speed <= hi):
            raise ValueError(
                f"speed={speed:g} m/s is outside the range {self.name!r} is validated for: {lo:g}-{hi:g} m/s "
                "(controllers.hierarchical.SPEED_RANGE_MPS)"
            )
        Ts = settings.control_period_s
        limits = settings.steering_limits
        if self._pinned_ts and not np.isclose(Ts, self.Ts, rtol=0, atol=1e-12):
            raise ValueError(
                f"control period {Ts:g} s (policy_frequency={1 / Ts:g}) differs from the {self.Ts:g} s this "
                f"{self.name!r} policy was built for (Ts=, tracker= or planner=); supported: policy_frequency={1 / self.Ts:g}"
            )
        if self._pinned_limits and limits != self.limits:
            raise ValueError(
                f"steering limits steering_angle_max={limits.angle_max_rad:g}, steering_rate_max={limits.rate_max_radps:g} "
                f"differ from the design of this {self.name!r} policy (limits= or tracker=); supported: "
                f"steering_angle_max={self.limits.angle_max_rad:g}, steering_rate_max={self.limits.rate_max_radps:g}"
            )
        design = getattr(self.tracker, "design", None)
        if self._tracker_given and design is not None:
            wanted = {"Ts": Ts, "limits": limits, "speed_mps": speed}
            have = {key: getattr(design, key, None) for key in wanted}
            if have != wanted:
                raise ValueError(f"the given tracker's design {have} does not match the env's settings {wanted}")
        if self._pinned_speed and float(self._tracker_options["speed_mps"]) != speed:
            raise ValueError(
                f"speed={speed:g} m/s differs from the tracker option speed_mps={self._tracker_options['speed_mps']:g} "
                f"of this {self.name!r} policy; supported: speed={self._tracker_options['speed_mps']:g}"
            )
        if not self._tracker_given:
            options = self._design_options(Ts, limits, speed)
            current = getattr(self.tracker, "design", None)
            if current is None or any(getattr(current, key) != value for key, value in options.items()):
                self.tracker = _cached_tracker(self.name, options)
        if not self._planner_given and not np.isclose(self.planner.config.Ts, Ts, rtol=0, atol=1e-12):
            n_traj = self._planner_options.get("n_traj", max(2, round(_DEFAULT_HORIZON_S / Ts)))
            self.planner = APFPlanner(replace(self.planner.config, Ts=Ts, n_traj=n_traj))
        self.Ts, self.limits = Ts, limits

    # ------------------------------------------------------------------ episode

    def reset(self, obs: Mapping[str, np.ndarray] | None = None, info: Mapping[str, Any] | None = None) -> None:
        """Start an episode: call with the env's ``reset()`` output (a vector env's: a batch).

        :raises ValueError: no ``info["control"]``, or a setting this policy cannot serve
            (module docstring)
        """
        if obs is not None and _is_batch(obs):
            singles = split_batch(obs)
            batch = []
            for i, single in enumerate(singles):
                copy_i = self.clone()
                copy_i.reset(single, _info_at(info, i))
                batch.append(copy_i)
            self._copies = batch
            return
        settings = control_settings_of(info, obs, f"{self.name!r} policy reset(obs, info)")
        observation_mode = settings.observation_mode
        if observation_mode != "physical":
            raise ValueError(
                f"observation_mode={observation_mode!r} is not supported by {self.name!r}: its planner and tracker "
                f"read the physical observation (SI units, world frame); supported: observation_mode='physical' "
                f"(valid env values: {', '.join(OBSERVATION_MODES)})"
            )
        if obs is not None:
            validate_observation(obs)
        self._fit(settings)
        from controllers.estimation import make_estimator

        self._estimator = make_estimator(self.estimator, settings, self.input_kind, self._estimator_tuning)
        self.planner.reset(obs if self._estimator is None or obs is None else self._estimator.reset(obs), info)
        self.tracker.reset()
        self.settings = settings
        self._info = dict(info or {})
        self.diagnostics = {}
        self._steps = 0

    def bind(self, env: Any) -> HierarchicalPolicy:
        """Bind the policy to ``env``, so that :meth:`predict` needs no :meth:`reset` (module docstring).

        :param env: the ``gymnasium.Env``, ``gymnasium.vector.VectorEnv`` or stable-baselines3 ``VecEnv`` the policy
            drives; its next observations are the ones :meth:`predict` gets
        :return: the policy itself
        :raises ValueError: ``env`` is none of them
        """
        super().bind(env)
        self.settings = None
        return self

    # ------------------------------------------------------------------ acting

    def act(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        """The normalized action ``(1,) float32`` in ``[-1, 1]`` for one observation.

        :raises RuntimeError: before :meth:`reset`, or on the first observation of a new
            episode the policy was not reset for
        """
        validate_observation(obs)
        if self.settings is None:
            raise RuntimeError(f"{self.name!r} policy: call reset(obs, info) with the env's reset() output before act()")
        if self._steps > 0 and self.settings.exact_sensors and is_first_step(obs):
            raise RuntimeError(
                f"{self.name!r} policy: the observation is the first step of a new episode (ego at x = 0, at rest "
                f"laterally) but the policy has acted {self._steps} steps since its reset; call reset(obs, info) "
                "with the env's reset() output"
            )
        self._steps += 1
        measured = obs
        if self._estimator is not None:
            obs = self._estimator.estimate(measured)
        self._schedule(float(obs["ego"][Ego.VX]))
        t0 = time.perf_counter()
        trajectory: Trajectory = self.planner.step(obs)
        planner_time = time.perf_counter() - t0
        error = plan_error(obs, trajectory)
        if self.input_kind == "steering_angle":
            xi = error[:4].copy()
        else:
            xi = np.array([*error[:4], float(obs["ego"][Ego.DELTA]), error[4]])
        t1 = time.perf_counter()
        u = float(self.tracker.control(xi))
        tracker_time = time.perf_counter() - t1
        if not np.isfinite(u):
            raise ValueError(f"tracker {self.name!r} returned a non-finite input {u!r} for xi={xi}")
        if self.input_kind == "steering_angle":
            command = u  # rad
            action = command / self.limits.angle_max_rad
        else:
            command = u / self.Ts  # rad/s
            action = command / self.limits.rate_max_radps
        clipped = float(np.clip(action, -1.0, 1.0))
        if self._estimator is not None:
            limit = self.limits.angle_max_rad if self.input_kind == "steering_angle" else self.limits.rate_max_radps
            self._estimator.command(clipped * limit)
        tracker_flags = dict(self.tracker.diagnostics or {})
        diagnostics: dict[str, Any] = {
            "xi": xi,
            "error": error,
            "trajectory": trajectory,
            "planner_time_s": planner_time,
            "tracker_time_s": tracker_time,
            "replanned": bool(self.planner.diagnostics.get("replanned", False)),
            "plan_source": trajectory.source,
            "plan": dict(self.planner.diagnostics),
            "tracker_output": u,
            "input_request": float(tracker_flags.get("input_request", u)),
            "input_limit": float(tracker_flags.get("input_limit", np.inf)),
            "steering_command": command,
            "action_clipped": clipped != action,
            **{f"tracker_{k}": v for k, v in tracker_flags.items()},
        }
        if self._estimator is not None:  # the error the raw measurement gives, beside the estimate's
            diagnostics["xi_measured"] = plan_error(measured, trajectory)[:4]
            diagnostics["ego_estimate"] = np.asarray(obs["ego"], float)
        self.diagnostics = cast(PolicyDiagnostics, diagnostics)
        return np.array([clipped], dtype=np.float32)

    def __call__(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        return self.act(obs)

    def predict(
        self,
        observation: Mapping[str, np.ndarray],
        state: Any = None,
        episode_start: np.ndarray | bool | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        """stable-baselines3-style prediction: ``(action, None)``.

        An unbound policy needs a :meth:`reset` first (a vector env's: its batched ``reset()`` output); a
        bound one (:meth:`bind`) resets itself on its first call. A copy restarts on the first
        observation of an episode (:func:`is_first_step`) and where ``episode_start`` is true, with
        the bound env's settings of the new episode (unbound: its sub-env's last reset info).

        :param observation: one observation, or a batch (leading axis = sub-env)
        :param state: unused (the policy's memory is internal), kept for the SB3 signature
        :param episode_start: per sub-env flags (or one flag); the marked copies restart before
            acting. Not needed: the observation tells an episode's first step
        :param deterministic: unused (the policy is deterministic)
        :return: action ``(1,)`` or ``(n_envs, 1)``, and ``None``
        :raises RuntimeError: unbound, and no (batched) reset before
        :raises ValueError: a batch of another size than the bound env's, or a setting the policy cannot serve
        """
        if not _is_batch(observation):
            start = episode_start is not None and bool(np.any(episode_start))
            if self._binding is not None:
                [(_, info)] = self._bound_copies([observation], False, start, f"{self.label!r} policy predict")
                if info is not None:
                    self.reset(observation, info)
            elif self.settings is None:
                raise RuntimeError(self._unbound_message("an observation", "reset(obs, info) with the env's reset() output"))
            elif self._restarts([self], [observation], start)[0]:
                self.reset(observation, self._info)
            return self.act(observation), None
        singles = split_batch(observation)
        if self._binding is not None:
            pairs = self._bound_copies(singles, True, episode_start, f"{self.label!r} policy predict")
        elif self._copies is None or len(self._copies) != len(singles):
            raise RuntimeError(
                self._unbound_message(
                    f"a batch of {len(singles)} observations", "reset(obs, infos) with the vector env's reset() output"
                )
                + ("" if self._copies is None else f" (the last batched reset had {len(self._copies)} sub-envs)")
            )
        else:
            restarts = self._restarts(self._copies, singles, episode_start)
            pairs = [(p, p._info if r else None) for p, r in zip(self._copies, restarts, strict=True)]
        actions = []
        for (policy, info), obs in zip(pairs, singles, strict=True):
            if info is not None:
                policy.reset(obs, info)
            actions.append(policy.act(obs))
        self.diagnostics = {"batch": [p.diagnostics for p, _ in pairs]}
        return np.stack(actions), None

    def _unbound_message(self, what: str, reset: str) -> str:
        return (
            f"{self.label!r} policy: predict on {what} needs the env's reset info (info['control']) of each episode; "
            f"bind the policy to the env, controllers.make({self.label!r}, env=vec_env) (vec_env: the env you step; "
            f"what SB3's evaluate_policy needs, it never calls reset), or call {reset} first"
        )


class PolicyBatch:
    """One policy per sub-env of a ``gymnasium.vector`` env.

    :meth:`reset` with the vector env's ``reset()`` output; :meth:`predict` then restarts
    policy ``i`` (with sub-env ``i``'s last reset info) on the first observation of an
    episode (:func:`is_first_step`) or where ``episode_start[i]``: right under both
    autoreset modes of ``gymnasium.vector``.

    :param policies: one :class:`controllers.base.Policy` per sub-env
    """

    def __init__(self, policies: Sequence[Policy]) -> None:
        if not policies:
            raise ValueError("PolicyBatch needs at least one policy")
        self.policies = list(policies)
        self._infos: list[dict[str, Any] | None] | None = None
        self._steps = [0] * len(self.policies)

    def reset(self, obs: Mapping[str, np.ndarray], infos: Mapping[str, Any] | None = None) -> None:
        """Reset every policy from the vector env's ``reset()`` output (``infos`` as gymnasium.vector gives it)."""
        singles = split_batch(obs)
        if len(singles) != len(self.policies):
            raise ValueError(f"batch of {len(singles)} observations for {len(self.policies)} policies")
        self._infos = [_info_at(infos, i) for i in range(len(singles))]
        for policy, single, info in zip(self.policies, singles, self._infos, strict=True):
            policy.reset(single, info)
        self._steps = [0] * len(self.policies)

    def predict(
        self,
        observation: Mapping[str, np.ndarray],
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        """Actions ``(n_envs, 1)``; restarts policy ``i`` on an episode's first observation or where ``episode_start[i]``."""
        singles = split_batch(observation)
        if len(singles) != len(self.policies):
            raise ValueError(f"batch of {len(singles)} observations for {len(self.policies)} policies")
        if self._infos is None:
            raise RuntimeError("PolicyBatch: call reset(obs, infos) with the vector env's reset() output first")
        starts = episode_starts(episode_start, len(singles))
        out = []
        for i, (policy, obs, start) in enumerate(zip(self.policies, singles, starts, strict=True)):
            if start or starts_new_episode(self._steps[i], getattr(policy, "settings", None), obs):
                policy.reset(obs, self._infos[i])
                self._steps[i] = 0
            out.append(policy.act(obs))
            self._steps[i] += 1
        return np.stack(out), None


def _serves(design: Any, speed_mps: float) -> bool:
    """Whether a tracker design serves the speed ``speed_mps`` (m/s): inside its ``speed_cell_mps``, or, for a
    single-speed design (no cell: designed at its ``speed_mps`` alone), that speed within
    :data:`SPEED_TOLERANCE_MPS`."""
    cell = design.speed_cell_mps
    if cell is None:
        return abs(speed_mps - design.speed_mps) <= SPEED_TOLERANCE_MPS
    return cell[0] - SPEED_TOLERANCE_MPS <= speed_mps <= cell[1] + SPEED_TOLERANCE_MPS


def _info_at(infos: Mapping[str, Any] | None, i: int) -> dict[str, Any] | None:
    """Sub-env ``i``'s info from gymnasium.vector's dict-of-arrays infos (keys masked by ``_key``)."""
    if not infos:
        return None
    out: dict[str, Any] = {}
    for key, value in infos.items():
        if key.startswith("_"):
            continue
        mask = infos.get(f"_{key}")
        if mask is not None and not bool(np.asarray(mask)[i]):
            continue
        if isinstance(value, Mapping):  # a nested info dict (info["control"]): its own masks
            out[key] = _info_at(value, i) or {}
            continue
        try:
            item = np.asarray(value)[i] if np.ndim(value) else value
            out[key] = item.item() if isinstance(item, np.generic) else item
        except (IndexError, ValueError):
            out[key] = value
    return out

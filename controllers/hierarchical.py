"""Hierarchical policies: the APF planner (upper layer) + an RMPC/LQR tracker (lower layer).

``controllers.make(name, **options)`` builds a :class:`HierarchicalPolicy` for ``offline``,
``offset-offline``, ``offline-no-am``, ``online`` and ``lqr``. At each control step it

1. lets the :class:`~controllers.planning.APFPlanner` replan (>= 10 Hz, and at once on a V2X
   warning or a newly visible pedestrian),
2. computes the Rajamani error state against the plan (:func:`controllers.planning.tracking_error`)
   and builds the tracker's state: ``[e_y, de_y, e_psi, de_psi, delta_prev, psi_dot_ref]``
   (augmented trackers, ``delta_prev`` = ``obs["ego"][Ego.DELTA]``) or ``[e_y, de_y, e_psi, de_psi]``
   (``offline-no-am``),
3. turns the tracker's output into the env's normalized action: ``Delta u / Ts /
   steering_rate_max`` (``action_type="steering_rate"``) or ``delta_f / steering_angle_max``
   (``action_type="steering_angle"``, ``offline-no-am``), clipped to ``[-1, 1]``.

The policy reads only the observation, the road adhesion included
(``obs["v2x"][V2X.ROAD_MU_ESTIMATE]``, read at every step; the planner bounds its lateral
acceleration by it), so single and vector use agree.

Vector envs: :meth:`HierarchicalPolicy.predict` accepts a batch of observations (leading
axis = sub-env, as ``gymnasium.vector`` and SB3 deliver them). The policy then keeps one
independent copy of itself per sub-env (:meth:`HierarchicalPolicy.clone`) and resets copy
``i`` whenever ``episode_start[i]`` is true (give ``episode_start`` from the ``dones`` of
the previous step; the copies read the adhesion from their observations).
:class:`PolicyBatch` does the same for any list of policies.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Mapping, Sequence
from typing import Any, cast

import numpy as np

from controllers.base import INPUT_KINDS, TRACKER_NAMES, Policy, PolicyDiagnostics, Tracker
from controllers.planning import APFPlanner, PlannerConfig, Trajectory, tracking_error, validate_observation
from rmpc_env.limits import SteeringLimits
from rmpc_env.spec import Ego

__all__ = ["HierarchicalPolicy", "PolicyBatch", "split_batch"]

_PLANNER_KEYS = frozenset(PlannerConfig.__dataclass_fields__)


def split_batch(obs: Mapping[str, np.ndarray]) -> list[dict[str, np.ndarray]]:
    """Split a batched Dict observation (leading axis = sub-env) into single observations."""
    n = int(np.asarray(obs["ego"]).shape[0])
    return [{key: np.asarray(value)[i] for key, value in obs.items()} for i in range(n)]


def _is_batch(obs: Mapping[str, np.ndarray]) -> bool:
    if not isinstance(obs, Mapping) or "ego" not in obs:
        raise ValueError("observation must be the env's Dict observation (keys ego, objects, road, v2x)")
    ndim = np.asarray(obs["ego"]).ndim
    if ndim not in (1, 2):
        raise ValueError(f"observation['ego'] must have shape (7,) or (n_envs, 7), got {np.asarray(obs['ego']).shape}")
    return ndim == 2


class HierarchicalPolicy:
    """APF planner + the tracker ``name`` acting on RmpcLaneChange-v0 (see the module docstring).

    :param name: tracker name, one of ``controllers.TRACKER_NAMES``
    :param tracker: a ready tracker to use instead of ``controllers.make_tracker(name, ...)``
    :param planner: a ready :class:`APFPlanner` (default: built from the planner options)
    :param limits: steering limits; must match the env's ``steering_angle_max`` / ``steering_rate_max``
    :param Ts: control period (s), ``1 / policy_frequency`` of the env
    :param tracker_options: keyword arguments of ``make_tracker``
    :param options: :class:`~controllers.planning.PlannerConfig` fields (e.g. ``n_traj=40``,
        ``road_mu=0.3`` overrides the observation's adhesion estimate); any other key is passed to ``make_tracker``
    """

    def __init__(
        self,
        name: str,
        *,
        tracker: Tracker | None = None,
        planner: APFPlanner | None = None,
        limits: SteeringLimits | None = None,
        Ts: float = 0.05,
        tracker_options: Mapping[str, Any] | None = None,
        **options: Any,
    ) -> None:
        from controllers.rmpc.trackers import make_tracker

        if name not in TRACKER_NAMES:
            raise ValueError(f"unknown hierarchical policy {name!r}; valid: {', '.join(TRACKER_NAMES)}")
        if not (np.isfinite(Ts) and Ts > 0):
            raise ValueError(f"Ts must be finite and > 0 s, got {Ts!r}")
        self.name = name
        self.Ts = float(Ts)
        self.limits = limits or SteeringLimits()
        planner_options = {k: v for k, v in options.items() if k in _PLANNER_KEYS}
        extra_tracker_options = {k: v for k, v in options.items() if k not in _PLANNER_KEYS}
        if planner is not None and planner_options:
            raise ValueError(f"give either planner= or planner options, not both (got {sorted(planner_options)})")
        self.planner = planner or APFPlanner(Ts=self.Ts, **planner_options)
        if tracker is None:
            # the tracker is designed for the policy's control period and steering limits
            tracker = make_tracker(
                name, **{"Ts": self.Ts, "limits": self.limits, **dict(tracker_options or {}), **extra_tracker_options}
            )
        elif extra_tracker_options or tracker_options:
            raise ValueError(f"give either tracker= or tracker options, not both (got {sorted(extra_tracker_options)})")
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
        """The env config ``action_type`` this policy needs."""
        self.diagnostics: PolicyDiagnostics = {}
        self._batch: list[HierarchicalPolicy] | None = None
        self._template: HierarchicalPolicy | None = None
        self._needs_reset = True

    # ------------------------------------------------------------------ episode

    def reset(self, obs: Mapping[str, np.ndarray] | None = None, info: Mapping[str, Any] | None = None) -> None:
        """Start an episode (call with the env's ``reset()`` output)."""
        if obs is not None:
            validate_observation(obs)
        self.planner.reset(obs, info)
        self.tracker.reset()
        self.diagnostics = {}
        self._needs_reset = False

    def clone(self) -> HierarchicalPolicy:
        """An independent copy (own planner and tracker state), e.g. one per vector sub-env."""
        other = copy.deepcopy(self)
        other._batch = None
        other._template = None
        return other

    # ------------------------------------------------------------------ acting

    def act(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        """The normalized action ``(1,) float32`` in ``[-1, 1]`` for one observation."""
        validate_observation(obs)
        if self._needs_reset:
            self.reset(obs, None)
        t0 = time.perf_counter()
        trajectory: Trajectory = self.planner.step(obs)
        planner_time = time.perf_counter() - t0
        error = tracking_error(np.asarray(obs["ego"], float), trajectory)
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
            "steering_command": command,
            "action_clipped": clipped != action,
            **{f"tracker_{k}": v for k, v in tracker_flags.items()},
        }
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

        :param observation: one observation, or a batch (leading axis = sub-env)
        :param state: unused (the policy's memory is internal), kept for the SB3 signature
        :param episode_start: per sub-env flags (or one flag) marking the first step of an
            episode; the corresponding copies are reset before acting
        :param deterministic: unused (the policy is deterministic)
        :return: action ``(1,)`` or ``(n_envs, 1)``, and ``None``
        """
        if not _is_batch(observation):
            if episode_start is not None and bool(np.any(episode_start)):
                self.reset(observation, None)
            return self.act(observation), None
        singles = split_batch(observation)
        if self._batch is None or len(self._batch) != len(singles):
            if self._template is None:
                self._template = self.clone()
            self._batch = [self._template.clone() for _ in singles]
            starts = np.ones(len(singles), dtype=bool)
        else:
            starts = (
                np.zeros(len(singles), dtype=bool)
                if episode_start is None
                else np.broadcast_to(np.asarray(episode_start, dtype=bool), (len(singles),))
            )
        actions = []
        for policy, obs, start in zip(self._batch, singles, starts, strict=True):
            if start:
                policy.reset(obs, None)
            actions.append(policy.act(obs))
        self.diagnostics = {"batch": [p.diagnostics for p in self._batch]}
        return np.stack(actions), None


class PolicyBatch:
    """One policy per sub-env of a ``gymnasium.vector`` env.

    :param policies: one :class:`controllers.base.Policy` per sub-env
    """

    def __init__(self, policies: Sequence[Policy]) -> None:
        if not policies:
            raise ValueError("PolicyBatch needs at least one policy")
        self.policies = list(policies)

    def reset(self, obs: Mapping[str, np.ndarray], infos: Mapping[str, Any] | None = None) -> None:
        """Reset every policy from the vector env's ``reset()`` output (``infos`` as gymnasium.vector gives it)."""
        for i, (policy, single) in enumerate(zip(self.policies, split_batch(obs), strict=False)):
            policy.reset(single, _info_at(infos, i))

    def predict(
        self,
        observation: Mapping[str, np.ndarray],
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        """Actions ``(n_envs, 1)``; resets policy ``i`` where ``episode_start[i]``."""
        singles = split_batch(observation)
        if len(singles) != len(self.policies):
            raise ValueError(f"batch of {len(singles)} observations for {len(self.policies)} policies")
        starts = (
            np.zeros(len(singles), bool)
            if episode_start is None
            else np.broadcast_to(np.asarray(episode_start, bool), (len(singles),))
        )
        out = []
        for policy, obs, start in zip(self.policies, singles, starts, strict=True):
            if start:
                policy.reset(obs, None)
            out.append(policy.act(obs))
        return np.stack(out), None


def _info_at(infos: Mapping[str, Any] | None, i: int) -> dict[str, Any] | None:
    """Sub-env ``i``'s info from gymnasium.vector's dict-of-arrays infos (keys masked by ``_key``)."""
    if not infos:
        return None
    out = {}
    for key, value in infos.items():
        if key.startswith("_"):
            continue
        mask = infos.get(f"_{key}")
        if mask is not None and not bool(np.asarray(mask)[i]):
            continue
        try:
            out[key] = np.asarray(value)[i].item() if np.ndim(value) else value
        except (IndexError, ValueError):
            out[key] = value
    return out

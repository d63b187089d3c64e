"""The RL policy behind a safety filter on the offline RMPC's certified set: ``rl-ppo-filtered``.

:class:`FilteredRLPolicy` runs the shipped PPO policy (:class:`~controllers.rl.policy.RLPolicy`) and the
``offline`` hierarchical policy (:class:`~controllers.hierarchical.HierarchicalPolicy`: APF planner +
offline look-up table) side by side at every control step, and applies the RL action unless a check
on the error model over ``horizon_steps`` control periods, with the RL's steering increment held,
says it would

- **ellipsoid**: leave the level set ``{xi: xi' P_0 xi <= c}`` of the offline table's outermost ellipsoid
  (``P_0 = Q_0^-1``, the largest, robustly invariant under the table's law; ``c = ellipsoid_level`` in
  ``(0, 1]``: with ``c < 1`` the rest of the ellipsoid is a margin for the model's error) around the APF plan:
  ``xi = [e_y, de_y, e_psi, de_psi, delta, psi_dot_ref]`` (m, m/s, rad, rad/s, rad, rad/s) is the
  offline tracker's error state against the plan, predicted ``xi(k+1) = A_j xi(k) + B_j Delta u``
  for every vertex ``(A_j, B_j)`` of the polytope the table is certified on (the largest value
  over the vertices counts; at the first step this is the robust one-step check, the value being
  convex in ``(A, B)``; later steps follow each vertex's own trajectory);
- **road**: take the ego's body over a road edge: the lateral extent ``y +- (L/2 |sin psi| +
  W/2 |cos psi|)`` (m; ``L``, ``W`` the ego's length and width, :data:`~rmpc_env.spec.EGO_LENGTH_M`,
  :data:`~rmpc_env.spec.EGO_WIDTH_M`) must stay within the road edges of ``obs["road"]`` shrunk by
  ``road_margin_m``; ``y``, ``psi`` are predicted with the same vertices on a straight reference
  (``e_y = y``, ``de_y = dy/dt``, ``e_psi = psi``, ``de_psi = r``, ``psi_dot_ref = 0``: a curved road,
  ``obs["road_curvature"]``, is refused at :meth:`FilteredRLPolicy.reset`);
- **clearance**: bring the ego within ``clearance_margin_m`` (m) of an observed road user: the
  distance between the ego's bounding box (its rotated rectangle's, so never larger than the real
  shapes' distance) and the user's box (length along ``x``, width along ``y``), the ego moving at its
  world velocity along ``x``, the user at its observed world velocity (constant velocity).

When any check fails the step applies the offline RMPC's command instead (the planner and tracker have
run anyway, so the plan and the command exist). The policy reads the observation only (physical
mode), like every policy; its ``reset`` needs the env's ``info["control"]`` and refuses what either
inner policy refuses. Bound to an env (``controllers.make("rl-ppo-filtered", env=env)``, :meth:`FilteredRLPolicy.bind`,
:mod:`controllers.binding`) it needs no ``reset``: ``predict`` resets one copy per sub-env at each episode start
with the settings the env holds, so stable-baselines3's ``evaluate_policy(policy, env)`` runs it.

:attr:`FilteredRLPolicy.diagnostics` holds, per step, the offline policy's diagnostics (``xi``,
``trajectory``, ``plan``, times) and ``intervened`` (bool), ``intervention_reasons`` (the failed checks,
names of :data:`INTERVENTION_REASONS`), ``rl_action`` and ``offline_action`` (normalized), and the
checks' values: ``filter_ellipsoid_value`` (largest predicted ``xi' P_0 xi``, -), ``filter_road_margin_m``
(smallest predicted distance from the body to a road edge, m, negative = over it) and
``filter_clearance_m`` (smallest predicted clearance, m; ``inf`` without road users), ``filter_time_s``.
The benchmark records ``intervened`` and the reasons per step (metrics ``interventions``,
``intervention_rate``, ``interventions_<reason>``; :func:`benchmarks.metrics.intervention_metrics`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from typing import Any, cast

import numpy as np

from controllers.base import INTERVENTION_REASONS, PolicyDiagnostics
from controllers.binding import BindablePolicy, EnvBinding, split_batch
from controllers.hierarchical import HierarchicalPolicy
from controllers.rl.evaluation import CLEARANCE_THRESHOLD_M
from rmpc_env.settings import ControlSettings
from rmpc_env.spec import EGO_LENGTH_M, EGO_WIDTH_M, ROAD_CURVATURE_KEY, Ego, Obj, object_rows

__all__ = [
    "DEFAULT_ELLIPSOID_LEVEL",
    "DEFAULT_HORIZON_STEPS",
    "INTERVENTION_REASONS",
    "FilteredRLPolicy",
    "SafetyCheck",
    "box_distance",
]

DEFAULT_HORIZON_STEPS: int = 1
"""Control periods the checks look ahead with the RL action held (the one-step check)."""
DEFAULT_ELLIPSOID_LEVEL: float = 0.3
"""Level ``c`` of the outermost ellipsoid ``xi' P_0 xi <= c`` the RL action's predicted error state must stay in."""


def box_distance(dx: np.ndarray, dy: np.ndarray, half_x: np.ndarray, half_y: np.ndarray) -> np.ndarray:
    """Distance (m) between axis-aligned boxes whose centres are ``(dx, dy)`` apart (m) and whose half
    extents sum to ``half_x``, ``half_y`` (m); 0 where they overlap. Broadcasts."""
    gap_x = np.maximum(np.abs(dx) - half_x, 0.0)
    gap_y = np.maximum(np.abs(dy) - half_y, 0.0)
    return np.hypot(gap_x, gap_y)


class SafetyCheck:
    """The filter's model-based checks of one steering increment held over a short horizon.

    :param vertices: ``(A_j, B_j)`` of the augmented error model, ``A_j`` (6, 6), ``B_j`` (6, 1), per
        control period (the polytope the offline table is certified on)
    :param P0: the outermost ellipsoid's matrix ``Q_0^-1`` (6, 6)
    :param Ts: control period (s)
    :param horizon_steps: number of control periods predicted, >= 1
    :param clearance_margin_m: smallest predicted clearance to a road user accepted (m, >= 0)
    :param road_margin_m: smallest predicted distance from the body to a road edge accepted (m)
    """

    def __init__(
        self,
        vertices: list[tuple[np.ndarray, np.ndarray]],
        P0: np.ndarray,
        Ts: float,
        horizon_steps: int = DEFAULT_HORIZON_STEPS,
        clearance_margin_m: float = CLEARANCE_THRESHOLD_M,
        road_margin_m: float = 0.0,
    ) -> None:
        self.A = np.stack([np.asarray(A, dtype=float) for A, _ in vertices])  # (V, 6, 6)
        self.B = np.stack([np.asarray(B, dtype=float).reshape(-1) for _, B in vertices])  # (V, 6)
        if self.A.shape[1:] != (6, 6) or self.B.shape[1:] != (6,):
            raise ValueError(f"vertices must be (A (6, 6), B (6, 1)) pairs, got A {self.A.shape[1:]}, B {self.B.shape[1:]}")
        self.P0 = np.asarray(P0, dtype=float)
        if self.P0.shape != (6, 6):
            raise ValueError(f"P0 must have shape (6, 6), got {self.P0.shape}")
        self.Ts = float(Ts)
        self.horizon_steps = int(horizon_steps)
        self.clearance_margin_m = float(clearance_margin_m)
        self.road_margin_m = float(road_margin_m)

    def _rollout(self, x0: np.ndarray, du: float) -> np.ndarray:
        """States (H, V, 6) after 1..H periods from ``x0`` (6,) with ``Delta u = du`` (rad) held, per vertex."""
        x = np.broadcast_to(np.asarray(x0, dtype=float), (self.A.shape[0], 6))
        out = np.empty((self.horizon_steps, self.A.shape[0], 6))
        for k in range(self.horizon_steps):
            x = np.einsum("vij,vj->vi", self.A, x) + self.B * du
            out[k] = x
        return out

    def ellipsoid_value(self, xi: np.ndarray, du: float) -> float:
        """Largest predicted ``xi' P_0 xi`` (-) over the horizon and the vertices; > 1 leaves the ellipsoid (the
        policy compares it with its ``ellipsoid_level``)."""
        X = self._rollout(xi, du)
        return float(np.max(np.einsum("hvi,ij,hvj->hv", X, self.P0, X)))

    def _world_rollout(self, ego: np.ndarray, du: float) -> np.ndarray:
        """Predicted ``[y offset, dy/dt, psi, r, delta, 0]`` (H, V, 6) on a straight reference."""
        psi, vy, vx = float(ego[Ego.PSI]), float(ego[Ego.VY]), float(ego[Ego.VX])
        dy = vx * math.sin(psi) + vy * math.cos(psi)
        z0 = np.array([0.0, dy, psi, float(ego[Ego.R]), float(ego[Ego.DELTA]), 0.0])
        return self._rollout(z0, du)

    @staticmethod
    def _half_extents(psi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Half extents (m) along ``x`` and ``y`` of the ego's rectangle rotated by ``psi`` (rad)."""
        c, s = np.abs(np.cos(psi)), np.abs(np.sin(psi))
        return 0.5 * (EGO_LENGTH_M * c + EGO_WIDTH_M * s), 0.5 * (EGO_LENGTH_M * s + EGO_WIDTH_M * c)

    def road_margin(self, ego: np.ndarray, road_edges: tuple[float, float], du: float) -> float:
        """Smallest predicted distance (m) from the ego's body to a road edge (negative: over it)."""
        Z = self._world_rollout(ego, du)
        y = float(ego[Ego.Y]) + Z[..., 0]
        _, half_y = self._half_extents(Z[..., 2])
        y_min, y_max = road_edges
        return float(min(np.min(y - half_y - y_min), np.min(y_max - (y + half_y))))

    def clearance(self, ego: np.ndarray, objects: np.ndarray, du: float) -> float:
        """Smallest predicted distance (m) between the ego's box and an observed road user's (``inf``: none).

        :param objects: rows ``(N, 8)`` of :func:`~rmpc_env.spec.object_rows` (physical observation)
        """
        present = objects[objects[:, Obj.PRESENT] > 0.5]
        if present.size == 0:
            return math.inf
        Z = self._world_rollout(ego, du)  # (H, V, 6)
        psi, vy, vx = float(ego[Ego.PSI]), float(ego[Ego.VY]), float(ego[Ego.VX])
        vx_world = vx * math.cos(psi) - vy * math.sin(psi)
        t = self.Ts * np.arange(1, self.horizon_steps + 1)[:, None, None]  # (H, 1, 1)
        half_x, half_y = self._half_extents(Z[..., 2])  # (H, V)
        # relative position of each user (H, V, N): the user's constant-velocity motion minus the ego's
        dx = present[:, Obj.DX] + (present[:, Obj.VX] - vx_world) * t
        dy = present[:, Obj.DY] + present[:, Obj.VY] * t - Z[..., 0][..., None]
        d = box_distance(
            dx, dy, half_x[..., None] + 0.5 * present[:, Obj.LENGTH], half_y[..., None] + 0.5 * present[:, Obj.WIDTH]
        )
        return float(np.min(d))


class FilteredRLPolicy(BindablePolicy):
    """``rl-ppo-filtered``: the RL action unless it fails a check of :class:`SafetyCheck`, then the ``offline``
    RMPC's command (module docstring).

    :param path: the RL model file (default: the shipped policy, :class:`~controllers.rl.policy.RLPolicy`)
    :param horizon_steps: control periods predicted with the RL action held (>= 1)
    :param ellipsoid_level: level ``c`` of the outermost ellipsoid, ``xi' P_0 xi <= c``, the prediction must
        stay in (``0 < c <= 1``; default :data:`DEFAULT_ELLIPSOID_LEVEL`)
    :param clearance_margin_m: smallest predicted clearance to a road user (m, >= 0; default
        :data:`~controllers.rl.evaluation.CLEARANCE_THRESHOLD_M`)
    :param road_margin_m: smallest predicted distance from the ego's body to a road edge (m, finite)
    :param allow_pickle: passed to :class:`~controllers.rl.policy.RLPolicy`
    :param offline_options: keyword arguments of the ``offline``
        :class:`~controllers.hierarchical.HierarchicalPolicy` (its project design); no ``estimator``
    :raises MissingExtraError: stable-baselines3 is not installed (the ``rl`` extra)
    :raises ValueError: an option out of range, or an ``estimator`` in ``offline_options``
    """

    action_type = "steering_rate"
    name = "rl-ppo-filtered"

    def __init__(
        self,
        path: Any = None,
        *,
        horizon_steps: int = DEFAULT_HORIZON_STEPS,
        ellipsoid_level: float = DEFAULT_ELLIPSOID_LEVEL,
        clearance_margin_m: float = CLEARANCE_THRESHOLD_M,
        road_margin_m: float = 0.0,
        allow_pickle: bool = False,
        offline_options: Mapping[str, Any] | None = None,
    ) -> None:
        from controllers.rl.policy import RLPolicy

        if isinstance(horizon_steps, bool) or not isinstance(horizon_steps, int) or horizon_steps < 1:
            raise ValueError(f"horizon_steps must be an integer >= 1 (control periods), got {horizon_steps!r}")
        is_number = isinstance(ellipsoid_level, (int, float)) and not isinstance(ellipsoid_level, bool)
        if not (is_number and 0.0 < ellipsoid_level <= 1.0):
            raise ValueError(
                f"ellipsoid_level must be a number in (0, 1] (the level of the outermost ellipsoid), got {ellipsoid_level!r}"
            )
        if not (
            isinstance(clearance_margin_m, (int, float)) and math.isfinite(clearance_margin_m) and clearance_margin_m >= 0
        ):
            raise ValueError(f"clearance_margin_m must be a finite number >= 0 (m), got {clearance_margin_m!r}")
        if not (isinstance(road_margin_m, (int, float)) and math.isfinite(road_margin_m)):
            raise ValueError(f"road_margin_m must be a finite number (m), got {road_margin_m!r}")
        self.horizon_steps = horizon_steps
        self.ellipsoid_level = float(ellipsoid_level)
        self.clearance_margin_m = float(clearance_margin_m)
        self.road_margin_m = float(road_margin_m)
        self.rl = RLPolicy(path, allow_pickle=allow_pickle)
        offline_options = dict(offline_options or {})
        if offline_options.get("estimator") is not None:
            raise ValueError(
                f"offline_options['estimator']={offline_options['estimator']!r} is not supported by {self.name!r}: "
                "the estimator would be fed the offline command on the steps where the RL action is applied; "
                "supported: estimator=None (the filter acts on the observation)"
            )
        self.offline = HierarchicalPolicy("offline", **offline_options)
        self.check: SafetyCheck | None = None
        """The checks for the env of the last :meth:`reset` (``None`` before)."""
        self.diagnostics: PolicyDiagnostics = {}
        self._info: dict[str, Any] | None = None
        self.settings: ControlSettings | None = None
        """The env's ``info["control"]`` of the last :meth:`reset` (``None`` before)."""
        self._steps = 0
        self._binding: EnvBinding | None = None
        self._copies: list[FilteredRLPolicy] | None = None

    def reset(self, obs: Mapping[str, np.ndarray], info: Mapping[str, Any] | None = None) -> None:
        """Start an episode with the env's ``reset()`` output: resets both policies and builds the checks for the
        offline table of the env's settings.

        :raises ValueError: a setting either policy cannot serve (they name it), a batch of observations, or a
            curved road's observation (the checks' rollout is the straight road's)
        """
        if ROAD_CURVATURE_KEY in obs:
            raise ValueError(
                f"{self.name!r} does not support a curved road (the observation has {ROAD_CURVATURE_KEY!r}: "
                "road_curvature != 0 or scenario='commonroad'): its checks predict on a straight reference "
                "(psi_dot_ref = 0); supported: a straight road (road_curvature=0)"
            )
        if np.asarray(obs["ego"]).ndim != 1:
            raise ValueError(
                f"{self.name!r} acts on one observation at a time; for a vector env use one policy per sub-env "
                "(controllers.hierarchical.PolicyBatch)"
            )
        self.offline.reset(obs, info)
        self.rl.reset(obs, info)
        tracker = self.offline.tracker
        table, design = getattr(tracker, "table", None), getattr(tracker, "design", None)
        if table is None or design is None:
            raise ValueError(f"the offline policy's tracker {tracker!r} has no table and design to check against")
        self.check = SafetyCheck(
            design.vertices(True),
            table.P[0],
            self.offline.Ts,
            self.horizon_steps,
            self.clearance_margin_m,
            self.road_margin_m,
        )
        self.settings = self.offline.settings
        self._info = dict(info or {})
        self.diagnostics = {}
        self._steps = 0

    def act(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        """The normalized steering-rate action ``(1,) float32`` in ``[-1, 1]``: the RL's, or the offline RMPC's
        where a check fails.

        :raises RuntimeError: before :meth:`reset`
        """
        if self.check is None:
            raise RuntimeError(f"{self.name!r}: call reset(obs, info) with the env's reset() output before act()")
        self._steps += 1
        offline_action = self.offline.act(obs)
        offline_diag: dict[str, Any] = dict(self.offline.diagnostics)
        rl_action = self.rl.act(obs)
        t0 = time.perf_counter()
        limits = self.offline.limits
        du = float(rl_action[0]) * limits.rate_max_radps * self.offline.Ts  # rad per control period
        ego = np.asarray(obs["ego"], dtype=float)
        road = np.asarray(obs["road"], dtype=float)
        xi = np.asarray(offline_diag["xi"], dtype=float)
        value = self.check.ellipsoid_value(xi, du)
        road_margin = self.check.road_margin(ego, (float(road[-2]), float(road[-1])), du)
        clearance = self.check.clearance(ego, np.asarray(object_rows(obs), dtype=float), du)
        reasons = tuple(
            reason
            for reason, failed in zip(
                INTERVENTION_REASONS,
                (value > self.ellipsoid_level, road_margin < self.road_margin_m, clearance < self.clearance_margin_m),
                strict=True,
            )
            if failed
        )
        intervened = bool(reasons)
        filter_time = time.perf_counter() - t0
        rl_time = float(self.rl.diagnostics.get("tracker_time_s", 0.0))
        diagnostics: dict[str, Any] = {
            **offline_diag,
            "tracker_time_s": float(offline_diag.get("tracker_time_s", 0.0)) + rl_time + filter_time,
            "intervened": intervened,
            "intervention_reasons": reasons,
            "rl_action": rl_action.copy(),
            "offline_action": offline_action.copy(),
            "raw_action": np.asarray(self.rl.diagnostics.get("raw_action", rl_action)).copy(),
            "filter_ellipsoid_value": value,
            "filter_road_margin_m": road_margin,
            "filter_clearance_m": clearance,
            "filter_time_s": filter_time,
        }
        if not intervened:  # the applied command is the RL's: no control law's request to report
            diagnostics.update(
                input_request=float("nan"),
                input_limit=float("nan"),
                steering_command=float(rl_action[0]) * limits.rate_max_radps,
                action_clipped=False,
            )
        self.diagnostics = cast(PolicyDiagnostics, diagnostics)
        return (offline_action if intervened else rl_action).astype(np.float32).reshape(1)

    def __call__(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        return self.act(obs)

    def predict(
        self,
        observation: Mapping[str, np.ndarray],
        state: Any = None,
        episode_start: np.ndarray | bool | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """stable-baselines3-style prediction: ``(action, state)``.

        Unbound: one observation; restarts (with the last reset's info) on an episode's first observation
        (:func:`~controllers.binding.is_first_step`) or where ``episode_start`` is true. Bound (:meth:`bind`): one
        observation or a batch of the bound env's sub-envs, one copy per sub-env reset with the env's settings at
        its first call, where ``episode_start`` is true and on an episode's first observation.

        :param state: returned unchanged
        :param deterministic: unused (the RL policy acts with the constructor's choice)
        :return: action ``(1,)`` or ``(n_envs, 1)``, and ``state``
        :raises ValueError: a batch of an unbound policy, or of another size than the bound env's
        :raises RuntimeError: unbound and no reset before
        """
        batched = np.asarray(observation["ego"]).ndim != 1
        binding = self._binding
        if binding is None:
            if batched:
                raise ValueError(
                    f"{self.name!r} predicts one observation at a time unless bound to the env: "
                    "controllers.make('rl-ppo-filtered', env=env) (or one policy per sub-env, "
                    "controllers.hierarchical.PolicyBatch)"
                )
            restart = episode_start is not None and bool(np.any(episode_start))
            if self.check is not None and self._restarts([self], [observation], restart)[0]:
                self.reset(observation, self._info)
            return self.act(observation), state
        singles = split_batch(observation) if batched else [dict(observation)]
        pairs = self._bound_copies(singles, batched, episode_start, f"{self.name!r} predict")
        actions = []
        for (policy, info), obs in zip(pairs, singles, strict=True):
            if info is not None:
                policy.reset(obs, info)
            actions.append(policy.act(obs))
        if batched:
            self.diagnostics = cast(PolicyDiagnostics, {"batch": [p.diagnostics for p, _ in pairs]})
            return np.stack(actions), state
        return actions[0], state

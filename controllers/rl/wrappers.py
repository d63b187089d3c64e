"""Training-side wrappers of ``RmpcLaneChange-v0`` and the factory of one training env.

- :class:`EpisodeSampler` draws the scenario, ``road_mu`` and the V2X warning time per episode
  and reports ``info["is_success"]`` at the end of an episode;
- :class:`RewardPenalty` is the base of the six RL-side reward terms below, and
  :class:`RewardShaping` their weights and scales (a weight of 0 leaves a term out);
- :class:`PreWarningPenalty` adds the RL-side cost of leaving the ego lane before the warning;
- :class:`ClearancePenalty` adds the RL-side cost of passing a road user closer than a margin;
- :class:`RearApproachPenalty` adds the RL-side cost of entering the target lane in front of a
  road user that would reach the ego within a time gap;
- :class:`PedestrianApproachPenalty` adds the RL-side cost of heading for a pedestrian ahead that
  the ego would reach within a time gap;
- :class:`RoadEdgePenalty` adds the RL-side cost of the ego's body coming within a margin of a road edge;
- :class:`FrictionUsePenalty` adds the RL-side cost of a lateral acceleration near the road's friction limit;
- :func:`make_wrapped_env` stacks them (:meth:`RewardShaping.wrap`) with :class:`~controllers.rl.features.FeatureObservation`;
  :func:`make_env` returns a picklable factory of that env inside SB3's ``Monitor``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from functools import partial
from typing import Any

import gymnasium as gym
import numpy as np

from controllers.rl.features import FeatureObservation, target_lane_gaps
from rmpc_env._optional import require
from rmpc_env.plant import friction_share
from rmpc_env.spec import (
    EGO_LENGTH_M,
    EGO_WIDTH_M,
    ENV_ID,
    ROAD_MUS,
    SCENARIOS,
    V2X,
    Ego,
    Kind,
    Obj,
    object_rows,
    v2x_warning_on,
)

__all__ = [
    "MONITOR_INFO_KEYWORDS",
    "ClearancePenalty",
    "EpisodeSampler",
    "FrictionUsePenalty",
    "PedestrianApproachPenalty",
    "PreWarningPenalty",
    "RearApproachPenalty",
    "RewardPenalty",
    "RewardShaping",
    "RoadEdgePenalty",
    "check_choices",
    "check_warning_range",
    "make_env",
    "make_wrapped_env",
]

MONITOR_INFO_KEYWORDS: tuple[str, ...] = ("is_success",)
"""Info keys SB3's ``Monitor`` records per episode."""


def check_choices(scenarios: Sequence[str], road_mus: Sequence[float]) -> tuple[tuple[str, ...], tuple[float, ...]]:
    scenarios = tuple(scenarios)
    road_mus = tuple(float(mu) for mu in road_mus)
    if not scenarios:
        raise ValueError(f"scenarios must not be empty; valid: {', '.join(SCENARIOS)}")
    for scenario in scenarios:
        if scenario not in SCENARIOS:
            raise ValueError(f"unknown scenario {scenario!r}; valid: {', '.join(SCENARIOS)}")
    if not road_mus:
        raise ValueError("road_mus must not be empty; give values in (0, 1.2]")
    for mu in road_mus:
        if not (np.isfinite(mu) and 0.0 < mu <= 1.2):
            raise ValueError(f"road_mu must be in (0, 1.2] (the env's range), got {mu!r}")
    return scenarios, road_mus


def check_warning_range(warning_time_s: Sequence[float] | None) -> tuple[float, float] | None:
    if warning_time_s is None:
        return None
    try:
        low, high = (float(v) for v in warning_time_s)
    except (TypeError, ValueError):
        raise ValueError(f"warning_time_s must be None or a (low, high) pair of times (s), got {warning_time_s!r}") from None
    if not (np.isfinite(low) and np.isfinite(high) and 0.0 <= low <= high <= 600.0):
        raise ValueError(f"warning_time_s must satisfy 0 <= low <= high <= 600 s, got {warning_time_s!r}")
    return low, high


def _check_weight(name: str, value: float) -> float:
    """``value`` as a float if finite and >= 0, else ``ValueError`` naming ``name``."""
    if not (np.isfinite(value) and value >= 0.0):
        raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
    return float(value)


def _check_scale(name: str, value: float) -> float:
    """``value`` as a float if finite and > 0, else ``ValueError`` naming ``name``."""
    if not (np.isfinite(value) and value > 0.0):
        raise ValueError(f"{name} must be finite and > 0, got {value!r}")
    return float(value)


def _check_share(name: str, value: float) -> float:
    """``value`` as a float if in (0, 1), else ``ValueError`` naming ``name``."""
    if not (np.isfinite(value) and 0.0 < value < 1.0):
        raise ValueError(f"{name} must be in (0, 1), got {value!r}")
    return float(value)


class EpisodeSampler(gym.Wrapper):
    """Draw the scenario, ``road_mu`` and (optionally) the V2X warning time of each episode.

    The draw uses the wrapper's own generator, seeded by ``seed`` at construction and
    re-seeded whenever ``reset(seed=...)`` is called, so a seeded run is reproducible.
    The chosen values are passed to the env as ``options={"config": {...}}`` (highway-env
    style); the warning time as ``scenario_params={"warning_time_s": ...}``. Drawing the
    warning time over a wider range than the env's own randomization (0.5-1 s) makes the
    policy wait for the warning instead of anticipating a fixed instant. On the last step
    of an episode ``info["is_success"]`` is set (a lane change completed and neither a
    collision nor leaving the road), which SB3's ``EvalCallback`` reports as the success
    rate.

    :param env: an ``RmpcLaneChange-v0`` env
    :param scenarios: scenarios drawn uniformly (repeat a name to draw it more often)
    :param road_mus: road adhesion values drawn uniformly (repeat a value to draw it more often)
    :param warning_time_s: ``(low, high)`` range of the uniform warning-time draw (s), or
        ``None`` to keep the env's own
    :param seed: seed of the draw
    """

    def __init__(
        self,
        env: gym.Env,
        scenarios: Sequence[str] = SCENARIOS,
        road_mus: Sequence[float] = ROAD_MUS,
        warning_time_s: tuple[float, float] | None = None,
        seed: int | None = None,
    ) -> None:
        super().__init__(env)
        self.scenarios, self.road_mus = check_choices(scenarios, road_mus)
        self.warning_time_s = check_warning_range(warning_time_s)
        self._rng = np.random.default_rng(seed)
        self._completed = False
        self._failed = False

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        config: dict[str, Any] = {
            "scenario": self.scenarios[self._rng.integers(len(self.scenarios))],
            "road_mu": self.road_mus[self._rng.integers(len(self.road_mus))],
        }
        if self.warning_time_s is not None:
            config["scenario_params"] = {"warning_time_s": float(self._rng.uniform(*self.warning_time_s))}
        options = dict(options or {})
        options["config"] = {**config, **options.get("config", {})}
        self._completed = self._failed = False
        return self.env.reset(seed=seed, options=options)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._completed |= bool(info.get("lane_change_completed", False))
        self._failed |= bool(info.get("crashed", False)) or bool(info.get("offroad", False))
        if terminated or truncated:
            info = dict(info)
            info["is_success"] = self._completed and not self._failed
        return obs, reward, terminated, truncated, info


class RewardPenalty(gym.Wrapper):
    """Base of the RL-side reward terms: subtracts :meth:`penalty` of each step from the reward
    and reports it in ``info[info_key]``."""

    info_key: str = ""
    """Key of the term in the step's ``info``."""

    def penalty(self, obs: Mapping[str, np.ndarray], info: Mapping[str, Any]) -> float:
        """The term of one step (>= 0), from the step's observation and info."""
        raise NotImplementedError

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        penalty = self.penalty(obs, info)
        info = dict(info)
        info[self.info_key] = penalty
        return obs, float(reward) - penalty, terminated, truncated, info


class PreWarningPenalty(RewardPenalty):
    """RL-side reward term: hold the ego lane until the V2X warning.

    Subtracts ``weight * min(|y - y_0| / w, 1)`` from the reward at every step before the
    warning, with ``y_0`` the ego's lateral position at reset (its lane centre) and ``w``
    the lane width (from ``obs["road"]``). Why: the obstacle is inside the perception
    range from the start, and the env's own pre-warning term (``lane_reward * (1 -
    |y - y_ref| / w)``, 0.6 per lane width) is far smaller than what an early start earns
    after the warning, so PPO learns to start the lane change ~0.5 s *before* the V2X
    warning. The task is a V2X-triggered lane change, so training adds this term; the
    evaluation uses the env's reward and metrics unchanged. The term is in
    ``info["prewarning_penalty"]``.

    :param env: an env with the ``RmpcLaneChange-v0`` Dict observation
    :param weight: penalty per step for one lane width of deviation (>= 0)
    """

    info_key = "prewarning_penalty"

    def __init__(self, env: gym.Env, weight: float = 5.0) -> None:
        super().__init__(env)
        self.weight = _check_weight("prewarning penalty weight", weight)
        self._y0 = 0.0
        self._lane_width = 1.0

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._y0 = float(obs["ego"][Ego.Y])
        road = np.asarray(obs["road"], dtype=float)
        self._lane_width = float(road[1] - road[0]) if road.size > 3 and road[1] > road[0] else 1.0
        return obs, info

    def penalty(self, obs: Mapping[str, np.ndarray], info: Mapping[str, Any]) -> float:
        if v2x_warning_on(obs["v2x"]):
            return 0.0
        return self.weight * min(abs(float(obs["ego"][Ego.Y]) - self._y0) / self._lane_width, 1.0)


class ClearancePenalty(RewardPenalty):
    """RL-side reward term: keep a margin to every road user.

    Subtracts ``weight * max(0, 1 - d / margin_m)`` from the reward at every step, with ``d``
    the step's true-shape clearance ``info["min_distance_m"]`` (the smallest distance
    between the ego's rotated rectangle and any other road user's over the step's frames,
    m; 0 at contact). Why: the env's reward only charges a contact, so a policy trained on
    it alone passes the obstacle or the pedestrian at a few centimetres; this term makes
    the last metre before contact cost, growing linearly to ``weight`` per step at contact.
    Evaluation uses the env's reward and metrics unchanged. The term is in
    ``info["clearance_penalty"]``.

    :param env: an ``RmpcLaneChange-v0`` env (its info carries ``min_distance_m``)
    :param weight: penalty per step at contact (>= 0)
    :param margin_m: clearance from which on no penalty is charged (m, > 0)
    """

    info_key = "clearance_penalty"

    DEFAULT_MARGIN_M = 1.0
    """Default ``margin_m`` (m)."""

    def __init__(self, env: gym.Env, weight: float = 1.0, margin_m: float = DEFAULT_MARGIN_M) -> None:
        super().__init__(env)
        self.weight = _check_weight("clearance penalty weight", weight)
        self.margin_m = _check_scale("clearance margin", margin_m)

    def penalty(self, obs: Mapping[str, np.ndarray], info: Mapping[str, Any]) -> float:
        return self.weight * max(0.0, 1.0 - float(info["min_distance_m"]) / self.margin_m)


class RearApproachPenalty(RewardPenalty):
    """RL-side reward term: do not cut into the target lane in front of a faster road user.

    While the ego's body reaches into the target lane (``|y - target_lane_y| < w / 2 +
    EGO_WIDTH_M / 2``, half a lane width plus half the ego's width, 0.95 m), subtracts ``weight * max(0, 1 - tau /
    time_gap_s)`` at every step, with ``tau = -rear_gap / rear_closing_speed`` the time the
    nearest road user behind in the target lane needs to reach the ego's centre
    (:func:`~controllers.rl.features.target_lane_gaps`; no term if none closes in). Why:
    in ``aggressive`` the fast car hits the ego from behind ~0.1 s after the clearance
    falls below a metre, so only a time-based term tells the policy early that it started
    the lane change too soon. Evaluation uses the env's reward unchanged. The term is in
    ``info["rear_approach_penalty"]``.

    :param env: an env with the ``RmpcLaneChange-v0`` physical Dict observation
    :param weight: penalty per step when the road user behind reaches the ego (``tau`` = 0, >= 0)
    :param time_gap_s: ``tau`` from which on no penalty is charged (s, > 0)
    """

    info_key = "rear_approach_penalty"

    EGO_HALF_WIDTH_M = 0.5 * EGO_WIDTH_M
    """Half the ego's width (m), added to half a lane width for the body's reach into the target lane."""

    DEFAULT_TIME_GAP_S = 2.0
    """Default ``time_gap_s`` (s)."""

    def __init__(self, env: gym.Env, weight: float = 1.0, time_gap_s: float = DEFAULT_TIME_GAP_S) -> None:
        super().__init__(env)
        self.weight = _check_weight("rear approach penalty weight", weight)
        self.time_gap_s = _check_scale("rear approach time gap", time_gap_s)

    def penalty(self, obs: Mapping[str, np.ndarray], info: Mapping[str, Any]) -> float:
        road = np.asarray(obs["road"], dtype=float)
        reach = 0.5 * abs(float(road[1] - road[0])) + self.EGO_HALF_WIDTH_M
        if abs(float(obs["ego"][Ego.Y]) - float(obs["v2x"][V2X.TARGET_LANE_Y])) >= reach:
            return 0.0
        rear_gap, closing, _, _ = (float(v) for v in target_lane_gaps(obs))
        if closing <= 0.0:
            return 0.0
        return self.weight * max(0.0, 1.0 - (-rear_gap / closing) / self.time_gap_s)


class PedestrianApproachPenalty(RewardPenalty):
    """RL-side reward term: do not head for a pedestrian ahead.

    For every observed pedestrian ahead whose lateral distance to the ego's centre is below
    ``(EGO_WIDTH_M + width) / 2 + LATERAL_MARGIN_M`` (their rectangles would overlap
    laterally, with a 0.3 m margin), ``tau = gap / closing`` is the time the ego needs to reach
    it at the current closing speed (``gap`` = centre distance minus the two half lengths, m;
    ``closing`` = ego speed along the road minus the pedestrian's, m/s). Subtracts
    ``weight * max(0, 1 - tau / time_gap_s)`` for the smallest ``tau`` at every step. Why:
    in ``unexpected`` the pedestrian stops inside the target lane 2.5-3 s ahead of the ego, and
    :class:`ClearancePenalty` charges only the last metre, a fraction of a second before
    contact at the ego's speed, while the lane term pays for driving at the target-lane centre
    where the pedestrian stands; a time-based term charges being on a collision course seconds
    before it. Evaluation uses the env's reward unchanged. The term is in
    ``info["pedestrian_approach_penalty"]``.

    :param env: an env with the ``RmpcLaneChange-v0`` physical Dict observation
    :param weight: penalty per step when the ego reaches the pedestrian (``tau`` = 0, >= 0)
    :param time_gap_s: ``tau`` from which on no penalty is charged (s, > 0)
    """

    info_key = "pedestrian_approach_penalty"

    LATERAL_MARGIN_M = 0.3
    """Lateral margin (m) added to the two half widths: the clearance the evaluation asks for."""

    DEFAULT_TIME_GAP_S = 2.0
    """Default ``time_gap_s`` (s)."""

    def __init__(self, env: gym.Env, weight: float = 3.0, time_gap_s: float = DEFAULT_TIME_GAP_S) -> None:
        super().__init__(env)
        self.weight = _check_weight("pedestrian approach penalty weight", weight)
        self.time_gap_s = _check_scale("pedestrian approach time gap", time_gap_s)

    def penalty(self, obs: Mapping[str, np.ndarray], info: Mapping[str, Any]) -> float:
        ego = np.asarray(obs["ego"], dtype=np.float64)
        rows = object_rows(obs).astype(np.float64)
        ego_vx = ego[Ego.VX] * np.cos(ego[Ego.PSI]) - ego[Ego.VY] * np.sin(ego[Ego.PSI])
        gap = rows[:, Obj.DX] - 0.5 * (EGO_LENGTH_M + rows[:, Obj.LENGTH])
        closing = ego_vx - rows[:, Obj.VX]
        in_path = np.abs(rows[:, Obj.DY]) < 0.5 * (EGO_WIDTH_M + rows[:, Obj.WIDTH]) + self.LATERAL_MARGIN_M
        pedestrian = (rows[:, Obj.PRESENT] > 0.5) & (np.rint(rows[:, Obj.KIND]) == Kind.PEDESTRIAN)
        heading_for = pedestrian & in_path & (gap > 0.0) & (closing > 0.0)
        if not heading_for.any():
            return 0.0
        tau = float(np.min(gap[heading_for] / closing[heading_for]))
        return self.weight * max(0.0, 1.0 - tau / self.time_gap_s)


class RoadEdgePenalty(RewardPenalty):
    """RL-side reward term: keep the ego's body a margin inside the road.

    Subtracts ``weight * min(1, max(0, 1 - d / margin_m))`` from the reward at every step, with
    ``d`` the distance between the ego's side and the nearer road edge (``obs["road"]``'s last two
    entries, m): its centre's distance minus half the ego's width (the body's extent at zero
    heading), negative past the edge. Why: the env ends an episode when the ego's centre leaves the
    road, and its lane term still pays half its weight per step there, so a policy returning to the
    target lane fast (after the pedestrian of ``unexpected``) can overshoot it by a lane half-width
    and leave the road; this term charges
    the last ``margin_m`` before the body reaches the edge. At the centre of a 4 m lane the body is
    1.05 m from the edge. Evaluation uses the env's reward unchanged. The term is in
    ``info["road_edge_penalty"]``.

    :param env: an env with the ``RmpcLaneChange-v0`` physical Dict observation
    :param weight: penalty per step with the body at (or past) the edge (>= 0)
    :param margin_m: distance of the body to the edge from which on no penalty is charged (m, > 0)
    """

    info_key = "road_edge_penalty"

    DEFAULT_MARGIN_M = 0.5
    """Default ``margin_m`` (m)."""

    def __init__(self, env: gym.Env, weight: float = 3.0, margin_m: float = DEFAULT_MARGIN_M) -> None:
        super().__init__(env)
        self.weight = _check_weight("road edge penalty weight", weight)
        self.margin_m = _check_scale("road edge margin", margin_m)

    def penalty(self, obs: Mapping[str, np.ndarray], info: Mapping[str, Any]) -> float:
        road = np.asarray(obs["road"], dtype=float)
        y = float(obs["ego"][Ego.Y])
        side_m = min(y - float(road[-2]), float(road[-1]) - y) - 0.5 * EGO_WIDTH_M
        return self.weight * min(1.0, max(0.0, 1.0 - side_m / self.margin_m))


class FrictionUsePenalty(RewardPenalty):
    """RL-side reward term: stay below the road's friction limit.

    Subtracts ``weight * max(0, (u - threshold) / (1 - threshold))`` from the reward at every
    step, with ``u = |a_y| / (road_mu * g)`` the share of the friction limit the ego's lateral
    acceleration uses (``info["lateral_acceleration_mps2"]``, ``info["road_mu"]``; 1 when the tyres
    saturate). Why: at ``road_mu`` 0.3 a policy that steers at the limit in the recovery after the
    pedestrian of ``unexpected`` saturates the tyres, yaws far past its lane-change heading and spins off
    the road or into traffic, while the RMPCs keep a margin to the limit; the term charges the band
    between ``threshold`` and the limit. Evaluation uses the env's reward unchanged. The
    term is in ``info["friction_use_penalty"]``.

    :param env: an ``RmpcLaneChange-v0`` env (its info carries the lateral acceleration and ``road_mu``)
    :param weight: penalty per step at the friction limit (>= 0)
    :param threshold: friction share from which on the penalty is charged (in (0, 1))
    """

    info_key = "friction_use_penalty"

    DEFAULT_THRESHOLD = 0.9
    """Default ``threshold`` (share of the friction limit)."""

    def __init__(self, env: gym.Env, weight: float = 3.0, threshold: float = DEFAULT_THRESHOLD) -> None:
        super().__init__(env)
        self.weight = _check_weight("friction use penalty weight", weight)
        self.threshold = _check_share("friction use threshold", threshold)

    def penalty(self, obs: Mapping[str, np.ndarray], info: Mapping[str, Any]) -> float:
        used = friction_share(info["lateral_acceleration_mps2"], info["road_mu"])
        return self.weight * max(0.0, (min(used, 1.0) - self.threshold) / (1.0 - self.threshold))


@dataclass(frozen=True)
class RewardShaping:
    """The RL-side reward terms of a training env, applied by :meth:`wrap` (a weight of 0 leaves its term out).

    :param prewarning_penalty: weight of :class:`PreWarningPenalty`
    :param clearance_penalty: weight of :class:`ClearancePenalty`
    :param clearance_margin_m: its margin (m)
    :param rear_approach_penalty: weight of :class:`RearApproachPenalty`
    :param rear_approach_time_gap_s: its time gap (s)
    :param pedestrian_approach_penalty: weight of :class:`PedestrianApproachPenalty`
    :param pedestrian_approach_time_gap_s: its time gap (s)
    :param road_edge_penalty: weight of :class:`RoadEdgePenalty`
    :param road_edge_margin_m: its margin (m)
    :param friction_use_penalty: weight of :class:`FrictionUsePenalty`
    :param friction_use_threshold: its threshold (share of the friction limit)
    :raises ValueError: a weight that is not finite and >= 0, a margin or time gap that is not
        finite and > 0, or a threshold outside (0, 1) (naming the field)
    """

    prewarning_penalty: float = 0.0
    clearance_penalty: float = 0.0
    clearance_margin_m: float = ClearancePenalty.DEFAULT_MARGIN_M
    rear_approach_penalty: float = 0.0
    rear_approach_time_gap_s: float = RearApproachPenalty.DEFAULT_TIME_GAP_S
    pedestrian_approach_penalty: float = 0.0
    pedestrian_approach_time_gap_s: float = PedestrianApproachPenalty.DEFAULT_TIME_GAP_S
    road_edge_penalty: float = 0.0
    road_edge_margin_m: float = RoadEdgePenalty.DEFAULT_MARGIN_M
    friction_use_penalty: float = 0.0
    friction_use_threshold: float = FrictionUsePenalty.DEFAULT_THRESHOLD

    def __post_init__(self) -> None:
        for name in (
            "prewarning_penalty",
            "clearance_penalty",
            "rear_approach_penalty",
            "pedestrian_approach_penalty",
            "road_edge_penalty",
            "friction_use_penalty",
        ):
            object.__setattr__(self, name, _check_weight(name, getattr(self, name)))
        for name in ("clearance_margin_m", "rear_approach_time_gap_s", "pedestrian_approach_time_gap_s", "road_edge_margin_m"):
            object.__setattr__(self, name, _check_scale(name, getattr(self, name)))
        object.__setattr__(self, "friction_use_threshold", _check_share("friction_use_threshold", self.friction_use_threshold))

    def wrap(self, env: gym.Env) -> gym.Env:
        """``env`` inside the terms of non-zero weight, in the order of the fields."""
        if self.prewarning_penalty > 0.0:
            env = PreWarningPenalty(env, self.prewarning_penalty)
        if self.clearance_penalty > 0.0:
            env = ClearancePenalty(env, self.clearance_penalty, self.clearance_margin_m)
        if self.rear_approach_penalty > 0.0:
            env = RearApproachPenalty(env, self.rear_approach_penalty, self.rear_approach_time_gap_s)
        if self.pedestrian_approach_penalty > 0.0:
            env = PedestrianApproachPenalty(env, self.pedestrian_approach_penalty, self.pedestrian_approach_time_gap_s)
        if self.road_edge_penalty > 0.0:
            env = RoadEdgePenalty(env, self.road_edge_penalty, self.road_edge_margin_m)
        if self.friction_use_penalty > 0.0:
            env = FrictionUsePenalty(env, self.friction_use_penalty, self.friction_use_threshold)
        return env


def make_wrapped_env(
    seed: int | None = None,
    scenarios: Sequence[str] = SCENARIOS,
    road_mus: Sequence[float] = ROAD_MUS,
    env_config: Mapping[str, Any] | None = None,
    warning_time_s: tuple[float, float] | None = None,
    shaping: RewardShaping | None = None,
) -> gym.Env:
    """One training env: ``RmpcLaneChange-v0`` -> :class:`EpisodeSampler` -> the terms of
    ``shaping`` (:meth:`RewardShaping.wrap`) -> :class:`~controllers.rl.features.FeatureObservation`.

    :param seed: seed of the episode draws (the env itself is seeded at its first reset)
    :param scenarios: scenarios drawn per episode
    :param road_mus: road adhesion values drawn per episode
    :param env_config: extra env configuration (the scenario and ``road_mu`` are drawn)
    :param warning_time_s: range of the warning-time draw (s), see :class:`EpisodeSampler`
    :param shaping: the RL-side reward terms (default: none, the env's reward)
    """
    import rmpc_env  # noqa: F401  (registers RmpcLaneChange-v0)

    scenarios, road_mus = check_choices(scenarios, road_mus)
    config = dict(env_config or {})
    env = gym.make(ENV_ID, config=config) if config else gym.make(ENV_ID)
    env = EpisodeSampler(env, scenarios, road_mus, check_warning_range(warning_time_s), seed=seed)
    return FeatureObservation((shaping or RewardShaping()).wrap(env))


def _monitored_env(**kwargs: Any) -> gym.Env:
    require("stable_baselines3", "rl", "the PPO training env (controllers.rl.make_env)")
    from stable_baselines3.common.monitor import Monitor

    return Monitor(make_wrapped_env(**kwargs), info_keywords=MONITOR_INFO_KEYWORDS)


def make_env(
    seed: int,
    scenarios: Sequence[str] = SCENARIOS,
    road_mus: Sequence[float] = ROAD_MUS,
    env_config: Mapping[str, Any] | None = None,
    warning_time_s: tuple[float, float] | None = None,
    shaping: RewardShaping | None = None,
) -> Callable[[], gym.Env]:
    """Picklable factory (for ``SubprocVecEnv``) of :func:`make_wrapped_env` inside SB3's ``Monitor``.

    The arguments are those of :func:`make_wrapped_env`, checked here (a bad value raises at
    once, not in a subprocess).
    """
    scenarios, road_mus = check_choices(scenarios, road_mus)
    if shaping is not None and not isinstance(shaping, RewardShaping):
        raise ValueError(f"shaping must be a RewardShaping or None, got {type(shaping).__name__} {shaping!r}")
    return partial(
        _monitored_env,
        seed=seed,
        scenarios=scenarios,
        road_mus=road_mus,
        env_config=dict(env_config or {}),
        warning_time_s=check_warning_range(warning_time_s),
        shaping=shaping,
    )

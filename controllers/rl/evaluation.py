"""Evaluation of a policy on every (scenario, ``road_mu``) pair: success, collision, off-road and
input-limit rates (the RL training's final evaluation; works for any :class:`controllers.base.Policy`)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, cast

import gymnasium as gym
import numpy as np

from controllers.base import Policy
from controllers.rl.wrappers import check_choices
from rmpc_env.env import RmpcLaneChangeEnv
from rmpc_env.spec import ENV_ID, Ego, v2x_warning_on

__all__ = ["CLEARANCE_THRESHOLD_M", "evaluate"]

CLEARANCE_THRESHOLD_M = 0.3
"""Clearance of ``clearance_ok_rate`` (m): the RL baseline's goal is >= 0.3 m in >= 95% of episodes."""


def evaluate(
    policy: Policy,
    scenarios: Sequence[str] = ("normal",),
    road_mus: Sequence[float] = (1.0,),
    n_episodes: int = 50,
    seed: int = 0,
    env_config: Mapping[str, Any] | None = None,
) -> list[dict[str, Any]]:
    """Run ``policy`` on ``n_episodes`` seeds of every (scenario, mu) pair.

    An episode succeeds when a lane change completes and the ego neither collides nor
    leaves the road (the benchmark's definition). ``input_limit_rate`` is the fraction of
    episodes in which the steering rate or angle limit was active at least once,
    ``input_limit_step_rate`` the fraction of steps at which it was.
    ``mean_prewarning_deviation_m`` is the mean over episodes of the largest lateral
    deviation from the start position before the V2X warning (m). An episode's clearance is
    the smallest ``info["min_distance_m"]`` over its steps (true shapes, m, 0 at contact);
    ``clearance_ok_rate`` is the fraction of episodes with a clearance of at least
    :data:`CLEARANCE_THRESHOLD_M`.

    :param policy: the policy (``reset(obs, info)`` and ``act(obs)`` are used)
    :param seed: episode ``i`` is reset with ``seed + i``
    :return: one dict per pair: ``scenario``, ``road_mu``, ``episodes``, ``success_rate``,
        ``collision_rate``, ``offroad_rate``, ``input_limit_rate``, ``input_limit_step_rate``,
        ``mean_return``, ``mean_prewarning_deviation_m``, ``clearance_ok_rate``,
        ``min_clearance_m`` (over the episodes), ``median_clearance_m``
    """
    import rmpc_env  # noqa: F401

    scenarios, road_mus = check_choices(scenarios, road_mus)
    if int(n_episodes) != n_episodes or n_episodes < 1:
        raise ValueError(f"n_episodes must be an integer >= 1, got {n_episodes!r}")
    rows = []
    for scenario in scenarios:
        for mu in road_mus:
            config = {**dict(env_config or {}), "scenario": scenario, "road_mu": mu}
            env = gym.make(ENV_ID, config=config)
            successes = collisions = offroads = limited_episodes = limited_steps = steps = 0
            returns, prewarning, clearances = [], [], []
            for i in range(n_episodes):
                obs, info = env.reset(seed=seed + i)
                policy.reset(obs, info)
                completed = crashed = offroad = limited = False
                # the deviation is measured on the physical observation (the policy may act on the normalized one)
                physical = cast(RmpcLaneChangeEnv, env.unwrapped).physical_observation
                total, done, y0, early = 0.0, False, float(physical()["ego"][Ego.Y]), 0.0
                clearance = float(info["min_distance_m"])
                while not done:
                    obs, reward, terminated, truncated, info = env.step(policy.act(obs))
                    total += float(reward)
                    steps += 1
                    step_limited = bool(info.get("rate_limited")) or bool(info.get("angle_limited"))
                    limited_steps += step_limited
                    limited |= step_limited
                    completed |= bool(info.get("lane_change_completed"))
                    crashed |= bool(info.get("crashed"))
                    offroad |= bool(info.get("offroad"))
                    clearance = min(clearance, float(info["min_distance_m"]))
                    if not v2x_warning_on(obs["v2x"]):
                        early = max(early, abs(float(physical()["ego"][Ego.Y]) - y0))
                    done = terminated or truncated
                prewarning.append(early)
                clearances.append(clearance)
                successes += completed and not crashed and not offroad
                collisions += crashed
                offroads += offroad
                limited_episodes += limited
                returns.append(total)
            env.close()
            rows.append(
                {
                    "scenario": scenario,
                    "road_mu": mu,
                    "episodes": n_episodes,
                    "success_rate": successes / n_episodes,
                    "collision_rate": collisions / n_episodes,
                    "offroad_rate": offroads / n_episodes,
                    "input_limit_rate": limited_episodes / n_episodes,
                    "input_limit_step_rate": limited_steps / max(steps, 1),
                    "mean_return": float(np.mean(returns)),
                    "mean_prewarning_deviation_m": float(np.mean(prewarning)),
                    "clearance_ok_rate": float(np.mean(np.asarray(clearances) >= CLEARANCE_THRESHOLD_M)),
                    "min_clearance_m": float(np.min(clearances)),
                    "median_clearance_m": float(np.median(clearances)),
                }
            )
    return rows

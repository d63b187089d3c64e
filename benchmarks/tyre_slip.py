"""Tyre sliding in benchmark episodes: the control steps at which a policy drives a tyre of the
plant beyond the Fiala model's full-sliding slip.

``python -m benchmarks.tyre_slip --controllers offline offline-no-am --scenario unexpected
--mu 0.5 --seed 1 --speed 20 30`` plays each (controller, speed) episode as the benchmark
does (:func:`benchmarks.harness.make_env`, ``randomize_scenario=True``) and prints, per
episode, the control steps with a sliding tyre, the peak slip ratio and the outcome.

Slip ratio of a tyre: ``|tan(alpha)| / (3 mu Fz / C)``, its slip over the slip at which the
Fiala force of :func:`rmpc_env.plant.fiala_tyre_force` saturates at ``mu Fz`` (1 = fully
sliding, the force no longer grows with the slip), with the plant's true stiffness ``C`` and
adhesion ``mu`` at that instant; read at the end of every control period.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from typing import Any

from benchmarks.harness import EpisodeTask, make_env, make_policy
from rmpc_env.plant import SingleTrackPlant

__all__ = ["main", "sliding_steps", "tyre_slip_ratios"]


def tyre_slip_ratios(plant: SingleTrackPlant) -> tuple[float, float]:
    """Front and rear slip ratios (-) at the plant's current state: >= 1 means the tyre slides fully."""
    _, _, _, vy, r, delta = plant.state_tuple
    lf, lr, vx = plant.params.lf, plant.params.lr, plant.speed_mps
    alpha_front = delta - math.atan2(vy + lf * r, vx)
    alpha_rear = -math.atan2(vy - lr * r, vx)
    front = abs(math.tan(alpha_front)) * plant.Cf / (3.0 * plant.road_mu * plant.Fz_front)
    rear = abs(math.tan(alpha_rear)) * plant.Cr / (3.0 * plant.road_mu * plant.Fz_rear)
    return front, rear


def sliding_steps(task: EpisodeTask) -> dict[str, Any]:
    """Play ``task``'s episode; return ``steps``, ``sliding_steps`` (a tyre's ratio >= 1 at the end of
    the control period), ``peak_ratio`` and the outcome (``crashed``, ``offroad``, ``completed``)."""
    env = make_env(task)
    try:
        obs, info = env.reset(seed=int(task.seed))
        policy = make_policy(task)
        policy.reset(obs, info)
        plant = env.unwrapped.plant
        steps = sliding = 0
        peak = 0.0
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(policy.act(obs))
            done = terminated or truncated
            ratio = max(tyre_slip_ratios(plant))
            steps += 1
            sliding += ratio >= 1.0
            peak = max(peak, ratio)
        return {
            "steps": steps,
            "sliding_steps": sliding,
            "peak_ratio": peak,
            "crashed": bool(info.get("crashed", False)),
            "offroad": bool(info.get("offroad", False)),
            "completed": bool(info.get("lane_change_completed", False)),
        }
    finally:
        env.close()


def main(argv: Sequence[str] | None = None) -> list[dict[str, Any]]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--controllers", nargs="+", default=["offline", "offline-no-am"])
    parser.add_argument("--scenario", default="unexpected")
    parser.add_argument("--mu", type=float, default=0.5)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--speed", type=float, nargs="+", default=[20.0], help="ego speeds (m/s), 10-30")
    args = parser.parse_args(argv)
    rows = []
    print(f"{'controller':<15}{'speed':>7}{'steps':>7}{'sliding':>9}{'peak ratio':>12}  outcome")
    for controller in args.controllers:
        for speed in args.speed:
            env_config = {"randomize_scenario": True, "speed": speed}
            task = EpisodeTask(controller, args.scenario, args.mu, args.seed, env_config=env_config, keep_series=False)
            row = {"controller": controller, "speed_mps": speed, **sliding_steps(task)}
            outcome = "collision" if row["crashed"] else "off-road" if row["offroad"] else "ok"
            counts = f"{row['steps']:>7}{row['sliding_steps']:>9}{row['peak_ratio']:>12.2f}"
            print(f"{controller:<15}{speed:>7.1f}{counts}  {outcome}")
            rows.append(row)
    return rows


if __name__ == "__main__":
    main()

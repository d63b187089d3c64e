"""Tyre sliding in benchmark episodes: the control steps at which a policy drives a tyre of the
plant beyond the Fiala model's full-sliding slip.

``python -m benchmarks.studies.tyre_slip --controllers offline offline-no-am --scenario unexpected
--mu 0.5 --seed 1 --speed 20 30`` plays each (controller, speed) episode as the benchmark
does (:func:`benchmarks.harness.make_env`, ``randomize_scenario=True``) and prints, per
episode, the control steps with a sliding tyre, the peak slip ratio and the outcome.

Slip ratio of a tyre: :meth:`rmpc_env.plant.SingleTrackPlant.slip_ratios`, its ``|tan(alpha)|``
over the slip ``3 mu Fz / C`` at which the Fiala force saturates at ``mu Fz`` (1 = fully
sliding, the force no longer grows with the slip), with the plant's true stiffness and
adhesion at that instant; read at the end of every control period.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from typing import Any

from benchmarks.harness import EpisodeTask, play_episode

__all__ = ["main", "sliding_steps"]


def sliding_steps(task: EpisodeTask) -> dict[str, Any]:
    """Play ``task``'s episode; return ``steps``, ``sliding_steps`` (a tyre's ratio >= 1 at the end of
    the control period), ``peak_ratio`` and the outcome (``crashed``, ``offroad``, ``completed``)."""
    steps = sliding = 0
    peak = 0.0
    final: dict[str, Any] = {}  # the info of the step that ended the episode
    for env, _policy, info in play_episode(task):
        ratio = max(env.unwrapped.plant.slip_ratios())
        steps += 1
        sliding += ratio >= 1.0
        peak = max(peak, ratio)
        final = info
    return {
        "steps": steps,
        "sliding_steps": sliding,
        "peak_ratio": peak,
        "crashed": bool(final.get("crashed", False)),
        "offroad": bool(final.get("offroad", False)),
        "completed": bool(final.get("lane_change_completed", False)),
    }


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

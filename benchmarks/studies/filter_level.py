"""How the safety filter's ellipsoid level was chosen: ``rl-ppo-filtered`` over ``ellipsoid_level`` on design seeds.

For each level ``c`` (``controllers.rl.filtered.FilteredRLPolicy(ellipsoid_level=c)``: the RL action is
replaced where its predicted error state leaves ``xi' P_0 xi <= c``) runs the shipped policy behind the
filter on

- the stress preset's plant (``kappa`` 1.8, time-varying stiffness: outside the polytope the offline table
  is certified on) in ``aggressive`` and ``unexpected`` at ``mu`` 0.5 and 0.3, where ``rl-ppo`` alone fails;
- the default plant in ``normal`` at ``mu`` 1 and 0.3, for the intervention rate of an ordinary lane change;

and prints per level and cell the episodes, successes, collisions, off-road episodes and the intervention
rate (share of the control steps, pooled over the episodes). The seeds must be design seeds
(:data:`rmpc_env.seeds.DESIGN_SEEDS`): a level chosen here is never judged on them.

Run: ``python -m benchmarks.studies.filter_level [--levels 1.0 0.5 0.3] [--seeds 6000 ... 6049] [--workers 2]``.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from typing import Any

from benchmarks.cli import PRESETS
from benchmarks.studies.output import add_out_argument, start_output

__all__ = ["CELLS", "LEVEL_SEEDS", "level_rows", "main"]

DEFAULT_PLANT: dict[str, Any] = {"randomize_scenario": True}
"""The env config of the default ``rmpc-bench run``."""
STRESS_PLANT: dict[str, Any] = {**DEFAULT_PLANT, **PRESETS["stress"].env}
"""The env config of ``rmpc-bench run --preset stress``: the default run's with the preset's ``--env``."""
CELLS: tuple[tuple[str, dict[str, Any], str, float], ...] = (
    ("stress", STRESS_PLANT, "aggressive", 0.5),
    ("stress", STRESS_PLANT, "aggressive", 0.3),
    ("stress", STRESS_PLANT, "unexpected", 0.5),
    ("stress", STRESS_PLANT, "unexpected", 0.3),
    ("default", DEFAULT_PLANT, "normal", 1.0),
    ("default", DEFAULT_PLANT, "normal", 0.3),
)
"""(plant label, env config, scenario, mu) of the cells run per level."""
LEVEL_SEEDS: tuple[int, ...] = tuple(range(6000, 6050))
"""The design seeds the level was chosen on (they also chose the RL recipe's clearance margin)."""


def level_rows(level: float, seeds: Sequence[int], workers: int) -> list[dict[str, Any]]:
    """Per cell of :data:`CELLS`: episodes, successes, collisions, off-road and the pooled intervention rate."""
    from benchmarks.executors import local_executor
    from benchmarks.harness import EpisodeTask
    from benchmarks.metrics import pooled_intervention_rate

    tasks = [
        EpisodeTask(
            controller="rl-ppo-filtered",
            scenario=scenario,
            mu=mu,
            seed=int(seed),
            env_config=config,
            keep_series=False,
            controller_options={"ellipsoid_level": level},
        )
        for _, config, scenario, mu in CELLS
        for seed in seeds
    ]
    records = list(local_executor(workers)(tasks))
    rows = []
    for plant, config, scenario, mu in CELLS:
        cell = [
            r for r in records if r["scenario"] == scenario and float(r["mu"]) == mu and dict(r["env_config"]) == dict(config)
        ]
        failed = [r for r in cell if r["status"] != "ok"]
        if failed:
            first = failed[0]["error"]
            raise RuntimeError(f"level {level}, {plant} {scenario} mu {mu}: {len(failed)} episodes failed: {first}")
        metrics: list[dict[str, Any]] = [dict(r["metrics"] or {}) for r in cell]
        rows.append(
            {
                "level": level,
                "plant": plant,
                "scenario": scenario,
                "mu": mu,
                "episodes": len(metrics),
                "successes": sum(bool(m["success"]) for m in metrics),
                "collisions": sum(bool(m["collision"]) for m in metrics),
                "offroad": sum(bool(m["offroad"]) for m in metrics),
                "intervention_rate": pooled_intervention_rate(metrics),
            }
        )
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    from rmpc_env.seeds import DESIGN_SEEDS

    parser = argparse.ArgumentParser(prog="python -m benchmarks.studies.filter_level", description=__doc__.splitlines()[0])
    parser.add_argument("--levels", type=float, nargs="+", default=[1.0, 0.5, 0.3])
    parser.add_argument("--seeds", type=int, nargs="+", default=list(LEVEL_SEEDS))
    parser.add_argument("--workers", type=int, default=2)
    add_out_argument(parser)
    args = parser.parse_args(argv)
    wrong = [level for level in args.levels if not 0.0 < level <= 1.0]
    if wrong:
        parser.error(f"--levels must be in (0, 1] (levels of the outermost ellipsoid); got {wrong}")
    held_out = sorted(set(args.seeds) - DESIGN_SEEDS)
    if held_out:
        parser.error(f"--seeds must be design seeds (rmpc_env.seeds.DESIGN_SEEDS); not design seeds: {held_out}")
    output = start_output(args.out, "filter_level", argv, markdown=True)
    rows = [row for level in args.levels for row in level_rows(level, args.seeds, args.workers)]
    print("| ellipsoid level | plant | scenario | mu | episodes | success | collision | off-road | intervention rate |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        print(
            f"| {r['level']:g} | {r['plant']} | {r['scenario']} | {r['mu']:g} | {r['episodes']} | {r['successes']} | "
            f"{r['collisions']} | {r['offroad']} | {r['intervention_rate']:.1%} |"
        )
    print(
        f"\nseeds {min(args.seeds)}-{max(args.seeds)} ({len(args.seeds)} design seeds per cell); "
        f"plants: stress = {STRESS_PLANT}, default = {DEFAULT_PLANT}"
    )
    output.finish()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

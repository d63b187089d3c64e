"""Final evaluations of the recipe-trial runs beside an earlier recipe's, per scenario x mu.

Reads the earlier recipe, per seed: by default ``earlier-recipe-training.json`` (the
``results/rl/training/training.json`` it was trained for), or with ``--baseline DIR [DIR ...] --``
the ``rl_ppo.json`` of those run directories; and the ``rl_ppo.json`` of each run directory given
(the trial), and prints one markdown table per seed present in both:
success / collision / off-road / clearance >= 0.3 m.

Run: ``python results/rl/recipe-trials/compare.py results/rl/recipe-trials/ppo-s0 ...``
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

TODAY = Path(__file__).resolve().parent / "earlier-recipe-training.json"
METRICS = ("success_rate", "collision_rate", "offroad_rate", "clearance_ok_rate")


BASELINES: list[str] = []
"""Run directories of the earlier recipe (``--baseline``); empty: :data:`TODAY`."""


def today_cells(seed: int) -> dict[tuple[str, float], dict[str, float]]:
    """The earlier recipe, seed ``seed``: ``{(scenario, mu): {metric: rate}}``."""
    for run_dir in BASELINES:
        meta = json.loads((Path(run_dir) / "rl_ppo.json").read_text())
        if meta["seed"] == seed:
            return {(c["scenario"], float(c["road_mu"])): {m: c[m] for m in METRICS} for c in meta["evaluation"]}
    if BASELINES:
        raise SystemExit(f"no --baseline run of seed {seed}")
    ppo = json.loads(TODAY.read_text())["ppo"]
    index = [run["seed"] for run in ppo["runs"]].index(seed)
    return {(c["scenario"], float(c["road_mu"])): {m: c[m]["values"][index] for m in METRICS} for c in ppo["cells"]}


def main(run_dirs: list[str]) -> None:
    for run_dir in run_dirs:
        meta = json.loads((Path(run_dir) / "rl_ppo.json").read_text())
        seed, today = meta["seed"], today_cells(meta["seed"])
        print(f"### seed {seed}: `{meta['command']}`")
        print()
        print(f"{meta['total_timesteps']} steps in {meta['training_time_s']:.0f} s; each cell: earlier recipe -> this run, 50 episodes")
        print()
        print("| scenario | mu | success | collision | off-road | clearance >= 0.3 m |")
        print("| --- | --- | --- | --- | --- | --- |")
        for cell in sorted(meta["evaluation"], key=lambda c: (c["scenario"], c["road_mu"])):
            key = (cell["scenario"], float(cell["road_mu"]))
            values = " | ".join(f"{today[key][m]:.0%} -> {cell[m]:.0%}" for m in METRICS)
            print(f"| {key[0]} | {key[1]:g} | {values} |")
        mean_today = sum(v["success_rate"] for v in today.values()) / len(today)
        mean_trial = sum(c["success_rate"] for c in meta["evaluation"]) / len(meta["evaluation"])
        print()
        print(f"success over all cells: {mean_today:.1%} -> {mean_trial:.1%}")
        print()


def summary(run_dirs: list[str]) -> None:
    """Per cell, mean +- std over the given runs' seeds: the earlier recipe, then the runs."""
    metas = [json.loads((Path(d) / "rl_ppo.json").read_text()) for d in run_dirs]
    seeds = [meta["seed"] for meta in metas]
    todays = [today_cells(seed) for seed in seeds]
    print(f"### mean +- std over seeds {', '.join(map(str, seeds))}: earlier recipe -> these runs")
    print()
    print("| scenario | mu | success | collision | off-road | clearance >= 0.3 m |")
    print("| --- | --- | --- | --- | --- | --- |")
    trials = [{(c["scenario"], float(c["road_mu"])): c for c in meta["evaluation"]} for meta in metas]
    for key in sorted(todays[0]):
        cells = []
        for m in METRICS:
            a = np.array([today[key][m] for today in todays])
            b = np.array([trial[key][m] for trial in trials])
            cells.append(f"{a.mean():.1%} +- {a.std():.1%} -> {b.mean():.1%} +- {b.std():.1%}")
        print(f"| {key[0]} | {key[1]:g} | " + " | ".join(cells) + " |")
    overall_today = [np.mean([v["success_rate"] for v in today.values()]) for today in todays]
    overall_trial = [np.mean([c["success_rate"] for c in trial.values()]) for trial in trials]
    print()
    print(
        f"success over all cells: {np.mean(overall_today):.1%} +- {np.std(overall_today):.1%} -> "
        f"{np.mean(overall_trial):.1%} +- {np.std(overall_trial):.1%} (std over seeds, population)"
    )


if __name__ == "__main__":
    args = sys.argv[1:]
    if args[:1] == ["--baseline"]:
        end = args.index("--")
        BASELINES.extend(args[1:end])
        args = args[end + 1 :]
    main(args)
    if len(args) > 1:
        summary(args)

"""Report RL training runs over seeds: learning curves and the final evaluation as mean +- std.

``python -m benchmarks.studies.rl_training RUN_DIR [RUN_DIR ...] --out DIR`` reads each
``rmpc-train-rl`` output directory (its ``rl_<algorithm>.json`` and the ``EvalCallback``'s
``eval/evaluations.npz``) and writes in ``DIR``:

- ``learning_curves.png``: the evaluation success rate and mean episode reward (the
  training reward, penalties included) against env steps, one line per run and the mean
  +- std over the runs of each algorithm;
- ``training.md`` and ``training.json``: per run the training time, throughput and the
  final evaluation (success, collision, off-road rates and the share of episodes with a
  true-shape clearance >= :data:`controllers.rl.evaluation.CLEARANCE_THRESHOLD_M` per
  scenario and ``mu``), and per algorithm the mean +- std (population std, ``ddof=0``) over
  its runs and its median seed (:func:`median_run`), the one to ship.

The runs of one algorithm are its seeds; the report groups them by the ``algorithm`` of
their metadata.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from controllers.rl.evaluation import CLEARANCE_THRESHOLD_M
from controllers.rl.train import normalizer_path

__all__ = ["MEDIAN_RANKING", "TrainingRun", "load_run", "main", "median_run", "plot_learning_curves", "summary_table"]

RATE_KEYS: tuple[str, ...] = ("success_rate", "collision_rate", "offroad_rate", "clearance_ok_rate")
"""Final-evaluation rates reported per (scenario, mu), as mean +- std over seeds."""
MEDIAN_RANKING: tuple[str, ...] = ("success_rate", "clearance_ok_rate", "min_clearance_m")
"""What ranks the runs for :func:`median_run`, each key breaking the ties of the ones before it: the success over
all cells, the share of episodes with a clearance >= the threshold, then the smallest clearance of any episode (m)."""


@dataclass(frozen=True)
class TrainingRun:
    """One ``rmpc-train-rl`` run.

    :param path: its output directory
    :param metadata: its ``rl_<algorithm>.json``
    :param timesteps: env steps of the evaluations, shape (E,)
    :param success: success rate of each evaluation, shape (E,)
    :param reward: mean episode reward of each evaluation, shape (E,)
    """

    path: Path
    metadata: dict[str, Any]
    timesteps: np.ndarray
    success: np.ndarray
    reward: np.ndarray

    @property
    def algorithm(self) -> str:
        return str(self.metadata.get("algorithm", "ppo"))

    @property
    def label(self) -> str:
        return f"{self.algorithm} seed {self.metadata['seed']}"


def load_run(path: str | Path) -> TrainingRun:
    """Read one run directory.

    :raises FileNotFoundError: no ``rl_*.json`` or no ``eval/evaluations.npz`` in it
    :raises ValueError: more than one ``rl_*.json``, or a metadata file without the final evaluation
    """
    path = Path(path)
    normalizers = {normalizer_path(zip_path) for zip_path in path.glob("rl_*.zip")}
    metadata_files = sorted(p for p in path.glob("rl_*.json") if p not in normalizers)
    if not metadata_files:
        raise FileNotFoundError(f"{path}: no rl_*.json (the metadata rmpc-train-rl writes)")
    if len(metadata_files) > 1:
        raise ValueError(f"{path}: several metadata files {[p.name for p in metadata_files]}; one run per directory")
    metadata = json.loads(metadata_files[0].read_text())
    if not metadata.get("evaluation"):
        raise ValueError(f"{metadata_files[0]} has no final evaluation; train with --final-eval-episodes > 0")
    curves = path / "eval" / "evaluations.npz"
    if not curves.is_file():
        raise FileNotFoundError(f"{curves} does not exist; train with --eval-freq > 0")
    with np.load(curves) as data:
        if "successes" not in data:
            raise ValueError(f"{curves} has no success rates (the env's is_success was not recorded)")
        return TrainingRun(
            path=path,
            metadata=metadata,
            timesteps=np.asarray(data["timesteps"], dtype=float),
            success=np.asarray(data["successes"], dtype=float).mean(axis=1),
            reward=np.asarray(data["results"], dtype=float).mean(axis=1),
        )


def _by_algorithm(runs: Sequence[TrainingRun]) -> dict[str, list[TrainingRun]]:
    groups: dict[str, list[TrainingRun]] = {}
    for run in runs:
        groups.setdefault(run.algorithm, []).append(run)
    return groups


def plot_learning_curves(runs: Sequence[TrainingRun], path: Path) -> None:
    """Success rate and mean reward of the periodic evaluations against env steps (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11.0, 4.0))
    cmap = matplotlib.colormaps["tab10"]
    for index, (algorithm, group) in enumerate(sorted(_by_algorithm(runs).items())):
        color = cmap(index)
        for run in group:
            axes[0].plot(run.timesteps, run.success, color=color, alpha=0.35, linewidth=0.8)
            axes[1].plot(run.timesteps, run.reward, color=color, alpha=0.35, linewidth=0.8)
        n = min(len(run.timesteps) for run in group)
        steps = group[0].timesteps[:n]
        label = f"{algorithm.upper()}, " + (f"mean of {len(group)} seeds" if len(group) > 1 else "1 seed")
        for ax, values in ((axes[0], [r.success[:n] for r in group]), (axes[1], [r.reward[:n] for r in group])):
            mean, std = np.mean(values, axis=0), np.std(values, axis=0)
            ax.plot(steps, mean, color=color, linewidth=2.0, label=label)
            ax.fill_between(steps, mean - std, mean + std, color=color, alpha=0.15)
    axes[0].set_ylabel("evaluation success rate")
    axes[0].set_ylim(-0.02, 1.02)
    axes[1].set_ylabel("evaluation mean episode reward (training reward)")
    for ax in axes:
        ax.set_xlabel("env steps")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="lower right", fontsize=8)
    fig.suptitle("RL training: periodic evaluations (thin: each seed; thick and band: mean +- std)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _cells(run: TrainingRun) -> dict[tuple[str, float], dict[str, Any]]:
    return {(row["scenario"], float(row["road_mu"])): row for row in run.metadata["evaluation"]}


def summary(runs: Sequence[TrainingRun]) -> dict[str, Any]:
    """Per algorithm: the runs' training time and final evaluation, mean +- std of each rate per cell, and the
    median seed (:func:`median_run`)."""
    out: dict[str, Any] = {}
    for algorithm, group in sorted(_by_algorithm(runs).items()):
        rows = [_cells(run) for run in group]
        stats = []
        for cell in sorted(set.intersection(*(set(r) for r in rows))):
            entry: dict[str, Any] = {"scenario": cell[0], "road_mu": cell[1]}
            for key in RATE_KEYS:
                values = [float(r[cell][key]) for r in rows]
                entry[key] = {"mean": float(np.mean(values)), "std": float(np.std(values)), "values": values}
            stats.append(entry)
        overall = [float(np.mean([row["success_rate"] for row in run.metadata["evaluation"]])) for run in group]
        clear = [float(np.mean([row["clearance_ok_rate"] for row in run.metadata["evaluation"]])) for run in group]
        smallest = [min(float(row["min_clearance_m"]) for row in run.metadata["evaluation"]) for run in group]
        out[algorithm] = {
            "runs": [
                {
                    "run": run.path.name,
                    "seed": run.metadata["seed"],
                    "command": run.metadata.get("command"),
                    "total_timesteps": run.metadata["total_timesteps"],
                    "training_time_s": run.metadata["training_time_s"],
                    "steps_per_s": run.metadata["steps_per_s"],
                    "success_rate": overall[i],
                    "clearance_ok_rate": clear[i],
                    "min_clearance_m": smallest[i],
                    "episodes_per_cell": run.metadata["evaluation"][0]["episodes"],
                }
                for i, run in enumerate(group)
            ],
            "success_rate": {"mean": float(np.mean(overall)), "std": float(np.std(overall))},
            "cells": stats,
        }
        out[algorithm]["median_seed"] = median_run(out[algorithm]["runs"])["seed"]
    return out


def median_run(runs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The run in the middle of ``runs`` ranked by :data:`MEDIAN_RANKING` (the lower middle of an even count).

    :param runs: the ``runs`` entries of :func:`summary` (each with the keys of :data:`MEDIAN_RANKING`)
    """
    ranked = sorted(runs, key=lambda run: tuple(float(run[key]) for key in MEDIAN_RANKING))
    return ranked[(len(ranked) - 1) // 2]


def _spread(stat: dict[str, float], n_runs: int) -> str:
    """``mean +- std`` of a rate, or the mean alone for one run (a std over one seed says nothing)."""
    return f"{stat['mean']:.1%}" + (f" +- {stat['std']:.1%}" if n_runs > 1 else "")


def summary_table(report: dict[str, Any]) -> str:
    """Markdown of :func:`summary`."""
    lines = []
    for algorithm, entry in report.items():
        runs = entry["runs"]
        seeds = f"{len(runs)} seed{'s' if len(runs) > 1 else ''}"
        over = "mean +- std over seeds of the success" if len(runs) > 1 else "the success"
        lines += [
            f"## {algorithm.upper()}: {seeds}, success {_spread(entry['success_rate'], len(runs))} ({over} over all cells)",
            "",
            "| seed | env steps | training time (s) | steps/s | success (all cells) | "
            f"clearance >= {CLEARANCE_THRESHOLD_M} m (all cells) | smallest clearance (m) | episodes per cell |",
            "| --- | --- | --- | --- | --- | --- | --- | --- |",
        ]
        lines += [
            f"| {r['seed']} | {r['total_timesteps']} | {r['training_time_s']:.0f} | {r['steps_per_s']:.0f} | "
            f"{r['success_rate']:.1%} | {r['clearance_ok_rate']:.1%} | {r['min_clearance_m']:.2f} | {r['episodes_per_cell']} |"
            for r in runs
        ]
        lines += [
            "",
            f"Median seed: {entry['median_seed']} (ranked by success, then the clearance share, then the smallest "
            "clearance, all over every cell).",
        ]
        lines += [
            "",
            f"| scenario | mu | success | collision | off-road | clearance >= {CLEARANCE_THRESHOLD_M} m |",
            "| --- | --- | --- | --- | --- | --- |",
        ]
        for cell in entry["cells"]:
            rates = " | ".join(_spread(cell[k], len(runs)) for k in RATE_KEYS)
            lines.append(f"| {cell['scenario']} | {cell['road_mu']:g} | {rates} |")
        lines.append("")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.studies.rl_training", description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="rmpc-train-rl output directories")
    parser.add_argument("--out", required=True, help="directory of learning_curves.png, training.md and training.json")
    args = parser.parse_args(argv)
    try:
        runs = [load_run(path) for path in args.runs]
    except (FileNotFoundError, ValueError) as error:
        parser.exit(2, f"error: {error}\n")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    report = summary(runs)
    plot_learning_curves(runs, out / "learning_curves.png")
    (out / "training.json").write_text(json.dumps(report, indent=1) + "\n")
    text = summary_table(report)
    per_cell = sorted({r["episodes_per_cell"] for entry in report.values() for r in entry["runs"]})
    (out / "training.md").write_text(
        "# RL training over seeds\n\nMade by `python -m benchmarks.studies.rl_training` from the runs below; the final "
        f"evaluation of each run is `rmpc-train-rl`'s ({' / '.join(map(str, per_cell))} episodes per cell, seeds "
        "the training never used).\n\n" + text
    )
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

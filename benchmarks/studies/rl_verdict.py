"""Judge RL policies on a benchmark run: every training seed in every cell, lane-change time, comfort and clearance.

``python -m benchmarks.studies.rl_verdict RUN_DIR --seeds LABEL [LABEL ...] --references LABEL [LABEL ...]
--out DIR`` reads the records of one ``rmpc-bench run`` (its ``episodes.jsonl``) and writes ``DIR/verdict.md``
and ``DIR/verdict.json``:

- **every seed, every cell**: per policy of ``--seeds`` (one per training seed) and per (scenario, mu) cell,
  the success count and the count of episodes whose true-shape clearance is at least
  :data:`~controllers.rl.evaluation.CLEARANCE_THRESHOLD_M`, each with its exact (Clopper-Pearson) 95%
  interval; a cell passes when both shares reach :data:`CELL_GOAL`; then per cell the mean +- std over the
  seeds (population std);
- **lane-change time**: per RL policy (``--seeds`` and ``--policies``), scenario of :data:`LANE_CHANGE_SCENARIOS`
  and reference controller, the geometric mean of the paired ratio of ``time_to_complete_s`` over the
  episodes both completed successfully (:func:`lane_change_ratios`), with its 95% interval and signed-rank p;
  the goal is an interval whose upper end is at most :data:`LANE_CHANGE_RATIO_GOAL`;
- **comfort and clearance with intervals**: per controller (every policy and reference) and scenario, the mean of
  each :data:`COMFORT_METRICS` over the episodes with its 95% interval, and the clearance share with its exact
  interval.

The intervals of means resample whole episode seeds (:func:`seed_bootstrap_mean_ci`): a seed draws the scene,
so its episodes at several ``mu`` are not independent. A run whose seeds include design seeds
(:data:`rmpc_env.seeds.DESIGN_SEEDS`) is titled so: it is no verdict.

Every figure is of the records; nothing is re-simulated. The interval levels and the bootstrap seed are
:mod:`benchmarks.claims`'.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.claims import (
    BOOTSTRAP_RESAMPLES,
    BOOTSTRAP_SEED,
    CONFIDENCE,
    clopper_pearson,
    episode_value,
    signed_rank_p,
)
from benchmarks.records import ResultsStore
from benchmarks.report import RESULTS_FILE
from benchmarks.statistics import ordered
from controllers.rl.evaluation import CLEARANCE_THRESHOLD_M
from rmpc_env.seeds import held_out

__all__ = [
    "CELL_GOAL",
    "COMFORT_METRICS",
    "LANE_CHANGE_RATIO_GOAL",
    "LANE_CHANGE_SCENARIOS",
    "cell_verdicts",
    "clear_of_road_users",
    "comfort_intervals",
    "lane_change_ratios",
    "main",
    "seed_bootstrap_mean_ci",
    "succeeded",
    "verdict_markdown",
]

CELL_GOAL = 0.95
"""Share of a cell's episodes that must succeed, and keep the clearance, for the cell to pass."""
LANE_CHANGE_RATIO_GOAL = 1.3
"""Largest lane-change time of an RL policy over a reference controller's, paired by seed."""
LANE_CHANGE_SCENARIOS: tuple[str, ...] = ("normal", "unexpected")
"""Scenarios of the lane-change time comparison (in ``aggressive`` the lane change waits for the fast car)."""
COMFORT_METRICS: tuple[tuple[str, str, str], ...] = (
    ("time_to_complete_s", "LC time [s]", ".2f"),
    ("max_lateral_acceleration_mps2", "peak abs a_y [m/s^2]", ".2f"),
    ("max_lateral_jerk_mps3", "peak abs jerk [m/s^3]", ".1f"),
    ("rms_steering_rate_radps", "RMS rate [rad/s]", ".3f"),
    ("min_distance_m", "smallest clearance [m]", ".2f"),
)
"""Per-episode metrics of the comfort and clearance table: (record metric, title, format)."""

Record = Mapping[str, Any]


def succeeded(record: Record) -> bool:
    """Whether the record is ``ok`` and its episode succeeded."""
    return record.get("status") == "ok" and bool((record.get("metrics") or {}).get("success"))


def clear_of_road_users(record: Record) -> bool:
    """Whether an ``ok`` record's clearance is at least the threshold (``inf``, no road user seen, is clear)."""
    value = (record.get("metrics") or {}).get("min_distance_m") if record.get("status") == "ok" else None
    return value is not None and float(value) >= CLEARANCE_THRESHOLD_M


def _key(record: Record) -> tuple[str, float, int]:
    return (str(record["scenario"]), float(record["mu"]), int(record["seed"]))


def seed_bootstrap_mean_ci(
    values: np.ndarray, seeds: np.ndarray, resamples: int = BOOTSTRAP_RESAMPLES, seed: int = BOOTSTRAP_SEED
) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean of ``values`` resampling whole seeds.

    An episode seed draws the scene, the traffic and the stiffness, so the episodes of one seed at several
    ``mu`` are not independent: the seeds (the clusters) are drawn with replacement, each with all its values.

    :param values: shape (n,)
    :param seeds: the episode seed of each value, shape (n,)
    :param resamples: number of resamples
    :param seed: seed of ``numpy.random.default_rng``, fresh for this call
    :return: ``(low, high)`` at :data:`benchmarks.claims.CONFIDENCE`, in the unit of ``values``
    """
    values, seeds = np.asarray(values, dtype=float), np.asarray(seeds)
    if values.ndim != 1 or values.size == 0 or seeds.shape != values.shape:
        raise ValueError(f"values and seeds must be non-empty 1-D arrays of one shape, got {values.shape}, {seeds.shape}")
    clusters, index = np.unique(seeds, return_inverse=True)
    sums = np.bincount(index, weights=values)
    counts = np.bincount(index).astype(float)
    rng = np.random.default_rng(seed)
    drawn = rng.integers(0, clusters.size, size=(resamples, clusters.size))
    means = sums[drawn].sum(axis=1) / counts[drawn].sum(axis=1)
    alpha = (1.0 - CONFIDENCE) / 2.0
    low, high = np.quantile(means, [alpha, 1.0 - alpha])
    return float(low), float(high)


def _share(k: int, n: int) -> dict[str, Any]:
    low, high = clopper_pearson(k, n) if n else (math.nan, math.nan)
    return {"k": k, "n": n, "rate": k / n if n else math.nan, "low": low, "high": high}


def cell_verdicts(records: Sequence[Record], policies: Sequence[str]) -> dict[str, Any]:
    """Per policy and (scenario, mu): success and clearance shares with exact intervals, and whether the cell passes.

    :param records: the run's records (status ``ok`` only are counted; any other counts as a failure)
    :param policies: the labels judged, one per training seed
    :return: ``{"policies": {label: {"cells": [...], "passed": int, "cells_total": int}}, "cells": [mean +- std]}``
    """
    scenarios = ordered([r["scenario"] for r in records], ("normal", "aggressive", "unexpected"))
    mus = sorted({float(r["mu"]) for r in records}, reverse=True)
    out: dict[str, Any] = {"policies": {}, "cells": []}
    per_cell: dict[tuple[str, float], list[tuple[float, float]]] = {}
    for label in policies:
        rows = []
        for scenario in scenarios:
            for mu in mus:
                group = [r for r in records if r["controller"] == label and r["scenario"] == scenario and float(r["mu"]) == mu]
                if not group:
                    continue
                n = len(group)
                success = sum(1 for r in group if succeeded(r))
                clear = sum(1 for r in group if clear_of_road_users(r))
                row = {
                    "scenario": scenario,
                    "mu": mu,
                    "success": _share(success, n),
                    "clearance": _share(clear, n),
                    "seeds": sorted({int(r["seed"]) for r in group}),
                }
                row["passed"] = bool(success / n >= CELL_GOAL and clear / n >= CELL_GOAL)
                rows.append(row)
                per_cell.setdefault((scenario, mu), []).append((success / n, clear / n))
        if not rows:
            raise ValueError(f"no records of {label!r}; the run has {sorted({r['controller'] for r in records})}")
        out["policies"][label] = {"cells": rows, "passed": sum(bool(r["passed"]) for r in rows), "cells_total": len(rows)}
    for (scenario, mu), values in per_cell.items():
        success, clear = np.array(values).T
        out["cells"].append(
            {
                "scenario": scenario,
                "mu": mu,
                "success": {"mean": float(success.mean()), "std": float(success.std())},
                "clearance": {"mean": float(clear.mean()), "std": float(clear.std())},
                "seeds": len(values),
            }
        )
    return out


def lane_change_ratios(records: Sequence[Record], policies: Sequence[str], references: Sequence[str]) -> list[dict[str, Any]]:
    """Per policy, scenario of :data:`LANE_CHANGE_SCENARIOS` and reference: the paired lane-change time ratio.

    The pairs are the (scenario, mu, seed) episodes that both controllers completed successfully (a failed
    episode's lane change says nothing about driving like a controller); the others are counted in
    ``n_excluded``. The ratio is the geometric mean of policy / reference, its interval the seed bootstrap
    (:func:`seed_bootstrap_mean_ci`) of the mean log ratio mapped back, ``p`` the two-sided signed-rank
    p-value of the log ratios (:func:`benchmarks.claims.signed_rank_p`); the goal is met when the interval's
    upper end is at most :data:`LANE_CHANGE_RATIO_GOAL`.

    :return: rows ``{policy, reference, scenario, ratio, low, high, p, n_pairs, n_excluded, met}``
    """
    rows = []
    for policy in policies:
        mine = {_key(r): r for r in records if r["controller"] == policy}
        for reference in references:
            theirs = {_key(r): r for r in records if r["controller"] == reference}
            for scenario in LANE_CHANGE_SCENARIOS:
                keys = sorted(k for k in mine.keys() & theirs.keys() if k[0] == scenario)
                pairs = []
                for k in keys:
                    x, y = episode_value(mine[k], "time_to_complete_s"), episode_value(theirs[k], "time_to_complete_s")
                    if succeeded(mine[k]) and succeeded(theirs[k]) and x and y and x > 0 and y > 0:
                        pairs.append((k[2], math.log(x / y)))
                row: dict[str, Any] = {
                    "policy": policy,
                    "reference": reference,
                    "scenario": scenario,
                    "n_pairs": len(pairs),
                    "n_excluded": len(keys) - len(pairs),
                }
                if pairs:
                    seeds, logs = (np.array(v) for v in zip(*pairs, strict=True))
                    low, high = seed_bootstrap_mean_ci(logs, seeds)
                    row.update(ratio=float(np.exp(logs.mean())), low=float(np.exp(low)), high=float(np.exp(high)))
                    row.update(p=signed_rank_p(logs), met=bool(np.exp(high) <= LANE_CHANGE_RATIO_GOAL))
                else:
                    row.update(ratio=math.nan, low=math.nan, high=math.nan, p=math.nan, met=False)
                rows.append(row)
    return rows


def comfort_intervals(records: Sequence[Record], controllers: Sequence[str]) -> list[dict[str, Any]]:
    """Per controller and scenario: mean and bootstrap 95% interval of each :data:`COMFORT_METRICS`, and the clearance share.

    :return: rows ``{controller, scenario, n, metrics: {key: {mean, low, high, n}}, clearance: share}``
    """
    scenarios = ordered([r["scenario"] for r in records], ("normal", "aggressive", "unexpected"))
    rows = []
    for controller in controllers:
        for scenario in scenarios:
            group = sorted((r for r in records if r["controller"] == controller and r["scenario"] == scenario), key=_key)
            if not group:
                continue
            metrics: dict[str, Any] = {}
            for key, _title, _fmt in COMFORT_METRICS:
                pairs = [(int(r["seed"]), v) for r in group if (v := episode_value(r, key)) is not None]
                values = np.array([v for _seed, v in pairs])
                if values.size:
                    low, high = seed_bootstrap_mean_ci(values, np.array([seed for seed, _v in pairs]))
                    metrics[key] = {"mean": float(values.mean()), "low": low, "high": high, "n": int(values.size)}
                else:
                    metrics[key] = {"mean": math.nan, "low": math.nan, "high": math.nan, "n": 0}
            clear = sum(1 for r in group if clear_of_road_users(r))
            rows.append(
                {
                    "controller": controller,
                    "scenario": scenario,
                    "n": len(group),
                    "metrics": metrics,
                    "clearance": _share(clear, len(group)),
                }
            )
    return rows


def _pct(share: Mapping[str, Any]) -> str:
    return f"{share['k']}/{share['n']} [{share['low']:.0%}, {share['high']:.0%}]"


def _interval(entry: Mapping[str, Any], fmt: str) -> str:
    if not entry["n"]:
        return "n/a"
    return f"{entry['mean']:{fmt}} [{entry['low']:{fmt}}, {entry['high']:{fmt}}]"


def verdict_markdown(report: Mapping[str, Any]) -> str:
    """Markdown of the three tables of the report (``main``'s JSON)."""
    cells = report["cells"]
    lines = [f"## Every training seed in every cell: success and clearance >= {CLEARANCE_THRESHOLD_M:g} m", ""]
    lines.append(
        f"k/n [exact 95% interval] per cell; a cell passes when both shares are >= {CELL_GOAL:.0%}. Seeds: "
        f"{report['seeds_text']}."
    )
    policies = report["seed_policies"]
    lines += [
        "",
        "| scenario | mu | " + " | ".join(policies) + " |",
        "| --- | --- | " + " | ".join("---" for _ in policies) + " |",
    ]
    by_key = {label: {(c["scenario"], c["mu"]): c for c in cells["policies"][label]["cells"]} for label in policies}
    keys = list(dict.fromkeys(key for label in policies for key in by_key[label]))
    for key in keys:
        texts = []
        for label in policies:
            c = by_key[label].get(key)
            text = f"success {_pct(c['success'])}; clear {_pct(c['clearance'])}" if c else "n/a"
            texts.append(text if c and c["passed"] else f"**{text}**")
        lines.append(f"| {key[0]} | {key[1]:g} | " + " | ".join(texts) + " |")
    passed = [f"{cells['policies'][label]['passed']}/{cells['policies'][label]['cells_total']}" for label in policies]
    lines.append("| cells passed | | " + " | ".join(passed) + " |")
    lines += ["", "Over the seeds (mean +- std, population std):", ""]
    lines += [
        f"| scenario | mu | success | clearance >= {CLEARANCE_THRESHOLD_M:g} m | seeds |",
        "| --- | --- | --- | --- | --- |",
    ]
    for c in cells["cells"]:
        lines.append(
            f"| {c['scenario']} | {c['mu']:g} | {c['success']['mean']:.1%} +- {c['success']['std']:.1%} | "
            f"{c['clearance']['mean']:.1%} +- {c['clearance']['std']:.1%} | {c['seeds']} |"
        )
    lines += ["", f"## Lane-change time against the RMPCs (goal: ratio <= {LANE_CHANGE_RATIO_GOAL:g})", ""]
    lines.append(
        "Geometric mean of the paired ratio policy / reference of the time from the V2X warning to the completed lane "
        "change, every mu pooled, [95% interval: bootstrap over the episode seeds], the pairs n (the episodes both "
        "controllers completed successfully; the pairs left out, where either failed, after +) and the two-sided "
        f"signed-rank p of the log ratios. The goal is met when the interval's upper end is <= {LANE_CHANGE_RATIO_GOAL:g}."
    )
    references = report["references"]
    lines += ["", "| policy | scenario | " + " | ".join(f"vs {ref}" for ref in references) + " | goal met |"]
    lines.append("| --- | --- | " + " | ".join("---" for _ in references) + " | --- |")
    ratios = report["lane_change_ratios"]
    for policy in report["rl_policies"]:
        for scenario in LANE_CHANGE_SCENARIOS:
            rows = [r for r in ratios if r["policy"] == policy and r["scenario"] == scenario]
            texts = [
                f"{r['ratio']:.2f} [{r['low']:.2f}, {r['high']:.2f}] (n={r['n_pairs']}+{r['n_excluded']}, p={r['p']:.2g})"
                if r["n_pairs"]
                else "n/a"
                for r in rows
            ]
            met = "yes" if rows and all(r["met"] for r in rows) else "**no**"
            lines.append(f"| {policy} | {scenario} | " + " | ".join(texts) + f" | {met} |")
    lines += ["", "## Comfort and clearance with their intervals (every mu pooled)", ""]
    lines.append(
        "Mean over the episodes [95% interval of the mean: bootstrap over the episode seeds]; clearance share = "
        "episodes with a true-shape "
        f"clearance >= {CLEARANCE_THRESHOLD_M:g} m, k/n [exact 95% interval]. LC time over the episodes that completed it."
    )
    titles = [title for _key, title, _fmt in COMFORT_METRICS]
    lines += ["", "| controller | scenario | n | " + " | ".join(titles) + f" | clearance >= {CLEARANCE_THRESHOLD_M:g} m |"]
    lines.append("| --- | --- | --- | " + " | ".join("---" for _ in titles) + " | --- |")
    for row in report["comfort"]:
        texts = [_interval(row["metrics"][key], fmt) for key, _title, fmt in COMFORT_METRICS]
        lines.append(
            f"| {row['controller']} | {row['scenario']} | {row['n']} | " + " | ".join(texts) + f" | {_pct(row['clearance'])} |"
        )
    return "\n".join(lines) + "\n"


def _json_safe(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_json_safe(v) for v in value]
    return value


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.studies.rl_verdict", description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="an rmpc-bench run directory (its episodes.jsonl)")
    parser.add_argument("--seeds", nargs="+", required=True, metavar="LABEL", help="the RL policies, one per training seed")
    parser.add_argument(
        "--policies", nargs="*", default=[], metavar="LABEL", help="other RL policies of the lane-change and comfort tables"
    )
    parser.add_argument("--references", nargs="+", required=True, metavar="LABEL", help="the reference controllers (RMPCs)")
    parser.add_argument("--out", type=Path, required=True, help="directory of verdict.md and verdict.json")
    args = parser.parse_args(argv)
    store = args.run / RESULTS_FILE
    if not store.is_file():
        parser.exit(2, f"error: {store} does not exist (not an rmpc-bench run directory)\n")
    records = ResultsStore(store).load()
    labels = {r["controller"] for r in records}
    missing = [label for label in (*args.seeds, *args.policies, *args.references) if label not in labels]
    if missing:
        parser.exit(2, f"error: no records of {missing} in {store}; it has {sorted(labels)}\n")
    rl_policies = [*args.policies, *args.seeds]
    seeds = sorted({int(r["seed"]) for r in records if r["controller"] in args.seeds})
    report: dict[str, Any] = {
        "run": str(args.run),
        "seed_policies": list(args.seeds),
        "rl_policies": rl_policies,
        "references": list(args.references),
        "held_out": held_out(seeds),
        "seeds_text": f"{len(seeds)} benchmark seeds {seeds[0]}-{seeds[-1]} per cell" if seeds else "none",
        "cells": cell_verdicts(records, args.seeds),
        "lane_change_ratios": lane_change_ratios(records, rl_policies, args.references),
        "comfort": comfort_intervals(records, [*rl_policies, *args.references]),
    }
    args.out.mkdir(parents=True, exist_ok=True)
    text = verdict_markdown(report)
    command = "python -m benchmarks.studies.rl_verdict " + " ".join(
        [
            str(args.run),
            "--seeds",
            *args.seeds,
            *(["--policies", *args.policies] if args.policies else []),
            "--references",
            *args.references,
            "--out",
            str(args.out),
        ]
    )
    (args.out / "verdict.json").write_text(json.dumps(_json_safe(report), indent=1) + "\n")
    title = (
        "RL policies judged on held-out seeds"
        if report["held_out"]
        else "RL policies on seeds that include design seeds (no verdict)"
    )
    (args.out / "verdict.md").write_text(f"# {title}\n\nMade by `{command}` from the run's records.\n\n{text}")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

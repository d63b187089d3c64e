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
  and reference controller, the geometric mean of the paired ratio of ``time_to_complete_s`` (paired by
  scenario, mu and seed; episodes that did not complete the lane change on either side are left out and
  counted) with the percentile-bootstrap 95% interval of the mean log ratio mapped back
  (:func:`benchmarks.claims.bootstrap_mean_ci`); the goal is a ratio of at most :data:`LANE_CHANGE_RATIO_GOAL`;
- **comfort and clearance with intervals**: per controller (every policy and reference) and scenario, the mean of
  each :data:`COMFORT_METRICS` over the episodes with its bootstrap 95% interval, and the clearance share
  with its exact interval.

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

from benchmarks.claims import bootstrap_mean_ci, clopper_pearson, paired_values
from benchmarks.records import ResultsStore
from benchmarks.report import RESULTS_FILE
from benchmarks.statistics import ordered
from controllers.rl.evaluation import CLEARANCE_THRESHOLD_M

__all__ = [
    "CELL_GOAL",
    "COMFORT_METRICS",
    "LANE_CHANGE_RATIO_GOAL",
    "LANE_CHANGE_SCENARIOS",
    "cell_verdicts",
    "comfort_intervals",
    "lane_change_ratios",
    "main",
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


def _metric(record: Record, key: str) -> float | None:
    value = (record.get("metrics") or {}).get(key)
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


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
                success = sum(1 for r in group if r.get("status") == "ok" and _metric(r, "success"))
                clear = sum(1 for r in group if (d := _metric(r, "min_distance_m")) is not None and d >= CLEARANCE_THRESHOLD_M)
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

    :return: rows ``{policy, reference, scenario, ratio, low, high, n_pairs, n_left_out, met}``; ``ratio`` is the
        geometric mean of policy / reference over the pairs (``nan`` without pairs)
    """
    rows = []
    for policy in policies:
        mine = [r for r in records if r["controller"] == policy]
        for scenario in LANE_CHANGE_SCENARIOS:
            for reference in references:
                theirs = [r for r in records if r["controller"] == reference]
                _keys, x, y, left_out = paired_values(mine, theirs, "time_to_complete_s", (scenario,))
                positive = (x > 0) & (y > 0)
                logs = np.log(x[positive] / y[positive])
                row: dict[str, Any] = {
                    "policy": policy,
                    "reference": reference,
                    "scenario": scenario,
                    "n_pairs": int(logs.size),
                    "n_left_out": int(left_out + 2 * np.count_nonzero(~positive)),
                }
                if logs.size:
                    low, high = bootstrap_mean_ci(logs)
                    row.update(ratio=float(np.exp(logs.mean())), low=float(np.exp(low)), high=float(np.exp(high)))
                    row["met"] = bool(row["ratio"] <= LANE_CHANGE_RATIO_GOAL)
                else:
                    row.update(ratio=math.nan, low=math.nan, high=math.nan, met=False)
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
            group = [r for r in records if r["controller"] == controller and r["scenario"] == scenario]
            if not group:
                continue
            metrics: dict[str, Any] = {}
            for key, _title, _fmt in COMFORT_METRICS:
                values = np.array([v for r in group if (v := _metric(r, key)) is not None])
                if values.size:
                    low, high = bootstrap_mean_ci(values)
                    metrics[key] = {"mean": float(values.mean()), "low": low, "high": high, "n": int(values.size)}
                else:
                    metrics[key] = {"mean": math.nan, "low": math.nan, "high": math.nan, "n": 0}
            clear = sum(1 for r in group if (d := _metric(r, "min_distance_m")) is not None and d >= CLEARANCE_THRESHOLD_M)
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
    for index, first in enumerate(cells["policies"][policies[0]]["cells"]):
        texts = []
        for label in policies:
            c = cells["policies"][label]["cells"][index]
            text = f"success {_pct(c['success'])}; clear {_pct(c['clearance'])}"
            texts.append(text if c["passed"] else f"**{text}**")
        lines.append(f"| {first['scenario']} | {first['mu']:g} | " + " | ".join(texts) + " |")
    passed = [f"{cells['policies'][label]['passed']}/{cells['policies'][label]['cells_total']}" for label in policies]
    lines.append("| cells passed | | " + " | ".join(passed) + " |")
    lines += ["", "Over the seeds (mean +- std, population std):", ""]
    lines += ["| scenario | mu | success | clearance >= 0.3 m | seeds |", "| --- | --- | --- | --- | --- |"]
    for c in cells["cells"]:
        lines.append(
            f"| {c['scenario']} | {c['mu']:g} | {c['success']['mean']:.1%} +- {c['success']['std']:.1%} | "
            f"{c['clearance']['mean']:.1%} +- {c['clearance']['std']:.1%} | {c['seeds']} |"
        )
    lines += ["", f"## Lane-change time against the RMPCs (goal: ratio <= {LANE_CHANGE_RATIO_GOAL:g})", ""]
    lines.append(
        "Geometric mean of the paired ratio policy / reference of the time from the V2X warning to the completed lane "
        "change, every mu pooled, with its bootstrap 95% interval and the number of pairs (episodes without a "
        "completed lane change on either side are left out)."
    )
    references = report["references"]
    lines += ["", "| policy | scenario | " + " | ".join(f"vs {ref}" for ref in references) + " | goal met |"]
    lines.append("| --- | --- | " + " | ".join("---" for _ in references) + " | --- |")
    ratios = report["lane_change_ratios"]
    for policy in report["rl_policies"]:
        for scenario in LANE_CHANGE_SCENARIOS:
            rows = [r for r in ratios if r["policy"] == policy and r["scenario"] == scenario]
            texts = [
                f"{r['ratio']:.2f} [{r['low']:.2f}, {r['high']:.2f}] (n={r['n_pairs']})" if r["n_pairs"] else "n/a"
                for r in rows
            ]
            met = "yes" if rows and all(r["met"] for r in rows) else "**no**"
            lines.append(f"| {policy} | {scenario} | " + " | ".join(texts) + f" | {met} |")
    lines += ["", "## Comfort and clearance with their intervals (every mu pooled)", ""]
    lines.append(
        "Mean over the episodes [bootstrap 95% interval of the mean]; clearance share = episodes with a true-shape "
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
    (args.out / "verdict.md").write_text(
        f"# RL policies judged on held-out seeds\n\nMade by `{command}` from the run's records.\n\n{text}"
    )
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

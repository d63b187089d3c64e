"""Benchmark report: summary.md, results.csv/.json and the figures of a results directory.

:func:`build_report` reads ``episodes.jsonl`` (and ``run.json`` if present) in a results
directory and writes

- ``summary.md``: a headline sentence of the run's key figures (:func:`benchmarks.tables.headline`),
  the paper's Table I analogue (average, 99th percentile and maximum computation time per
  control step and method over all steps pooled, and the deadline misses), the fair
  comparison of every controller per scenario (outcome, time to complete, comfort, steering
  effort, deadline misses), success/collision rates against ``mu``, and per scenario and
  ``mu`` tables of the metrics per controller (mean over seeds, with the spread); metrics
  that a record predates show as ``n/a``;
- ``results.csv`` and ``results.json``: one row per episode (metrics, no series);
- PNG figures: steering angle and rate against time per scenario (paper Figs. 3, 5, 7),
  the four error states against time per scenario (Figs. 4, 6, 8), x-y paths with the
  road users over the APF potential and a zoom on the manoeuvre, and the per-episode
  distributions of RMS / max ``e_y``, the smallest clearance and the step time.

The concerns live in their own modules: the numbers in :mod:`benchmarks.statistics`, the
markdown tables in :mod:`benchmarks.tables`, the figures in :mod:`benchmarks.figures`. Their
public names stay importable from here.
"""

from __future__ import annotations

import csv
import json
import math
import os
import warnings
from collections import defaultdict
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from benchmarks.claims import claims_markdown, claims_report, write_claims
from benchmarks.figures import plot_distributions, plot_errors, plot_paths, plot_steering
from benchmarks.records import EpisodeRecord, RecordKey, ResultsStore, record_key
from benchmarks.statistics import (
    NEW_METRICS,
    POOLED_STATISTICS,
    TIMING_PARTS,
    _axes_of,
    metric_summary,
    ordered,
    pooled_statistic,
    timing_table,
)
from benchmarks.tables import (
    CLEARANCE_COLUMNS,
    COMFORT_COLUMNS,
    COMPARISON_COLUMNS,
    CSV_METRICS,
    OUTCOME_COLUMNS,
    POOLED_COLUMNS,
    TRACKING_COLUMNS,
    _preset_lines,
    _scenario_cell,
    _timing_markdown,
    clearance_table,
    comparison_table,
    episode_rows,
    headline,
    intervention_table,
    markdown_table,
    pooled_scenario_table,
)
from controllers.rl.evaluation import CLEARANCE_THRESHOLD_M
from rmpc_env.spec import SCENARIOS

__all__ = [
    "CLEARANCE_COLUMNS",
    "CLEARANCE_THRESHOLD_M",
    "COMFORT_COLUMNS",
    "COMPARISON_COLUMNS",
    "CSV_METRICS",
    "NEW_METRICS",
    "OUTCOME_COLUMNS",
    "POOLED_COLUMNS",
    "POOLED_STATISTICS",
    "REPORT_FIGURES",
    "RESULTS_FILE",
    "RUN_FILE",
    "TIMING_PARTS",
    "TRACKING_COLUMNS",
    "build_report",
    "clearance_table",
    "comparison_table",
    "episode_rows",
    "load_results",
    "markdown_table",
    "metric_summary",
    "ordered",
    "plot_distributions",
    "plot_errors",
    "plot_paths",
    "plot_steering",
    "pooled_scenario_table",
    "pooled_statistic",
    "timing_table",
    "unlisted_controllers",
]

RESULTS_FILE = "episodes.jsonl"
RUN_FILE = "run.json"

REPORT_FIGURES: tuple[str, ...] = ("steering_*.png", "errors_*.png", "paths_*.png", "distributions.png", "rates_vs_mu.png")
"""File patterns of the report's PNGs (``rates_vs_mu.png``: the retired success-rate figure): a rebuilt report
removes those it did not write again, so no stale figure stays beside the new ones."""


# --------------------------------------------------------------------------- loading


def load_results(out_dir: str | Path) -> tuple[list[EpisodeRecord], dict[str, Any]]:
    """Records of ``out_dir/episodes.jsonl`` (last record per key wins) and ``run.json``.

    :raises FileNotFoundError: if the directory has no results file
    """
    out = Path(out_dir)
    path = out / RESULTS_FILE
    if not path.exists():
        raise FileNotFoundError(f"no {RESULTS_FILE} in {out}: run `rmpc-bench run --out {out}` first")
    latest: dict[RecordKey, EpisodeRecord] = {}
    for record in ResultsStore(path).load():
        latest[record_key(record)] = record
    run_path = out / RUN_FILE
    run = json.loads(run_path.read_text(encoding="utf-8")) if run_path.exists() else {}
    return list(latest.values()), run


def unlisted_controllers(records: list[EpisodeRecord], run: Mapping[str, Any]) -> dict[str, int]:
    """Episodes per controller of ``records`` that the last ``rmpc-bench run`` (``run["controllers"]``) did not run
    (another run into the same directory, or records added by hand); ``{}`` without a controller list."""
    listed = run.get("controllers")
    if not isinstance(listed, list):
        return {}
    counts: dict[str, int] = defaultdict(int)
    for record in records:
        if record["controller"] not in listed:
            counts[record["controller"]] += 1
    return dict(counts)


def _unlisted_note(records: list[EpisodeRecord], run: Mapping[str, Any]) -> str | None:
    unlisted = unlisted_controllers(records, run)
    if not unlisted:
        return None
    episodes = ", ".join(f"{name} ({count})" for name, count in unlisted.items())
    return (
        f"episodes of controllers that the last `rmpc-bench run` into this directory did not run: {episodes} "
        f"(its controllers: {', '.join(run['controllers'])}); from another run or added by hand, each in its own rows"
    )


def _notes(records: list[EpisodeRecord], run: Mapping[str, Any]) -> list[str]:
    """The summary's notes: the run's own, then the episodes of controllers it did not run."""
    unlisted = _unlisted_note(records, run)
    return [*run.get("notes", []), *([f"{unlisted}."] if unlisted is not None else [])]


# --------------------------------------------------------------------------- summary.md and the tables


def _claims_section(claims: Mapping[str, Any], scenarios: list[str]) -> list[str]:
    """The summary's claims section: the verdicts, or why a run without the paper's scenarios has none."""
    parts = ["## The paper's claims, re-derived (rules in `benchmarks/claims.py`)", ""]
    if set(scenarios) & set(SCENARIOS):
        return [*parts, claims_markdown(claims), ""]
    return [*parts, f"Not judged: the claims are about the paper's scenarios ({', '.join(SCENARIOS)}); this run has none.", ""]


def _summary_markdown(
    records: list[EpisodeRecord],
    run: Mapping[str, Any],
    figures: Mapping[str, list[str]],
    claims: Mapping[str, Any] | None = None,
) -> str:
    claims = claims_report(records) if claims is None else claims
    controllers, scenarios, mus, seeds = _axes_of(records)
    parts = ["# rmpc-bench results", "", headline(records), ""]
    config = run.get("env_config") or (records[0].get("env_config") if records else {})
    parts.append(
        f"Controllers: {', '.join(controllers)}. Scenarios: {', '.join(scenarios)}. "
        f"mu: {', '.join(f'{m:g}' for m in mus)}. Seeds: {', '.join(map(str, seeds))}. "
        f"Episodes: {len(records)} ({sum(r.get('status') != 'ok' for r in records)} failed). "
        f"Env config overrides: {json.dumps(config or {})}."
    )
    if run.get("wall_time_s") is not None:
        parts.append(
            f"Wall time of the last `rmpc-bench run`: {run['wall_time_s']:.1f} s "
            f"(executor {run.get('executor', '?')}, {run.get('workers', '?')} workers, "
            f"{run.get('episodes_run', '?')} episodes run in it)."
        )
    parts += _preset_lines(run)
    parts += [f"\nNote: {note}" for note in _notes(records, run)]
    parts += ["", "## Table I analogue: computation time per control step", ""]
    parts += [_timing_markdown(records, run), ""]

    parts += _claims_section(claims, scenarios)

    parts += ["## Per scenario, every mu and seed pooled", ""]
    parts.append(
        "Means over episodes, except max e_y (largest over the episodes) and min clearance (smallest); "
        "clearance = distance between the true (rotated) shapes; the steering columns are on the commanded "
        "series; rate cmd > limit = steps whose command asked for more than the rate limit over the control period."
    )
    parts += ["", pooled_scenario_table(records), ""]
    parts.append(
        "e_y measured against: the tracking errors (RMS/max e_y and the state violations) are taken "
        "against the policy's own plan, or, for a policy without one (an RL policy), against a passive APF "
        "plan computed on the same observations that the policy does not follow (`xi_source` of the record)."
    )

    parts += ["", "## Fair comparison: every controller, RL policies included (every mu and seed pooled)", ""]
    parts.append(
        "Metrics that need no plan, so they mean the same for every controller. Means over episodes, except "
        "min clearance (smallest) and the deadline misses and steps (sums). LC time = seconds from the V2X "
        "warning onset to the step at which the env reports the lane change completed (mean over the "
        "episodes that completed it). Peak abs a_y = the largest body-frame lateral acceleration "
        "a_y = dvy/dt + vx r of the plant at the end of a control period; peak abs jerk = the largest "
        "finite difference of a_y over the control period; RMS delta / RMS rate = RMS of the applied "
        "steering angle / rate over the episode (steering effort); deadline misses = steps whose "
        "`policy.act` time exceeded the control period. n/a: a record of the group was made before the "
        "metric existed (or no episode has a finite value)."
    )
    parts += ["", comparison_table(records), ""]
    parts += ["## Success and clearance per scenario and mu", ""]
    parts.append(
        f"Cells: success rate / share of episodes whose true-shape clearance (the smallest distance between "
        f"the ego's rotated rectangle and any road user's over the episode) is at least "
        f"{CLEARANCE_THRESHOLD_M:g} m / the smallest clearance over the episodes [m] (n episodes)."
    )
    parts += ["", clearance_table(records), ""]
    interventions = intervention_table(records)
    if interventions:
        parts += ["## Safety filter: interventions per scenario and mu", ""]
        parts.append(
            "Cells: share of the control steps (pooled over the episodes) whose action the safety filter replaced "
            "with the offline RMPC's command (`controllers.rl.filtered`), then the steps on which each check failed "
            "(ellipsoid: the predicted error state leaves the filter's level set of the offline table's outermost "
            "ellipsoid; road: the "
            "predicted body crosses a road edge; clearance: the predicted clearance to a road user is below the "
            "margin; a step can fail several), n episodes."
        )
        parts += ["", interventions, ""]

    parts += ["## Success / collision rate against road adhesion mu (all scenarios and seeds)", ""]
    header = ["controller", *(f"mu = {m:g}" for m in mus)]
    rows = []
    for name in controllers:
        cells = []
        for mu in mus:
            group = [r for r in records if r["controller"] == name and float(r["mu"]) == mu]
            success, _, n = metric_summary(group, "success")
            collision, _, _ = metric_summary(group, "collision")
            cells.append(f"{success:.0%} / {collision:.0%} (n={n})" if n else "n/a")
        rows.append([name, *cells])
    parts += [markdown_table(header, rows), ""]

    for scenario in scenarios:
        for mu in mus:
            group = [r for r in records if r["scenario"] == scenario and float(r["mu"]) == mu]
            if not group:
                continue
            parts += [f"## Scenario `{scenario}`, mu = {mu:g}", ""]
            for columns in (OUTCOME_COLUMNS, TRACKING_COLUMNS, COMFORT_COLUMNS):
                header = ["controller", "n", *(title for _, title, _ in columns)]
                rows = []
                for name in controllers:
                    episodes = [r for r in group if r["controller"] == name]
                    if episodes:
                        cells = [_scenario_cell(episodes, key, style) for key, _, style in columns]
                        rows.append([name, str(len(episodes)), *cells])
                parts += [markdown_table(header, rows), ""]
    parts.append(
        "Cells: mean ± standard deviation over seeds; rates are fractions of episodes (a failed episode "
        "counts as unsuccessful). 'rate cmd > limit steps' / 'angle cmd > limit steps': control steps "
        "whose command asked for more than the actuator's rate / angle limit over the control period "
        "(angle command: |delta_cmd - delta(k)| / Ts > rate_max; or an action outside [-1, 1] in the "
        "commanded quantity). 'servo rate-sat. steps': steps where the steering-angle servo ran at its "
        "rate limit at some plant sub-step (its internal saturation, not a violation). 'LC time', "
        "'deadline misses', peak a_y / jerk and RMS delta / rate: as in the fair comparison above "
        "(n/a where a record predates them)."
    )
    failed = [r for r in records if r.get("status") != "ok"]
    if failed:
        parts += ["", "## Failed episodes", ""]
        for record in sorted(failed, key=record_key):
            first = (record.get("error") or "").splitlines()[0] if record.get("error") else "?"
            parts.append(
                f"- {record['controller']} / {record['scenario']} / mu={record['mu']:g} / seed={record['seed']}: `{first}`"
            )
    if figures:
        parts += ["", "## Figures", ""]
        for title, paths in figures.items():
            parts.append(f"- {title}: " + ", ".join(f"[{Path(p).name}]({Path(p).name})" for p in paths))
    return "\n".join(parts) + "\n"


def _strict_json(value: Any) -> Any:
    """NaN/inf -> None so that results.json is strict JSON."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {k: _strict_json(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_strict_json(v) for v in value]
    return value


def _write_tables(records: list[EpisodeRecord], out: Path) -> None:
    rows = episode_rows(records)
    with (out / "results.csv").open("w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]) if rows else ["controller"])
        writer.writeheader()
        writer.writerows(rows)
    payload = {"episodes": rows, "table_i": timing_table(records)}
    (out / "results.json").write_text(json.dumps(_strict_json(payload), indent=1), encoding="utf-8")


def build_report(out_dir: str | Path, figures: bool = True) -> dict[str, list[str]]:
    """Rebuild summary.md, results.csv/.json and the figures of ``out_dir`` from its records.

    :param out_dir: results directory with ``episodes.jsonl``
    :param figures: also draw the PNG figures
    :return: figure titles -> written PNG paths
    """
    import matplotlib

    matplotlib.use("Agg")
    out = Path(out_dir)
    records, run = load_results(out)
    unlisted = _unlisted_note(records, run)
    if unlisted is not None:
        warnings.warn(f"{out}: {unlisted}", UserWarning, stacklevel=2)
    _, scenarios, _, _ = _axes_of(records)
    written: dict[str, list[str]] = defaultdict(list)
    if figures and records:
        for scenario in scenarios:
            for title, plot, stem in (
                ("Steering angle and rate (paper Figs. 3, 5, 7)", plot_steering, "steering"),
                ("Tracking errors (paper Figs. 4, 6, 8)", plot_errors, "errors"),
                ("x-y paths over the APF potential", plot_paths, "paths"),
            ):
                path = out / f"{stem}_{scenario}.png"
                if plot(records, scenario, path):
                    written[title].append(str(path))
        path = out / "distributions.png"
        if plot_distributions(records, path):
            written["Per-episode distributions of RMS / max e_y, clearance and step time"].append(str(path))
        kept = {Path(p).name for paths in written.values() for p in paths}
        for pattern in REPORT_FIGURES:
            for stale in out.glob(pattern):
                if stale.name not in kept:
                    stale.unlink()
    _write_tables(records, out)
    claims = write_claims(out, records)
    # atomically: an interrupted report leaves the previous summary (or none), never half of one
    summary = out / "summary.md"
    partial = summary.with_name(summary.name + ".tmp")
    partial.write_text(_summary_markdown(records, run, written, claims), encoding="utf-8")
    os.replace(partial, summary)
    return dict(written)

"""Benchmark report: tables (summary.md, results.csv/.json) and figures from saved records.

:func:`build_report` reads ``episodes.jsonl`` (and ``run.json`` if present) in a results
directory and writes

- ``summary.md``: the paper's Table I analogue (average, 99th percentile and maximum
  computation time per control step and method over all steps pooled, and the deadline
  misses), the fair comparison of every controller per scenario (outcome, time to complete,
  comfort, steering effort, deadline misses), success/collision rates against ``mu``, and
  per scenario and ``mu`` tables of the metrics per controller (mean over seeds, with the
  spread); metrics that a record predates show as ``n/a``;
- ``results.csv`` and ``results.json``: one row per episode (metrics, no series);
- PNG figures: steering angle and rate against time per scenario (paper Figs. 3, 5, 7),
  the four error states against time per scenario (Figs. 4, 6, 8), x-y paths with the
  road users over the APF potential, and success/collision rate against ``mu``.
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections import defaultdict
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.claims import claims_markdown, claims_report, write_claims
from benchmarks.metrics import ERROR_STATE_NAMES, timing_stats
from benchmarks.records import (
    EpisodeRecord,
    Metrics,
    RecordKey,
    ResultsStore,
    decode_series,
    decode_timings,
    record_key,
)
from controllers import POLICY_NAMES
from controllers.rl.evaluation import CLEARANCE_THRESHOLD_M
from rmpc_env.limits import SteeringLimits
from rmpc_env.spec import SCENARIOS

__all__ = [
    "CLEARANCE_COLUMNS",
    "POOLED_STATISTICS",
    "RESULTS_FILE",
    "RUN_FILE",
    "build_report",
    "clearance_table",
    "comparison_table",
    "episode_rows",
    "load_results",
    "markdown_table",
    "metric_summary",
    "ordered",
    "plot_errors",
    "plot_paths",
    "plot_rates_vs_mu",
    "plot_steering",
    "pooled_statistic",
    "timing_table",
]

RESULTS_FILE = "episodes.jsonl"
RUN_FILE = "run.json"

# (metric key, column title, format) of the two per-scenario tables
OUTCOME_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("success", "success", "rate"),
    ("collision", "collision", "rate"),
    ("offroad", "off-road", "rate"),
    ("lane_change_completed", "LC done", "rate"),
    ("min_distance_m", "min dist [m]", ".2f"),
    ("state_violation_steps", "state viol. steps", ".1f"),
    ("return", "return", ".1f"),
    ("time_to_complete_s", "LC time [s]", ".2f"),
    ("tracker_time_mean_ms", "tracker avg [ms]", ".2f"),
    ("step_time_mean_ms", "step avg [ms]", ".1f"),
    ("deadline_misses", "deadline misses", ".1f"),
)
TRACKING_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("rms_e_y", "RMS e_y [m]", ".3f"),
    ("max_e_y", "max abs e_y [m]", ".3f"),
    ("rms_de_y", "RMS de_y [m/s]", ".3f"),
    ("rms_e_psi", "RMS e_psi [rad]", ".4f"),
    ("rms_de_psi", "RMS de_psi [rad/s]", ".4f"),
    ("max_steering_angle_rad", "max abs delta [rad]", ".3f"),
    ("max_steering_rate_radps", "max abs rate [rad/s]", ".3f"),
    ("steering_angle_cmd_tv_rad", "TV angle cmd [rad]", ".3f"),
    ("steering_rate_cmd_rms_above_2hz_radps", "rate cmd RMS > 2 Hz [rad/s]", ".4f"),
    ("steering_rate_cmd_reversals_db0.001", "rate cmd reversals", ".1f"),
    ("angle_limit_steps", "angle cmd > limit steps", ".1f"),
    ("rate_limit_steps", "rate cmd > limit steps", ".1f"),
    ("servo_rate_saturation_steps", "servo rate-sat. steps", ".1f"),
)
COMFORT_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("max_lateral_acceleration_mps2", "peak abs a_y [m/s^2]", ".2f"),
    ("max_lateral_jerk_mps3", "peak abs jerk [m/s^3]", ".1f"),
    ("rms_steering_angle_rad", "RMS delta [rad]", ".4f"),
    ("rms_steering_rate_radps", "RMS rate [rad/s]", ".4f"),
)

NEW_METRICS: tuple[str, ...] = (
    "time_to_complete_s",
    "max_lateral_acceleration_mps2",
    "max_lateral_jerk_mps3",
    "rms_steering_angle_rad",
    "rms_steering_rate_radps",
    "deadline_misses",
)
"""Metrics that records made before them lack: a group with such a record shows ``n/a``
(not a mean over the newer records alone)."""

CSV_METRICS: tuple[str, ...] = (
    "success",
    "collision",
    "offroad",
    "lane_change_completed",
    "steps",
    "step_time_mean_ms",
    "step_time_max_ms",
    "step_time_p99_ms",
    "planner_time_mean_ms",
    "planner_time_max_ms",
    "planner_time_p99_ms",
    "tracker_time_mean_ms",
    "tracker_time_max_ms",
    "tracker_time_p99_ms",
    *(f"{stat}_{name}" for name in ERROR_STATE_NAMES for stat in ("rms", "max")),
    "max_steering_angle_rad",
    "max_steering_rate_radps",
    "input_vibration_radps",
    "steering_angle_cmd_tv_rad",
    "steering_rate_cmd_rms_above_2hz_radps",
    "steering_rate_cmd_reversals_db0.001",
    "max_steering_rate_cmd_radps",
    "angle_limit_steps",
    "rate_limit_steps",
    "servo_rate_saturation_steps",
    "action_clipped_steps",
    "state_violation_steps",
    "min_distance_m",
    "return",
    *NEW_METRICS,
)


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


def ordered(values: Sequence[str], order: Sequence[str]) -> list[str]:
    """The distinct ``values`` in the order of ``order``, the others after them sorted."""
    unique = list(dict.fromkeys(values))
    return sorted(unique, key=lambda v: (order.index(v) if v in order else len(order), v))


def _axes_of(records: Sequence[EpisodeRecord]) -> tuple[list[str], list[str], list[float], list[int]]:
    controllers = ordered([r["controller"] for r in records], POLICY_NAMES)
    scenarios = ordered([r["scenario"] for r in records], SCENARIOS)
    mus = sorted({float(r["mu"]) for r in records}, reverse=True)
    seeds = sorted({int(r["seed"]) for r in records})
    return controllers, scenarios, mus, seeds


# --------------------------------------------------------------------------- tables


def episode_rows(records: Sequence[EpisodeRecord]) -> list[dict[str, Any]]:
    """One flat row per episode: key, status, first error line, and :data:`CSV_METRICS`."""
    rows = []
    for record in sorted(records, key=record_key):
        metrics = record.get("metrics") or {}
        error = record.get("error")
        row: dict[str, Any] = {
            "controller": record["controller"],
            "scenario": record["scenario"],
            "mu": float(record["mu"]),
            "seed": int(record["seed"]),
            "status": record.get("status", "ok"),
            "error": error.splitlines()[0] if error else "",
            "wall_time_s": record.get("wall_time_s"),
            "xi_source": record.get("xi_source"),
        }
        for name in CSV_METRICS:
            row[name] = metrics.get(name)
        rows.append(row)
    return rows


def _finite(values: Sequence[Any]) -> np.ndarray:
    array = np.asarray([float(v) for v in values if v is not None], dtype=float)
    return array[np.isfinite(array)]


TIMING_PARTS: tuple[tuple[str, str], ...] = (
    ("tracker", "tracker_time_s"),
    ("planner", "planner_time_s"),
    ("step", "act_time_s"),
)
"""The parts of a control step in the Table I analogue: (name, its per-step time series of
:data:`benchmarks.records.TIMING_SERIES`)."""


def _sum_if_all(episodes: Sequence[Metrics], key: str) -> float:
    """Sum of metric ``key`` over ``episodes``; NaN if any episode lacks it (an older record)."""
    values = [m.get(key) for m in episodes]
    if not values or any(v is None for v in values):
        return math.nan
    return float(sum(float(v) for v in values if v is not None))


def timing_table(records: Sequence[EpisodeRecord]) -> list[dict[str, Any]]:
    """The paper's Table I analogue: per-step computation time per controller.

    Every step of every successful episode of a controller is pooled: averages are over
    all steps (episode means weighted by their step counts), maxima over all steps, and
    the 99th percentiles ``{part}_p99_ms`` of all steps pooled, from every record's
    per-step ``timings`` (exact; NaN if any episode of the controller lacks them, a record
    made before they were stored). ``deadline_misses`` is the number of steps whose
    ``policy.act`` time exceeded the control period (NaN if any episode lacks the count).

    :return: one dict per controller with ``controller, episodes, steps, deadline_misses``
        and, for each part ``tracker``, ``planner``, ``step``: ``{part}_mean_ms``,
        ``{part}_p99_ms``, ``{part}_max_ms``
    """
    controllers = _axes_of(records)[0]
    table = []
    for name in controllers:
        ok_records = [r for r in records if r["controller"] == name and r.get("metrics")]
        episodes: list[Metrics] = [m for r in ok_records if (m := r.get("metrics"))]
        row: dict[str, Any] = {"controller": name, "episodes": len(episodes), "steps": int(sum(m["steps"] for m in episodes))}
        timings = [decode_timings(r) for r in ok_records]
        for part, series_name in TIMING_PARTS:
            means = np.array([m.get(f"{part}_time_mean_ms", math.nan) for m in episodes], dtype=np.float64)
            steps = np.array([m["steps"] for m in episodes], dtype=np.float64)
            ok = np.isfinite(means)
            row[f"{part}_mean_ms"] = float(np.sum(means[ok] * steps[ok]) / np.sum(steps[ok])) if ok.any() else math.nan
            maxima = _finite([m.get(f"{part}_time_max_ms") for m in episodes])
            row[f"{part}_max_ms"] = float(np.max(maxima)) if maxima.size else math.nan
            row[f"{part}_p99_ms"] = math.nan
            if episodes and all(t is not None and series_name in t for t in timings):
                pooled = np.concatenate([t[series_name] for t in timings if t is not None])
                row[f"{part}_p99_ms"] = timing_stats(pooled)["p99_ms"]
        row["deadline_misses"] = _sum_if_all(episodes, "deadline_misses")
        table.append(row)
    return table


def metric_summary(records: Sequence[EpisodeRecord], key: str) -> tuple[float, float, int]:
    """Mean, standard deviation (population) and count of metric ``key`` over ``records``.

    Failed episodes count as unsuccessful (``success`` = 0) and are otherwise ignored.
    """
    values = []
    for record in records:
        metrics = record.get("metrics")
        if metrics is None:
            if key == "success":
                values.append(0.0)
            continue
        value = metrics.get(key)
        if value is not None:
            values.append(float(value))
    finite = _finite(values)
    if finite.size == 0:
        return math.nan, math.nan, 0
    return float(np.mean(finite)), float(np.std(finite)), int(finite.size)


POOLED_COLUMNS: tuple[tuple[str, str, str, str], ...] = (
    ("success", "success", "rate", "mean"),
    ("collision", "collision", "rate", "mean"),
    ("offroad", "off-road", "rate", "mean"),
    ("rms_e_y", "RMS e_y [m]", ".3f", "mean"),
    ("max_e_y", "max e_y [m]", ".3f", "max"),
    ("steering_angle_cmd_tv_rad", "TV angle cmd [rad]", ".3f", "mean"),
    ("steering_rate_cmd_rms_above_2hz_radps", "rate cmd RMS > 2 Hz [rad/s]", ".4f", "mean"),
    ("steering_rate_cmd_reversals_db0.001", "rate reversals", ".1f", "mean"),
    ("rate_limit_steps", "rate cmd > limit steps", ".2f", "mean"),
    ("min_distance_m", "min clearance [m]", ".2f", "min"),
)
"""Columns of the per-scenario table with every ``mu`` and seed pooled: (metric, title, format,
statistic over the episodes: ``mean``, ``max``, ``min``, ``sum``, or ``share_clear``: the
fraction of episodes whose clearance is at least :data:`CLEARANCE_THRESHOLD_M`)."""

COMPARISON_COLUMNS: tuple[tuple[str, str, str, str], ...] = (
    ("success", "success", "rate", "mean"),
    ("collision", "collision", "rate", "mean"),
    ("min_distance_m", "min clearance [m]", ".2f", "min"),
    ("min_distance_m", f"clearance >= {CLEARANCE_THRESHOLD_M:g} m", "rate", "share_clear"),
    ("time_to_complete_s", "LC time [s]", ".2f", "mean"),
    ("max_lateral_acceleration_mps2", "peak abs a_y [m/s^2]", ".2f", "mean"),
    ("max_lateral_jerk_mps3", "peak abs jerk [m/s^3]", ".1f", "mean"),
    ("rms_steering_angle_rad", "RMS delta [rad]", ".4f", "mean"),
    ("rms_steering_rate_radps", "RMS rate [rad/s]", ".4f", "mean"),
    ("deadline_misses", "deadline misses", ".0f", "sum"),
    ("steps", "steps", ".0f", "sum"),
)
"""Columns of the fair comparison: the metrics that mean the same for every
controller, RL policies included (no plan needed), in the form of :data:`POOLED_COLUMNS`."""


def _predates(group: Sequence[EpisodeRecord], key: str) -> bool:
    """Whether metric ``key`` is one of :data:`NEW_METRICS` and a finished record of ``group`` lacks it."""
    return key in NEW_METRICS and any(key not in m for r in group if (m := r.get("metrics")))


POOLED_STATISTICS: tuple[str, ...] = ("mean", "max", "min", "sum", "share_clear")
"""The statistics of a pooled column (:data:`POOLED_COLUMNS`)."""


def pooled_statistic(group: Sequence[EpisodeRecord], key: str, stat: str) -> float:
    """``stat`` (one of :data:`POOLED_STATISTICS`) of metric ``key`` over the episodes of ``group``.

    ``mean`` counts a failed episode's ``success`` as 0 (:func:`metric_summary`); NaN where no
    finished episode has a finite value, or a record of ``group`` predates the metric
    (:data:`NEW_METRICS`).

    :raises ValueError: an unknown ``stat``
    """
    if stat not in POOLED_STATISTICS:
        raise ValueError(f"unknown statistic {stat!r}; valid: {', '.join(POOLED_STATISTICS)}")
    if _predates(group, key):
        return math.nan
    if stat == "mean":
        return metric_summary(group, key)[0]
    if stat == "share_clear":
        return _clear_share(group)
    episodes = [m for r in group if (m := r.get("metrics"))]
    if stat == "sum":
        return _sum_if_all(episodes, key)
    values = _finite([m.get(key) for m in episodes])
    if not values.size:
        return math.nan
    return float(np.max(values) if stat == "max" else np.min(values))


def _pooled_cell(group: Sequence[EpisodeRecord], key: str, style: str, stat: str) -> str:
    """One cell of a pooled table: ``stat`` of metric ``key`` over the episodes of ``group``."""
    value = pooled_statistic(group, key, stat)
    if not math.isfinite(value):
        return "n/a"
    return _format_cell(value, 0.0, 1, style) if stat in ("mean", "share_clear") else format(value, style)


def _clear_share(group: Sequence[EpisodeRecord]) -> float:
    """Fraction of the finished episodes of ``group`` with ``min_distance_m >= CLEARANCE_THRESHOLD_M``
    (an episode without a finite clearance counts as not clear); NaN if none finished."""
    distances = np.array([float(m.get("min_distance_m", math.nan)) for r in group if (m := r.get("metrics"))])
    if distances.size == 0:
        return math.nan
    return float(np.mean(np.nan_to_num(distances, nan=-1.0) >= CLEARANCE_THRESHOLD_M))


CLEARANCE_COLUMNS: tuple[tuple[str, str, str, str], ...] = (
    ("success", "success", "rate", "mean"),
    ("min_distance_m", f"clearance >= {CLEARANCE_THRESHOLD_M:g} m", "rate", "share_clear"),
    ("min_distance_m", "min clearance [m]", ".2f", "min"),
)
"""The three figures of each cell of :func:`clearance_table`, in the form of :data:`POOLED_COLUMNS`."""


def clearance_table(records: Sequence[EpisodeRecord]) -> str:
    """Markdown table per controller and scenario, one column per ``mu``: success rate, share of
    episodes with a true-shape clearance >= :data:`CLEARANCE_THRESHOLD_M`, smallest clearance (m)
    (:data:`CLEARANCE_COLUMNS`)."""
    controllers, scenarios, mus, _seeds = _axes_of(records)
    header = ["controller", "scenario", *(f"mu = {mu:g}" for mu in mus)]
    rows = []
    for scenario in scenarios:
        for name in controllers:
            cells = []
            for mu in mus:
                group = [r for r in records if r["controller"] == name and r["scenario"] == scenario and float(r["mu"]) == mu]
                n = metric_summary(group, "success")[2]
                if not n:
                    cells.append("n/a")
                    continue
                success, clear, smallest = (_pooled_cell(group, k, style, st) for k, _t, style, st in CLEARANCE_COLUMNS)
                cells.append(f"{success} / {clear} / {smallest} (n={n})")
            if any(cell != "n/a" for cell in cells):
                rows.append([name, scenario, *cells])
    return markdown_table(header, rows)


def _xi_source_cell(group: Sequence[EpisodeRecord]) -> str:
    """What the group's tracking errors were measured against: its own plan or the passive APF plan."""
    sources = {r.get("xi_source") for r in group if r.get("metrics")}
    labels = sorted({"n/a" if s is None else ("own plan" if s == "policy" else "passive APF plan") for s in sources})
    return " / ".join(labels) if labels else "n/a"


def pooled_scenario_table(
    records: Sequence[EpisodeRecord],
    columns: Sequence[tuple[str, str, str, str]] = POOLED_COLUMNS,
    with_source: bool = True,
) -> str:
    """Markdown table per controller and scenario, every ``mu`` and seed pooled.

    :param columns: (metric, title, format, statistic) per column, :data:`POOLED_COLUMNS` or
        :data:`COMPARISON_COLUMNS`
    :param with_source: add a last column saying what ``e_y`` was measured against (the
        records' ``xi_source``: the policy's own plan, or the passive APF plan)
    """
    controllers, scenarios, _mus, _seeds = _axes_of(records)
    header = ["controller", "scenario", "n", *(title for _, title, _, _ in columns)]
    header += ["e_y measured against"] if with_source else []
    rows = []
    for scenario in scenarios:
        for name in controllers:
            group = [r for r in records if r["controller"] == name and r["scenario"] == scenario]
            if not group:
                continue
            cells = [name, scenario, str(len(group))]
            cells += [_pooled_cell(group, key, style, stat) for key, _title, style, stat in columns]
            cells += [_xi_source_cell(group)] if with_source else []
            rows.append(cells)
    return markdown_table(header, rows)


def comparison_table(records: Sequence[EpisodeRecord]) -> str:
    """The fair comparison of every controller per scenario (:data:`COMPARISON_COLUMNS`), markdown."""
    return pooled_scenario_table(records, COMPARISON_COLUMNS, with_source=False)


def _scenario_cell(episodes: Sequence[EpisodeRecord], key: str, style: str) -> str:
    """Mean ± std of metric ``key`` over ``episodes``; n/a if a record predates a metric of :data:`NEW_METRICS`."""
    if _predates(episodes, key):
        return "n/a"
    return _format_cell(*metric_summary(episodes, key), style)


def _format_ms(value: float) -> str:
    if not math.isfinite(value):
        return "n/a"
    return f"{value:.3g}" if value < 100 else f"{value:.0f}"


def _format_cell(mean: float, std: float, count: int, style: str) -> str:
    if count == 0 or not math.isfinite(mean):
        return "n/a"
    if style == "rate":
        return f"{mean:.0%}"
    text = format(mean, style)
    return text if count < 2 else f"{text} ± {format(std, style)}"


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A GitHub markdown table of ``header`` and ``rows`` (cells as ``str``)."""
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def _timing_markdown(records: Sequence[EpisodeRecord], run: Mapping[str, Any]) -> str:
    """The Table I analogue of summary.md: its note and the :func:`timing_table` rows."""
    parts: list[str] = []
    parts.append(
        "Tracker = the RMPC/LQR law (the paper's Table I); planner = APF upper layer; step = the whole "
        "`policy.act` call measured by the harness. avg, p99 and max over all steps of all episodes of a "
        "method pooled (p99 = 99th percentile of the pooled per-step times; n/a where a record was made "
        "before every episode stored its per-step times). Deadline misses = steps whose step time exceeded "
        "the control period Ts (n/a where a record predates the count). Wall-clock times of this machine, "
        f"measured while {run.get('workers', 'several')} episodes ran in parallel."
    )
    parts.append("")
    header = ["method"]
    for part in ("tracker", "planner", "step"):
        header += [f"{part} avg [ms]", f"{part} p99 [ms]", f"{part} max [ms]"]
    header += ["deadline misses", "steps", "episodes"]
    rows = []
    for r in timing_table(records):
        cells = [r["controller"]]
        for part in ("tracker", "planner", "step"):
            cells += [_format_ms(r[f"{part}_{stat}_ms"]) for stat in ("mean", "p99", "max")]
        misses = r["deadline_misses"]
        cells += [f"{misses:.0f}" if math.isfinite(misses) else "n/a", str(r["steps"]), str(r["episodes"])]
        rows.append(cells)
    parts.append(markdown_table(header, rows))
    return "\n".join(parts)


def _preset_lines(run: Mapping[str, Any]) -> list[str]:
    """The summary's line naming the run's ``--preset`` and the flags that overrode it (none without a preset)."""
    if not run.get("preset"):
        return []
    overrides = run.get("preset_overrides") or []
    given = f", overridden by {', '.join(f'`{o}`' for o in overrides)}." if overrides else " (no flag overrode it)."
    return [f"Preset: `--preset {run['preset']}`{given}"]


def _summary_markdown(
    records: list[EpisodeRecord],
    run: Mapping[str, Any],
    figures: Mapping[str, list[str]],
    claims: Mapping[str, Any] | None = None,
) -> str:
    claims = claims_report(records) if claims is None else claims
    controllers, scenarios, mus, seeds = _axes_of(records)
    parts = ["# rmpc-bench results", ""]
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
    for note in run.get("notes", []):
        parts.append(f"\nNote: {note}")
    parts += ["", "## Table I analogue: computation time per control step", ""]
    parts += [_timing_markdown(records, run), ""]

    parts += ["## The paper's claims, re-derived (rules in `benchmarks/claims.py`)", "", claims_markdown(claims), ""]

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


# --------------------------------------------------------------------------- figures


def _colors(controllers: Sequence[str]) -> dict[str, Any]:
    import matplotlib

    cmap = matplotlib.colormaps["tab10"]
    return {name: cmap(POLICY_NAMES.index(name) if name in POLICY_NAMES else 6 + i) for i, name in enumerate(controllers)}


SeriesRow = tuple[str, Callable[[dict[str, Any]], np.ndarray], float | None]
"""``(y-axis label, decoded series -> values of shape (T,), +- limit or None)`` of one figure row."""


def _series_records(records: Sequence[EpisodeRecord]) -> dict[tuple[str, str, float], tuple[EpisodeRecord, dict[str, Any]]]:
    """Per (controller, scenario, mu): the record with series of the smallest seed, decoded."""
    chosen: dict[tuple[str, str, float], tuple[EpisodeRecord, dict[str, Any]]] = {}
    for record in sorted(records, key=lambda r: int(r["seed"])):
        key = (record["controller"], record["scenario"], float(record["mu"]))
        if key in chosen or record.get("status") != "ok":
            continue
        series = decode_series(record)
        if series is not None:
            chosen[key] = (record, series)
    return chosen


def _legend_entries(axes: np.ndarray) -> tuple[list[Any], list[str]]:
    """The legend handles and labels of all ``axes``, each label once, in first-seen order."""
    handles: list[Any] = []
    labels: list[str] = []
    for ax in axes.ravel():
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            if label not in labels:
                handles.append(handle)
                labels.append(label)
    return handles, labels


def _plot_time_series(
    records: Sequence[EpisodeRecord], scenario: str, rows: Sequence[SeriesRow], path: Path, suptitle: str
) -> bool:
    """Grid of time series: one row per ``(label, extractor, limit)``, one column per mu,
    every controller on the same axes; ``limit`` (or None) is drawn as dashed +-lines."""
    import matplotlib.pyplot as plt

    controllers, _, mus, _ = _axes_of(records)
    data = _series_records(records)
    mus = [mu for mu in mus if any((c, scenario, mu) in data for c in controllers)]
    if not mus:
        return False
    colors = _colors(controllers)
    fig, axes = plt.subplots(
        len(rows), len(mus), figsize=(max(4.2 * len(mus), 9.0), 2.1 * len(rows) + 0.6), sharex=True, squeeze=False
    )
    for j, mu in enumerate(mus):
        for i, (label, extract, limit) in enumerate(rows):
            ax = axes[i][j]
            if limit is not None:
                for sign in (-1.0, 1.0):
                    ax.axhline(sign * limit, color="black", lw=0.8, ls="--", alpha=0.6)
            for k, name in enumerate(controllers):  # thinner lines on top: coinciding curves stay visible
                if (name, scenario, mu) not in data:
                    continue
                series = data[(name, scenario, mu)][1]
                values = extract(series)
                if np.all(~np.isfinite(values)):
                    continue
                width = 2.2 - 1.3 * k / max(len(controllers) - 1, 1)
                ax.plot(series["t"], values, color=colors[name], lw=width, label=name)
            ax.grid(alpha=0.3)
            if j == 0:
                ax.set_ylabel(label)
            if i == 0:
                ax.set_title(f"mu = {mu:g}")
            if i == len(rows) - 1:
                ax.set_xlabel("time [s]")
    handles, labels = _legend_entries(axes)
    height = fig.get_figheight()
    fig.suptitle(suptitle, y=1.0 - 0.08 / height, va="top", fontsize=10)
    fig.legend(handles, labels, loc="upper center", ncol=len(labels), frameon=False, bbox_to_anchor=(0.5, 1.0 - 0.3 / height))
    fig.tight_layout(rect=(0, 0, 1, 1.0 - 0.5 / height))
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True


def plot_steering(records: Sequence[EpisodeRecord], scenario: str, path: Path) -> bool:
    """Steering angle and rate against time, all controllers (paper Figs. 3, 5, 7).

    Dashed lines: the actuator limits."""
    config = next((r.get("env_config") or {} for r in records if r["scenario"] == scenario), {})
    limits = SteeringLimits()
    angle_max = float(config.get("steering_angle_max", limits.angle_max_rad))
    rate_max = float(config.get("steering_rate_max", limits.rate_max_radps))
    rows = [
        ("steering angle [deg]", lambda s: np.degrees(s["steering_angle"]), math.degrees(angle_max)),
        ("steering rate [deg/s]", lambda s: np.degrees(s["steering_rate"]), math.degrees(rate_max)),
    ]
    return _plot_time_series(records, scenario, rows, path, f"Scenario {scenario}: front road-wheel angle and rate")


def plot_errors(records: Sequence[EpisodeRecord], scenario: str, path: Path) -> bool:
    """The four tracking-error states against time, all controllers (paper Figs. 4, 6, 8)."""
    labels = ("e_y [m]", "de_y [m/s]", "e_psi [deg]", "de_psi [deg/s]")
    scale = (1.0, 1.0, 180.0 / math.pi, 180.0 / math.pi)
    rows = [(labels[j], (lambda s, j=j: s["xi"][:, j] * scale[j]), None) for j in range(4)]
    return _plot_time_series(
        records, scenario, rows, path, f"Scenario {scenario}: tracking errors against the planned trajectory"
    )


def _potential_map(
    snapshot: Mapping[str, Any] | None, x_range: tuple[float, float], y_range: tuple[float, float]
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """APF potential on a world grid from a stored observation (None if unavailable).

    :param x_range: ``(x_min, x_max)`` of the grid (m), 240 points
    :param y_range: ``(y_min, y_max)`` of the grid (m), 60 points
    :return: ``X, Y, potential``, each of shape (60, 240)
    """
    if not snapshot:
        return None
    try:
        from controllers.planning import potential_field
    except ImportError:
        return None
    obs = {name: np.asarray(value, dtype=float) for name, value in snapshot["obs"].items()}
    X, Y = np.meshgrid(np.linspace(*x_range, 240), np.linspace(*y_range, 60))
    try:
        values = np.asarray(potential_field(obs, (X, Y)), dtype=float).reshape(X.shape)
    except Exception:
        return None
    return X, Y, values


def plot_paths(records: Sequence[EpisodeRecord], scenario: str, path: Path) -> bool:
    """x-y paths of every controller with the road users, over the APF potential heat map."""
    import matplotlib.pyplot as plt

    controllers, _, mus, _ = _axes_of(records)
    data = _series_records(records)
    mus = [mu for mu in mus if any((c, scenario, mu) in data for c in controllers)]
    if not mus:
        return False
    colors = _colors(controllers)
    markers = {"vehicle": "s", "pedestrian": "o", "obstacle": "X"}
    fig, axes = plt.subplots(len(mus), 1, figsize=(11, 2.3 * len(mus) + 0.8), squeeze=False)
    for i, mu in enumerate(mus):
        ax = axes[i][0]
        available = [name for name in controllers if (name, scenario, mu) in data]
        reference_record, reference = data[(available[0], scenario, mu)]
        ego_all = np.concatenate([data[(n, scenario, mu)][1]["ego_xy"] for n in available])
        users = reference["users_xy"]
        finite_users = users[np.isfinite(users).all(axis=-1)] if users.size else np.empty((0, 2))
        points = np.concatenate([ego_all, finite_users]) if finite_users.size else ego_all
        x_range = (float(np.nanmin(ego_all[:, 0])) - 10.0, float(np.nanmax(ego_all[:, 0])) + 30.0)
        snapshot: Mapping[str, Any] = reference_record.get("snapshot") or {}
        road_obs = np.asarray(snapshot.get("obs", {}).get("road", []), dtype=float)
        y_range = (
            (float(road_obs[-2]) - 2.5, float(road_obs[-1]) + 1.0)
            if road_obs.size >= 2
            else (float(np.nanmin(points[:, 1])) - 2.0, float(np.nanmax(points[:, 1])) + 2.0)
        )
        field = _potential_map(reference_record.get("snapshot"), x_range, y_range)
        if field is not None:
            X, Y, values = field
            mesh = ax.pcolormesh(X, Y, np.log1p(np.clip(values, 0.0, None)), cmap="magma", shading="auto", alpha=0.55)
            fig.colorbar(mesh, ax=ax, pad=0.01, label="log(1 + APF potential)")
        if road_obs.size >= 2:
            for lane_y in road_obs[:-2][:-1] + np.diff(road_obs[:-2]) / 2.0:
                ax.axhline(lane_y, color="grey", lw=0.8, ls="--")
            ax.axhline(road_obs[-2], color="black", lw=1.2)
            ax.axhline(road_obs[-1], color="black", lw=1.2)
        for k, name in enumerate(available):  # thinner lines on top: coinciding paths stay visible
            ego = data[(name, scenario, mu)][1]["ego_xy"]
            ax.plot(ego[:, 0], ego[:, 1], color=colors[name], lw=3.0 - 2.0 * k / max(len(available) - 1, 1), label=name)
        k_snap = int(np.argmin(np.abs(reference["t"] - float(snapshot.get("time_s", reference["t"][-1])))))
        ego_snap = reference["ego_xy"][k_snap]
        ax.plot(ego_snap[0], ego_snap[1], ">", color="white", ms=7, mec="k", label="ego (plot time)")
        for u, kind in enumerate(reference.get("users_kind", [])):
            track = users[:, u, :]
            if not np.isfinite(track).all(axis=1).any():
                continue
            ax.plot(track[:, 0], track[:, 1], color="tab:cyan", lw=0.9, ls=":")
            if np.isfinite(track[k_snap]).all():
                ax.plot(
                    track[k_snap, 0],
                    track[k_snap, 1],
                    markers.get(kind, "s"),
                    color="tab:cyan",
                    ms=7,
                    mec="k",
                    label=kind if kind not in ax.get_legend_handles_labels()[1] else None,
                )
        ax.set_xlim(*x_range)
        ax.set_ylim(*y_range)
        ax.set_ylabel("y [m]")
        ax.set_title(
            f"mu = {mu:g}: ego paths; road users (dotted: their tracks in the {available[0]} episode) "
            f"and the APF potential at t = {reference['t'][k_snap]:.2f} s",
            fontsize=9,
        )
    axes[-1][0].set_xlabel("x [m]")
    handles, labels = _legend_entries(axes)
    fig.suptitle(f"Scenario {scenario}: ego paths", fontsize=10)
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 8), fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.45 / fig.get_figheight(), 1, 1))
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True


def plot_rates_vs_mu(records: Sequence[EpisodeRecord], path: Path) -> bool:
    """Success and collision rate against mu, per controller, one column per scenario."""
    import matplotlib.pyplot as plt

    controllers, scenarios, mus, _ = _axes_of(records)
    if not records:
        return False
    colors = _colors(controllers)
    fig, axes = plt.subplots(2, len(scenarios), figsize=(3.8 * len(scenarios), 5.0), sharex=True, sharey=True, squeeze=False)
    for j, scenario in enumerate(scenarios):
        for i, key in enumerate(("success", "collision")):
            ax = axes[i][j]
            for offset, name in enumerate(controllers):
                xs, ys = [], []
                for mu in sorted(mus):
                    group = [
                        r for r in records if r["controller"] == name and r["scenario"] == scenario and float(r["mu"]) == mu
                    ]
                    mean, _, n = metric_summary(group, key)
                    if n:
                        xs.append(mu)
                        ys.append(mean)
                # small x offsets and distinct markers keep coinciding lines visible
                jitter = (offset - (len(controllers) - 1) / 2) * 0.012
                ax.plot(
                    np.asarray(xs) + jitter,
                    ys,
                    marker="osD^vP"[offset % 6],
                    ls="-",
                    color=colors[name],
                    label=name,
                    ms=5,
                    alpha=0.85,
                )
            ax.set_ylim(-0.05, 1.05)
            ax.grid(alpha=0.3)
            if i == 0:
                ax.set_title(scenario)
            if j == 0:
                ax.set_ylabel(f"{key} rate")
            if i == 1:
                ax.set_xlabel("road adhesion mu")
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper center", ncol=len(labels), frameon=False)
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True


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
        path = out / "rates_vs_mu.png"
        if plot_rates_vs_mu(records, path):
            written["Success and collision rate against mu"].append(str(path))
    _write_tables(records, out)
    claims = write_claims(out, records)
    # atomically: an interrupted report leaves the previous summary (or none), never half of one
    summary = out / "summary.md"
    partial = summary.with_name(summary.name + ".tmp")
    partial.write_text(_summary_markdown(records, run, written, claims), encoding="utf-8")
    os.replace(partial, summary)
    return dict(written)

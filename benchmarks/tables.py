"""Markdown tables of benchmark records: the column definitions and the tables of summary.md.

The numbers come from :mod:`benchmarks.statistics`; a column is ``(metric, title, format)`` or,
for the pooled tables, ``(metric, title, format, statistic)``. Format ``rate`` prints a
fraction as a percentage; any other format is a :func:`format` spec.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from benchmarks.metrics import ERROR_STATE_NAMES, pooled_intervention_rate
from benchmarks.records import EpisodeRecord, follows_own_plan, record_key
from benchmarks.statistics import NEW_METRICS, _axes_of, _predates, metric_summary, pooled_statistic, timing_table
from controllers.base import INTERVENTION_REASONS
from controllers.rl.evaluation import CLEARANCE_THRESHOLD_M

__all__ = [
    "CLEARANCE_COLUMNS",
    "COMFORT_COLUMNS",
    "COMPARISON_COLUMNS",
    "CSV_METRICS",
    "INTERVENTION_METRICS",
    "OUTCOME_COLUMNS",
    "POOLED_COLUMNS",
    "TRACKING_COLUMNS",
    "clearance_table",
    "comparison_table",
    "episode_rows",
    "headline",
    "intervention_table",
    "markdown_table",
    "pooled_scenario_table",
    "recorded_scenes_table",
    "timing_rows_table",
]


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


INTERVENTION_METRICS: tuple[str, ...] = (
    "interventions",
    "intervention_rate",
    *(f"interventions_{reason}" for reason in INTERVENTION_REASONS),
)
"""The safety filter's metrics (:func:`benchmarks.metrics.intervention_metrics`): columns of ``results.csv``
when a record of the run has them."""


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


CLEARANCE_COLUMNS: tuple[tuple[str, str, str, str], ...] = (
    ("success", "success", "rate", "mean"),
    ("min_distance_m", f"clearance >= {CLEARANCE_THRESHOLD_M:g} m", "rate", "share_clear"),
    ("min_distance_m", "min clearance [m]", ".2f", "min"),
)
"""The three figures of each cell of :func:`clearance_table`, in the form of :data:`POOLED_COLUMNS`."""


def episode_rows(records: Sequence[EpisodeRecord]) -> list[dict[str, Any]]:
    """One flat row per episode: key, status, first error line, and :data:`CSV_METRICS`."""
    rows = []
    filtered = any("intervention_rate" in (r.get("metrics") or {}) for r in records)
    columns = (*CSV_METRICS, *INTERVENTION_METRICS) if filtered else CSV_METRICS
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
        for name in columns:
            row[name] = metrics.get(name)
        rows.append(row)
    return rows


def intervention_table(records: Sequence[EpisodeRecord]) -> str:
    """Markdown table of a safety filter's interventions per controller and scenario, one column per ``mu``:
    the share of the control steps whose action the filter replaced (steps pooled over the episodes),
    then the steps on which each check failed (:data:`~controllers.base.INTERVENTION_REASONS`), and the
    number of episodes. Only the controllers whose records have the metric; ``""`` when none has."""
    controllers, scenarios, mus, _seeds = _axes_of(records)
    finished = [r for r in records if "intervention_rate" in (r.get("metrics") or {})]
    names = [name for name in controllers if any(r["controller"] == name for r in finished)]
    if not names:
        return ""
    header = ["controller", "scenario", *(f"mu = {mu:g}" for mu in mus)]
    rows = []
    for name in names:
        for scenario in scenarios:
            cells = []
            for mu in mus:
                group: list[Mapping[str, Any]] = [
                    r["metrics"] or {}
                    for r in finished
                    if r["controller"] == name and r["scenario"] == scenario and float(r["mu"]) == mu
                ]
                rate = pooled_intervention_rate(group)
                if math.isnan(rate):
                    cells.append("n/a")
                    continue
                counts = ", ".join(
                    f"{reason} {sum(int(m[f'interventions_{reason}']) for m in group)}" for reason in INTERVENTION_REASONS
                )
                cells.append(f"{rate:.1%} ({counts}; n={len(group)})")
            rows.append([name, scenario, *cells])
    return markdown_table(header, rows)


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A GitHub markdown table of ``header`` and ``rows`` (cells as ``str``)."""
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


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


def _pooled_cell(group: Sequence[EpisodeRecord], key: str, style: str, stat: str) -> str:
    """One cell of a pooled table: ``stat`` of metric ``key`` over the episodes of ``group``."""
    value = pooled_statistic(group, key, stat)
    if not math.isfinite(value):
        return "n/a"
    return _format_cell(value, 0.0, 1, style) if stat in ("mean", "share_clear") else format(value, style)


def _scenario_cell(episodes: Sequence[EpisodeRecord], key: str, style: str) -> str:
    """Mean ± std of metric ``key`` over ``episodes``; n/a if a record predates a metric of :data:`NEW_METRICS`."""
    if _predates(episodes, key):
        return "n/a"
    return _format_cell(*metric_summary(episodes, key), style)


def _xi_source_cell(group: Sequence[EpisodeRecord]) -> str:
    """What the group's tracking errors were measured against: its own plan or the passive APF plan."""
    sources = {r.get("xi_source") for r in group if r.get("metrics")}
    labels = sorted({"n/a" if s is None else ("own plan" if s == "policy" else "passive APF plan") for s in sources})
    return " / ".join(labels) if labels else "n/a"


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
    parts.append(timing_rows_table(records))
    return "\n".join(parts)


def timing_rows_table(records: Sequence[EpisodeRecord], format_ms: Callable[[float], str] = _format_ms) -> str:
    """:func:`timing_table` as markdown: avg / p99 / max (ms, written by ``format_ms``) of the tracker, the planner
    and the whole step, deadline misses, steps and episodes per controller."""
    header = ["method"]
    for part in ("tracker", "planner", "step"):
        header += [f"{part} avg [ms]", f"{part} p99 [ms]", f"{part} max [ms]"]
    header += ["deadline misses", "steps", "episodes"]
    rows = []
    for r in timing_table(records):
        cells = [r["controller"]]
        for part in ("tracker", "planner", "step"):
            cells += [format_ms(r[f"{part}_{stat}_ms"]) for stat in ("mean", "p99", "max")]
        misses = r["deadline_misses"]
        cells += [f"{misses:.0f}" if math.isfinite(misses) else "n/a", str(r["steps"]), str(r["episodes"])]
        rows.append(cells)
    return markdown_table(header, rows)


def _preset_lines(run: Mapping[str, Any]) -> list[str]:
    """The summary's line naming the run's ``--preset`` and the flags that overrode it (none without a preset)."""
    if not run.get("preset"):
        return []
    overrides = run.get("preset_overrides") or []
    given = f", overridden by {', '.join(f'`{o}`' for o in overrides)}." if overrides else " (no flag overrode it)."
    return [f"Preset: `--preset {run['preset']}`{given}"]


def _first_line(text: Any) -> str:
    """The exception line of a failed record's error (the last ``...Error: ...`` line), absolute paths cut to
    their file name (a record's paths are the machine's that ran it)."""
    lines = [line.strip() for line in str(text or "").splitlines() if line.strip()]
    last = next((line for line in reversed(lines) if "Error" in line.split(":")[0]), lines[-1] if lines else "")
    return re.sub(r"(?<![\w.])/(?:[^\s/:]+/)+([^\s/:]+)", r"\1", last).replace("|", "/")


_SCENE_OUTCOMES = ("goal_reached", "collision", "offroad", "success")


def recorded_scenes_table(records: Sequence[EpisodeRecord]) -> str:
    """Markdown table of the recorded (CommonRoad) scenes, per scenario, controller and ``mu``: episodes; goal
    region reached, collision, off-road and success counts; the largest ``|e_y|`` and the smallest true-shape
    clearance over the episodes (m); the env times (s) at which the colliding episodes ended; and, for episodes
    that did not run, the last line of their error."""
    files = [r for r in records if "scenario_file" in r]
    controllers, scenarios, mus, _seeds = _axes_of(files)
    header = [
        "scenario", "controller", "mu", "n", "goal reached", "collision", "off-road", "success", "max e_y [m]",
        "min clearance [m]", "collisions at [s]", "did not run",
    ]  # fmt: skip
    rows = []
    for scenario in scenarios:
        for name in controllers:
            for mu in mus:
                group = [r for r in files if r["scenario"] == scenario and r["controller"] == name and float(r["mu"]) == mu]
                if not group:
                    continue
                ok: list[Mapping[str, Any]] = [m for r in group if r.get("status") == "ok" and (m := r.get("metrics"))]
                failed = [r for r in group if r.get("status") != "ok"]
                counts = {key: f"{sum(bool(m.get(key)) for m in ok)}/{len(group)}" for key in _SCENE_OUTCOMES}

                e_y = [float(m["max_e_y"]) for m in ok if math.isfinite(float(m.get("max_e_y", math.nan)))]
                clear = [float(m["min_distance_m"]) for m in ok if math.isfinite(float(m.get("min_distance_m", math.nan)))]
                period = {float((r.get("actuator") or {}).get("Ts", 0.05)) for r in group}
                ts = max(period)
                times = sorted({round(int(m["steps"]) * ts, 2) for m in ok if m.get("collision")})
                errors = sorted({_first_line(r.get("error")) for r in failed})
                rows.append(
                    [
                        scenario,
                        name,
                        f"{mu:g}",
                        str(len(group)),
                        *(counts[key] for key in _SCENE_OUTCOMES),
                        f"{max(e_y):.3f}" if e_y else "n/a",
                        f"{min(clear):.2f}" if clear else "n/a",
                        ", ".join(f"{t:g}" for t in times) or "-",
                        "; ".join(errors) or "-",
                    ]
                )
    return markdown_table(header, rows)


def _names(names: Sequence[str], most: int = 3) -> str:
    """``names`` joined, or ``"<k> controllers"`` when there are more than ``most``."""
    return ", ".join(names) if len(names) <= most else f"{len(names)} controllers"


def _extremes(values: Mapping[str, float]) -> tuple[tuple[float, list[str]], tuple[float, list[str]]] | None:
    """``((lowest, its controllers), (highest, its controllers))`` of the finite ``values``; None if none is."""
    finite = {name: value for name, value in values.items() if math.isfinite(value)}
    if not finite:
        return None
    low, high = min(finite.values()), max(finite.values())
    return (low, [n for n, v in finite.items() if v == low]), (high, [n for n, v in finite.items() if v == high])


def headline(records: Sequence[EpisodeRecord]) -> str:
    """One sentence of a run's key figures: episodes, success (overall, best and worst controller), the
    lowest and highest mean RMS ``e_y`` among the controllers that follow their own plan, the smallest
    clearance and the range of the mean step time, all from ``records``."""
    controllers, scenarios, mus, seeds = _axes_of(records)
    failed = sum(r.get("status") != "ok" for r in records)
    groups = {name: [r for r in records if r["controller"] == name] for name in controllers}
    seed_text = f"{len(seeds)} seed{'s' if len(seeds) != 1 else ''}"
    parts = [
        f"{len(records)} episodes ({failed} failed) of {len(controllers)} controller{'s' if len(controllers) != 1 else ''} "
        f"on {len(scenarios)} scenario{'s' if len(scenarios) != 1 else ''} x {len(mus)} mu x {seed_text}"
    ]
    overall = metric_summary(records, "success")[0]
    success = _extremes({name: metric_summary(group, "success")[0] for name, group in groups.items()})
    if success is not None:
        (worst, worst_names), (best, best_names) = success
        if best == worst:
            parts.append(f"success {best:.0%} for every controller")
        else:
            parts.append(
                f"success {overall:.0%} overall, best {_names(best_names)} ({best:.0%}), "
                f"worst {_names(worst_names)} ({worst:.0%})"
            )
    planners = {name: group for name, group in groups.items() if group and all(follows_own_plan(r) for r in group)}
    tracking = _extremes({name: metric_summary(group, "rms_e_y")[0] for name, group in planners.items()})
    if tracking is not None and len(planners) > 1:
        (low, low_names), (high, high_names) = tracking
        parts.append(
            f"mean RMS e_y against the own plan lowest for {_names(low_names)} ({low:.3f} m), "
            f"highest for {_names(high_names)} ({high:.3f} m)"
        )
    clearance = _extremes({name: pooled_statistic(group, "min_distance_m", "min") for name, group in groups.items()})
    if clearance is not None:
        (smallest, smallest_names), _ = clearance
        parts.append(f"smallest clearance {smallest:.2f} m ({_names(smallest_names)})")
    step = _extremes({name: metric_summary(group, "step_time_mean_ms")[0] for name, group in groups.items()})
    if step is not None:
        (fast, fast_names), (slow, slow_names) = step
        parts.append(
            f"mean step time {_format_ms(fast)} ms ({_names(fast_names)})"
            + (f" to {_format_ms(slow)} ms ({_names(slow_names)})" if slow != fast else "")
        )
    return "**Headline:** " + "; ".join(parts) + "."

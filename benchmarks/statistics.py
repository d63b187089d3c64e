"""Statistics of benchmark records: metric summaries, pooled statistics and the per-step timing table.

Everything here reads :class:`~benchmarks.records.EpisodeRecord` lists and returns numbers;
:mod:`benchmarks.tables` formats them as markdown and :mod:`benchmarks.report` writes the files.
A failed episode (a record without metrics) counts as unsuccessful and is otherwise left out.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from benchmarks.metrics import timing_stats
from benchmarks.records import EpisodeRecord, Metrics, decode_timings
from controllers.base import REPORT_ORDER
from controllers.rl.evaluation import CLEARANCE_THRESHOLD_M
from rmpc_env.spec import SCENARIOS

__all__ = [
    "NEW_METRICS",
    "POOLED_STATISTICS",
    "TIMING_PARTS",
    "metric_summary",
    "ordered",
    "pooled_statistic",
    "timing_table",
]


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


def ordered(values: Sequence[str], order: Sequence[str]) -> list[str]:
    """The distinct ``values`` in the order of ``order``, the others after them sorted."""
    unique = list(dict.fromkeys(values))
    return sorted(unique, key=lambda v: (order.index(v) if v in order else len(order), v))


def _axes_of(records: Sequence[EpisodeRecord]) -> tuple[list[str], list[str], list[float], list[int]]:
    controllers = ordered([r["controller"] for r in records], REPORT_ORDER)
    scenarios = ordered([r["scenario"] for r in records], SCENARIOS)
    mus = sorted({float(r["mu"]) for r in records}, reverse=True)
    seeds = sorted({int(r["seed"]) for r in records})
    return controllers, scenarios, mus, seeds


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


def _clear_share(group: Sequence[EpisodeRecord]) -> float:
    """Fraction of the finished episodes of ``group`` with ``min_distance_m >= CLEARANCE_THRESHOLD_M``
    (an episode without a finite clearance counts as not clear); NaN if none finished."""
    distances = np.array([float(m.get("min_distance_m", math.nan)) for r in group if (m := r.get("metrics"))])
    if distances.size == 0:
        return math.nan
    return float(np.mean(np.nan_to_num(distances, nan=-1.0) >= CLEARANCE_THRESHOLD_M))

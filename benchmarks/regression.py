"""Regression check of one controller between two benchmark runs, metric by metric (``rmpc-bench compare``).

:func:`compare_runs` pairs the episodes of a baseline run and a candidate run by
``(scenario, mu, seed)`` and compares the driving metrics of the report's per-scenario tables
(``summary.md``) in the statistic the report shows each in:

- per scenario, every ``mu`` and seed pooled: the columns of
  :data:`~benchmarks.report.POOLED_COLUMNS` and :data:`~benchmarks.report.COMPARISON_COLUMNS`
  with their statistics (``max e_y`` the largest over the episodes, the clearance the smallest,
  the rest means);
- per scenario and ``mu``: the cells of :data:`~benchmarks.report.CLEARANCE_COLUMNS` and the
  means of the per-``mu`` tables (:data:`~benchmarks.report.OUTCOME_COLUMNS`,
  :data:`~benchmarks.report.TRACKING_COLUMNS`, :data:`~benchmarks.report.COMFORT_COLUMNS`);
- in every scope, the episodes that failed to run (:data:`FAILED_EPISODES`; the report counts
  them as unsuccessful and leaves them out of every other metric).

Wall-clock metrics (:data:`WALL_CLOCK_METRICS`: per-step times, deadline misses) and the step
count are left out: they measure the machine. A metric is **worse** when it moved in its bad
direction (:data:`HIGHER_IS_BETTER`, else lower is better) by more than ``rtol`` of the
baseline's value (0: any move); a metric that only one run has a value for is ``n/a`` (listed,
not judged); one that neither has (records older than the metric) is left out.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

from benchmarks.records import EpisodeRecord
from benchmarks.report import (
    CLEARANCE_COLUMNS,
    COMFORT_COLUMNS,
    COMPARISON_COLUMNS,
    OUTCOME_COLUMNS,
    POOLED_COLUMNS,
    TRACKING_COLUMNS,
    markdown_table,
    ordered,
    pooled_statistic,
)
from rmpc_env.spec import SCENARIOS

__all__ = [
    "FAILED_EPISODES",
    "HIGHER_IS_BETTER",
    "VERDICTS",
    "WALL_CLOCK_METRICS",
    "MetricChange",
    "Verdict",
    "changes_markdown",
    "compare_runs",
    "compared_metrics",
]

WALL_CLOCK_METRICS: frozenset[str] = frozenset({"tracker_time_mean_ms", "step_time_mean_ms", "deadline_misses"})
"""Metrics of the report that measure the machine's wall clock, not the controller's driving: not compared."""

HIGHER_IS_BETTER: frozenset[str] = frozenset({"success", "lane_change_completed", "min_distance_m", "return"})
"""Metrics (and the ``share_clear`` statistic) whose larger value is the better one; lower is better for the rest."""

FAILED_EPISODES: str = "failed episodes"
"""The metric name of the count of episodes that failed to run (``status`` ``"failed"``, no metrics)."""

_NOT_COMPARED: frozenset[str] = WALL_CLOCK_METRICS | {"steps"}

Verdict = Literal["worse", "same", "better", "n/a"]
VERDICTS: tuple[Verdict, ...] = ("worse", "same", "better", "n/a")
"""The verdicts of a :class:`MetricChange`: ``n/a`` where only one run has a value."""


@dataclass(frozen=True)
class MetricChange:
    """One metric of one scope in both runs.

    :ivar scenario: the scenario
    :ivar mu: the road adhesion, or ``None`` for every ``mu`` pooled
    :ivar metric: the record's metric key
    :ivar title: the report's column title
    :ivar stat: the statistic over the episodes (:data:`~benchmarks.report.POOLED_STATISTICS`)
    :ivar baseline: the baseline's value (NaN: none)
    :ivar candidate: the candidate's value (NaN: none)
    :ivar verdict: one of :data:`VERDICTS`
    """

    scenario: str
    mu: float | None
    metric: str
    title: str
    stat: str
    baseline: float
    candidate: float
    verdict: Verdict

    @property
    def relative_change(self) -> float:
        """``(candidate - baseline) / |baseline|`` (signed); for a zero baseline 0 if the candidate is 0 too,
        else ``+-inf``; NaN where a value is missing."""
        if not (math.isfinite(self.baseline) and math.isfinite(self.candidate)):
            return math.nan
        if self.baseline == 0:
            return 0.0 if self.candidate == 0 else math.copysign(math.inf, self.candidate)
        return (self.candidate - self.baseline) / abs(self.baseline)


def compared_metrics() -> tuple[list[tuple[str, str, str]], list[tuple[str, str, str]]]:
    """The compared ``(metric, title, statistic)`` of the pooled scope and of the per-``mu`` scope
    (each metric and statistic once, in the report's column order); :func:`compare_runs` compares
    :data:`FAILED_EPISODES` first in every scope."""
    pooled: dict[tuple[str, str], str] = {}
    for key, title, _style, stat in (*POOLED_COLUMNS, *COMPARISON_COLUMNS):
        if key not in _NOT_COMPARED:
            pooled.setdefault((key, stat), title)
    per_mu: dict[tuple[str, str], str] = {}
    for key, title, _style, stat in CLEARANCE_COLUMNS:
        per_mu.setdefault((key, stat), title)
    for key, title, _style in (*OUTCOME_COLUMNS, *TRACKING_COLUMNS, *COMFORT_COLUMNS):
        if key not in _NOT_COMPARED:
            per_mu.setdefault((key, "mean"), title)
    return [(k, t, s) for (k, s), t in pooled.items()], [(k, t, s) for (k, s), t in per_mu.items()]


def _episodes(records: Sequence[EpisodeRecord], controller: str, run: str) -> dict[tuple[str, float, int], EpisodeRecord]:
    """The records of ``controller`` by ``(scenario, mu, seed)``; ``ValueError`` if it has none."""
    episodes = {(r["scenario"], float(r["mu"]), int(r["seed"])): r for r in records if r["controller"] == controller}
    if not episodes:
        present = sorted({r["controller"] for r in records})
        raise ValueError(f"the {run} run has no episode of controller {controller!r}; it has: {', '.join(present) or 'none'}")
    return episodes


def _verdict(metric: str, stat: str, baseline: float, candidate: float, rtol: float) -> Verdict:
    if not (math.isfinite(baseline) and math.isfinite(candidate)):
        return "n/a"
    sign = -1.0 if (metric in HIGHER_IS_BETTER or stat == "share_clear") else 1.0
    change = sign * (candidate - baseline)
    tolerance = rtol * abs(baseline)
    if change > tolerance:
        return "worse"
    return "better" if change < -tolerance else "same"


def compare_runs(
    baseline: Sequence[EpisodeRecord],
    candidate: Sequence[EpisodeRecord],
    baseline_controller: str,
    candidate_controller: str | None = None,
    rtol: float = 0.0,
) -> list[MetricChange]:
    """Every compared metric of ``baseline_controller`` in ``baseline`` against ``candidate_controller``
    (default: the same name) in ``candidate``, on the same episodes.

    :param rtol: relative move (>= 0) within which a metric counts as the same
    :raises ValueError: a controller has no episode in its run, the runs do not hold the same
        ``(scenario, mu, seed)`` episodes (the message names the difference), an episode's
        ``env_config`` differs between the runs, or ``rtol`` is negative
    """
    if not (math.isfinite(rtol) and rtol >= 0):
        raise ValueError(f"rtol must be a finite number >= 0, got {rtol!r}")
    name = candidate_controller or baseline_controller
    base = _episodes(baseline, baseline_controller, "baseline")
    cand = _episodes(candidate, name, "candidate")
    if set(base) != set(cand):
        only_base = sorted(set(base) - set(cand))[:5]
        only_cand = sorted(set(cand) - set(base))[:5]
        raise ValueError(
            "the runs do not hold the same (scenario, mu, seed) episodes: "
            f"only in the baseline {only_base}, only in the candidate {only_cand} (first 5 of each)"
        )
    for key in sorted(base):
        if base[key].get("env_config") != cand[key].get("env_config"):
            raise ValueError(
                f"episode {key} ran with env_config {base[key].get('env_config')} in the baseline and "
                f"{cand[key].get('env_config')} in the candidate"
            )
    pooled, per_mu = compared_metrics()
    scopes: list[tuple[str, float | None, list[tuple[str, str, str]]]] = []
    for scenario in ordered([k[0] for k in base], SCENARIOS):
        scopes.append((scenario, None, pooled))
        for road_mu in sorted({k[1] for k in base if k[0] == scenario}, reverse=True):
            scopes.append((scenario, road_mu, per_mu))
    changes = []
    for scenario, mu, metrics in scopes:
        keys = [k for k in base if k[0] == scenario and (mu is None or k[1] == mu)]
        group_b = [base[k] for k in keys]
        group_c = [cand[k] for k in keys]
        failed_b = float(sum(r.get("metrics") is None for r in group_b))
        failed_c = float(sum(r.get("metrics") is None for r in group_c))
        verdict = _verdict(FAILED_EPISODES, "sum", failed_b, failed_c, rtol)
        changes.append(MetricChange(scenario, mu, FAILED_EPISODES, FAILED_EPISODES, "sum", failed_b, failed_c, verdict))
        for metric, title, stat in metrics:
            vb, vc = pooled_statistic(group_b, metric, stat), pooled_statistic(group_c, metric, stat)
            if math.isfinite(vb) or math.isfinite(vc):
                changes.append(MetricChange(scenario, mu, metric, title, stat, vb, vc, _verdict(metric, stat, vb, vc, rtol)))
    return changes


def _scope(change: MetricChange) -> str:
    return f"{change.scenario}, every mu" if change.mu is None else f"{change.scenario}, mu = {change.mu:g}"


def _value(v: float) -> str:
    return f"{v:.6g}" if math.isfinite(v) else "n/a"


def changes_markdown(changes: Sequence[MetricChange], only_worse: bool = False) -> str:
    """The changes as a markdown table (scope, metric, statistic, both values, relative change, verdict),
    after a line counting the verdicts.

    :param only_worse: list only the metrics that got worse
    """
    counts = {v: sum(c.verdict == v for c in changes) for v in VERDICTS}
    head = (
        f"{len(changes)} metrics compared: {counts['worse']} worse, {counts['same']} the same, "
        f"{counts['better']} better, {counts['n/a']} with a value in one run only."
    )
    rows = [
        [
            _scope(c),
            c.title,
            c.stat,
            _value(c.baseline),
            _value(c.candidate),
            f"{c.relative_change:+.3%}" if math.isfinite(c.relative_change) else "n/a",
            c.verdict,
        ]
        for c in changes
        if c.verdict == "worse" or not only_worse
    ]
    table = markdown_table(["scope", "metric", "statistic", "baseline", "candidate", "change", "verdict"], rows)
    return head + "\n\n" + (table if rows else "(none)")

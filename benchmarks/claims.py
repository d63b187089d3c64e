"""The paper's claims, judged on paired episodes with their uncertainty.

Each claim of the paper's case study (Table I and Section VI-B) is judged once per design
of the RMPC controllers (``paper``: the labels ``NAME@paper``, or bare names whose record
says ``"design": "paper"``; ``project``: the bare names), against the controllers without
a design (``lqr``, ``nominal-mpc``) shared by both.

Pairing
    Two controller labels are compared on the episodes they share: same ``scenario``,
    ``mu`` and ``seed``. An episode without a partner, a failed episode (no metrics) and
    an episode whose metric is missing or not finite are excluded and counted
    (``n_unpaired``).

Paired difference (``kind = "paired"``)
    ``d_i = a_i - b_i`` per pair, where the claim says ``a`` is lower than ``b``. The
    effect is ``mean(d)``; its 95% interval is the percentile bootstrap of the mean
    (:data:`BOOTSTRAP_RESAMPLES` resamples of the pairs with replacement, a fresh
    ``numpy.random.default_rng(BOOTSTRAP_SEED)`` per comparison, so a rerun gives the same
    figures); the p-value is the two-sided Wilcoxon signed-rank test
    (``scipy.stats.wilcoxon``, ``zero_method="wilcox"``: zero differences are dropped;
    all differences zero gives p = 1). Verdict: ``reproduced`` when the interval lies
    below 0 (the claimed direction), ``contradicted`` when it lies above 0, ``no
    detectable difference`` otherwise.

Ratio (``kind = "ratio"``)
    ``log(a_i / b_i)`` per pair (both > 0); the effect is the geometric-mean ratio
    ``exp(mean log ratio)`` with the bootstrap interval of the mean log ratio mapped back
    by ``exp``; the p-value is the signed-rank test of ``log ratio - log(reference)``.
    Rule ``>= T``: ``reproduced`` when the interval's low end is >= T, ``contradicted``
    when its high end is < T. Rule ``within [L, H]``: ``reproduced`` when the interval
    lies inside, ``contradicted`` when it lies entirely outside. ``inconclusive``
    otherwise.

Counts (``kind = "counts"``)
    Episodes with a collision, off-road or a failed run per controller, with the exact
    (Clopper-Pearson) two-sided 95% interval of the rate; its high end is the upper bound.

A comparison needs at least :data:`MIN_PAIRS` pairs (the fewest with which the two-sided
signed-rank test can reach p < 0.05), else it is ``n/a``, as it is when a controller or a
metric is missing. A claim with several pairs is reproduced only if every pair is,
contradicted if any pair is, ``n/a`` if any pair is (and none contradicts it), else the
pairs' common verdict.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.metrics import REVERSAL_DEAD_BANDS_RADPS, reversals_metric
from controllers.base import DESIGN_SEPARATOR, DESIGNS, split_design
from controllers.base import DESIGNED_TRACKERS as RMPC_NAMES
from rmpc_env.seeds import DESIGN_SEEDS

__all__ = [
    "BOOTSTRAP_RESAMPLES",
    "BOOTSTRAP_SEED",
    "CLAIMS_FILE",
    "DESIGNS",
    "MIN_PAIRS",
    "PAPER_TABLE_I_MS",
    "RMPC_NAMES",
    "bootstrap_mean_ci",
    "claims_markdown",
    "claims_report",
    "claims_side_by_side",
    "claims_verdicts",
    "clopper_pearson",
    "design_claims",
    "episode_value",
    "paired_values",
    "robust_vs_nominal",
    "robust_vs_nominal_markdown",
    "signed_rank_p",
    "split_label",
    "write_claims",
]

CLAIMS_FILE = "claims.json"
"""File name of the claims report in a results directory."""

SCHEMA = "rmpc-claims/1"
"""Name and version of the layout of :data:`CLAIMS_FILE`."""


PAPER_TABLE_I_MS: dict[str, float] = {"offline": 1.16, "offset-offline": 1.37, "offline-no-am": 1.14, "online": 1840.0}
"""The paper's Table I: average computation time per step (ms)."""

BASELINES = ("offset-offline", "offline-no-am")
"""The two offline baselines the paper says track better in normal driving and violate inputs otherwise."""

PROPOSED = ("offline", "online")
"""The paper's method and the online RMPC it is compared with."""

OFFLINE_FAMILY = ("offline", "offset-offline", "offline-no-am")
"""The three offline RMPC variants of Table I."""

ALL_SCENARIOS = ("normal", "aggressive", "unexpected")
HARD_SCENARIOS = ("aggressive", "unexpected")

BOOTSTRAP_RESAMPLES = 10_000
"""Bootstrap resamples per comparison."""

BOOTSTRAP_SEED = 20_260_101
"""Seed of the bootstrap generator, the same for every comparison (reruns are identical)."""

CONFIDENCE = 0.95
"""Level of every interval."""

ZERO_METHOD = "wilcox"
"""``scipy.stats.wilcoxon`` zero method: zero differences are dropped before ranking."""

MIN_PAIRS = 6
"""Fewest pairs for a verdict: with 5 pairs the two-sided signed-rank p-value cannot go below 1/16."""

ORDERS_OF_MAGNITUDE = 100.0
"""Table I: "online costs orders of magnitude more" is read as a ratio of at least 10^2 (the
paper's own ratio in :data:`PAPER_TABLE_I_MS`, online over offline, is above it)."""

SAME_COST_BAND = (0.5, 2.0)
"""Table I: two offline variants "cost about the same" when their time ratio lies within a
factor 2 either way (the paper's ratios are 0.98-1.20)."""

SIMILAR_TRACKING_BAND = (0.8, 1.25)
"""Normal driving: offline tracks "about as well as" online when the ratio of RMS e_y lies in
the conventional equivalence band of geometric-mean ratios, 0.80-1.25."""

REVERSAL_DEAD_BANDS: tuple[tuple[str, str], ...] = tuple((reversals_metric(b), f"{b:g}") for b in REVERSAL_DEAD_BANDS_RADPS)
"""The rate-reversal metric at each dead band (rad/s)."""

VIBRATION_METRICS: tuple[tuple[str, str], ...] = (
    ("steering_angle_cmd_tv_rad", "total variation of the commanded angle [rad]"),
    ("steering_rate_cmd_rms_above_2hz_radps", "RMS of the commanded rate above 2 Hz [rad/s]"),
    *((key, f"sign reversals of the commanded rate, dead band {band} rad/s") for key, band in REVERSAL_DEAD_BANDS),
)

FAILED = "failed"
"""Pseudo-metric: 1 for an episode with a collision, off-road or a failed run, else 0."""

NOMINAL = "nominal-mpc"
"""The nominal MPC the robust offline table is compared with."""

CLEARANCE_KEYS = ("min_clearance_m", "min_distance_m")
"""Names of the smallest true-shape clearance (m), the first one a record has."""

Record = Mapping[str, Any]
Key = tuple[str, float, int]


# ---------------------------------------------------------------- labels and designs


def split_label(label: str) -> tuple[str, str | None]:
    """A record's controller label as ``(name, design)``.

    An RMPC name (:data:`RMPC_NAMES`) is read by :func:`controllers.base.split_design`:
    ``"offline@paper"`` -> ``("offline", "paper")``, ``"offline"`` -> ``("offline", "project")``; any
    other label has no design and stays whole: ``("lqr", None)``, ``("my@agent", None)``.

    :param label: the ``controller`` field of an episode record
    :raises ValueError: an empty label, or an RMPC name with a suffix that is not a design
    """
    if not isinstance(label, str) or not label:
        raise ValueError(f"controller label must be a non-empty string, got {label!r}")
    if label.partition(DESIGN_SEPARATOR)[0] in RMPC_NAMES:
        return split_design(label)
    return label, None


def _name_and_design(record: Record) -> tuple[str, str | None]:
    """The record's controller name and design: its ``design`` field if set, else from its label."""
    name, design = split_label(record["controller"])
    stored = record.get("design")
    if stored is None:
        return name, design
    if stored not in DESIGNS:
        raise ValueError(f"record {record['controller']!r}: design must be one of {DESIGNS} or None, got {stored!r}")
    if DESIGN_SEPARATOR in record["controller"] and design != stored:
        raise ValueError(f"record {record['controller']!r} says design {stored!r}, its label says {design!r}")
    return name, stored


@dataclass(frozen=True)
class _Group:
    """The records of one controller of one design, under the label the run used."""

    label: str
    records: tuple[Record, ...]


class _Controllers:
    """Look-up of a design's controllers: RMPC names by design, the others shared."""

    def __init__(self, records: Sequence[Record]) -> None:
        self.groups: dict[tuple[str, str | None], list[Record]] = {}
        self.labels: dict[tuple[str, str | None], str] = {}
        for record in records:
            key = _name_and_design(record)
            if key[0] not in RMPC_NAMES:
                key = (key[0], None)
            self.groups.setdefault(key, []).append(record)
            self.labels.setdefault(key, record["controller"])
        self.designs = [d for d in DESIGNS if any(name in RMPC_NAMES and dd == d for name, dd in self.groups)]

    def get(self, name: str, design: str) -> _Group:
        key = (name, design if name in RMPC_NAMES else None)
        default = name if name not in RMPC_NAMES or design == "project" else f"{name}@{design}"
        return _Group(self.labels.get(key, default), tuple(self.groups.get(key, ())))


# ---------------------------------------------------------------- statistics


def episode_value(record: Record, metric: str) -> float | None:
    """The episode's finite value of ``metric`` (bools as 0/1), or None."""
    metrics = record.get("metrics")
    if metric == FAILED:
        if record.get("status") != "ok" or metrics is None:
            return 1.0
        return float(bool(metrics.get("collision")) or bool(metrics.get("offroad")))
    if record.get("status") != "ok" or metrics is None:
        return None
    value = metrics.get(metric)
    if value is None or isinstance(value, str):
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def _clearance_key(records: Sequence[Record]) -> str:
    """The clearance metric's name in these records (the first of :data:`CLEARANCE_KEYS` any has)."""
    for key in CLEARANCE_KEYS:
        if any((m := r.get("metrics")) is not None and key in m for r in records):
            return key
    return CLEARANCE_KEYS[0]


def paired_values(
    a: Sequence[Record], b: Sequence[Record], metric: str, scenarios: Sequence[str]
) -> tuple[list[Key], np.ndarray, np.ndarray, int]:
    """The values of ``metric`` on the episodes ``a`` and ``b`` share, paired by (scenario, mu, seed).

    :param a: records of the first controller
    :param b: records of the second controller
    :param metric: a key of ``record["metrics"]`` (or :data:`FAILED`)
    :param scenarios: the scenarios to use
    :return: ``(keys, a_values, b_values, n_unpaired)``: the pairs' keys in sorted order, the
        two value arrays of shape (n,), and the number of episodes of ``a`` or ``b`` (in
        ``scenarios``) left out: no partner, or no finite value on either side. A key seen
        twice on one side keeps its last record (as a resumed store does).
    """

    def by_key(records: Sequence[Record]) -> dict[Key, float | None]:
        out: dict[Key, float | None] = {}
        for r in records:
            if r["scenario"] in scenarios:
                out[(str(r["scenario"]), float(r["mu"]), int(r["seed"]))] = episode_value(r, metric)
        return out

    va, vb = by_key(a), by_key(b)
    keys = sorted(k for k in va.keys() & vb.keys() if va[k] is not None and vb[k] is not None)
    x = np.array([va[k] for k in keys], dtype=float)
    y = np.array([vb[k] for k in keys], dtype=float)
    return keys, x, y, len(va) + len(vb) - 2 * len(keys)


def bootstrap_mean_ci(
    values: np.ndarray, resamples: int = BOOTSTRAP_RESAMPLES, seed: int = BOOTSTRAP_SEED, confidence: float = CONFIDENCE
) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean of ``values`` (shape (n,), n >= 1).

    :param values: the paired differences (or log ratios)
    :param resamples: number of resamples with replacement
    :param seed: seed of ``numpy.random.default_rng``, fresh for this call
    :param confidence: level of the interval, in (0, 1)
    :return: ``(low, high)`` in the unit of ``values``
    """
    values = np.asarray(values, dtype=float)
    if values.ndim != 1 or values.size == 0:
        raise ValueError(f"values must be a non-empty 1-D array, got shape {values.shape}")
    rng = np.random.default_rng(seed)
    means = values[rng.integers(0, values.size, size=(resamples, values.size))].mean(axis=1)
    alpha = (1.0 - confidence) / 2.0
    low, high = np.quantile(means, [alpha, 1.0 - alpha])
    return float(low), float(high)


def signed_rank_p(differences: np.ndarray) -> float:
    """Two-sided Wilcoxon signed-rank p-value of ``differences`` (shape (n,)) against 0.

    Zero differences are dropped (:data:`ZERO_METHOD`); all zero gives 1.
    """
    from scipy.stats import wilcoxon

    d = np.asarray(differences, dtype=float)
    if not np.any(d != 0):
        return 1.0
    return float(wilcoxon(d, zero_method=ZERO_METHOD, alternative="two-sided").pvalue)


def clopper_pearson(k: int, n: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Exact (Clopper-Pearson) two-sided interval of a rate from ``k`` events in ``n`` trials."""
    from scipy.stats import binomtest

    if not (0 <= k <= n and n > 0):
        raise ValueError(f"need 0 <= k <= n and n > 0, got k={k}, n={n}")
    ci = binomtest(k, n).proportion_ci(confidence_level=confidence, method="exact")
    return float(ci.low), float(ci.high)


def _finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None


def _row(a: _Group, b: _Group, statistic: str) -> dict[str, Any]:
    return {
        "a": a.label,
        "b": b.label,
        "statistic": statistic,
        "effect": None,
        "ci_low": None,
        "ci_high": None,
        "p_value": None,
        "n_pairs": 0,
        "n_unpaired": 0,
        "seeds": [],
        "verdict": "n/a",
        "better": None,
        "note": "",
    }


def _checked_pairs(
    row: dict[str, Any], a: _Group, b: _Group, metric: str, scenarios: Sequence[str]
) -> tuple[np.ndarray, np.ndarray] | None:
    """Pair the groups into ``row`` (n_pairs, n_unpaired, seeds, note); None if no verdict is possible."""
    for group in (a, b):
        if not any(r["scenario"] in scenarios for r in group.records):
            row["note"] = f"no episodes of {group.label} in {', '.join(scenarios)}"
            return None
    keys, x, y, unpaired = paired_values(a.records, b.records, metric, scenarios)
    row.update(n_pairs=len(keys), n_unpaired=unpaired, seeds=sorted({k[2] for k in keys}))
    if not keys and metric != FAILED and not any(episode_value(r, metric) is not None for r in (*a.records, *b.records)):
        row["note"] = f"the records have no {metric}"
        return None
    if len(keys) < MIN_PAIRS:
        row["note"] = f"{len(keys)} pairs, fewer than {MIN_PAIRS}"
        return None
    if unpaired:
        row["note"] = f"{unpaired} unpaired episodes left out"
    return x, y


def _paired_difference(
    a: _Group, b: _Group, metric: str, scenarios: Sequence[str], lower_is_better: bool = True
) -> dict[str, Any]:
    """The row of "``a`` has a lower ``metric`` than ``b``": mean of ``a - b`` with its interval and test.

    :param lower_is_better: for ``better``: which label the interval favours
    """
    row = _row(a, b, "mean difference a - b")
    pairs = _checked_pairs(row, a, b, metric, scenarios)
    if pairs is None:
        return row
    d = pairs[0] - pairs[1]
    low, high = bootstrap_mean_ci(d)
    row.update(effect=float(d.mean()), ci_low=low, ci_high=high, p_value=signed_rank_p(d))
    row["verdict"] = "reproduced" if high < 0 else "contradicted" if low > 0 else "no detectable difference"
    lower = a.label if high < 0 else b.label if low > 0 else None
    higher = b.label if high < 0 else a.label if low > 0 else None
    row["better"] = lower if lower_is_better else higher
    return row


def _ratio(
    a: _Group, b: _Group, metric: str, scenarios: Sequence[str], rule: tuple[float, float], paper: float | None = None
) -> dict[str, Any]:
    """The row of the geometric-mean ratio ``a / b`` of ``metric`` judged by ``rule``.

    :param rule: ``(low, high)``: reproduced when the interval lies inside; ``high = inf``
        is the rule ``>= low``
    :param paper: the paper's ratio, shown beside ours
    """
    row = _row(a, b, "geometric-mean ratio a / b")
    row["paper"] = paper
    pairs = _checked_pairs(row, a, b, metric, scenarios)
    if pairs is None:
        return row
    x, y = pairs
    positive = (x > 0) & (y > 0)
    if not np.all(positive):
        row["n_unpaired"] += 2 * int(np.count_nonzero(~positive))
        x, y = x[positive], y[positive]
        if x.size < MIN_PAIRS:
            row.update(n_pairs=int(x.size), note=f"{x.size} pairs with both values > 0, fewer than {MIN_PAIRS}")
            return row
        row.update(n_pairs=int(x.size), note=f"{row['n_unpaired']} episodes left out (unpaired or value <= 0)")
    logs = np.log(x / y)
    low, high = bootstrap_mean_ci(logs)
    lo_rule, hi_rule = rule
    reference = lo_rule if math.isinf(hi_rule) else 1.0
    row.update(
        effect=float(np.exp(logs.mean())),
        ci_low=float(np.exp(low)),
        ci_high=float(np.exp(high)),
        p_value=signed_rank_p(logs - math.log(reference)),
    )
    inside = row["ci_low"] >= lo_rule and row["ci_high"] <= hi_rule
    outside = row["ci_high"] < lo_rule or row["ci_low"] > hi_rule
    row["verdict"] = "reproduced" if inside else "contradicted" if outside else "inconclusive"
    return row


def _failure_counts(group: _Group, scenarios: Sequence[str]) -> dict[str, Any]:
    """Collisions, off-road and failed runs of one controller, with the exact 95% interval of their rate."""
    records = [r for r in group.records if r["scenario"] in scenarios]
    failed = sum(r.get("status") != "ok" or r.get("metrics") is None for r in records)
    collision = sum(bool((r.get("metrics") or {}).get("collision")) for r in records)
    offroad = sum(bool((r.get("metrics") or {}).get("offroad")) for r in records)
    events = sum(episode_value(r, FAILED) == 1.0 for r in records)
    low, high = clopper_pearson(events, len(records)) if records else (math.nan, math.nan)
    return {
        "episodes": len(records),
        "collision": collision,
        "offroad": offroad,
        "failed_runs": failed,
        "episodes_with_any": events,
        "rate": events / len(records) if records else None,
        "rate_ci_low": _finite_or_none(low),
        "rate_ci_high": _finite_or_none(high),
        "seeds": sorted({int(r["seed"]) for r in records}),
    }


def _limit_counts(group: _Group, scenarios: Sequence[str]) -> dict[str, Any]:
    """Per controller: episodes and steps whose request exceeded the limit, and the env's rate flags."""
    records = [r for r in group.records if r["scenario"] in scenarios]
    out: dict[str, Any] = {"episodes": len(records)}
    for metric in ("input_request_over_limit_steps", "rate_limit_steps"):
        values = [v for r in records if (v := episode_value(r, metric)) is not None]
        out[metric] = {
            "episodes_with_data": len(values),
            "episodes_over_zero": sum(v > 0 for v in values),
            "total_steps": float(sum(values)) if values else None,
        }
    return out


# ---------------------------------------------------------------- claims


def _overall(rows: Sequence[Mapping[str, Any]]) -> str:
    verdicts = [r["verdict"] for r in rows]
    if not verdicts:
        return "n/a"
    if all(v == "reproduced" for v in verdicts):
        return "reproduced"
    if "contradicted" in verdicts:
        return "contradicted"
    if "n/a" in verdicts:
        return "n/a"
    return next(v for v in verdicts if v != "reproduced")


def _claim(
    ident: str, claim: str, metric: str, rule: str, scenarios: Sequence[str], kind: str, pairs: list[dict[str, Any]]
) -> dict[str, Any]:
    return {
        "id": ident,
        "claim": claim,
        "metric": metric,
        "rule": rule,
        "scenarios": list(scenarios),
        "kind": kind,
        "pairs": pairs,
        "counts": None,
        "note": "",
        "verdict": _overall(pairs),
    }


def _lower_claims(
    c: _Controllers,
    design: str,
    ident: str,
    claim: str,
    metric: str,
    title: str,
    lower: Sequence[str],
    higher: Sequence[str],
    scenarios: Sequence[str],
) -> dict[str, Any]:
    pairs = [_paired_difference(c.get(a, design), c.get(b, design), metric, scenarios) for a in lower for b in higher]
    names = " and ".join(lower) + " below " + " and ".join(higher)
    rule = f"{title}; each pair a - b: reproduced when the 95% CI of the mean paired difference lies below 0 ({names})"
    return _claim(ident, claim, metric, rule, scenarios, "paired", pairs)


def design_claims(records: Sequence[Record], design: str) -> list[dict[str, Any]]:
    """Every claim of the paper judged on the RMPC controllers of ``design`` (see the module docstring)."""
    c = _Controllers(records)
    claims: list[dict[str, Any]] = []

    metric = "tracker_time_mean_ms"
    pairs = [
        _ratio(
            c.get("online", design),
            c.get(n, design),
            metric,
            ALL_SCENARIOS,
            (ORDERS_OF_MAGNITUDE, math.inf),
            PAPER_TABLE_I_MS["online"] / PAPER_TABLE_I_MS[n],
        )
        for n in OFFLINE_FAMILY
    ]
    claims.append(
        _claim(
            "table1-online-cost",
            "Table I: the online RMPC costs orders of magnitude more per step than each offline RMPC",
            metric,
            f"mean tracker time per step [ms]; per-pair log ratio online / offline variant: reproduced when the "
            f"95% CI of the geometric-mean ratio is >= {ORDERS_OF_MAGNITUDE:g}, contradicted when its high end is below",
            ALL_SCENARIOS,
            "ratio",
            pairs,
        )
    )
    table_i = {}
    for name in (*OFFLINE_FAMILY, "online"):
        group = c.get(name, design)
        values = [v for r in group.records if (v := episode_value(r, metric)) is not None]
        ours = float(np.mean(values)) if values else None
        table_i[group.label] = {"ours_ms": ours, "paper_ms": PAPER_TABLE_I_MS[name], "episodes": len(values)}
    claims[-1]["table_i"] = table_i
    band = SAME_COST_BAND
    same = [("offset-offline", "offline"), ("offline-no-am", "offline"), ("offset-offline", "offline-no-am")]
    pairs = [
        _ratio(c.get(a, design), c.get(b, design), metric, ALL_SCENARIOS, band, PAPER_TABLE_I_MS[a] / PAPER_TABLE_I_MS[b])
        for a, b in same
    ]
    claims.append(
        _claim(
            "table1-offline-same-cost",
            "Table I: the three offline RMPCs cost about the same per step",
            metric,
            f"mean tracker time per step [ms]; per-pair log ratio: reproduced when the 95% CI of the "
            f"geometric-mean ratio lies within [{band[0]:g}, {band[1]:g}], contradicted when entirely outside",
            ALL_SCENARIOS,
            "ratio",
            pairs,
        )
    )
    claims[-1]["table_i"] = table_i

    band = SIMILAR_TRACKING_BAND
    pairs = [_ratio(c.get("offline", design), c.get("online", design), "rms_e_y", ("normal",), band)]
    claims.append(
        _claim(
            "normal-similar-tracking",
            "normal driving: the proposed offline RMPC tracks about as well as the online RMPC",
            "rms_e_y",
            f"RMS e_y [m]; per-pair log ratio offline / online: reproduced when the 95% CI of the "
            f"geometric-mean ratio lies within [{band[0]:g}, {band[1]:g}], contradicted when entirely outside",
            ("normal",),
            "ratio",
            pairs,
        )
    )
    claims.append(
        _lower_claims(
            c,
            design,
            "normal-baselines-track-better",
            "normal driving: offset-offline and offline w/o AM track better than offline and online",
            "rms_e_y",
            "RMS e_y [m]",
            BASELINES,
            PROPOSED,
            ("normal",),
        )
    )

    metric = "input_request_over_limit_steps"
    claim = _lower_claims(
        c,
        design,
        "hard-input-violations",
        "aggressive and unexpected: offset-offline and w/o AM violate the input constraint, offline and online do not",
        metric,
        "control steps whose law requested (before any clip) more than its input limit",
        PROPOSED,
        BASELINES,
        HARD_SCENARIOS,
    )
    counts = {g.label: _limit_counts(g, HARD_SCENARIOS) for g in (c.get(n, design) for n in (*BASELINES, *PROPOSED))}
    claim["counts"] = counts
    totals = {label: v[metric]["total_steps"] for label, v in counts.items()}
    if all(t is not None for t in totals.values()):
        labels = list(totals)
        holds = all(totals[lab] > 0 for lab in labels[:2]) and all(totals[lab] == 0 for lab in labels[2:])
        claim["note"] = (
            f"the paper's pattern (both baselines > 0 steps, offline and online 0) {'holds' if holds else 'does not hold'}"
        )
    claim["rule"] += "; counts: episodes and steps over the limit, beside the env's per-period rate flag rate_limit_steps"
    claims.append(claim)

    for key, title in VIBRATION_METRICS:
        claims.append(
            _lower_claims(
                c,
                design,
                f"hard-vibration-{key}",
                "aggressive and unexpected: offline and online vibrate less than offset-offline and w/o AM",
                key,
                title,
                PROPOSED,
                BASELINES,
                HARD_SCENARIOS,
            )
        )

    groups = [c.get(n, design) for n in RMPC_NAMES]
    counts = {g.label: _failure_counts(g, ALL_SCENARIOS) for g in groups}
    claim = _claim(
        "no-collisions",
        "every RMPC variant avoids collisions in every scenario",
        FAILED,
        "episodes with a collision, leaving the road or a failed run, per RMPC variant, every scenario and mu; "
        "reproduced when none has any, contradicted when one has; exact (Clopper-Pearson) 95% interval of the rate",
        ALL_SCENARIOS,
        "counts",
        [],
    )
    claim["counts"] = counts
    if all(v["episodes"] > 0 for v in counts.values()):
        claim["verdict"] = "contradicted" if any(v["episodes_with_any"] for v in counts.values()) else "reproduced"
    claims.append(claim)
    return claims


def robust_vs_nominal(records: Sequence[Record], design: str) -> dict[str, Any]:
    """The robust offline table of ``design`` against the nominal MPC, on every scenario of the records.

    Rows: paired differences offline - nominal-mpc of RMS e_y, max e_y, the smallest clearance
    (higher is better), the input requests over the limit and the failure indicator
    (collision, off-road or failed run), each saying which controller the interval favours;
    plus the failure counts of both.
    """
    c = _Controllers(records)
    scenarios = tuple(sorted({str(r["scenario"]) for r in records}))
    offline, nominal = c.get("offline", design), c.get(NOMINAL, design)
    rows = []
    for metric, lower_is_better in (
        ("rms_e_y", True),
        ("max_e_y", True),
        (_clearance_key(records), False),
        ("input_request_over_limit_steps", True),
        (FAILED, True),
    ):
        row = _paired_difference(offline, nominal, metric, scenarios, lower_is_better)
        row["metric"] = metric
        row["lower_is_better"] = lower_is_better
        rows.append(row)
    return {
        "claim": f"the robust offline table ({offline.label}) against the nominal MPC ({nominal.label})",
        "scenarios": list(scenarios),
        "rows": rows,
        "counts": {g.label: _failure_counts(g, scenarios) for g in (offline, nominal)},
    }


def claims_report(records: Sequence[Record]) -> dict[str, Any]:
    """Every claim for every design present in ``records``, JSON-ready.

    :param records: episode records (``benchmarks.records.EpisodeRecord`` or plain dicts)
    :return: ``{"schema", "method", "designs": {design: {"labels", "claims",
        "robust_vs_nominal"}}}``; see :func:`write_claims` for the keys of a claim
    """
    c = _Controllers(records)
    designs: dict[str, Any] = {}
    for design in c.designs:
        designs[design] = {
            "labels": {name: c.get(name, design).label for name in (*RMPC_NAMES, "lqr", NOMINAL)},
            "claims": design_claims(records, design),
            "robust_vs_nominal": robust_vs_nominal(records, design),
        }
    return {
        "schema": SCHEMA,
        "method": {
            "pairing": "episodes of two controllers with the same (scenario, mu, seed)",
            "bootstrap": {
                "kind": "percentile",
                "resamples": BOOTSTRAP_RESAMPLES,
                "rng": "numpy.random.default_rng",
                "seed": BOOTSTRAP_SEED,
                "confidence": CONFIDENCE,
            },
            "test": {"name": "scipy.stats.wilcoxon", "alternative": "two-sided", "zero_method": ZERO_METHOD},
            "min_pairs": MIN_PAIRS,
        },
        "designs": designs,
    }


# ---------------------------------------------------------------- output


def _design_seeds() -> tuple[list[int] | None, str]:
    """``rmpc_env.seeds.DESIGN_SEEDS`` and where it came from."""
    return sorted(DESIGN_SEEDS), "rmpc_env.seeds.DESIGN_SEEDS"


def write_claims(
    run_dir: str | Path,
    records: Sequence[Record],
    held_out: Sequence[int] | None = None,
    design_seeds: Sequence[int] | None = None,
) -> dict[str, Any]:
    """Write :func:`claims_report` of ``records`` with the seed lists to ``run_dir/claims.json``.

    Keys: ``schema``, ``method``, ``seeds`` (``run``: the seeds of the run, ``design``: the
    seeds that chose anything in a design, ``design_source``, ``overlap``: seeds in both) and
    ``designs``: per design ``labels`` (name -> label), ``claims`` (each: ``id``, ``claim``,
    ``metric``, ``rule``, ``scenarios``, ``kind``, ``pairs``, ``counts``, ``note``,
    ``verdict``; the Table I claims also ``table_i``: label -> ``ours_ms``, ``paper_ms``,
    ``episodes``; a ratio pair also ``paper``, the paper's ratio) with each pair: ``a``,
    ``b``, ``statistic``, ``effect``, ``ci_low``, ``ci_high``, ``p_value``, ``n_pairs``,
    ``n_unpaired``, ``seeds``, ``verdict``, ``better``, ``note``; and ``robust_vs_nominal``
    (``claim``, ``scenarios``, ``rows``: pairs with ``metric`` and ``lower_is_better``,
    ``counts``). Counts per label: ``episodes``, ``collision``, ``offroad``, ``failed_runs``,
    ``episodes_with_any``, ``rate``, ``rate_ci_low``, ``rate_ci_high``, ``seeds`` (failures);
    ``input_request_over_limit_steps`` and ``rate_limit_steps`` each with
    ``episodes_with_data``, ``episodes_over_zero``, ``total_steps`` (input requests).

    :param run_dir: the results directory
    :param records: its episode records
    :param held_out: the run's seeds; default: every seed of ``records``
    :param design_seeds: the design seeds; default: ``rmpc_env.seeds.DESIGN_SEEDS`` if it exists
    :return: the report as written
    """
    report = claims_report(records)
    run = sorted({int(s) for s in held_out}) if held_out is not None else sorted({int(r["seed"]) for r in records})
    design: list[int] | None
    if design_seeds is not None:
        design, source = sorted({int(s) for s in design_seeds}), "given"
    else:
        design, source = _design_seeds()
    report["seeds"] = {
        "run": run,
        "design": design,
        "design_source": source,
        "overlap": sorted(set(run) & set(design)) if design is not None else None,
    }
    path = Path(run_dir) / CLAIMS_FILE
    partial = path.with_name(path.name + ".tmp")
    partial.write_text(json.dumps(report, indent=1, allow_nan=False) + "\n", encoding="utf-8")
    os.replace(partial, path)
    return report


def _number(value: float | None, digits: int = 3) -> str:
    if value is None:
        return "n/a"
    return f"{value:.0f}" if 10**digits <= abs(value) < 1e7 else f"{value:.{digits}g}"


def _effect_cell(row: Mapping[str, Any]) -> str:
    if row["effect"] is None:
        return f"n/a ({row['note']})" if row["note"] else "n/a"
    cell = f"{_number(row['effect'])} [{_number(row['ci_low'])}, {_number(row['ci_high'])}]"
    if row.get("paper") is not None:
        cell += f" (paper {_number(row['paper'])})"
    return cell


def _p_cell(row: Mapping[str, Any]) -> str:
    return "n/a" if row["p_value"] is None else f"{row['p_value']:.2g}"


def _pair_name(row: Mapping[str, Any]) -> str:
    sign = " / " if row["statistic"].startswith("geometric") else " - "
    return f"{row['a']}{sign}{row['b']}"


def _counts_cell(label: str, v: Mapping[str, Any]) -> str:
    if not v["episodes"]:
        return f"{label}: no episodes"
    return (
        f"{label}: {v['episodes_with_any']} of {v['episodes']} (collision {v['collision']}, off-road {v['offroad']}, "
        f"failed {v['failed_runs']}); rate <= {_number(v['rate_ci_high'], 2)}"
    )


def _limit_cell(label: str, v: Mapping[str, Any]) -> str:
    def part(key: str, title: str) -> str:
        m = v[key]
        if not m["episodes_with_data"]:
            return f"{title} n/a"
        return f"{title} {m['episodes_over_zero']} of {m['episodes_with_data']} episodes, {m['total_steps']:g} steps"

    return f"{label}: " + "; ".join(
        (part("input_request_over_limit_steps", "request > limit"), part("rate_limit_steps", "env rate flag"))
    )


def _design_markdown(block: Mapping[str, Any]) -> list[str]:
    lines = [
        "| paper's claim | metric and rule | pair | effect [95% CI] | p | n | verdict |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for claim in block["claims"]:
        head = [claim["claim"], claim["rule"]]
        if claim["kind"] == "counts":
            cells = "<br>".join(_counts_cell(label, v) for label, v in claim["counts"].items())
            lines.append(f"| {head[0]} | {head[1]} | every RMPC variant | {cells} | | | **{claim['verdict']}** |")
            continue
        for row in claim["pairs"]:
            lines.append(
                f"| {head[0]} | {head[1]} | {_pair_name(row)} | {_effect_cell(row)} | {_p_cell(row)} | "
                f"{row['n_pairs']} | {row['verdict']} |"
            )
            head = ["", ""]
        extra = []
        if claim.get("table_i"):
            extra.append(
                "mean tracker time per step: "
                + ", ".join(
                    f"{label} {_number(v['ours_ms'])} ms (paper {v['paper_ms']:g} ms)" for label, v in claim["table_i"].items()
                )
            )
        if claim["counts"]:
            extra.append("<br>".join(_limit_cell(label, v) for label, v in claim["counts"].items()))
        if claim["note"]:
            extra.append(claim["note"])
        if len(claim["pairs"]) == 1 and not extra:
            lines[-1] = lines[-1][: lines[-1].rindex("|", 0, -1)] + f"| **{claim['verdict']}** |"
        else:
            lines.append(f"| | | all pairs | {'<br>'.join(extra)} | | | **{claim['verdict']}** |")
    return [*lines, "", *_robust_markdown(block["robust_vs_nominal"])]


def _robust_markdown(robust: Mapping[str, Any]) -> list[str]:
    """The robust-offline-against-nominal-MPC table of one design."""
    lines = [
        f"Not a claim of the paper: {robust['claim']}, every scenario of the run "
        f"({', '.join(robust['scenarios'])}), paired differences offline - nominal.",
        "",
        "| metric | pair | effect [95% CI] | p | n | better |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for row in robust["rows"]:
        direction = "lower is better" if row["lower_is_better"] else "higher is better"
        better = row["better"] or ("n/a" if row["effect"] is None else "no detectable difference")
        lines.append(
            f"| {row['metric']} ({direction}) | {_pair_name(row)} | {_effect_cell(row)} | {_p_cell(row)} | "
            f"{row['n_pairs']} | {better} |"
        )
    lines += ["", "Failures: " + "; ".join(_counts_cell(label, v) for label, v in robust["counts"].items()) + "."]
    return lines


def robust_vs_nominal_markdown(records: Sequence[Record]) -> str:
    """The robust offline table against ``nominal-mpc`` for each design the records hold (the docs show it on the
    stress run)."""
    designs = [d for d in DESIGNS if any(_name_and_design(r) == ("offline", d) for r in records)]
    if not designs:
        return "No `offline` records: nothing to compare with `nominal-mpc`."
    lines: list[str] = []
    for design in designs:
        lines += [f"### Design `{design}`", "", *_robust_markdown(robust_vs_nominal(records, design)), ""]
    return "\n".join(lines).rstrip("\n")


def _verdict_cell(claim: Mapping[str, Any]) -> str:
    """A claim's verdict with each pair's effect and interval, for the side-by-side table."""
    if claim["kind"] == "counts":
        cells = [_counts_cell(label, v) for label, v in claim["counts"].items()]
    else:
        cells = [f"{_pair_name(row)}: {_effect_cell(row)}" for row in claim["pairs"]]
    return f"**{claim['verdict']}**<br>" + "<br>".join(cells)


def _per_design_table(report: Mapping[str, Any], second: tuple[str, str], cell: Callable[[Mapping[str, Any]], str]) -> str:
    """One row per claim, one column per design: ``second`` names the second column and its claim key, ``cell``
    gives a design's cell for a claim."""
    designs = [d for d in DESIGNS if d in report["designs"]]
    if not designs:
        return "No RMPC controller in the records: no claim to judge."
    by_design = {d: {c["id"]: c for c in report["designs"][d]["claims"]} for d in designs}
    title, key = second
    lines = [
        f"| paper's claim | {title} | " + " | ".join(f"`{d}` design" for d in designs) + " |",
        "| --- | --- | " + " | ".join("---" for _ in designs) + " |",
    ]
    for claim_id, claim in by_design[designs[0]].items():
        cells = [cell(by_design[d][claim_id]) if claim_id in by_design[d] else "n/a" for d in designs]
        lines.append(f"| {claim['claim']} | {claim[key]} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def claims_side_by_side(report: Mapping[str, Any]) -> str:
    """The verdicts of both designs side by side (claim, rule, one column per design: verdict, effects [CI])."""
    return _per_design_table(report, ("metric and rule", "rule"), _verdict_cell)


def claims_verdicts(report: Mapping[str, Any]) -> str:
    """Each claim's verdict per design, one column per design (the README's short form of :func:`claims_side_by_side`)."""
    return _per_design_table(report, ("measured by", "metric"), lambda claim: str(claim["verdict"]))


def claims_markdown(report: Mapping[str, Any] | Sequence[Record]) -> str:
    """One markdown table per design (claim, metric and rule, pair, effect [CI], p, n, verdict) for ``summary.md``.

    :param report: a :func:`claims_report`, or the records to compute it from
    """
    if not isinstance(report, Mapping):
        report = claims_report(report)
    method = report["method"]
    lines = [
        f"Paired episodes (same scenario, mu, seed); effect = mean paired difference a - b, or geometric-mean ratio "
        f"a / b; 95% percentile-bootstrap CI ({method['bootstrap']['resamples']} resamples, seed "
        f"{method['bootstrap']['seed']}); p = two-sided Wilcoxon signed-rank (zero_method "
        f"`{method['test']['zero_method']}`; all differences zero: p = 1); n = pairs; at least "
        f"{method['min_pairs']} pairs for a verdict. Same content in `{CLAIMS_FILE}`."
    ]
    if not report["designs"]:
        lines += ["", "No RMPC controller in the records: no claim to judge."]
    for design, block in report["designs"].items():
        lines += ["", f"### Design `{design}`", "", *_design_markdown(block)]
    return "\n".join(lines)

"""The paper's claims, re-derived from benchmark records by stated rules.

Each claim of the paper's case study (Table I and Section VI-B) is a :class:`Claim`: the
paper's words, the metric that measures it, a rule that decides the verdict from the
records, and the figures the rule used. Verdicts are ``reproduced``, ``not reproduced``
or ``n/a`` (the records lack the controllers or scenarios the claim needs). Means are
over the episodes of a (controller, scenario) group, every ``mu`` and seed pooled.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from benchmarks.records import EpisodeRecord

__all__ = ["PAPER_TABLE_I_MS", "Claim", "claims_markdown", "paper_claims"]

PAPER_TABLE_I_MS: dict[str, float] = {"offline": 1.16, "offset-offline": 1.37, "offline-no-am": 1.14, "online": 1840.0}
"""The paper's Table I: average computation time per step (ms)."""

BASELINES = ("offset-offline", "offline-no-am")
"""The two offline baselines the paper says track better in normal driving and violate inputs otherwise."""

PROPOSED = ("offline", "online")
"""The paper's method and the online RMPC it is compared with."""

SIMILAR_TRACKING = 1.25
"""``offline`` tracks "about as well as" ``online`` if its RMS e_y is at most this factor above."""

VIBRATION_METRICS: tuple[tuple[str, str], ...] = (
    ("steering_angle_cmd_tv_rad", "total variation of the commanded angle [rad]"),
    ("steering_rate_cmd_rms_above_2hz_radps", "RMS of the commanded rate above 2 Hz [rad/s]"),
    ("steering_rate_cmd_reversals_db0.001", "sign reversals of the commanded rate"),
)


@dataclass(frozen=True)
class Claim:
    """One claim of the paper and our verdict on it.

    :param claim: the paper's claim, in short
    :param metric: what measures it here, and the rule that decides the verdict
    :param figures: our figures, as text
    :param verdict: ``"reproduced"``, ``"not reproduced"`` or ``"n/a"``
    """

    claim: str
    metric: str
    figures: str
    verdict: str


def _mean(records: Sequence[EpisodeRecord], controller: str, scenarios: Sequence[str], key: str) -> float:
    values = [
        float(value)
        for r in records
        if r["controller"] == controller and r["scenario"] in scenarios
        if (m := r.get("metrics")) is not None and (value := m.get(key)) is not None
    ]
    finite = [v for v in values if math.isfinite(v)]
    return sum(finite) / len(finite) if finite else math.nan


def _verdict(ok: bool | None) -> str:
    return "n/a" if ok is None else ("reproduced" if ok else "not reproduced")


def _all_finite(values: Sequence[float]) -> bool:
    return all(math.isfinite(v) for v in values)


def _timing_claim(records: Sequence[EpisodeRecord]) -> Claim:
    ours = {
        name: _mean(records, name, ("normal", "aggressive", "unexpected"), "tracker_time_mean_ms") for name in PAPER_TABLE_I_MS
    }
    ok: bool | None = None
    if _all_finite(list(ours.values())):
        offline_family = [ours[n] for n in ("offline", "offset-offline", "offline-no-am")]
        ok = max(offline_family) <= 2.0 * min(offline_family) and ours["online"] >= 100.0 * ours["offline"]
    figures = ", ".join(f"{n} {v:.3g} ms (paper {PAPER_TABLE_I_MS[n]:g})" for n, v in ours.items())
    if math.isfinite(ours["online"]) and math.isfinite(ours["offline"]) and ours["offline"] > 0:
        figures += (
            f"; online / offline = {ours['online'] / ours['offline']:.0f}x "
            f"(paper {PAPER_TABLE_I_MS['online'] / PAPER_TABLE_I_MS['offline']:.0f}x)"
        )
    return Claim(
        "Table I: the three offline RMPCs cost about the same, the online RMPC orders of magnitude more",
        "mean tracker time per step; rule: offline family within 2x of each other and online >= 100x offline",
        figures,
        _verdict(ok),
    )


def _similar_tracking_claim(records: Sequence[EpisodeRecord]) -> Claim:
    off, on = (_mean(records, n, ("normal",), "rms_e_y") for n in ("offline", "online"))
    ok = off <= SIMILAR_TRACKING * on if _all_finite([off, on]) else None
    return Claim(
        "normal driving: the proposed offline RMPC tracks about as well as the online RMPC",
        f"RMS e_y in normal; rule: offline <= {SIMILAR_TRACKING:g} x online",
        f"offline {off:.4f} m, online {on:.4f} m",
        _verdict(ok),
    )


def _better_tracking_claim(records: Sequence[EpisodeRecord]) -> Claim:
    values = {n: _mean(records, n, ("normal",), "rms_e_y") for n in (*BASELINES, *PROPOSED)}
    ok = max(values[b] for b in BASELINES) < min(values[p] for p in PROPOSED) if _all_finite(list(values.values())) else None
    return Claim(
        "normal driving: offset-offline and offline w/o AM track better than offline and online",
        "RMS e_y in normal; rule: both baselines below both offline and online",
        ", ".join(f"{n} {v:.4f} m" for n, v in values.items()),
        _verdict(ok),
    )


def _input_violation_claim(records: Sequence[EpisodeRecord]) -> Claim:
    hard = ("aggressive", "unexpected")
    steps = {n: _mean(records, n, hard, "rate_limit_steps") for n in (*BASELINES, *PROPOSED)}
    ok = None
    if _all_finite(list(steps.values())):
        ok = all(steps[b] > 0 for b in BASELINES) and all(steps[p] == 0 for p in PROPOSED)
    return Claim(
        "aggressive and unexpected: offset-offline and w/o AM violate the input (rate) constraint, offline and online do not",
        "steps per episode whose command asked for more than the rate limit over the control period; "
        "rule: > 0 for both baselines and 0 for offline and online",
        ", ".join(f"{n} {v:.2f}" for n, v in steps.items()),
        _verdict(ok),
    )


def _vibration_claims(records: Sequence[EpisodeRecord]) -> list[Claim]:
    hard = ("aggressive", "unexpected")
    claims = []
    for key, title in VIBRATION_METRICS:
        values = {n: _mean(records, n, hard, key) for n in (*BASELINES, *PROPOSED)}
        ok = (
            max(values[p] for p in PROPOSED) < min(values[b] for b in BASELINES)
            if _all_finite(list(values.values()))
            else None
        )
        claims.append(
            Claim(
                "aggressive and unexpected: offline and online vibrate less than offset-offline and w/o AM",
                f"{title}; rule: offline and online both below both baselines",
                ", ".join(f"{n} {v:.4g}" for n, v in values.items()),
                _verdict(ok),
            )
        )
    return claims


def _no_crash_claim(records: Sequence[EpisodeRecord]) -> Claim:
    rmpc = (*PROPOSED, *BASELINES)
    group = [r for r in records if r["controller"] in rmpc]
    failed = [r for r in group if r.get("metrics") is None]
    crashes = [r for r in group if (m := r.get("metrics")) is not None and (m.get("collision") or m.get("offroad"))]
    ok = None if not group else (not crashes and not failed)
    return Claim(
        "every RMPC variant avoids collisions in every scenario",
        "episodes with a collision or leaving the road, RMPC variants, every scenario and mu",
        f"{len(crashes)} of {len(group)} episodes ({len(failed)} failed to run)",
        _verdict(ok),
    )


CLAIMS: tuple[Callable[[Sequence[EpisodeRecord]], Claim | list[Claim]], ...] = (
    _timing_claim,
    _similar_tracking_claim,
    _better_tracking_claim,
    _input_violation_claim,
    _vibration_claims,
    _no_crash_claim,
)


def paper_claims(records: Sequence[EpisodeRecord]) -> list[Claim]:
    """Every claim with our figures and verdict, in the paper's order."""
    out: list[Claim] = []
    for make in CLAIMS:
        made = make(records)
        out.extend(made if isinstance(made, list) else [made])
    return out


def claims_markdown(records: Sequence[EpisodeRecord]) -> str:
    """The claims as a markdown table: claim, metric and rule, our figures, verdict."""
    lines = ["| paper's claim | metric and rule | our figures | verdict |", "| --- | --- | --- | --- |"]
    lines += [f"| {c.claim} | {c.metric} | {c.figures} | {c.verdict} |" for c in paper_claims(records)]
    return "\n".join(lines)

"""The ``deviations`` region of ``docs/deviations.md``: every difference between the two designs with its measured
effect, the planner's re-anchoring and the trackers' own clipping, from committed records.

Sources: :data:`controllers.rmpc.designs.DESIGN_DIFFERENCES` (what and why), the design ablation
(``results/studies/design_ablation/ablation.json``, :mod:`benchmarks.studies.design_ablation`: the effect of each
difference alone) and the claims run (re-anchorings and input requests per controller).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from benchmarks.docs.common import STUDIES_DIR
from benchmarks.records import EpisodeRecord
from benchmarks.statistics import ordered
from controllers.base import REPORT_ORDER
from controllers.rmpc.designs import DESIGN_DIFFERENCES
from rmpc_env.spec import SCENARIOS

__all__ = ["ABLATION_FILE", "DEVIATIONS_REGION", "deviations_region"]

DEVIATIONS_REGION = "deviations"
"""The region's marker name in ``docs/deviations.md``."""

ABLATION_FILE = f"{STUDIES_DIR}/design_ablation/ablation.json"
"""The design ablation's output, relative to the repository root."""

_EFFECT_METRICS = ("rms_e_y", "max_e_y", "steering_rate_cmd_rms_above_2hz_radps")


def _effect(row: Mapping[str, Any] | None) -> str:
    if row is None or row.get("effect") is None:
        return "n/a"
    return f"{row['effect']:+.3g} [{row['ci_low']:+.3g}, {row['ci_high']:+.3g}]"


def _ablation_table(ablation: Mapping[str, Any]) -> list[str]:
    rows = {(r["variant"], r["metric"]): r for r in ablation["rows"]}
    run = ablation["run"]
    lines = [
        f"Effect of each difference alone on `offline`: the paper design with that one option at the project's value, "
        f"minus the paper design, paired over {', '.join(run['scenarios'])} x mu {', '.join(map(str, run['mu']))} x "
        f"seeds {run['seeds'][0]}-{run['seeds'][-1]} (held out: {run['held_out']}); mean difference [bootstrap 95% CI]; "
        "negative is better for all three metrics.",
        "",
        "| option | trackers | paper design | project design | why | RMS e_y [m] | max e_y [m] | rate RMS > 2 Hz [rad/s] |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for d in DESIGN_DIFFERENCES:
        variant = f"paper + {d.option}"
        effects = " | ".join(_effect(rows.get((variant, m))) if "offline" in d.trackers else "n/a" for m in _EFFECT_METRICS)
        lines.append(f"| `{d.option}` | {', '.join(d.trackers)} | {d.paper} | {d.project} | {d.why} | {effects} |")
    effects = " | ".join(_effect(rows.get(("project", m))) for m in _EFFECT_METRICS)
    lines.append(f"| all of them | offline | | | the project design minus the paper design | {effects} |")
    return lines


def _mean(values: Sequence[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return sum(finite) / len(finite) if finite else math.nan


def _by_controller(records: Sequence[EpisodeRecord]) -> dict[str, list[dict[str, Any]]]:
    """The finished episodes' metrics per controller label."""
    out: dict[str, list[dict[str, Any]]] = {}
    for r in records:
        if (metrics := r.get("metrics")) is not None:
            out.setdefault(str(r["controller"]), []).append({"scenario": r["scenario"], **metrics})
    return {label: out[label] for label in ordered(list(out), REPORT_ORDER)}


def _reanchor_table(records: Sequence[EpisodeRecord], ablation: Mapping[str, Any]) -> list[str]:
    groups = _by_controller(records)
    lines = [
        "Re-anchorings of the planner (a replan from the measured state, the ego more than `reinit_threshold_m` or "
        "`reinit_heading_rad` off the previous plan): mean per episode, and the share of episodes with one, per "
        "controller and scenario of the claims run.",
        "",
        "| controller | " + " | ".join(SCENARIOS) + " |",
        "| --- | " + " | ".join("---" for _ in SCENARIOS) + " |",
    ]
    for label, group in groups.items():
        cells = []
        for scenario in SCENARIOS:
            values = [float(r.get("planner_reanchors", math.nan)) for r in group if r["scenario"] == scenario]
            known = [v for v in values if math.isfinite(v)]
            share = sum(v > 0 for v in known) / len(known) if known else math.nan
            cells.append(f"{_mean(values):.2f} ({share:.0%})" if known else "n/a")
        lines.append(f"| `{label}` | " + " | ".join(cells) + " |")
    rows = {(r["variant"], r["metric"]): r for r in ablation["rows"]}
    lines += ["", "`offline` without re-anchoring minus with it, on the ablation's episodes:", ""]
    for design in ("paper", "project"):
        variant = f"{design}, no re-anchoring"
        lines.append(
            f"- {design} design: max e_y {_effect(rows.get((variant, 'max_e_y')))} m, RMS e_y "
            f"{_effect(rows.get((variant, 'rms_e_y')))} m, smallest clearance "
            f"{_effect(rows.get((variant, 'min_distance_m')))} m, re-anchorings per episode "
            f"{_effect(rows.get((variant, 'planner_reanchors')))}."
        )
    return lines


def _clipping_table(records: Sequence[EpisodeRecord]) -> list[str]:
    groups = _by_controller(records)
    lines = [
        "The trackers' own clipping: control steps whose law asked for more than its input limit before the tracker "
        "clipped it (`input_request_over_limit_steps`), against the env's per-period flag of a command over the rate "
        "limit (`rate_limit_steps`), summed over the claims run's episodes.",
        "",
        "| controller | episodes | with a request over the limit | request steps over the limit | env rate-flag steps |",
        "| --- | --- | --- | --- | --- |",
    ]
    for label, group in groups.items():
        requests = [r.get("input_request_over_limit_steps") for r in group]
        known = [float(v) for v in requests if v is not None and math.isfinite(float(v))]
        flags = sum(float(r.get("rate_limit_steps", 0)) for r in group)
        over = f"{sum(v > 0 for v in known)}" if known else "n/a"
        steps = f"{sum(known):.0f}" if known else "n/a"
        lines.append(f"| `{label}` | {len(group)} | {over} | {steps} | {flags:.0f} |")
    return lines


def deviations_region(root: Path, claims_records: Sequence[EpisodeRecord]) -> str:
    """The region's markdown from the ablation file under ``root`` and the claims run's records.

    :raises FileNotFoundError: the ablation's output is not committed
    """
    path = root / ABLATION_FILE
    if not path.exists():
        raise FileNotFoundError(f"{ABLATION_FILE} is missing: run `python -m benchmarks.studies.design_ablation`")
    ablation = json.loads(path.read_text(encoding="utf-8"))
    lines = [
        "### The project design against the paper design",
        "",
        *_ablation_table(ablation),
        "",
        "### Re-anchoring of the planner",
        "",
        *_reanchor_table(claims_records, ablation),
        "",
        "### The trackers' own clipping",
        "",
        *_clipping_table(claims_records),
    ]
    return "\n".join(lines)

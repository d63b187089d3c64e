"""The measured effect of each difference between the paper and project designs of ``offline``, and of the planner's
re-anchoring: ``python -m benchmarks.studies.design_ablation [--seeds ...] [--workers 2] [--out DIR]``.

Variants of ``offline``, each run on the same episodes (every scenario and mu, held-out seeds):

- ``paper``: the paper design (:func:`controllers.rmpc.designs.design_options`);
- ``paper + <option>``: the paper design with one option of
  :data:`~controllers.rmpc.designs.DESIGN_DIFFERENCES` at the project's value;
- ``project``: the project design (the default);
- ``paper, no re-anchoring`` and ``project, no re-anchoring``: either design with the planner never replanning from
  the measured state (``reinit_threshold_m`` and ``reinit_heading_rad`` out of reach).

Each variant against its reference (``paper`` for the single changes, ``project`` and the paper design without re-
anchoring; ``project`` for the project design without it) is judged like the claims (:mod:`benchmarks.claims`): the
paired mean difference of a metric, its bootstrap 95% interval and the Wilcoxon signed-rank p-value. The records go
to ``OUT/episodes.jsonl`` (resumed), the table to ``OUT/summary.md`` and ``OUT/ablation.json``."""

from __future__ import annotations

import argparse
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from benchmarks.claims import bootstrap_mean_ci, paired_values, signed_rank_p
from benchmarks.executors import make_executor
from benchmarks.harness import EpisodeTask, run_sweep
from benchmarks.records import EpisodeRecord, ResultsStore
from controllers.agents import AgentSpec
from controllers.rmpc.designs import DESIGN_DIFFERENCES, design_options
from rmpc_env.seeds import CLAIMS_SEEDS, held_out
from rmpc_env.spec import ROAD_MUS, SCENARIOS

__all__ = ["ABLATION_METRICS", "NO_REANCHOR", "ablation_rows", "variants"]

NO_REANCHOR: dict[str, float] = {"reinit_threshold_m": 1e3, "reinit_heading_rad": 1e3}
"""Planner options under which it never replans from the measured state."""

ABLATION_METRICS: tuple[tuple[str, str], ...] = (
    ("rms_e_y", "RMS e_y [m]"),
    ("max_e_y", "max e_y [m]"),
    ("steering_rate_cmd_rms_above_2hz_radps", "rate RMS above 2 Hz [rad/s]"),
    ("min_distance_m", "smallest clearance [m]"),
    ("planner_reanchors", "re-anchorings per episode"),
)
"""The metrics of the table (lower is better, but the clearance)."""


def variants() -> dict[str, tuple[dict[str, Any], str | None]]:
    """``label -> (controller options, reference label)`` of every variant (the references have ``None``)."""
    paper = design_options("offline", "paper")
    out: dict[str, tuple[dict[str, Any], str | None]] = {"paper": (dict(paper), None)}
    for difference in DESIGN_DIFFERENCES:
        if "offline" not in difference.trackers:
            continue
        options = {key: value for key, value in paper.items() if key != difference.option}
        if difference.option == "table_design":
            options.pop("table_cornering", None)  # the visited design takes no cornering ladder
        out[f"paper + {difference.option}"] = (options, "paper")
    out["project"] = ({}, "paper")
    out["paper, no re-anchoring"] = (dict(paper) | NO_REANCHOR, "paper")
    out["project, no re-anchoring"] = (dict(NO_REANCHOR), "project")
    return out


def _label(name: str) -> str:
    """A record label for a variant: ``ablation.paper+interpolate``."""
    return "ablation." + name.replace(" + ", "+").replace(", ", ".").replace(" ", "-")


def ablation_rows(records: Sequence[EpisodeRecord]) -> list[dict[str, Any]]:
    """One row per variant with a reference and metric: effect (variant - reference), interval, p, pairs."""
    by_label: dict[str, list[EpisodeRecord]] = {}
    for record in records:
        by_label.setdefault(str(record["controller"]), []).append(record)
    rows = []
    for name, (_, reference) in variants().items():
        if reference is None:
            continue
        a, b = by_label.get(_label(name), []), by_label.get(_label(reference), [])
        for metric, title in ABLATION_METRICS:
            _, x, y, unpaired = paired_values(a, b, metric, SCENARIOS)
            row: dict[str, Any] = {"variant": name, "reference": reference, "metric": metric, "title": title}
            row |= {"n_pairs": int(x.size), "n_unpaired": unpaired}
            if x.size:
                d = x - y
                low, high = bootstrap_mean_ci(d)
                row |= {
                    "variant_mean": float(x.mean()),
                    "reference_mean": float(y.mean()),
                    "effect": float(d.mean()),
                    "ci_low": low,
                    "ci_high": high,
                    "p_value": signed_rank_p(d),
                }
            rows.append(row)
    return rows


def ablation_markdown(rows: Sequence[Mapping[str, Any]], run: Mapping[str, Any]) -> str:
    """The rows as markdown: one table per metric."""
    lines = [
        "# The designs' differences, one at a time",
        "",
        f"Made by `python -m benchmarks.studies.design_ablation` on `offline`: scenarios {', '.join(run['scenarios'])}, "
        f"mu {', '.join(map(str, run['mu']))}, seeds {run['seeds'][0]}-{run['seeds'][-1]} (held out: {run['held_out']}). "
        "Effect = variant minus reference, paired by (scenario, mu, seed), with its bootstrap 95% interval "
        "and the Wilcoxon signed-rank p-value.",
    ]
    for metric, title in ABLATION_METRICS:
        lines += ["", f"## {title}", ""]
        lines += ["| variant | reference | variant mean | reference mean | effect [95% CI] | p | pairs |"]
        lines.append("| --- | --- | --- | --- | --- | --- | --- |")
        for r in rows:
            if r["metric"] != metric or "effect" not in r:
                continue
            lines.append(
                f"| {r['variant']} | {r['reference']} | {r['variant_mean']:.4g} | {r['reference_mean']:.4g} | "
                f"{r['effect']:+.4g} [{r['ci_low']:+.4g}, {r['ci_high']:+.4g}] | {r['p_value']:.2g} | {r['n_pairs']} |"
            )
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.studies.design_ablation", description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=list(CLAIMS_SEEDS[:10]))
    parser.add_argument("--mu", type=float, nargs="+", default=list(ROAD_MUS))
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("results") / "studies" / "design_ablation")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    tasks = [
        EpisodeTask(
            controller=_label(name),
            scenario=scenario,
            mu=float(mu),
            seed=int(seed),
            env_config={"randomize_scenario": True},
            keep_series=False,
            controller_options=options,
            agent=AgentSpec(label=_label(name), source="offline"),
        )
        for name, (options, _) in variants().items()
        for scenario in SCENARIOS
        for mu in args.mu
        for seed in args.seeds
    ]
    store = ResultsStore(args.out / "episodes.jsonl")
    run_sweep(tasks, store, make_executor("local", args.workers, None), progress=not args.no_progress)
    records = store.load()
    run = {"scenarios": list(SCENARIOS), "mu": args.mu, "seeds": args.seeds, "held_out": held_out(args.seeds)}
    rows = ablation_rows(records)
    (args.out / "ablation.json").write_text(json.dumps({"run": run, "rows": rows}, indent=1))
    (args.out / "summary.md").write_text(ablation_markdown(rows, run))
    print(ablation_markdown(rows, run))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

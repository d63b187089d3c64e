"""The pages and the README region written from the committed runs: results, claims, performance."""

from __future__ import annotations

import ast
import json
import math
import os
import re
import shlex
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from benchmarks.claims import claims_markdown, claims_side_by_side, robust_vs_nominal_markdown
from benchmarks.docs.common import (
    ASSET_DIR,
    CITED_STUDIES,
    CLAIMS_RUNS,
    HEADLINE_RUN,
    REGENERATE,
    RESULTS_DIR,
    RUN_NOTES,
    RUN_ORDER,
    RUN_TITLES,
    STUDIES_DIR,
    STUDY_MODES,
    STUDY_OUTPUTS,
    SUBFOLDER_PAGE_ORDER,
    Generated,
    demote,
    ms_text,
    seeds_text,
)
from benchmarks.records import SCENARIO_FILE_PREFIX, EpisodeRecord
from benchmarks.report import (
    RUN_FILE,
    clearance_table,
    comparison_table,
    load_results,
    markdown_table,
    ordered,
    pooled_statistic,
    timing_table,
)
from benchmarks.studies.output import load_text, render_output
from benchmarks.tables import recorded_scenes_table, timing_rows_table
from rmpc_env.spec import SCENARIOS

__all__ = [
    "Run",
    "claims_run",
    "claims_values",
    "headline_region",
    "headline_table",
    "load_runs",
    "performance_values",
    "results_values",
    "run_command",
    "timing_markdown",
]


@dataclass(frozen=True)
class Run:
    """A committed run: ``name`` is its folder relative to ``results/`` (e.g. ``speed/speed15``)."""

    name: str
    path: Path
    records: list[EpisodeRecord]
    info: dict[str, Any]


def load_runs(root: Path) -> list[Run]:
    """Every folder of ``results/`` with a ``run.json`` and records, sorted by name (symbolic links followed)."""
    base = root / RESULTS_DIR
    runs = []
    folders = sorted(Path(path) for path, _dirs, files in os.walk(base, followlinks=True) if RUN_FILE in files)
    for folder in folders:
        records, info = load_results(folder)
        runs.append(Run(folder.relative_to(base).as_posix(), folder, records, info))
    return runs


def _group_key(name: str) -> tuple[int, int, list[tuple[int, float, str]]]:
    """Order of the runs: :data:`RUN_ORDER` of the top folder, then shallower first, then numbers by value
    (``speed10`` before ``speed12.5``)."""
    top = name.split("/")[0]
    chunks = [(0, float(part), "") if re.fullmatch(r"\d+(\.\d+)?", part) else (1, 0.0, part) for part in _CHUNKS.findall(name)]
    return (RUN_ORDER.index(top) if top in RUN_ORDER else len(RUN_ORDER), name.count("/"), chunks)


_CHUNKS = re.compile(r"\d+(?:\.\d+)?|[^\d]+")


def _flag_value(value: Any) -> str:
    """A ``--env`` value as the CLI reads it: a string as is, anything else as JSON."""
    if isinstance(value, str):
        return value
    return json.dumps(value)


def run_command(run: Mapping[str, Any], out: str) -> str:
    """The ``rmpc-bench run`` command with every flag that makes the run of ``run.json`` ``run``.

    Flags are given explicitly (a preset's too), so the command does not depend on a preset's
    values; ``--workers`` changes only the wall-clock figures. A ``run.json`` with a ``command``
    string gives that command instead.

    :param out: the results folder (``--out``)
    """
    if isinstance(run.get("command"), str):  # a run.json that records its own command line
        return str(run["command"])
    words = ["rmpc-bench", "run"]
    agents = run.get("agents") or {}
    controllers = []
    for label in run.get("controllers", []):
        agent = agents.get(label)
        source = (agent.get("source_as_given") or agent.get("source")) if isinstance(agent, Mapping) else None
        controllers.append(f"{label}={source}" if source and source != label else label)
    words += ["--controllers", *controllers]
    for label, agent in agents.items():
        if isinstance(agent, Mapping) and agent.get("vecnormalize"):
            words += ["--vecnormalize", f"{label}={agent['vecnormalize']}"]
    files = dict(run.get("scenario_files") or {})
    scenarios = [s for s in run.get("scenarios", []) if s not in files]
    if scenarios or not files:
        words += ["--scenarios", *scenarios]
    if files:
        words += ["--scenario-file", *files.values()]
    words += ["--mu", *(f"{float(mu):g}" for mu in run.get("mu", []))]
    words += ["--seeds", *(str(int(s)) for s in run.get("seeds", []))]
    config = dict(run.get("env_config") or {})
    if config.pop("randomize_scenario", True) is False:
        words.append("--fixed-scenarios")
    if "duration" in config:
        words += ["--duration", _flag_value(config.pop("duration"))]
    for key, value in config.items():
        words += ["--env", f"{key}={_flag_value(value)}"]
    if run.get("quick"):
        words.append("--quick")
    if run.get("series"):
        words += ["--series", str(run["series"])]
    if run.get("estimator"):
        words += ["--estimator", str(run["estimator"])]
    words += ["--workers", str(run.get("workers", 2)), "--out", out]
    return shlex.join(words)


def _run_facts(run: Run) -> str:
    """What the run is, from its ``run.json`` and records, as a markdown list."""
    info = run.info
    records = run.records
    controllers = ordered([r["controller"] for r in records], list(info.get("controllers", [])))
    failed = sum(r.get("status") != "ok" for r in records)
    config = info.get("env_config") or {}
    lines = [
        f"- Controllers: {', '.join(f'`{c}`' for c in controllers)}; scenarios: {', '.join(info.get('scenarios', []))}; "
        f"mu: {', '.join(f'{float(m):g}' for m in info.get('mu', []))}; seeds: {seeds_text(info.get('seeds', []))}.",
        f"- Episodes: {len(records)} ({failed} failed); env config overrides: `{json.dumps(config)}`"
        + (f"; preset `{info['preset']}`" if info.get("preset") else "")
        + f"; per-step series kept: {info.get('series', '?')}.",
    ]
    if info.get("preset"):
        from benchmarks.cli import PRESETS

        preset = PRESETS.get(str(info["preset"]))
        if preset is not None:
            lines.append(f"- Preset `{info['preset']}`: {preset.description}.")
    if info.get("wall_time_s") is not None:
        lines.append(
            f"- Wall time of the run: {float(info['wall_time_s']):.0f} s with {info.get('workers', '?')} workers "
            f"(executor {info.get('executor', '?')}) on the machine that made it."
        )
    designs = sorted({str(d) for r in records if (d := r.get("design")) is not None})
    if designs:
        lines.append(f"- Designs: {', '.join(f'`{d}`' for d in designs)}.")
    return "\n".join(lines)


def _figures(root: Path, run: Run, generated: Generated) -> list[str]:
    """Copy the run's PNGs and summary into :data:`ASSET_DIR` and return the markdown that embeds them."""
    target = f"{ASSET_DIR}/{run.name}"
    lines: list[str] = []
    summary = run.path / "summary.md"
    if summary.exists():
        generated.texts[f"{target}/summary.md"] = summary.read_text(encoding="utf-8")
    for png in sorted(run.path.glob("*.png"), key=_figure_key):
        generated.copies[f"{target}/{png.name}"] = png
        kind, _, scenario = png.stem.partition("_")
        title = FIGURE_TITLES.get(png.stem) or FIGURE_TITLES.get(kind, png.stem.replace("_", " "))
        named = scenario in SCENARIOS or scenario.startswith(SCENARIO_FILE_PREFIX)
        caption = f"{title}, scenario {scenario}" if kind in FIGURE_TITLES and named else title
        lines.append(f"![{run.name}: {caption}](assets/results/{run.name}/{png.name})")
        lines.append(f"*{caption}*")
    return lines


FIGURE_TITLES: dict[str, str] = {
    "steering": "Steering angle and rate against time (paper Figs. 3, 5, 7)",
    "errors": "Tracking errors against time (paper Figs. 4, 6, 8)",
    "paths": "x-y paths over the APF potential",
    "distributions": "Per-episode distributions of RMS / max e_y, smallest clearance and step time per controller",
}
"""Captions of the report's figures, by file stem or by its part before ``_<scenario>``."""


def _figure_key(png: Path) -> tuple[int, int, str]:
    """Per scenario (the paper's order) steering, errors, paths; then the others."""
    kind, _, scenario = png.stem.partition("_")
    kinds = ("steering", "errors", "paths")
    if kind in kinds and scenario in SCENARIOS:
        return (SCENARIOS.index(scenario), kinds.index(kind), png.name)
    return (len(SCENARIOS), 0, png.name)


def _page_rank(relative: str) -> tuple[int, str]:
    """Sort key of a subfolder page's path in its run: :data:`SUBFOLDER_PAGE_ORDER` first, then by path."""
    order = SUBFOLDER_PAGE_ORDER
    return (order.index(relative) if relative in order else len(order), relative)


def _extra_pages(run: Run, generated: Generated) -> list[str]:
    """Markdown outputs in the run's subfolders (e.g. ``training/training.md``), embedded with their PNGs; other
    markdown files of the run's folder (e.g. ``rmpc-bench compare`` tables), copied and linked."""
    parts: list[str] = []
    for page in sorted(run.path.glob("*/*.md"), key=lambda page: _page_rank(page.relative_to(run.path).as_posix())):
        sub = page.parent.relative_to(run.path).as_posix()
        text = page.read_text(encoding="utf-8")
        for png in sorted(page.parent.glob("*.png")):
            destination = f"{ASSET_DIR}/{run.name}/{sub}/{png.name}"
            generated.copies[destination] = png
            text = re.sub(rf"\]\(({re.escape(png.name)})\)", f"](assets/results/{run.name}/{sub}/{png.name})", text)
            if f"assets/results/{run.name}/{sub}/{png.name}" not in text:
                text += f"\n\n![{png.stem.replace('_', ' ')}](assets/results/{run.name}/{sub}/{png.name})"
        parts += ["", f"From `results/{run.name}/{sub}/{page.name}`:", "", demote(text.strip(), 2)]
    linked = []
    for page in sorted(run.path.glob("*.md")):
        if page.name == "summary.md":
            continue
        text = page.read_text(encoding="utf-8")
        generated.texts[f"{ASSET_DIR}/{run.name}/{page.name}"] = text
        title = next((line.lstrip("# ").strip() for line in text.splitlines() if line.startswith("# ")), page.stem)
        counts = next((line.strip() for line in text.splitlines() if re.match(r"\d+ metrics compared", line)), "")
        linked.append(f"- [{title}](assets/results/{run.name}/{page.name})" + (f": {counts}" if counts else ""))
    if linked:
        parts += ["", f"Other outputs in `results/{run.name}/`:", "", *linked]
    return parts


def timing_markdown(records: Sequence[EpisodeRecord]) -> str:
    """:func:`benchmarks.report.timing_table` as markdown (avg / p99 / max ms per part, :func:`ms_text`)."""
    return timing_rows_table(records, ms_text)


def _headline_line(run: Run) -> str:
    """Per controller, over every episode of the run: success rate, collisions and the smallest clearance."""
    cells = []
    for controller in ordered([r["controller"] for r in run.records], list(run.info.get("controllers", []))):
        group = [r for r in run.records if r["controller"] == controller]
        success = pooled_statistic(group, "success", "mean")
        collisions = sum(1 for r in group if (m := r.get("metrics")) and m.get("collision"))
        clearance = pooled_statistic(group, "min_distance_m", "min")
        cells.append(
            f"`{controller}` {success:.0%} ({collisions} collision{'s' if collisions != 1 else ''}, smallest clearance "
            f"{clearance:.2f} m)"
            if math.isfinite(success) and math.isfinite(clearance)
            else f"`{controller}` n/a"
        )
    return "**Headline** (success over all its episodes): " + "; ".join(cells) + "."


def _run_section(root: Path, run: Run, generated: Generated) -> str:
    """The results-page section of one run: facts, command, headline, tables, figures."""
    title = RUN_TITLES.get(run.name, run.name)
    parts = [f"## {title}", "", f"Records: `results/{run.name}/` ({len(run.records)} episodes).", ""]
    parts += [_run_facts(run), "", "Regenerate the records (then this page with `" + REGENERATE + "`):", ""]
    parts += ["```bash", run_command(run.info, f"{RESULTS_DIR}/{run.name}"), "```", ""]
    recorded = any("scenario_file" in r for r in run.records)
    note = RUN_NOTES.get(run.name)
    if note and not recorded:
        parts += [note, ""]
    if any(r.get("metrics") for r in run.records):
        parts += [_headline_line(run), ""]
        if recorded:
            parts += ["### Recorded scenes: outcome per file, controller and mu", ""]
            parts += [*([note, ""] if note else []), recorded_scenes_table(run.records), ""]
        parts += ["### Fair comparison (every mu and seed pooled)", "", comparison_table(run.records), ""]
        parts += ["### Success / clearance share / smallest clearance [m] per scenario and mu", ""]
        parts += [clearance_table(run.records), ""]
        parts += ["### Computation time per control step (Table I analogue)", "", timing_markdown(run.records), ""]
    figures = _figures(root, run, generated)
    if figures:
        parts += ["### Figures", "", *(f"{line}\n" for line in figures)]
    if (run.path / "summary.md").exists():
        parts += [f"The full report of this run: [summary](assets/results/{run.name}/summary.md).", ""]
    parts += _extra_pages(run, generated)
    return "\n".join(parts).rstrip("\n") + "\n"


def _sweep_section(root: Path, name: str, runs: Sequence[Run], generated: Generated) -> str:
    """One section for a folder of runs: per run and controller, the pooled outcome figures."""
    title = RUN_TITLES.get(name, name)
    parts = [f"## {title}", ""]
    parts.append(
        f"{len(runs)} runs in `results/{name}/`, {sum(len(r.records) for r in runs)} episodes. Per run and "
        "controller, every scenario, mu and seed pooled: success rate, smallest clearance [m] and largest |e_y| [m] "
        "over the episodes."
    )
    header = ["run", "env config overrides", "controller", "episodes", "success", "smallest clearance [m]", "max e_y [m]"]
    rows = []
    for run in runs:
        config = json.dumps({k: v for k, v in (run.info.get("env_config") or {}).items() if k != "randomize_scenario"})
        for controller in ordered([r["controller"] for r in run.records], list(run.info.get("controllers", []))):
            group = [r for r in run.records if r["controller"] == controller]
            success = pooled_statistic(group, "success", "mean")
            clearance = pooled_statistic(group, "min_distance_m", "min")
            e_y = pooled_statistic(group, "max_e_y", "max")
            rows.append(
                [
                    run.name.removeprefix(f"{name}/"),
                    f"`{config}`",
                    controller,
                    str(len(group)),
                    f"{success:.0%}" if math.isfinite(success) else "n/a",
                    f"{clearance:.2f}" if math.isfinite(clearance) else "n/a",
                    f"{e_y:.3f}" if math.isfinite(e_y) else "n/a",
                ]
            )
    parts += ["", markdown_table(header, rows), "", "Regenerate the records:", "", "```bash"]
    parts += [run_command(run.info, f"{RESULTS_DIR}/{run.name}") for run in runs]
    parts += ["```", ""]
    for run in runs:
        _figures(root, run, generated)
    parts.append(
        "Full reports: "
        + ", ".join(
            f"[{run.name}](assets/results/{run.name}/summary.md)" for run in runs if (run.path / "summary.md").exists()
        )
        + "."
    )
    return "\n".join(parts) + "\n"


def _other_outputs(root: Path, runs: Sequence[Run]) -> str:
    """Committed ``summary.md`` files of ``results/`` folders that hold no run (e.g. mutation testing)."""
    base = root / RESULTS_DIR
    run_tops = {run.name.split("/")[0] for run in runs}
    parts = []
    for summary in sorted(base.glob("*/summary.md")):
        top = summary.parent.name
        if top in run_tops or summary.parent == root / STUDIES_DIR:
            continue
        parts += [f"## `results/{top}/`", "", demote(summary.read_text(encoding="utf-8").strip(), 2), ""]
    return "\n".join(parts)


def results_values(root: Path, runs: Sequence[Run], generated: Generated) -> dict[str, str]:
    """The placeholder values of ``docs/templates/results.md``; copies the runs' figures into ``generated``."""
    groups: dict[str, list[Run]] = {}
    for run in sorted(runs, key=lambda r: _group_key(r.name)):
        groups.setdefault(run.name.split("/")[0], []).append(run)
    sections = []
    for top, members in groups.items():
        if len(members) == 1 and members[0].name == top:
            sections.append(_run_section(root, members[0], generated))
        else:
            sections.append(_sweep_section(root, top, members, generated))
    index = [
        f"- [{RUN_TITLES.get(top, top)}](#{_anchor(RUN_TITLES.get(top, top))}): `results/{top}/`"
        + (f" ({len(members)} runs)" if len(members) > 1 else "")
        for top, members in groups.items()
    ]
    return {
        "run_index": "\n".join(index),
        "runs": "\n".join(sections).rstrip("\n"),
        "other_outputs": _other_outputs(root, runs).rstrip("\n") or "None committed.",
    }


def _anchor(title: str) -> str:
    """The anchor mkdocs' toc extension gives a heading ``title``."""
    slug = re.sub(r"[^\w\s-]", "", title.lower()).strip()
    return re.sub(r"[-\s]+", "-", slug)


def headline_table(records: Sequence[EpisodeRecord], controllers: Sequence[str] = ()) -> str:
    """Controller x scenario: success rate / largest |e_y| (m) / smallest clearance (m), and the tracker's
    average time per step (ms, every step pooled), as markdown.

    :param controllers: the row order (others after, sorted)
    """
    names = ordered([r["controller"] for r in records], list(controllers))
    scenarios = ordered([r["scenario"] for r in records], SCENARIOS)
    tracker = {row["controller"]: row["tracker_mean_ms"] for row in timing_table(records)}
    header = ["controller", *scenarios, "tracker avg [ms]"]
    rows = []
    for name in names:
        cells = [f"`{name}`"]
        for scenario in scenarios:
            group = [r for r in records if r["controller"] == name and r["scenario"] == scenario]
            success = pooled_statistic(group, "success", "mean")
            e_y = pooled_statistic(group, "max_e_y", "max")
            clearance = pooled_statistic(group, "min_distance_m", "min")
            cells.append(
                " / ".join(
                    [
                        f"{success:.0%}" if math.isfinite(success) else "n/a",
                        f"{e_y:.2f}" if math.isfinite(e_y) else "n/a",
                        f"{clearance:.2f}" if math.isfinite(clearance) else "n/a",
                    ]
                )
            )
        cells.append(ms_text(tracker.get(name, math.nan)))
        rows.append(cells)
    return markdown_table(header, rows)


def headline_region(run: Run) -> str:
    """The README's headline region: its note, the cell legend and :func:`headline_table` of ``run``."""
    mus = ", ".join(f"{float(m):g}" for m in run.info.get("mu", []))
    return "\n".join(
        [
            f"<!-- Generated by `{REGENERATE}` from results/{run.name}: do not edit between the markers. -->",
            "",
            f"Cells: success rate / largest abs(e_y) [m] (against the policy's plan; an RL policy's: against a passive "
            f"APF plan) / smallest true-shape clearance [m] over the "
            f"{len(run.records)} episodes of `results/{run.name}` (mu {mus}, seeds {seeds_text(run.info.get('seeds', []))}, "
            "randomized scenarios); tracker avg: time per control step of the tracking law, every step pooled.",
            "",
            headline_table(run.records, run.info.get("controllers", [])),
        ]
    )


STRESS_RUN = "stress"
"""The run of the claims page's robust-against-nominal comparison."""


def claims_run(runs: Mapping[str, Run]) -> Run:
    """The run the claims are judged on: the first of :data:`CLAIMS_RUNS` committed.

    :raises FileNotFoundError: none of them is committed
    """
    chosen = next((runs[name] for name in CLAIMS_RUNS if name in runs), None)
    if chosen is None:
        raise FileNotFoundError(
            f"no committed run to judge the claims on: expected one of {[f'results/{n}' for n in CLAIMS_RUNS]}"
        )
    return chosen


def claims_values(runs: Mapping[str, Run], chosen: Run, report: Mapping[str, Any]) -> dict[str, str]:
    """The placeholder values of ``docs/templates/claims.md``: the claims of ``chosen`` (:func:`claims_run`), whose
    :func:`~benchmarks.claims.claims_report` is ``report``, and the stress run's robust-against-nominal tables."""
    note = (
        ""
        if chosen.name == CLAIMS_RUNS[0]
        else f" (`results/{CLAIMS_RUNS[0]}` is not committed yet; the claims are judged on `results/{chosen.name}`)"
    )
    designs = sorted({str(d) for r in chosen.records if (d := r.get("design")) is not None})
    return {
        "claims_run": f"`results/{chosen.name}`{note}",
        "claims_episodes": str(len(chosen.records)),
        "claims_designs": ", ".join(f"`{d}`" for d in designs)
        if designs
        else "the project's (records without a `design` field)",
        "claims_command": run_command(chosen.info, f"{RESULTS_DIR}/{chosen.name}"),
        "claims_side_by_side": claims_side_by_side(report),
        "stress_robust_vs_nominal": robust_vs_nominal_markdown(runs[STRESS_RUN].records)
        if STRESS_RUN in runs
        else f"`results/{STRESS_RUN}` is not committed.",
        "claims_table": claims_markdown(report),
    }


def _study_block(root: Path, name: str) -> str:
    """A study's committed output with its command and machine, or the command to run when none is committed."""
    data_path = root / STUDIES_DIR / f"{name}.json"
    module, arguments = STUDY_MODES.get(name, (name, ""))
    command = f"python -m benchmarks.studies.{module} {arguments}{' ' if arguments else ''}--out {STUDIES_DIR}/{name}.md"
    if not data_path.exists():
        return f"Not run for these pages. Run it with `{command}`; the page then embeds its output."
    data = json.loads(data_path.read_text(encoding="utf-8"))
    machine = data["machine"]
    lines = [
        f"Output of `{data['command']}` ({float(data['wall_time_s']):.0f} s), on {machine['cpu_count']} cores "
        f"({machine['usable_cores']} usable), {load_text(machine)}; Python {machine['python']}, numpy {machine['numpy']}, "
        f"scipy {machine['scipy']}. Wall-clock figures of a shared machine: compare the ratios measured in the same "
        "run, not the absolute times across machines.",
        "",
    ]
    lines.append(render_output(str(data["output"]), bool(data.get("markdown"))))
    return "\n".join(lines)


def performance_values(root: Path, runs: Mapping[str, Run]) -> dict[str, str]:
    """The placeholder values of ``docs/templates/performance.md``."""
    values: dict[str, str] = {}
    run = runs.get(HEADLINE_RUN)
    if run is None:
        raise FileNotFoundError(f"results/{HEADLINE_RUN} is not committed: the performance page's Table I needs it")
    values["timing_run"] = f"`results/{run.name}`"
    values["timing_workers"] = str(run.info.get("workers", "?"))
    values["timing_table"] = timing_markdown(run.records)
    for name in CITED_STUDIES:
        values[f"study_{name}"] = _study_block(root, name)
    committed = {p.stem for p in (root / STUDIES_DIR).glob("*.json")}
    lines = []
    for script in sorted((root / "benchmarks" / "studies").glob("*.py")):
        if script.stem.startswith("_") or script.stem == "output":
            continue
        doc = ast.get_docstring(ast.parse(script.read_text(encoding="utf-8"))) or ""
        summary = doc.split("\n\n")[0].replace("\n", " ").replace("``", "`")
        outputs = [stem for stem in (script.stem, *(n for n, (m, _) in STUDY_MODES.items() if m == script.stem))]
        where = (
            "output in " + ", ".join(f"`{STUDIES_DIR}/{stem}.md`" for stem in outputs if stem in committed)
            if committed.intersection(outputs)
            else STUDY_OUTPUTS.get(script.stem, f"no output committed in `{STUDIES_DIR}/`")
        )
        lines.append(f"- `python -m benchmarks.studies.{script.stem}`: {summary} ({where})")
    values["study_list"] = "\n".join(lines)
    return values

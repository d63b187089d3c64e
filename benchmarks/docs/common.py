"""Paths, markers, templates and number formats shared by the page generators of :mod:`benchmarks.docs`."""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = [
    "ASSET_DIR",
    "BEGIN_MARKER",
    "CITED_STUDIES",
    "CLAIMS_RUNS",
    "END_MARKER",
    "GENERATED_NOTE",
    "GENERATED_PAGES",
    "HEADLINE_REGION",
    "HEADLINE_RUN",
    "README",
    "REGENERATE",
    "RESULTS_DIR",
    "RUN_NOTES",
    "RUN_ORDER",
    "RUN_TITLES",
    "STUDIES_DIR",
    "STUDY_MODES",
    "STUDY_OUTPUTS",
    "SUBFOLDER_PAGE_ORDER",
    "TEMPLATE_DIR",
    "Generated",
    "cell_text",
    "demote",
    "fill_template",
    "ms_text",
    "number_text",
    "replace_region",
    "seeds_text",
    "value_text",
]

GENERATED_PAGES: tuple[str, ...] = (
    "docs/results.md",
    "docs/claims.md",
    "docs/performance.md",
    "docs/env.md",
    "docs/sensors.md",
)
"""The pages written from ``docs/templates/<name>.md`` (paths relative to the repository root)."""
TEMPLATE_DIR = "docs/templates"
ASSET_DIR = "docs/assets/results"
"""Where the runs' figures and full summaries are copied (one folder per run)."""
RESULTS_DIR = "results"
STUDIES_DIR = "results/studies"
README = "README.md"
HEADLINE_REGION = "headline"
HEADLINE_RUN = "default"
"""The run of the README's headline table and of the performance page's Table I analogue."""
CLAIMS_RUNS: tuple[str, ...] = ("claims", "default")
"""The run the claims page judges: the first of these that is committed."""
BEGIN_MARKER = "<!-- BEGIN GENERATED: {name} -->"
END_MARKER = "<!-- END GENERATED: {name} -->"
REGENERATE = "python -m benchmarks docs"
RUN_TITLES: dict[str, str] = {
    "default": "Default run: every controller on the paper's scenarios",
    "stress": "Stress sweep outside the trackers' design box",
    "claims": "Claims run: the paper's design beside the project's",
    "rl": "RL baseline: every training seed of the recipe, the shipped policy and its safety filter beside the RMPCs",
    "rl-filter": "Safety-filtered RL policy: rl-ppo-filtered beside rl-ppo and offline (default and stress seeds)",
    "baselines": "Table-design baselines",
    "speed": "Speed sweep",
    "commonroad": "Recorded traffic: CommonRoad scenes (NGSIM US-101, German A9)",
    "sensors": "Sensors sweep: noise and latency, with and without the estimator",
}
"""Section titles of the runs (a run not listed is titled by its folder)."""
SUBFOLDER_PAGE_ORDER: tuple[str, ...] = ("verdict/verdict.md", "verdict/failures.md", "training/training.md")
"""Pages of a run's subfolders embedded first, in this order (a verdict before what led to it); the others follow
by path."""
RUN_ORDER: tuple[str, ...] = ("default", "stress", "claims", "rl", "rl-filter", "baselines", "speed", "sensors", "commonroad")
RUN_NOTES: dict[str, str] = {
    "rl": (
        "Held-out seeds (`rmpc_env.seeds.RL_SEEDS`), every scenario and mu. `ppo-seed0`, `ppo-seed1` and `ppo-seed2` "
        "are the policies of `rmpc-train-rl --seed S` with the default recipe for S = 0, 1, 2 (their models, "
        "metadata and learning curves are in `results/rl/seeds/`); `rl-ppo` is the shipped one of them, the "
        "median seed of `rmpc-train-rl`'s own final evaluation by success, then clearance share, then smallest "
        'clearance (seeds the benchmark never uses; the "Median seed" of `results/rl/training/training.md`); '
        "`rl-ppo-filtered` is it behind the safety filter. The verdict below (`results/rl/verdict/verdict.md`, "
        "`python -m benchmarks.studies.rl_verdict`) judges every seed in every cell against a 95% success and "
        "clearance share, and the lane-change time against the RMPCs' paired by seed, with intervals; "
        "`results/rl/verdict/failures.md` (`python -m benchmarks.studies.rl_failures`) drives every failed RL "
        "episode again and says how it ended. `results/rl/recipe-trials/` holds the trials that chose the recipe."
    ),
    "commonroad": (
        "The two files of `tests/data/commonroad/` (BSD-3, from commonroad-io's test data) replayed in the env "
        "(`scenario='commonroad'`, `rmpc_env.commonroad`): the road is the path frame of the ego lane's centre line, "
        "every recorded vehicle follows its recording with its own rectangle (then IDM), the ego starts from the "
        "planning problem's initial state at its recorded speed; success = the goal region of the planning problem "
        "(position, time interval and, where the file gives one, velocity interval) reached, no collision, no off-road. "
        "The ego's speed follows the env's longitudinal layer (`ego_speed_control='idm'`, the default on these scenes, "
        "`rmpc_env.longitudinal`: highway-env's IDM on the leader in its lane), a departure from the paper (docs, "
        "Deviations); the controllers steer and re-schedule their tracker on the ego's speed at every step. The US-101 "
        "scene is NGSIM's congestion: the leader in the ego's lane brakes hard, the lane next to it is occupied, and the "
        "file's goal is the ego's own lanelet at the end at a lower speed, so the ego brakes behind the leader and stays "
        "in its lane. `offset-offline` collides on US-101 at mu 1 (the table gives when): after the V2X warning its "
        "plan turns into the occupied lane on the ego's right at low speed and meets a recorded car there, while on "
        "the same seeds the other controllers' plans keep to their lane. It is the plan that goes there, not a tracking "
        "error: `offset-offline` follows it closely, and the plan's reference yaw rate at that speed takes the tracker "
        "outside its table's outermost ellipsoid. Why the plans part is not established. The A9 goal is its time "
        "interval alone. "
        "`rl-ppo` runs "
        "on neither file, and its error says why: the policy was trained at another speed on the env's 3-lane road, so "
        "it refuses the A9 ego's speed at reset and the US-101 scene's 6 lanes (its `road` observation has another "
        "shape). An episode that did not run names its error."
    ),
}
"""Hand-written notes (no figures) shown above a run's recorded-scenes table."""
CITED_STUDIES: tuple[str, ...] = (
    "controller_speed",
    "planner_speed",
    "env_speed",
    "env_speed_road_users",
    "certificate_margins",
    "lambda_study",
    "rl_speed",
    "filter_level",
)
"""The studies the pages embed (``results/studies/<name>.json``; a missing one shows its command)."""
STUDY_MODES: dict[str, tuple[str, str]] = {"env_speed_road_users": ("env_speed", "--road-users")}
"""Cited outputs that are a mode of another study: output name -> (study module, its arguments)."""
STUDY_OUTPUTS: dict[str, str] = {
    "hero_image": "its output: `docs/assets/unexpected.png`, the README's picture",
    "rl_training": "its output: `results/rl/training/`, on the results page",
    "rl_verdict": "its output: `results/rl/verdict/`, on the results page",
    "rl_failures": "its outputs: `results/rl/verdict/failures.md`, on the results page, and the "
    "`failures.md` of `results/rl/recipe-trials/recipe-1e6-heldout/` and `recipe-1m-margin-heldout/`",
    "visited_directions": "its output: the design directions file of `controllers.rmpc.visited_directions`",
}
"""Where the studies that write elsewhere than ``results/studies/`` keep their output."""
GENERATED_NOTE = (
    "<!-- Generated by `{command}` from {sources}. Do not edit: edit {template} or the code, then run `{command}`. -->"
)


@dataclass
class Generated:
    """What the generator writes: text files and copied binary files.

    :param texts: repository-relative path -> full text (pages, summary copies, README)
    :param copies: repository-relative destination -> source path of a copied file (PNG)
    """

    texts: dict[str, str] = field(default_factory=dict)
    copies: dict[str, Path] = field(default_factory=dict)


_PLACEHOLDER = re.compile(r"\{\{\s*([A-Za-z_][A-Za-z0-9_]*)\s*\}\}")


def fill_template(template: str, values: Mapping[str, str], name: str = "template") -> str:
    """Replace every ``{{ key }}`` of ``template`` by ``values[key]``.

    :param name: the template's name, for the error messages
    :raises ValueError: a placeholder without a value, or a value without a placeholder
    """
    used = set(_PLACEHOLDER.findall(template))
    missing = sorted(used - set(values))
    if missing:
        raise ValueError(f"{name}: no value for placeholder(s) {missing}; the generator provides {sorted(values)}")
    unused = sorted(set(values) - used)
    if unused:
        raise ValueError(f"{name}: the generator provides {unused} but the template has no such placeholder")
    return _PLACEHOLDER.sub(lambda m: values[m.group(1)], template)


def replace_region(text: str, name: str, content: str, where: str = README) -> str:
    """``text`` with the lines between the ``name`` markers replaced by ``content``.

    The markers are :data:`BEGIN_MARKER` and :data:`END_MARKER` with ``{name}`` filled, each on
    its own line, once each, BEGIN first; they stay in the text, with one blank line between each
    marker and ``content``.

    :param where: the file's name, for the error messages
    :raises ValueError: a marker missing, repeated or out of order
    """
    begin, end = BEGIN_MARKER.format(name=name), END_MARKER.format(name=name)
    lines = text.splitlines(keepends=True)
    starts = [i for i, line in enumerate(lines) if line.strip() == begin]
    stops = [i for i, line in enumerate(lines) if line.strip() == end]
    if len(starts) != 1 or len(stops) != 1:
        raise ValueError(
            f"{where} must hold the line {begin!r} once and the line {end!r} once (found {len(starts)} and "
            f"{len(stops)}); put the pair where the generated {name} table goes, then run `{REGENERATE}`"
        )
    if stops[0] < starts[0]:
        raise ValueError(f"{where}: {end!r} comes before {begin!r}")
    body = "\n" + content.strip("\n") + "\n\n"  # blank lines: the content is its own markdown block
    return "".join([*lines[: starts[0] + 1], body, *lines[stops[0] :]])


def number_text(value: float) -> str:
    """A number to 6 significant digits (``-0.3``, ``100000``, ``3.14159``)."""
    return f"{value:.6g}"


def ms_text(value: float) -> str:
    """A time in milliseconds: 3 significant digits, whole numbers from a hundred up; ``n/a`` if not finite."""
    if not math.isfinite(value):
        return "n/a"
    return f"{value:.3g}" if value < 100 else f"{value:.0f}"


def cell_text(text: str) -> str:
    """``text`` safe in a markdown table cell (``|`` escaped)."""
    return text.replace("|", "\\|")


def value_text(value: Any) -> str:
    """A config value as Python writes it (floats to 6 significant digits)."""
    if isinstance(value, float):
        return number_text(value)
    if isinstance(value, tuple):
        return "(" + ", ".join(value_text(v) for v in value) + ")"
    if isinstance(value, list):
        return "[" + ", ".join(value_text(v) for v in value) + "]"
    return repr(value)


def seeds_text(seeds: Sequence[int]) -> str:
    """Seeds as ``0-9`` when consecutive (more than 3), else listed."""
    values = [int(s) for s in seeds]
    if len(values) > 3 and values == list(range(values[0], values[0] + len(values))):
        return f"{values[0]}-{values[-1]}"
    return ", ".join(map(str, values))


def demote(markdown: str, levels: int) -> str:
    """Headings of ``markdown`` moved ``levels`` deeper (outside code blocks)."""
    out, fenced = [], False
    for line in markdown.splitlines():
        if line.startswith("```"):
            fenced = not fenced
        if not fenced and re.match(r"#{1,6} ", line):
            line = "#" * levels + line
        out.append(line)
    return "\n".join(out)

"""How RL policies fail in a benchmark run: each failed episode re-driven and classified.

``python -m benchmarks.studies.rl_failures RUN_DIR LABEL=MODEL [LABEL=MODEL ...] --out FILE``
reads ``RUN_DIR/episodes.jsonl`` (:class:`benchmarks.records.ResultsStore`), takes every episode
of each ``LABEL`` that did not succeed or whose true-shape clearance fell below
:data:`controllers.rl.evaluation.CLEARANCE_THRESHOLD_M`, drives it again with ``MODEL`` (an
``rmpc-train-rl`` zip, :class:`controllers.rl.RLPolicy`) in the record's env
(:func:`benchmarks.harness.make_env` of its scenario, ``mu``, seed, env configuration and
scenario file), and writes a Markdown table of what happened:

- the end: ``collision``, ``off-road (target side)`` / ``off-road (far side)`` (the ego's
  centre past the road edge next to the target lane or the other one), ``no lane change`` or
  ``clearance`` (succeeded with a small clearance);
- the peak ``|psi|`` (rad) and the peak friction share ``|a_y| / (mu g)`` of the episode, the
  ego's smallest distance of its centre to the target lane's outer road edge (m), and the road
  user nearest to the ego (true shapes, :func:`rmpc_env.traffic.clearance`) at the end of the step
  on which the episode's clearance was smallest: ``pedestrian``, ``obstacle`` or ``vehicle``.

A second table gives, from the records alone, every controller's largest friction share per
scenario (``max_lateral_acceleration_mps2 / (mu g)``, the largest over its episodes and ``mu``).

A re-driven episode must end as its record did (same step count, collision, off-road and
success); a mismatch is refused, since the table would then describe another episode. So is a
label without records in the run.
"""

from __future__ import annotations

import argparse
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from benchmarks.harness import EpisodeTask, make_env
from benchmarks.records import ResultsStore
from benchmarks.report import RESULTS_FILE
from benchmarks.studies.rl_verdict import clear_of_road_users, succeeded
from controllers.rl.evaluation import CLEARANCE_THRESHOLD_M
from rmpc_env.plant import friction_share
from rmpc_env.traffic import clearance, kind_of

__all__ = ["Failure", "classify", "failures", "friction_shares", "main", "markdown", "shares_markdown"]


@dataclass(frozen=True)
class Failure:
    """One failed episode, re-driven.

    :param label: the policy's label in the run
    :param scenario: the scenario
    :param mu: road adhesion
    :param seed: episode seed
    :param end: how it ended (see the module docstring)
    :param steps: control steps driven
    :param peak_heading_rad: largest ``|psi|`` (rad)
    :param peak_friction_share: largest ``|a_y| / (mu g)``
    :param target_edge_distance_m: smallest distance of the ego's centre to the road edge beside the target lane (m)
    :param nearest_road_user: ``pedestrian``, ``obstacle`` or ``vehicle``: the road user nearest to the ego
        at the end of the step of the episode's smallest clearance (``-`` without one)
    """

    label: str
    scenario: str
    mu: float
    seed: int
    end: str
    steps: int
    peak_heading_rad: float
    peak_friction_share: float
    target_edge_distance_m: float
    nearest_road_user: str


def _nearest_road_user(env: Any) -> str:
    """The kind of the road user nearest to the ego now, by true-shape clearance (``-`` without one)."""
    ego, best, kind = env.vehicle, float("inf"), "-"
    for other in env.road.vehicles + env.road.objects:
        if other is ego or not (other.collidable and other.solid):
            continue
        distance = clearance(SimpleNamespace(vehicles=[other], objects=[]), ego, env.path_frame)
        if distance < best:
            best, kind = distance, kind_of(other).name.lower()
    return kind


def _failed(record: Mapping[str, Any]) -> bool:
    """An ``ok`` record that did not succeed or came closer than the clearance threshold."""
    return record.get("status") == "ok" and not (succeeded(record) and clear_of_road_users(record))


def classify(record: Mapping[str, Any], policy: Any) -> Failure:
    """Drive ``record``'s episode again with ``policy`` and classify its end.

    :param record: an episode record of a benchmark run
    :param policy: the :class:`controllers.rl.RLPolicy` of the record's controller (its ``path`` is named in errors)
    :raises ValueError: the re-driven episode ends otherwise than the record's (steps, collision,
        off-road or success)
    """
    task = EpisodeTask(
        str(record["controller"]),
        str(record["scenario"]),
        float(record["mu"]),
        int(record["seed"]),
        env_config=record["env_config"],
        keep_series=False,
        scenario_file=record.get("scenario_file"),
    )
    env = make_env(task)  # the env the benchmark drove the episode in
    obs, info = env.reset(seed=task.seed)
    policy.reset(obs, info)
    lane_change: Any = env.unwrapped  # the RmpcLaneChangeEnv
    plant = lane_change.plant
    y_min, y_max = lane_change.road_edges
    target_low = lane_change.target_lane_y < plant.state_tuple[1]
    heading, share, edge, steps = 0.0, 0.0, np.inf, 0
    closest, nearest = np.inf, "-"
    terminated = truncated = False
    while not (terminated or truncated):
        obs, _, terminated, truncated, info = env.step(policy.act(obs))
        steps += 1
        y, psi = plant.state_tuple[1], plant.state_tuple[2]
        heading = max(heading, abs(psi))
        share = max(share, friction_share(info["lateral_acceleration_mps2"], record["mu"]))
        edge = min(edge, y - y_min if target_low else y_max - y)
        if info["min_distance_m"] < closest:
            closest, nearest = info["min_distance_m"], _nearest_road_user(lane_change)
    env.close()
    metrics = record["metrics"]
    again = (steps, bool(info["crashed"]), bool(info["offroad"]), bool(info["is_success"]))
    recorded = (int(metrics["steps"]), bool(metrics["collision"]), bool(metrics["offroad"]), bool(metrics["success"]))
    if again != recorded:
        raise ValueError(
            f"{record['controller']} {record['scenario']} mu {record['mu']} seed {record['seed']}: the re-driven episode "
            f"ran {steps} steps (collision, off-road, success: {again[1:]}), its record {recorded[0]} "
            f"({recorded[1:]}): is {policy.path} the model of that run?"
        )
    if info["crashed"]:
        end = "collision"
    elif info["offroad"]:
        y = plant.state_tuple[1]
        end = "off-road (target side)" if (y < y_min) == target_low else "off-road (far side)"
    elif not info["lane_change_completed"]:
        end = "no lane change"
    else:
        end = "clearance"
    return Failure(
        str(record["controller"]),
        str(record["scenario"]),
        float(record["mu"]),
        int(record["seed"]),
        end,
        steps,
        heading,
        share,
        float(edge),
        nearest,
    )


def failures(records: Sequence[Mapping[str, Any]], models: Mapping[str, str | Path]) -> list[Failure]:
    """Every failed episode of the labels of ``models`` among ``records``, re-driven (:func:`classify`).

    :param records: the episode records of one run
    :param models: each label's model zip (loaded once per label)
    :raises ValueError: a label of ``models`` without records, or a re-driven episode that ends otherwise
        than its record
    """
    from controllers.rl import RLPolicy

    missing = sorted(set(models) - {str(r["controller"]) for r in records})
    if missing:
        raise ValueError(f"the run has no records of {', '.join(missing)}")
    chosen = sorted(
        (r for r in records if r["controller"] in models and _failed(r)),
        key=lambda r: (r["controller"], r["scenario"], -float(r["mu"]), int(r["seed"])),
    )
    policies = {label: RLPolicy(path) for label, path in models.items()}
    return [classify(record, policies[str(record["controller"])]) for record in chosen]


def friction_shares(records: Sequence[Mapping[str, Any]]) -> dict[tuple[str, str], float]:
    """``{(controller, scenario): largest |a_y| / (mu g)}`` over the ``ok`` records."""
    shares: dict[tuple[str, str], float] = {}
    for record in records:
        if record.get("status") != "ok":
            continue
        share = friction_share(record["metrics"]["max_lateral_acceleration_mps2"], record["mu"])
        key = (str(record["controller"]), str(record["scenario"]))
        shares[key] = max(shares.get(key, 0.0), share)
    return shares


def shares_markdown(shares: Mapping[tuple[str, str], float]) -> str:
    """The table of :func:`friction_shares`: a row per controller, a column per scenario."""
    scenarios = sorted({scenario for _, scenario in shares})
    lines = ["| controller | " + " | ".join(scenarios) + " |", "| --- |" + " --- |" * len(scenarios)]
    for controller in sorted({c for c, _ in shares}):
        cells = [f"{shares[(controller, s)]:.2f}" if (controller, s) in shares else "-" for s in scenarios]
        lines.append(f"| {controller} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def markdown(found: Sequence[Failure], models: Mapping[str, str | Path]) -> str:
    """The table of ``found`` and the count of each end per label."""
    lines = [
        "| policy | scenario | mu | seed | end | steps | peak abs psi [rad] | peak abs a_y / (mu g) | "
        "closest to the target-side edge [m] | nearest road user at the smallest clearance |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for f in found:
        lines.append(
            f"| {f.label} | {f.scenario} | {f.mu:g} | {f.seed} | {f.end} | {f.steps} | {f.peak_heading_rad:.2f} | "
            f"{f.peak_friction_share:.2f} | {f.target_edge_distance_m:.2f} | {f.nearest_road_user} |"
        )
    counts = ["", "| policy | failed episodes | ends |", "| --- | --- | --- |"]
    for label in models:
        ends = Counter(f.end for f in found if f.label == label)
        text = ", ".join(f"{end} {n}" for end, n in sorted(ends.items())) or "none"
        counts.append(f"| {label} | {sum(ends.values())} | {text} |")
    return "\n".join(lines + counts) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.studies.rl_failures", description=__doc__.splitlines()[0])
    parser.add_argument("run", help="a benchmark run directory (its episodes.jsonl)")
    parser.add_argument("models", nargs="+", metavar="LABEL=MODEL", help="a policy's label in the run and its model zip")
    parser.add_argument("--out", required=True, help="the Markdown file to write")
    args = parser.parse_args(argv)
    models: dict[str, str] = {}
    for item in args.models:
        label, sep, path = item.partition("=")
        if not sep or not label or not path:
            parser.exit(2, f"error: {item!r} is not LABEL=MODEL\n")
        models[label] = path
    store = Path(args.run) / RESULTS_FILE
    if not store.is_file():
        parser.exit(2, f"error: {store} does not exist (not an rmpc-bench run directory)\n")
    records = ResultsStore(store).load()
    try:
        found = failures(records, models)
    except (FileNotFoundError, ValueError) as error:
        parser.exit(2, f"error: {error}\n")
    command = " ".join(["python -m benchmarks.studies.rl_failures", args.run, *args.models, "--out", args.out])
    text = (
        f"# How the RL policies of `{args.run}` fail\n\nMade by `{command}`: every episode that did not succeed or "
        f"came closer than {CLEARANCE_THRESHOLD_M} m to a road user, driven again with its model.\n\n"
        + markdown(found, models)
        + "\n## Largest friction share per controller and scenario\n\n"
        + "The largest `max_lateral_acceleration_mps2 / (mu g)` over the run's episodes and mu, from the records:\n\n"
        + shares_markdown(friction_shares(records))
    )
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Smallest certificate margin per condition: the shipped offline tables and online solves on the env.

Margins are dimensionless (:mod:`controllers.rmpc.certificate`): ``>= 0`` means the property
holds; a solution is accepted when every margin is ``>= -1e-9`` (round-off).

- Tables: the design of every tracker that uses one (``offline``, ``offset-offline``: the
  augmented table; ``offline-no-am``: the 4-state table), certified by
  :meth:`~controllers.rmpc.offline.OfflineTable.verify`.
- Online: the ``online`` policy driving ``RmpcLaneChange-v0`` (scenarios ``normal``,
  ``aggressive``, ``unexpected``, mu 1.0 then 0.3, seed 0, like the benchmark with
  ``randomize_scenario``) until ``--solves`` LMI solves: the margins of every accepted
  solution, the number of solves the IPM handed to Clarabel and of steps that fell back to the
  last certified gain, and the cost of the certificate per solve.

Run: ``python -m benchmarks.studies.certificate_margins [--solves 1000]``.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np

from benchmarks.studies.output import add_out_argument, start_output
from controllers.rmpc.certificate import worst_by_condition

EPISODES: tuple[tuple[str, float], ...] = tuple((s, mu) for mu in (1.0, 0.3) for s in ("normal", "aggressive", "unexpected"))


@dataclass
class OnlineMargins:
    """What :func:`online_margins` measured.

    :param solves: accepted LMI solves
    :param worst: ``{kind: (condition, smallest margin)}`` over all of them
    :param solver_fallbacks: solves the IPM handed to Clarabel (still certified)
    :param gain_fallbacks: steps whose solve failed: the last certified gain was used
    :param episodes: episodes played
    :param verify_time_s: mean time of one certificate check (s)
    :param solve_time_s: mean time of one solve, certificate included (s)
    """

    solves: int = 0
    worst: dict[str, tuple[str, float]] = field(default_factory=dict)
    solver_fallbacks: int = 0
    gain_fallbacks: int = 0
    episodes: int = 0
    verify_time_s: float = float("nan")
    solve_time_s: float = float("nan")
    failures: list[str] = field(default_factory=list)


def table_margins() -> dict[str, dict[str, tuple[str, float]]]:
    """``{table: {kind: (condition, smallest margin)}}`` for the shipped designs (cached tables)."""
    from controllers.rmpc.trackers import TrackerDesign

    design = TrackerDesign()
    out = {}
    for label, augmented in (("augmented (offline, offset-offline)", True), ("tracking (offline-no-am)", False)):
        table = design.table(augmented)
        margins = table.margins or table.verify(
            design.vertices(augmented), *design.weights(augmented), *design.bounds(augmented)
        )
        out[label] = worst_by_condition(margins)
        out[label]["interpolated pairs"] = (f"{int(table.interpolable.sum())}/{table.size - 1}", float("nan"))
    return out


def online_margins(solves: int = 1000, seed: int = 0) -> OnlineMargins:
    """Drive the env with the ``online`` policy until ``solves`` LMI solves; collect their margins."""
    import controllers
    from benchmarks.harness import EpisodeTask, make_env

    result = OnlineMargins()
    all_margins: dict[str, float] = {}
    solve_times: list[float] = []
    policy = controllers.make("online")
    verify_s = 0.0
    for scenario, mu in EPISODES * 10:
        if result.solves >= solves:
            break
        task = EpisodeTask("online", scenario, mu, seed, env_config={"randomize_scenario": True}, keep_series=False)
        env = make_env(task)
        try:
            obs, info = env.reset(seed=seed)
            policy.reset(obs, info)
            tracker = cast(Any, policy).tracker  # the OnlineTracker designed for this env at reset
            problem = tracker.problem
            result.episodes += 1
            done = False
            while not done and result.solves < solves:
                action = policy.act(obs)
                d = tracker.diagnostics
                if d.get("fallback"):
                    result.gain_fallbacks += 1
                    result.failures.append(str(d.get("status")))
                elif d.get("status") == "optimal":
                    sol = tracker.last_solution
                    result.solves += 1
                    result.solver_fallbacks += d.get("solver_fallback") is not None
                    solve_times.append(float(d["time_s"]))
                    for name, margin in sol.margins.items():
                        all_margins[name] = min(margin, all_margins.get(name, np.inf))
                    x = np.asarray(policy.diagnostics["xi"], dtype=float)
                    norm = float(np.linalg.norm(x))
                    x_solved = x if norm >= tracker.design.min_state_norm else x * (tracker.design.min_state_norm / norm)
                    t0 = time.perf_counter()
                    problem.verify(sol.gamma, sol.Q, sol.Y, x_solved)
                    verify_s += time.perf_counter() - t0
                obs, _reward, terminated, truncated, info = env.step(action)
                done = bool(terminated or truncated)
        finally:
            env.close()
    result.worst = worst_by_condition(all_margins)
    result.verify_time_s = verify_s / max(result.solves, 1)
    result.solve_time_s = float(np.mean(solve_times)) if solve_times else float("nan")
    return result


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--solves", type=int, default=1000)
    add_out_argument(parser)
    args = parser.parse_args(argv)
    output = start_output(args.out, "certificate_margins", argv)
    for label, worst in table_margins().items():
        print(f"table {label}:")
        for kind, (name, margin) in worst.items():
            print(f"  {kind:14s} {margin: .3e}  ({name})" if np.isfinite(margin) else f"  {kind:14s} {name}")
    t0 = time.perf_counter()
    res = online_margins(args.solves)
    print(f"online: {res.solves} certified solves in {res.episodes} episodes ({time.perf_counter() - t0:.0f} s)")
    for kind, (name, margin) in res.worst.items():
        print(f"  {kind:14s} {margin: .3e}  ({name})")
    print(f"  IPM -> Clarabel fallbacks: {res.solver_fallbacks}; steps on the last certified gain: {res.gain_fallbacks}")
    print(f"  per solve: {1e3 * res.solve_time_s:.1f} ms, of which the certificate {1e3 * res.verify_time_s:.2f} ms")
    for failure in res.failures[:5]:
        print(f"  fallback: {failure[:200]}")
    output.finish()


if __name__ == "__main__":
    main()

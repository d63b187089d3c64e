"""Measure the offline tables' visited-state design directions and write them for ``table_design="visited"``.

``python -m benchmarks.studies.visited_directions`` plays, in every speed cell of
:data:`~controllers.rmpc.speed_schedule.SPEED_GRID_MPS` at the cell's middle speed, the ``offline``
policy with the curve design (``table_design="curve"``) on ``unexpected`` episodes at ``mu`` 0.5
(seeds 10-15, randomized: not the seeds of the benchmark's sweeps), collects the tracking-error states
``xi`` (6,) of every control step, and stores per cell the median of ``xi / e_y`` over the states with
``|e_y| >`` the threshold (0.15 m; lowered to 0.10 and 0.05 m while fewer than 20 states pass) in
:data:`controllers.rmpc.visited_directions.DIRECTIONS_FILE`, with the episodes, threshold and count.
"""

from __future__ import annotations

import argparse
import itertools
import json
import subprocess
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.harness import EpisodeTask, play_episode
from controllers.rmpc.speed_schedule import SPEED_GRID_MPS
from controllers.rmpc.trackers import LATERAL_ACCEL_ERROR_WEIGHT, TrackerDesign
from controllers.rmpc.visited_directions import DIRECTIONS_FILE, cell_key

__all__ = ["cell_direction", "main", "visited_states"]

SEEDS: tuple[int, ...] = (10, 11, 12, 13, 14, 15)
THRESHOLDS_M: tuple[float, ...] = (0.15, 0.10, 0.05)
MIN_STATES: int = 20


def visited_states(speed_mps: float, seed: int, scenario: str = "unexpected", mu: float = 0.5) -> np.ndarray:
    """The states ``xi`` (T, 6) the curve-design ``offline`` policy meets in one episode at ``speed_mps``."""
    env_config = {"randomize_scenario": True, "speed": float(speed_mps)}
    task = EpisodeTask(
        "offline", scenario, mu, seed, env_config=env_config, keep_series=False, controller_options={"table_design": "curve"}
    )
    return np.array([np.asarray(policy.diagnostics["xi"], dtype=float) for _env, policy, _info in play_episode(task)])


def cell_direction(cell: tuple[float, float], seeds: Sequence[int] = SEEDS) -> dict[str, Any]:
    """The median ``xi / e_y`` of the cell's visited states with ``|e_y|`` above the threshold (see the module docstring)."""
    speed = 0.5 * (cell[0] + cell[1])
    X = np.concatenate([visited_states(speed, s) for s in seeds])
    for threshold in THRESHOLDS_M:
        big = X[np.abs(X[:, 0]) > threshold]
        if len(big) >= MIN_STATES:
            break
    else:
        raise RuntimeError(f"cell {cell_key(cell)}: fewer than {MIN_STATES} states with |e_y| > {THRESHOLDS_M[-1]} m")
    d = np.median(big / big[:, :1], axis=0)
    d[0] = 1.0
    return {"direction": [float(v) for v in d], "states": len(big), "threshold_m": threshold, "speed_mps": speed}


def _commit() -> str | None:
    """The git commit of the working tree (``None`` outside a git checkout)."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True, cwd=Path(__file__).parent
        )
    except (OSError, subprocess.CalledProcessError):
        return None
    return out.stdout.strip() or None


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DIRECTIONS_FILE, help=f"output JSON (default {DIRECTIONS_FILE})")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument(
        "--missing-only",
        action="store_true",
        help="measure only the cells --out has no direction for, and keep its measured cells as they are "
        "(each new cell records its commit and wall time)",
    )
    args = parser.parse_args(argv)
    if args.missing_only:
        return _add_missing(args.out, args.workers)
    cells = list(itertools.pairwise(SPEED_GRID_MPS))
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        results = list(pool.map(cell_direction, cells))
    data = {
        "meta": {
            "source": "python -m benchmarks.studies.visited_directions",
            "policy": "offline, table_design='curve'",
            "design": {
                "kappa": TrackerDesign.kappa,
                "yaw_ref_decay": TrackerDesign.yaw_ref_decay,
                "lateral_accel_error_weight": LATERAL_ACCEL_ERROR_WEIGHT,
                "table_size": TrackerDesign.table_size,
                "table_start_m": TrackerDesign.table_start_m,
                "table_stop_m": TrackerDesign.table_stop_m,
            },
            "commit": _commit(),
            "episodes": {"scenario": "unexpected", "mu": 0.5, "seeds": list(SEEDS), "randomize_scenario": True},
            "statistic": "median of xi / e_y over the states with |e_y| > threshold_m",
            "wall_time_s": round(time.perf_counter() - t0, 1),
        },
        "cells": {cell_key(c): r for c, r in zip(cells, results, strict=True)},
    }
    args.out.write_text(json.dumps(data, indent=1) + "\n")
    for c, r in zip(cells, results, strict=True):
        where = f"{cell_key(c):>12} m/s  {r['states']:4d} states (|e_y| > {r['threshold_m']:g} m)"
        print(f"{where}  d = {np.round(r['direction'], 3)}")
    print(f"wrote {args.out}")
    return data


def _add_missing(out: Path, workers: int) -> dict[str, Any]:
    """Measure the cells of :data:`SPEED_GRID_MPS` that ``out`` lacks and add them to it (the others unchanged)."""
    data = json.loads(out.read_text())
    cells = [c for c in itertools.pairwise(SPEED_GRID_MPS) if cell_key(c) not in data["cells"]]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=workers) as pool:
        results = list(pool.map(cell_direction, cells))
    wall = round(time.perf_counter() - t0, 1)
    for c, r in zip(cells, results, strict=True):
        data["cells"][cell_key(c)] = {**r, "commit": _commit(), "wall_time_s": wall}
        where = f"{cell_key(c):>12} m/s  {r['states']:4d} states (|e_y| > {r['threshold_m']:g} m)"
        print(f"{where}  d = {np.round(r['direction'], 3)}")
    data["cells"] = dict(sorted(data["cells"].items(), key=lambda item: float(item[0].split("-")[0])))
    out.write_text(json.dumps(data, indent=1) + "\n")
    print(f"added {len(cells)} cells to {out}")
    return data


if __name__ == "__main__":
    main()

"""Offline-table design directions taken from the states the closed loop visits (issue 13).

The curve design (``TrackerDesign.table_cornering``) places a table's design states at the steady
state of a curve. In the evasive manoeuvres the closed loop's large errors sit elsewhere: with
``psi_dot_ref`` of the opposite sign to the lateral error and a yaw-rate error (the plan has just
turned back while the car corrects). :data:`DIRECTIONS_FILE` holds, per speed cell of
:data:`~controllers.rmpc.speed_schedule.SPEED_GRID_MPS`, the median of ``xi / e_y`` (6,) over the
``offline`` policy's closed-loop states with ``|e_y|`` above a threshold, measured by
``python -m benchmarks.visited_directions`` (which also records the episodes, the threshold and the
count). ``TrackerDesign(table_design="visited")`` designs the states ``s_k (e_y + f (d - e_y))`` with
``f`` = :data:`VISITED_SCALE`.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["DIRECTIONS_FILE", "VISITED_SCALE", "cell_key", "load_directions", "visited_direction"]

DIRECTIONS_FILE: Path = Path(__file__).with_name("visited_directions.json")
"""The measured directions (JSON): ``{"meta": {...}, "cells": {"15-16.25": {"direction": [6 floats], "states": N}}}``."""

VISITED_SCALE: float = 0.5
"""``f``: the design direction is ``e_y + f (d - e_y)``. Measured at 15 m/s (README, "The offline table's
design states"): f = 0.4-0.6 hold the stress sweep's ``unexpected`` episodes below 0.28 m, 0.3 and 1.0 do not."""


def cell_key(cell: tuple[float, float]) -> str:
    """The JSON key of a speed cell (m/s): ``"15-16.25"``."""
    lo, hi = (float(v) for v in cell)
    return f"{lo:g}-{hi:g}"


@functools.cache
def load_directions(path: str = str(DIRECTIONS_FILE)) -> dict[str, Any]:
    """The parsed directions file (cached per path).

    :raises ValueError: the file is missing or malformed (the message names it)
    """
    try:
        data = json.loads(Path(path).read_text())
        cells = data["cells"]
        for key, entry in cells.items():
            d = np.asarray(entry["direction"], dtype=float)
            if d.shape != (6,) or not np.all(np.isfinite(d)) or d[0] != 1.0:
                raise ValueError(f"cell {key}: direction must be 6 finite numbers with e_y = 1, got {entry['direction']!r}")
    except (OSError, KeyError, TypeError, json.JSONDecodeError) as exc:
        raise ValueError(
            f"cannot read the visited-state directions {path}: {exc!r} (python -m benchmarks.visited_directions writes it)"
        ) from exc
    return dict(data)


def visited_direction(cell: tuple[float, float], path: str = str(DIRECTIONS_FILE)) -> np.ndarray:
    """The measured direction ``d`` (6,), ``d[0] = 1``, of the speed cell ``cell`` (m/s).

    :raises ValueError: no direction was measured for that cell (the message lists the cells that have one)
    """
    cells = load_directions(path)["cells"]
    key = cell_key(cell)
    if key not in cells:
        raise ValueError(f"no visited-state direction for the speed cell {key} m/s in {path}; measured: {sorted(cells)}")
    return np.array(cells[key]["direction"], dtype=float)

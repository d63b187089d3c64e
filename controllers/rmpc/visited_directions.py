"""Offline-table design directions taken from the states the closed loop visits.

The curve design (``TrackerDesign.table_cornering``) places a table's design states at the steady
state of a curve. In the evasive manoeuvres the closed loop's large errors sit elsewhere: with
``psi_dot_ref`` of the opposite sign to the lateral error and a yaw-rate error (the plan has just
turned back while the car corrects). :data:`DIRECTIONS_FILE` holds, per speed cell of
:data:`~controllers.rmpc.speed_schedule.SPEED_GRID_MPS`, the median of ``xi / e_y`` (6,) over the
``offline`` policy's closed-loop states with ``|e_y|`` above a threshold, measured by
``python -m benchmarks.studies.visited_directions`` (which also records the episodes, the threshold and the
count). ``TrackerDesign(table_design="visited")`` designs the states ``s_k (e_y + f (d - e_y))`` with
``f`` = :data:`VISITED_SCALE`.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

import numpy as np

__all__ = ["DIRECTIONS_FILE", "VISITED_SCALE", "VISITED_SCALE_LADDER", "cell_key", "load_directions", "visited_direction"]

DIRECTIONS_FILE: Path = Path(__file__).with_name("visited_directions.json")
"""The measured directions (JSON): ``{"meta": {...}, "cells": {"15-16.25": {"direction": [6 floats], "states": N}}}``."""

VISITED_SCALE: float = 0.5
"""``f``: the design direction is ``e_y + f (d - e_y)``. Measured at 15 m/s on the stress preset's
episodes: f = 0.4-0.6 hold the stress sweep's ``unexpected`` episodes below 0.28 m, 0.3 and 1.0 do not."""

VISITED_SCALE_LADDER: tuple[float, ...] = (VISITED_SCALE, 0.0)
"""With ``visited_scale=None`` (the default) a table takes the first ``f`` of these whose table builds and
certifies (``TrackerDesign.feasible_table``): :data:`VISITED_SCALE` in every cell from 5.625 m/s up; below it the
outermost visited state of ``f`` = 0.5 admits no certificate (its LMIs need a relaxation of 5.6e-4 to 2.9e-2), and
0 is the paper's ``e_y`` axis (its outermost ellipsoid reaches 0.6 m of pure ``e_y``; ``f`` = 0.25 also certifies
there but reaches 0.12-0.46 m only)."""


def _edge(v: float) -> str:
    """``repr`` of a float without a trailing ``.0``: ``15.0 -> "15"``, ``16.25 -> "16.25"`` (round-trips exactly)."""
    text = repr(float(v))
    return text.removesuffix(".0")


def cell_key(cell: tuple[float, float]) -> str:
    """The JSON key of a speed cell (m/s): ``"15-16.25"``; distinct edges give distinct keys."""
    return f"{_edge(cell[0])}-{_edge(cell[1])}"


@functools.cache
def _directions(path: str) -> tuple[tuple[tuple[float, float], tuple[float, ...]], ...]:
    """``((lo, hi), d)`` of every cell of the file at ``path``, validated (cached per path; immutable)."""

    def bad(what: str) -> ValueError:
        return ValueError(
            f"the visited-state directions file {path}: {what} (python -m benchmarks.studies.visited_directions writes it)"
        )

    try:
        data = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise bad(f"cannot be read: {exc}") from exc
    cells = data.get("cells") if isinstance(data, dict) else None
    if not isinstance(cells, dict) or not cells:
        raise bad('needs a non-empty "cells" object')
    out = []
    for key, entry in cells.items():
        try:
            lo, hi = (float(v) for v in key.split("-"))
            d = np.asarray(entry["direction"], dtype=float)
        except (ValueError, TypeError, KeyError) as exc:
            raise bad(f'cell {key!r} must be "lo-hi" with a "direction" of numbers ({exc})') from exc
        if d.shape != (6,) or not np.all(np.isfinite(d)) or d[0] != 1.0:
            raise bad(f"cell {key}: the direction must be 6 finite numbers with e_y = 1, got {entry['direction']!r}")
        out.append(((lo, hi), tuple(float(v) for v in d)))
    return tuple(out)


def load_directions(path: str = str(DIRECTIONS_FILE)) -> dict[str, np.ndarray]:
    """The measured directions by :func:`cell_key`, each (6,) (a fresh copy per call).

    :raises ValueError: the file is missing or malformed (the message names it and what is wrong)
    """
    return {cell_key(cell): np.array(d) for cell, d in _directions(str(path))}


def visited_direction(cell: tuple[float, float], path: str = str(DIRECTIONS_FILE)) -> np.ndarray:
    """The measured direction ``d`` (6,), ``d[0] = 1``, of the speed cell ``cell`` (m/s); the cell's edges
    must equal a measured cell's exactly.

    :raises ValueError: no direction was measured for that cell (the message lists the measured cells
        and names ``table_design="curve"``, which needs none)
    """
    edges = (float(cell[0]), float(cell[1]))
    for measured, d in _directions(str(path)):
        if measured == edges:
            return np.array(d)
    cells = ", ".join(cell_key(c) for c, _ in _directions(str(path)))
    raise ValueError(
        f"no visited-state direction for the speed cell {cell_key(edges)} m/s in {path} (measured: {cells} m/s); "
        "the cells of controllers.rmpc.speed_schedule.SPEED_GRID_MPS have one, and table_design='curve' needs none"
    )

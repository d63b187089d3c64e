"""The offline tables scheduled over speed: the speed grid, its cells, and their check grid.

The error model's coefficients scale with ``1/vx`` (:func:`rmpc_env.model.error_dynamics`), so a
table designed at one speed serves that speed only. The offline trackers of the policies are
therefore designed per **speed cell** ``[v_i, v_{i+1}]`` of :data:`SPEED_GRID_MPS` (2.5-35 m/s, cells of
0.625 m/s below 6.25 m/s and of 1.25 m/s above): one table robust over the 8 vertices "stiffness corner x end speed"
(:func:`rmpc_env.model.speed_polytope`), cached per cell, and the cell of the env's speed
serves it (:func:`speed_cell`).

The discrete model is not affine in ``vx`` (``1/vx`` and ``vx`` both enter, and the matrix
exponential follows), so the hull of the end speeds' vertices is not proven to hold the models
between them. The table is therefore **certified on a grid** (:func:`check_speeds`, every
:data:`CHECK_STEP_MPS` = 0.25 m/s of the cell, its ends included, at the 4 stiffness corners
each) after every build and cache load (:meth:`controllers.rmpc.trackers.TrackerDesign.table`):
every level's Lyapunov decrease, input and state bounds and every interpolated pair's Wan &
Kothare condition, as :meth:`controllers.rmpc.offline.OfflineTable.verify` does at the design
vertices. A cell whose table fails the grid is refused (``LMIError`` naming the speed), never
served. The guarantee between grid points of the check is then that of a continuous margin
on a 0.25 m/s grid, not a proof.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import numpy as np

__all__ = ["CHECK_STEP_MPS", "SPEED_GRID_MPS", "check_speeds", "speed_cell"]

SPEED_GRID_MPS: tuple[float, ...] = tuple(2.5 + 0.625 * i for i in range(6)) + tuple(6.25 + 1.25 * i for i in range(24))
"""Edges of the speed cells (m/s), increasing: cell ``i`` is ``[grid[i], grid[i+1]]``; 2.5-6.25 m/s in 0.625 m/s
steps, then 6.25-35 m/s in 1.25 m/s steps (29 cells; recorded traffic drives at 5-30 m/s, NGSIM's congested
US-101 below 10 m/s, and an ego that brakes behind it, ``ego_speed_control="idm"``, down to about 3 m/s). The
error model's coefficients go with ``1/vx``, so the low cells are narrower: their ratio ``hi/lo`` is at most
1.25 (6.25-7.5 m/s: 1.2). Wider cells cost tracking: the table robust over 12.5-15 m/s reached a max
``|e_y|`` of 0.52 m where the 15 m/s table reached 0.09 m (``unexpected``, ``mu`` 0.3, seed 0, at 15 m/s),
the one over 15-16.25 m/s 0.10 m (the committed speed sweep: docs, Results)."""

CHECK_STEP_MPS: float = 0.25
"""Largest step (m/s) of the speed grid a cell's table is certified on."""


def speed_cell(speed_mps: float, grid: Sequence[float] = SPEED_GRID_MPS) -> tuple[float, float]:
    """The cell ``(lo, hi)`` of ``grid`` that serves ``speed_mps``: ``lo <= speed < hi``, the last cell closed.

    :param speed_mps: ego speed (m/s)
    :param grid: increasing cell edges (m/s), at least two
    :raises ValueError: ``speed_mps`` outside ``[grid[0], grid[-1]]``, or a bad grid
    """
    edges = [float(v) for v in grid]
    if len(edges) < 2 or any(not (b > a) for a, b in itertools.pairwise(edges)) or edges[0] <= 0:
        raise ValueError(f"the speed grid must be at least two increasing speeds > 0 m/s, got {tuple(grid)!r}")
    v = float(speed_mps)
    if not (math.isfinite(v) and edges[0] <= v <= edges[-1]):
        raise ValueError(
            f"speed {speed_mps!r} m/s is outside the scheduled range {edges[0]:g}-{edges[-1]:g} m/s "
            "(controllers.rmpc.speed_schedule.SPEED_GRID_MPS)"
        )
    i = min(int(np.searchsorted(edges, v, side="right")) - 1, len(edges) - 2)
    return edges[i], edges[i + 1]


def check_speeds(cell: tuple[float, float], step_mps: float = CHECK_STEP_MPS) -> np.ndarray:
    """The speeds (m/s) a cell's table is certified at: ``lo`` to ``hi`` evenly, steps ``<= step_mps``.

    :param cell: ``(lo, hi)``, ``0 < lo < hi`` (m/s)
    :param step_mps: largest step (m/s), > 0
    :return: (M,) increasing, ``M >= 2``, first ``lo``, last ``hi``
    """
    lo, hi = (float(v) for v in cell)
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
        raise ValueError(f"a speed cell must be (lo, hi) with 0 < lo < hi (m/s), got {cell!r}")
    if not (math.isfinite(step_mps) and step_mps > 0):
        raise ValueError(f"step_mps must be finite and > 0, got {step_mps!r}")
    count = max(1, math.ceil((hi - lo) / step_mps - 1e-9))
    return np.linspace(lo, hi, count + 1)

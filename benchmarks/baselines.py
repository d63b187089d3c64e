"""Earlier designs of ``offline``, as benchmark agents (``module:callable``) for ``rmpc-bench compare``.

Run one next to today's default on the same episodes, e.g.::

    rmpc-bench run --controllers paper-table=benchmarks.baselines:paper_table_policy --out runs/paper-table
    rmpc-bench compare runs/paper-table results/default --controller paper-table --candidate-controller offline

The README ("The offline table's design states") gives the committed comparisons.
"""

from __future__ import annotations

from controllers import make
from controllers.base import Policy

__all__ = ["CURVE_TABLE_OPTIONS", "PAPER_TABLE_OPTIONS", "curve_table_policy", "paper_table_policy"]

PAPER_TABLE_OPTIONS: dict[str, object] = {
    "table_design": "curve",
    "table_cornering": 0.0,
    "state_weights": (1.0, 0.1, 1.0, 0.1, 0.0, 0.0),
    "yaw_ref_decay": 0.95,
    "speed_cell_mps": None,
}
"""The tracker options of ``offline`` when issue 13 was filed (2026-12-16): the paper's design states
along ``e_y``, the yaw-rate error weighted 0.1, the ``psi_dot_ref`` leak lambda = 0.95, one table at
the env's speed."""

CURVE_TABLE_OPTIONS: dict[str, object] = {
    "table_design": "curve",
    "state_weights": (1.0, 0.1, 1.0, 0.1, 0.0, 0.0),
}
"""The tracker options of ``offline`` at commit 072dc9f (2026-12-20): design states in a curve
(the ``table_cornering`` ladder), the yaw-rate error weighted 0.1, the speed cell's table."""


def paper_table_policy() -> Policy:
    """``offline`` with :data:`PAPER_TABLE_OPTIONS`."""
    return make("offline", tracker_options=dict(PAPER_TABLE_OPTIONS))


def curve_table_policy() -> Policy:
    """``offline`` with :data:`CURVE_TABLE_OPTIONS`."""
    return make("offline", tracker_options=dict(CURVE_TABLE_OPTIONS))

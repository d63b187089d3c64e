"""The lower layer: robust MPC trackers from LMIs (Kothare et al. 1996; Wan & Kothare 2003).

- :mod:`~controllers.rmpc.lmi`: the min-gamma LMI problem, its solve and verification;
- :mod:`~controllers.rmpc.lmi_cvxpy`, :mod:`~controllers.rmpc.lmi_ipm`: its backends (cvxpy with Clarabel/SCS;
  the interior-point form, with the screening of slack blocks);
- :mod:`~controllers.rmpc.ipm`: the dense interior-point SDP solver used online;
- :mod:`~controllers.rmpc.offline`: the offline look-up table of nested ellipsoids (cached);
- :mod:`~controllers.rmpc.speed_schedule`: the speed cells the offline tables are designed and certified for;
- :mod:`~controllers.rmpc.visited_directions`: the offline tables' design directions, measured from the closed loop;
- :mod:`~controllers.rmpc.trackers`: the trackers of :data:`TRACKER_NAMES` and :func:`make_tracker`;
- :mod:`~controllers.rmpc.nominal_mpc`: the nominal constrained MPC (a QP per step, OSQP), the non-robust peer.
"""

from controllers.base import TRACKER_NAMES
from controllers.rmpc.ipm import LMIProgram, SDPError, SDPResult, solve_lmi_program
from controllers.rmpc.lmi import SOLVERS, KothareProblem, KothareSolution, LMIError, solve_kothare
from controllers.rmpc.nominal_mpc import NominalMPCDiagnostics, NominalMPCTracker
from controllers.rmpc.offline import OfflineTable, TableLookup, geometric_states
from controllers.rmpc.trackers import (
    LQRTracker,
    OfflineTracker,
    OnlineTracker,
    TrackerDesign,
    make_tracker,
    steady_state_gain,
)

__all__ = [
    "SOLVERS",
    "TRACKER_NAMES",
    "KothareProblem",
    "KothareSolution",
    "LMIError",
    "LMIProgram",
    "LQRTracker",
    "NominalMPCDiagnostics",
    "NominalMPCTracker",
    "OfflineTable",
    "OfflineTracker",
    "OnlineTracker",
    "SDPError",
    "SDPResult",
    "TableLookup",
    "TrackerDesign",
    "geometric_states",
    "make_tracker",
    "solve_kothare",
    "solve_lmi_program",
    "steady_state_gain",
]

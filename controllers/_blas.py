"""Single-threaded BLAS for the small dense solves of the planner and the IPM (threadpoolctl).

The planner's L-BFGS-B works on vectors of ``N_traj`` entries and the IPM on products of at
most a few thousand entries; on these sizes a multithreaded OpenBLAS spends more time waking
its threads than computing, the more so when other processes share the cores.
"""

from __future__ import annotations

from threadpoolctl import ThreadpoolController

__all__ = ["single_blas_thread"]

_CONTROLLER: ThreadpoolController | None = None


def single_blas_thread():
    """Context manager: every BLAS library of the process runs one thread inside the block.

    The controller (a scan of the loaded libraries) is created once, at the first call.
    """
    global _CONTROLLER
    if _CONTROLLER is None:
        _CONTROLLER = ThreadpoolController()
    return _CONTROLLER.limit(limits=1, user_api="blas")

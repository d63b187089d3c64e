"""L-BFGS-B with box bounds, driving scipy's compiled ``setulb`` routine directly.

:func:`scipy.optimize.minimize` spends more time in its wrappers (``ScalarFunction``,
``MemoizeJac``, array checks and copies at every evaluation) than the planner's small
problem (``N_traj = 40`` variables) spends in the cost and in ``setulb`` together.
:func:`lbfgsb_minimize` runs the same reverse-communication loop as scipy's
``_minimize_lbfgsb`` (same ``setulb``, same stopping rules, hence the same iterates) without
those layers: the cost function writes its gradient into the routine's own array. scipy's
``maxfun`` (15 000 evaluations) is not checked: the planner's iteration budget keeps a replan
far below it (at most ~1 600 evaluations).

scipy 1.15 replaced the Fortran routine by a C translation with another signature; on an
older scipy (or if the private routine is not there) :func:`lbfgsb_minimize` calls
:func:`scipy.optimize.minimize` instead, with the same options, and warns once at import.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable

import numpy as np
import scipy
from scipy.optimize import Bounds, OptimizeResult, minimize

__all__ = ["lbfgsb_minimize"]

try:  # scipy >= 1.15: setulb(m, x, l, u, nbd, f, g, factr, pgtol, wa, iwa, task, lsave, isave, dsave, maxls, ln_task)
    from scipy.optimize import _lbfgsb
    from scipy.optimize._lbfgsb_py import status_messages, task_messages

    _major, _minor = (int(p) for p in scipy.__version__.split(".")[:2])
    _DIRECT = (_major, _minor) >= (1, 15) and hasattr(_lbfgsb, "setulb")
except (ImportError, ValueError):  # pragma: no cover - depends on the installed scipy
    _DIRECT = False
if not _DIRECT:  # pragma: no cover - depends on the installed scipy
    warnings.warn(
        f"scipy {scipy.__version__} has no L-BFGS-B routine setulb in its 1.15 form: the APF planner "
        "uses scipy.optimize.minimize instead (the same iterates, several times slower per replan)",
        RuntimeWarning,
        stacklevel=2,
    )

_EPS = float(np.finfo(float).eps)


def lbfgsb_minimize(
    fun_grad: Callable[[np.ndarray, np.ndarray], float],
    x0: np.ndarray,
    lower: float,
    upper: float,
    maxiter: int,
    ftol: float,
    gtol: float,
    maxcor: int = 10,
    maxls: int = 20,
) -> OptimizeResult:
    """Minimize ``f`` over the box ``lower <= x_i <= upper`` with L-BFGS-B.

    :param fun_grad: ``fun_grad(x, g) -> f``: the cost at ``x``, its gradient written into ``g``
    :param x0: start (clipped into the box)
    :param lower: lower bound of every variable
    :param upper: upper bound of every variable
    :param maxiter: iteration limit
    :param ftol: stop when ``(f_k - f_{k+1}) / max(|f_k|, |f_{k+1}|, 1) <= ftol``
    :param gtol: stop when the largest projected gradient component is ``<= gtol``
    :param maxcor: number of correction pairs kept (scipy's default 10)
    :param maxls: line-search steps per iteration (scipy's default 20)
    :return: ``x`` (the last iterate), ``fun``, ``nit``, ``nfev``, ``status`` (0 converged,
        1 iteration limit, 2 other stop: line-search or rounding failure) and ``message``,
        as :func:`scipy.optimize.minimize` reports them, and ``fun0``, the cost at the start
        (clipped into the box; the routine's first evaluation)
    """
    n = len(x0)
    x = np.clip(np.asarray(x0, dtype=np.float64), lower, upper)
    if not _DIRECT:  # pragma: no cover - older scipy

        def memo(z: np.ndarray) -> tuple[float, np.ndarray]:
            g = np.empty(n)
            return fun_grad(z, g), g

        return minimize(
            memo,
            x,
            jac=True,
            method="L-BFGS-B",
            bounds=Bounds(np.full(n, lower), np.full(n, upper)),
            options={"maxiter": maxiter, "ftol": ftol, "gtol": gtol, "maxcor": maxcor, "maxls": maxls},
        )
    m = maxcor
    low = np.full(n, lower, dtype=np.float64)
    up = np.full(n, upper, dtype=np.float64)
    nbd = np.full(n, 2, dtype=np.int32)  # both bounds
    f = 0.0
    g = np.zeros(n, dtype=np.float64)
    wa = np.zeros(2 * m * n + 5 * n + 11 * m * m + 8 * m, dtype=np.float64)
    iwa = np.zeros(3 * n, dtype=np.int32)
    task = np.zeros(2, dtype=np.int32)
    ln_task = np.zeros(2, dtype=np.int32)
    lsave = np.zeros(4, dtype=np.int32)
    isave = np.zeros(44, dtype=np.int32)
    dsave = np.zeros(29, dtype=np.float64)
    factr = ftol / _EPS
    nit = nfev = 0
    f0 = np.nan
    setulb = _lbfgsb.setulb
    while True:
        setulb(m, x, low, up, nbd, f, g, factr, gtol, wa, iwa, task, lsave, isave, dsave, maxls, ln_task)
        if task[0] == 3:  # FG: the routine wants f and g at x
            f = float(fun_grad(x, g))
            if nfev == 0:
                f0 = f
            nfev += 1
        elif task[0] == 1:  # NEW_X: an iteration is complete
            nit += 1
            if nit >= maxiter:
                task[0], task[1] = 5, 504
        else:
            break
    status = 0 if task[0] == 4 else (1 if nit >= maxiter else 2)
    return OptimizeResult(
        x=x,
        fun=f,
        fun0=f0,
        nit=nit,
        nfev=nfev,
        status=status,
        success=status == 0,
        message=f"{status_messages[task[0]]}: {task_messages.get(int(task[1]), '')}",
    )

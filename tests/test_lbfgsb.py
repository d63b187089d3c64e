"""The planner's L-BFGS-B driver (controllers.planning._lbfgsb) against scipy.optimize.minimize."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import Bounds, minimize, rosen, rosen_der

import controllers.planning._lbfgsb as lbfgsb_module
from controllers.planning._lbfgsb import lbfgsb_minimize


def _rosen_into(x: np.ndarray, g: np.ndarray) -> float:
    g[:] = rosen_der(x)
    return float(rosen(x))


def _scipy(x0: np.ndarray, lower: float, upper: float, maxiter: int) -> object:
    n = len(x0)
    return minimize(
        lambda x: (rosen(x), rosen_der(x)),
        x0,
        jac=True,
        method="L-BFGS-B",
        bounds=Bounds(np.full(n, lower), np.full(n, upper)),
        options={"maxiter": maxiter, "ftol": 1e-9, "gtol": 1e-6},
    )


@pytest.mark.parametrize("maxiter", [5, 1000])
@pytest.mark.parametrize("upper", [0.7, 2.0])  # an active bound, and none at the optimum
def test_the_direct_driver_takes_the_iterates_of_scipy_minimize(maxiter, upper):
    x0 = np.random.default_rng(3).uniform(-1.5, 1.5, 12)
    ours = lbfgsb_minimize(_rosen_into, x0, lower=-1.5, upper=upper, maxiter=maxiter, ftol=1e-9, gtol=1e-6)
    ref = _scipy(np.clip(x0, -1.5, upper), -1.5, upper, maxiter)
    np.testing.assert_array_equal(ours.x, ref.x)
    assert ours.fun == ref.fun and ours.nit == ref.nit and ours.nfev == ref.nfev and ours.status == ref.status
    assert ours.status == (1 if maxiter == 5 else 0)
    assert ours.fun0 == rosen(np.clip(x0, -1.5, upper))  # the first evaluation is at the (clipped) start
    assert np.all(ours.x >= -1.5) and np.all(ours.x <= upper)


def test_without_the_direct_routine_it_calls_scipy_minimize(monkeypatch):
    monkeypatch.setattr(lbfgsb_module, "_DIRECT", False)
    x0 = np.full(6, 0.3)
    res = lbfgsb_minimize(_rosen_into, x0, lower=-2.0, upper=2.0, maxiter=1000, ftol=1e-9, gtol=1e-6)
    assert res.status == 0 and res.fun < 1e-8
    assert lbfgsb_module._DIRECT is False

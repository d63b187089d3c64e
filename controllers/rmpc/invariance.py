"""Monte Carlo of an offline table on the LPV model: does the state stay in the outermost ellipsoid?

The robust guarantee of a table (:mod:`controllers.rmpc.offline`) is that a state in its
outermost ellipsoid ``E_1`` stays in ``E_1``, with the input and state bounds met, for any
plant in the polytope, even one that changes at every step. :func:`lpv_monte_carlo` checks it
on trajectories ``x+ = sum_j w_j (A_j x + B_j u)``, ``u`` the table's input for ``x`` and
``w`` random convex weights drawn afresh at every step.

Given the vertices of another model (e.g. with ``psi_dot_ref`` held constant, ``lambda = 1``,
outside the design's assumption ``lambda < 1``) the same run measures how far the table still
holds beyond its certificate; :func:`starts_with_yaw_rate` draws the starts for that.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from controllers.rmpc.offline import OfflineTable

__all__ = ["ESCAPE_TOL", "InvarianceResult", "lpv_monte_carlo", "starts_inside", "starts_with_yaw_rate"]

ESCAPE_TOL: float = 1e-9
"""A state escapes when ``x' P_1 x > 1 + ESCAPE_TOL`` (the certificate's round-off tolerance)."""


@dataclass(frozen=True)
class InvarianceResult:
    """Counts of one Monte Carlo run (trajectories, not steps).

    :param trajectories: number of trajectories
    :param steps: steps per trajectory
    :param escapes: trajectories whose state left the outermost ellipsoid at some step
        (``x' P_1 x > 1 +`` :data:`ESCAPE_TOL`)
    :param input_violations: trajectories whose table input (before clipping) exceeded ``u_max``
    :param state_violations: trajectories with ``|x_i| > x_max_i`` at some step
    :param final: (B, n) the states after the last step
    """

    trajectories: int
    steps: int
    escapes: int
    input_violations: int
    state_violations: int
    final: np.ndarray

    @property
    def holds(self) -> bool:
        """No escape and no constraint violation."""
        return self.escapes == 0 and self.input_violations == 0 and self.state_violations == 0


def starts_inside(rng: np.random.Generator, P: np.ndarray, count: int) -> np.ndarray:
    """``count`` random states with ``x' P x`` uniform in [0.05, 1] (inside the ellipsoid of ``P``).

    :param P: (n, n) positive definite
    :return: (count, n)
    """
    d = rng.normal(size=(count, P.shape[0]))
    v = np.einsum("bi,ij,bj->b", d, P, d)
    level = rng.uniform(0.05, 1.0, size=count)
    return d * np.sqrt(level / v)[:, None]


def starts_with_yaw_rate(rng: np.random.Generator, P: np.ndarray, count: int, yaw_rate: float) -> np.ndarray:
    """``count`` random states in the ellipsoid of ``P`` whose last entry (``psi_dot_ref``) is ``yaw_rate``.

    The other entries are a random direction scaled uniformly within the chord of the ellipsoid
    at that ``psi_dot_ref``.

    :param P: (n, n) positive definite
    :param yaw_rate: ``psi_dot_ref`` (rad/s); ``(0, ..., 0, yaw_rate)`` must be inside the ellipsoid
    :return: (count, n)
    :raises ValueError: ``(0, ..., yaw_rate)`` is outside the ellipsoid
    """
    n = P.shape[0]
    r = np.zeros(n)
    r[-1] = yaw_rate
    base = float(r @ P @ r)
    if base >= 1.0:
        raise ValueError(f"psi_dot_ref = {yaw_rate} alone is outside the ellipsoid (x' P x = {base:.3g} >= 1)")
    d = np.zeros((count, n))
    d[:, :-1] = rng.normal(size=(count, n - 1))
    # (t d + r)' P (t d + r) = a t^2 + 2 b t + base = 1 at the chord's end t_max > 0
    a = np.einsum("bi,ij,bj->b", d, P, d)
    b = d @ P @ r
    t_max = (-b + np.sqrt(b * b + a * (1.0 - base))) / a
    return d * (rng.uniform(0.0, 1.0, size=count) * t_max)[:, None] + r


def lpv_monte_carlo(
    table: OfflineTable,
    vertices: Sequence[tuple[np.ndarray, np.ndarray]],
    x_max: np.ndarray,
    X0: np.ndarray,
    steps: int,
    rng: np.random.Generator,
) -> InvarianceResult:
    """Run ``len(X0)`` trajectories of ``steps`` under the table, a fresh random vertex mixture every step.

    :param vertices: ``[(A_j, B_j)]`` of the simulated model (n, n), (n, m)
    :param x_max: (n,) state bounds (``inf`` = none), checked on every state after ``X0``
    :param X0: (B, n) initial states
    :param steps: number of steps >= 1
    :param rng: source of the mixtures (uniform on the simplex)
    """
    A = np.array([a for a, _ in vertices])
    B = np.array([b for _, b in vertices])
    X = np.array(X0, dtype=float)
    count = len(X)
    escaped = np.zeros(count, dtype=bool)
    saturated_any = np.zeros(count, dtype=bool)
    state_any = np.zeros(count, dtype=bool)
    bound = np.asarray(x_max, dtype=float) * (1.0 + 1e-9)
    P0 = table.P[0]
    for _ in range(int(steps)):
        U, _region, _alpha, saturated = table.lookup_batch(X)
        saturated_any |= saturated
        w = rng.dirichlet(np.ones(len(vertices)), size=count)
        X = np.einsum("bj,jkl,bl->bk", w, A, X) + np.einsum("bj,jkl,bl->bk", w, B, U)
        state_any |= np.any(np.abs(X) > bound, axis=1)
        escaped |= np.einsum("bi,ij,bj->b", X, P0, X) > 1.0 + ESCAPE_TOL
    return InvarianceResult(
        trajectories=count,
        steps=int(steps),
        escapes=int(escaped.sum()),
        input_violations=int(saturated_any.sum()),
        state_violations=int(state_any.sum()),
        final=X,
    )

"""The Kothare LMIs through :mod:`cvxpy` (Clarabel or SCS): the fallback of the IPM and the infeasibility diagnosis.

:class:`CvxpyBackend` builds the problem of :meth:`KothareProblem.blocks
<controllers.rmpc.lmi.KothareProblem.blocks>` **once** with cvxpy parameters (DPP): a new ``x``
(and, for nested tables, ``Q_outer``) only updates parameter values.

Clarabel and SCS stop slightly *outside* the feasible set (block eigenvalues down to about -1e-7
at their 1e-7 tolerances, certificate margins down to -1e-5): this path therefore solves every
block with a back-off, ``block >= backoff I`` (``backoff`` = :data:`CVXPY_BACKOFF` on the problem
scaled to ``|x| = 1``), whose solutions certify with margins of about +1e-5 at the price of a
gamma 1e-4 to 1e-2 (relative) above the optimum: the IPM is the solver, Clarabel the fallback.
"""

from __future__ import annotations

import time
import warnings
from typing import TYPE_CHECKING, Any

import cvxpy as cp
import numpy as np

from controllers.rmpc.lmi_result import KothareSolution, LMIError

if TYPE_CHECKING:
    from controllers.rmpc.lmi import KothareProblem

__all__ = ["CLARABEL_DEFAULTS", "CVXPY_BACKOFF", "SCS_DEFAULTS", "SDP_SOLVERS", "CvxpyBackend", "installed_solvers"]

SDP_SOLVERS: tuple[str, ...] = ("CLARABEL", "SCS")
"""cvxpy solvers that accept the semidefinite cone (those installed are usable)."""

CVXPY_BACKOFF: float = 1e-5
"""cvxpy path: every LMI block is solved as ``block >= backoff I`` (scaled problem, ``|x| = 1``),
so that a solution returned within the solver's tolerances still satisfies the LMIs strictly."""

CLARABEL_DEFAULTS: dict[str, Any] = {
    "tol_gap_abs": 1e-7,
    "tol_gap_rel": 1e-7,
    "tol_feas": 1e-7,
    # Clarabel's default 1e-8 ends AlmostSolved on the vehicle tables
    "static_regularization_constant": 1e-7,
}
"""Clarabel's default options on this problem."""

_CLARABEL_RETRY: dict[str, Any] = {"chordal_decomposition_enable": False}
"""Second attempt when Clarabel does not end ``optimal`` (slower, more robust)."""

SCS_DEFAULTS: dict[str, Any] = {"eps_abs": 1e-7, "eps_rel": 1e-7, "max_iters": 20000}
"""SCS's default options on this problem."""


def installed_solvers() -> list[str]:
    """The solvers cvxpy finds installed (names as cvxpy spells them)."""
    return list(cp.installed_solvers())


class CvxpyBackend:
    """The DPP cvxpy form of one :class:`~controllers.rmpc.lmi.KothareProblem`, built on its first solve.

    Reads the problem's formulation and its cvxpy settings (the solver and options of the cvxpy path,
    ``backoff``, ``retry``).

    :param problem: the problem whose LMIs are solved
    """

    def __init__(self, problem: KothareProblem) -> None:
        self.problem = problem
        self.cvx_problem: cp.Problem | None = None  # built on the first solve (verification needs no cvxpy)

    def build(self) -> cp.Problem:
        """Build the DPP cvxpy problem (:attr:`cvx_problem`) and return it."""
        problem = self.problem
        n, m = problem.n, problem.m
        self._gamma = cp.Variable(name="gamma")
        self._Q = cp.Variable((n, n), symmetric=True, name="Q")
        self._Y = cp.Variable((m, n), name="Y")
        self._x = cp.Parameter(n, name="x")
        self._Q_outer = cp.Parameter((n, n), symmetric=True, name="Q_outer") if problem.nested else None
        # squared bounds are parameters too: solve() scales the problem so that |x| = 1
        self._u_max2 = cp.Parameter(m, nonneg=True, name="u_max2")
        self._x_max2 = cp.Parameter(len(problem.constrained_states), nonneg=True, name="x_max2")
        x_col = cp.reshape(self._x, (n, 1), order="F")
        u2 = [cp.reshape(self._u_max2[i], (1, 1), order="F") for i in range(m)]
        x2 = [cp.reshape(self._x_max2[k], (1, 1), order="F") for k in range(len(problem.constrained_states))]
        lmis = problem.blocks(cp.bmat, self._gamma, self._Q, self._Y, x_col, self._Q_outer, u2, x2)
        constraints = [0.5 * (M + M.T) - problem.backoff * np.eye(M.shape[0]) >> 0 for M in lmis]
        self.cvx_problem = cp.Problem(cp.Minimize(self._gamma), constraints)
        if not self.cvx_problem.is_dpp():  # pragma: no cover - a formulation bug, not a user error
            raise RuntimeError("the Kothare problem is not DPP: parameters would force a rebuild per solve")
        return self.cvx_problem

    def solve(
        self,
        x: np.ndarray,
        Q_outer: np.ndarray | None,
        x_s: np.ndarray,
        u_max2: np.ndarray,
        x_max2: np.ndarray,
        Q_outer_s: np.ndarray | None,
        s2: float,
    ) -> KothareSolution:
        """Solve the problem scaled by ``s2 = |x|^2``; the solution is certified on the unscaled values.

        :param x: the state (n,)
        :param Q_outer: the outer ellipsoid (n, n) of a nested problem, else ``None``
        :param x_s: the scaled state ``x / |x|``
        :param u_max2: squared scaled input bounds (m,)
        :param x_max2: squared scaled bounds of the constrained states
        :param Q_outer_s: ``Q_outer / s2`` (nested problems), else ``None``
        :raises LMIError: a solver error, an infeasible problem (with its diagnosis), a status other
            than ``optimal``, or a solution that fails the certificate
        """
        kothare = self.problem
        problem = self.cvx_problem if self.cvx_problem is not None else self.build()
        solver, solver_options = kothare._cvx_solver, kothare._cvx_options
        self._x.value = x_s
        self._u_max2.value = u_max2
        self._x_max2.value = x_max2
        if self._Q_outer is not None:  # nested
            self._Q_outer.value = Q_outer_s
        t0 = time.perf_counter()
        attempts = [solver_options]
        if solver == "CLARABEL" and kothare.retry:
            attempts.append({**solver_options, **_CLARABEL_RETRY})
        for options in attempts:
            try:
                with warnings.catch_warnings():  # an inaccurate status is raised as LMIError below
                    warnings.simplefilter("ignore", UserWarning)
                    problem.solve(solver=solver, **options)
            except cp.error.SolverError as exc:
                raise LMIError(f"{solver} failed on the Kothare LMIs at x={x}: {exc}", status="solver_error") from exc
            if problem.status in (cp.OPTIMAL, cp.INFEASIBLE):
                break
        solve_time = time.perf_counter() - t0
        status = problem.status
        stats = problem.solver_stats
        if status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
            raise self.infeasibility_error(x, Q_outer, status)
        if status != cp.OPTIMAL:
            raise LMIError(f"{solver} ended with status {status!r} at x={x} (only 'optimal' is accepted)", status=status)
        gamma_value, Q_value = self._gamma.value, self._Q.value
        assert gamma_value is not None and Q_value is not None, "an optimal solve sets the variables"
        gamma = float(gamma_value) * s2
        Q = 0.5 * (Q_value + Q_value.T) * s2
        Y = np.array(self._Y.value, dtype=float).reshape(kothare.m, kothare.n) * s2
        margins, K = kothare.verify(gamma, Q, Y, x, Q_outer)
        return KothareSolution(
            gamma=gamma,
            Q=Q,
            Y=Y,
            K=K,
            status=status,
            solver=solver,
            solve_time_s=solve_time,
            margins=margins,
            iterations=getattr(stats, "num_iters", None),
        )

    def infeasibility_error(self, x: np.ndarray, Q_outer: np.ndarray | None, status: str) -> LMIError:
        """Diagnose an infeasible problem: the smallest uniform relaxation ``t`` of all blocks.

        Solves ``min t s.t. block + t I >= 0`` and names the blocks with the largest dual
        multipliers (the ones that make the problem infeasible).
        """
        kothare = self.problem
        n = kothare.n
        t = cp.Variable(name="t")
        gamma, Q, Y = cp.Variable(), cp.Variable((n, n), symmetric=True), cp.Variable((kothare.m, n))
        lmis = kothare.blocks(cp.bmat, gamma, Q, Y, x.reshape(-1, 1), Q_outer)
        cons = [0.5 * (M + M.T) + t * np.eye(M.shape[0]) >> 0 for M in lmis]
        # bound the variables so the relaxation is bounded below
        cons += [gamma <= 1e6, cp.trace(Q) <= 1e6 * n]
        relax = cp.Problem(cp.Minimize(t), cons)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)
                relax.solve(solver=kothare._cvx_solver, **kothare._cvx_options)
            duals = [float(np.trace(c.dual_value)) if c.dual_value is not None else 0.0 for c in cons[: len(lmis)]]
            order = np.argsort(duals)[::-1]
            total = sum(duals) or 1.0
            binding = [f"{kothare.block_names[k]} ({duals[k] / total:.0%})" for k in order[:3] if duals[k] > 1e-3 * total]
            if t.value is None:  # no solution: the same TypeError as float(None)
                raise TypeError("the relaxation has no value")
            t_val = float(t.value)
            worst = kothare.block_names[int(order[0])]
        except (cp.error.SolverError, TypeError, ValueError):
            binding, t_val, worst = ["unknown"], float("nan"), None
        return LMIError(
            f"the Kothare LMIs are infeasible at x={x} ({kothare._cvx_solver}: {status}); every block must be relaxed by "
            f"t = {t_val:.3e} to become feasible; binding constraints: {', '.join(binding)}",
            constraint=worst,
            violation=t_val,
            status=status,
        )

"""The min-gamma LMI problem of Kothare, Balakrishnan & Morari (1996) for polytopic systems.

For the uncertain system ``x(k+1) = A x(k) + B u(k)`` with ``[A, B]`` in the convex hull
of the vertices ``[(A_1, B_1), ..., (A_L, B_L)]``, the state feedback ``u = K x`` with
``K = Y Q^-1`` minimizes an upper bound ``gamma`` of the infinite-horizon worst-case cost
``sum x'Qw x + u'Rw u`` from the current state ``x`` when (``M_j = A_j Q + B_j Y``)::

    [1, x'; x, Q] >= 0                                          ellipsoid (x inside E(Q))
    [Q, M_j', Q Lw', Y' Lr'; M_j, Q, 0, 0; Lw Q, 0, gamma I, 0;
     Lr Y, 0, 0, gamma I] >= 0                  for every j      cost / Lyapunov decrease
    [u_max_i^2, Y_i; Y_i', Q] >= 0              for every input  |u_i| <= u_max_i on E(Q)
    [x_max_i^2, (M_j)_i; (M_j)_i', Q] >= 0      for every j and constrained state
                                                                 |x_i(k+1)| <= x_max_i
    Q_outer - Q >= 0                            optional         E(Q) inside E(Q_outer)

``Qw = Lw' Lw`` and ``Rw = Lr' Lr`` are rank factors, so positive *semi*definite weights
are allowed (a zero eigenvalue simply drops a row). ``E(Q) = {x : x' Q^-1 x <= 1}`` is a
robust invariant ellipsoid of the closed loop on which all constraints hold.

The LMIs are written once, in :meth:`KothareProblem.blocks`, for numpy and cvxpy operands, and
solved by one of two backends: ``solver="CLARABEL"`` or ``"SCS"`` through the DPP cvxpy problem of
:mod:`controllers.rmpc.lmi_cvxpy` (built **once**: a new ``x`` and, for nested tables,
``Q_outer`` only update parameter values), or ``solver="IPM"``, the dense primal-dual
interior-point method of :mod:`controllers.rmpc.ipm` on the coefficient matrices that
:mod:`controllers.rmpc.lmi_ipm` extracts from the same blocks, each solve starting from the
previous solution (``warm_start``); a cold solve that stalls is retried once at another step
fraction (``KothareSolution.ipm_retry``); when the IPM still fails or its result does not verify,
the problem is re-solved with the cvxpy fallback solver (Clarabel) and the solution says so
(``KothareSolution.fallback``).

**Screening** (``screen=True``, IPM only; the online tracker's setting): the blocks whose
certificate margin at the previous solve exceeded :data:`~controllers.rmpc.lmi_ipm.SCREEN_MARGIN`
are left out of the next solve (:mod:`controllers.rmpc.lmi_ipm` says why the result is still
optimal); the full certificate is checked as always, and the conditions left out must hold
strictly (margin ``> 0``), else the problem is re-solved with every block.
``KothareSolution.screened_out`` names them.

Every solution is **certified** independently of the solver (:mod:`controllers.rmpc.certificate`):
from ``gamma, Q, Y`` in float64, the properties the theorems use (Lyapunov decrease in
``P = gamma Q^-1`` form at every vertex, input and state bounds on the ellipsoid,
``x' Q^-1 x <= 1``, the nesting ``Q <= Q_outer``) must hold with margin ``>= -verify_tol``
(default :data:`~controllers.rmpc.certificate.CERTIFICATE_TOL`, 1e-9: round-off only), and ``Q``
must be well conditioned; the margins are in ``KothareSolution.margins``. A failure raises
:class:`LMIError` naming the condition (``constraint``, e.g. ``"decrease[2]"``: vertex 2) and its
margin (``violation``). The smallest eigenvalue of every LMI block is only a diagnostic
(:meth:`KothareProblem.block_min_eigs`, not computed per solve): a block eigenvalue slightly
below 0 is not a certificate (a -1e-7 relative block tolerance accepted the paper's infeasible
model, whose decrease fails by 5e-4 of ``P``), so it decides nothing.

The interior-point iterates are strictly feasible, so the IPM's solutions certify with
margins ``>= 0``; the cvxpy solvers stop slightly outside the feasible set, so that path solves
every block with a back-off (:data:`~controllers.rmpc.lmi_cvxpy.CVXPY_BACKOFF`, see
:mod:`controllers.rmpc.lmi_cvxpy`): the IPM is the solver, Clarabel the fallback.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from controllers.rmpc.certificate import CERTIFICATE_TOL, Certificate, CertificateError, kothare_margins, nesting_margin
from controllers.rmpc.ipm import LMIProgram, SDPError
from controllers.rmpc.lmi_cvxpy import (
    CLARABEL_DEFAULTS,
    CVXPY_BACKOFF,
    SCS_DEFAULTS,
    SDP_SOLVERS,
    CvxpyBackend,
    installed_solvers,
)
from controllers.rmpc.lmi_ipm import FAST_SOLVER, IPM_DEFAULTS, IPM_RETRY_STEP_FRACTION, SCREEN_MARGIN, IPMBackend
from controllers.rmpc.lmi_result import KothareSolution, LMIError

__all__ = [
    "CVXPY_BACKOFF",
    "DEFAULT_VERIFY_TOL",
    "FAST_SOLVER",
    "IPM_RETRY_STEP_FRACTION",
    "MAX_Q_CONDITION",
    "SCREEN_MARGIN",
    "SDP_SOLVERS",
    "SOLVERS",
    "KothareProblem",
    "KothareSolution",
    "LMIError",
    "rank_factor",
    "solve_kothare",
]

SOLVERS: tuple[str, ...] = (FAST_SOLVER, *SDP_SOLVERS)
"""Every accepted ``solver`` name."""

DEFAULT_VERIFY_TOL: float = CERTIFICATE_TOL
"""Allowed relative violation of a certified property after a solve (round-off only)."""

MAX_Q_CONDITION: float = 1e12
"""Largest accepted condition number of ``Q`` (else ``K = Y Q^-1`` is meaningless)."""


def rank_factor(W: np.ndarray, name: str = "weight", rtol: float = 1e-12) -> np.ndarray:
    """A factor ``L`` (r, n) with ``L' L = W`` for a symmetric PSD ``W`` (n, n), ``r = rank W``.

    :raises ValueError: ``W`` is not square, not finite, not symmetric or has a negative eigenvalue
    """
    W = np.atleast_2d(np.asarray(W, dtype=float))
    if W.ndim != 2 or W.shape[0] != W.shape[1]:
        raise ValueError(f"{name} must be a square matrix, got shape {W.shape}")
    if not np.all(np.isfinite(W)):
        raise ValueError(f"{name} must be finite, got {W!r}")
    scale = max(1.0, float(np.abs(W).max()))
    if np.abs(W - W.T).max() > 1e-9 * scale:
        raise ValueError(f"{name} must be symmetric, got {W!r}")
    w, U = np.linalg.eigh(0.5 * (W + W.T))
    if w.min() < -1e-9 * scale:
        raise ValueError(f"{name} must be positive semidefinite, smallest eigenvalue {w.min():.3g}")
    keep = w > rtol * max(w.max(), 0.0)
    return (U[:, keep] * np.sqrt(w[keep])).T


def _check_vertices(vertices: Sequence[tuple[np.ndarray, np.ndarray]]) -> list[tuple[np.ndarray, np.ndarray]]:
    try:
        pairs = [(np.atleast_2d(np.asarray(A, dtype=float)), np.atleast_2d(np.asarray(B, dtype=float))) for A, B in vertices]
    except (TypeError, ValueError) as exc:
        raise ValueError(f"vertices must be a sequence of (A_j, B_j) pairs of arrays: {exc}") from None
    if not pairs:
        raise ValueError("vertices must hold at least one (A_j, B_j) pair")
    n, m = pairs[0][1].shape
    for j, (A, B) in enumerate(pairs):
        if A.shape != (n, n) or B.shape != (n, m):
            raise ValueError(f"vertex {j}: A must be ({n}, {n}) and B ({n}, {m}) like vertex 0, got A {A.shape}, B {B.shape}")
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
            raise ValueError(f"vertex {j}: A and B must be finite")
    return pairs


def _bounds(values: Any, size: int, name: str, allow_inf: bool) -> np.ndarray:
    arr = np.asarray(values, dtype=float)
    if arr.ndim == 0:
        arr = np.full(size, float(arr))
    if arr.shape != (size,):
        raise ValueError(f"{name} must be a scalar or have shape ({size},), got shape {arr.shape}")
    if np.any(np.isnan(arr)) or np.any(arr <= 0) or (not allow_inf and not np.all(np.isfinite(arr))):
        allowed = "positive (np.inf = unconstrained)" if allow_inf else "finite and positive"
        raise ValueError(f"{name} must be {allowed}, got {arr!r}")
    return arr


class KothareProblem:
    """The min-gamma problem for a fixed polytope, weights and constraints; re-solved for new ``x``.

    :param vertices: ``[(A_j, B_j)]``, ``A_j`` (n, n), ``B_j`` (n, m), at least one
    :param Qw: state weight (n, n), symmetric positive semidefinite
    :param Rw: input weight (m, m), symmetric positive semidefinite (scalar for m = 1)
    :param u_max: input bounds ``|u_i| <= u_max_i``, scalar or (m,), positive
    :param x_max: state bounds ``|x_i| <= x_max_i`` on the predicted states, scalar or (n,);
        ``np.inf`` leaves a component unconstrained (no LMI is added for it); ``None`` = none
    :param nested: add the LMI ``Q_outer - Q >= 0`` (``Q_outer`` given to :meth:`solve`)
    :param solver: ``"CLARABEL"`` (default) or ``"SCS"`` through cvxpy, or ``"IPM"``, the
        dense interior-point method of :mod:`controllers.rmpc.ipm`
    :param solver_options: options passed to the solver (defaults: tolerances 1e-7 for the
        cvxpy solvers; ``tol_gap=1e-6, tol_feas=1e-6, max_iter=60`` for ``"IPM"``)
    :param verify_tol: allowed violation of a certified property, relative (a margin must be
        ``>= -verify_tol``; default 1e-9, float64 round-off)
    :param backoff: cvxpy path only: solve every block as ``block >= backoff I`` on the
        problem scaled to ``|x| = 1`` (default :data:`~controllers.rmpc.lmi_cvxpy.CVXPY_BACKOFF`; 0 = the plain LMIs, whose
        solutions the solvers return slightly infeasible)
    :param retry: Clarabel only: if a solve does not end ``optimal``, retry once without
        chordal decomposition before failing (an inaccurate result is never accepted)
    :param fallback_solver: ``"IPM"`` only: the cvxpy solver used when the IPM fails or its
        result does not verify (``None``: raise instead)
    :param fallback_options: options of the fallback solver (default: its defaults above)
    :param warm_start: ``"IPM"`` only: start each solve from the previous successful solve's
        solution (its variables and dual matrices, shifted into the interior: see
        :mod:`controllers.rmpc.ipm`).
        The result is still verified; a failed solve from this start is retried from the
        default start before the fallback solver. :meth:`forget_warm_start` drops it
    :param screen: ``"IPM"`` only (the online tracker sets it): leave out of each solve the LMI
        blocks whose certificate margin at the previous solve exceeded :data:`~controllers.rmpc.lmi_ipm.SCREEN_MARGIN`; the
        full certificate is checked after the solve, and if a condition left out does not hold
        strictly the problem is re-solved with every block (see the module docstring; counted in
        :attr:`screen_retries`)
    """

    def __init__(
        self,
        vertices: Sequence[tuple[np.ndarray, np.ndarray]],
        Qw: np.ndarray,
        Rw: np.ndarray | float,
        u_max: np.ndarray | float,
        x_max: np.ndarray | float | None = None,
        *,
        nested: bool = False,
        solver: str = "CLARABEL",
        solver_options: dict[str, Any] | None = None,
        verify_tol: float = DEFAULT_VERIFY_TOL,
        backoff: float = CVXPY_BACKOFF,
        retry: bool = True,
        fallback_solver: str | None = "CLARABEL",
        fallback_options: dict[str, Any] | None = None,
        warm_start: bool = True,
        screen: bool = False,
    ) -> None:
        self.vertices = _check_vertices(vertices)
        n, m = self.vertices[0][1].shape
        self.n: int = n
        self.m: int = m
        Qw = np.atleast_2d(np.asarray(Qw, dtype=float))
        Rw = np.atleast_2d(np.asarray(Rw, dtype=float))
        if Qw.shape != (n, n):
            raise ValueError(f"Qw must have shape ({n}, {n}), got {Qw.shape}")
        if Rw.shape != (m, m):
            raise ValueError(f"Rw must have shape ({m}, {m}), got {Rw.shape}")
        self.Qw, self.Rw = Qw, Rw
        self.Lw = rank_factor(Qw, "Qw")
        self.Lr = rank_factor(Rw, "Rw")
        if self.Lw.shape[0] + self.Lr.shape[0] == 0:
            raise ValueError("Qw and Rw are both zero: the cost bound gamma is not defined")
        self.u_max = _bounds(u_max, m, "u_max", allow_inf=False)
        self.x_max = np.full(n, np.inf) if x_max is None else _bounds(x_max, n, "x_max", allow_inf=True)
        self.constrained_states = tuple(int(i) for i in np.flatnonzero(np.isfinite(self.x_max)))
        self.nested = bool(nested)
        solver = str(solver).upper()
        if solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
        self.solver = solver
        self.solver_options = {**self._defaults(solver), **dict(solver_options or {})}
        if solver == FAST_SOLVER:
            unknown = sorted(set(self.solver_options) - set(IPM_DEFAULTS))
            if unknown:
                raise ValueError(f"unknown IPM option(s) {unknown}; valid: {sorted(IPM_DEFAULTS)}")
            if fallback_solver is not None:
                fallback_solver = str(fallback_solver).upper()
                if fallback_solver not in SDP_SOLVERS:
                    raise ValueError(f"fallback_solver must be one of {SDP_SOLVERS} or None, got {fallback_solver!r}")
            # the cvxpy path (fallback and infeasibility diagnosis)
            self._cvx_solver = fallback_solver or "CLARABEL"
            self._cvx_options = {**self._defaults(self._cvx_solver), **dict(fallback_options or {})}
        else:
            fallback_solver = None
            self._cvx_solver, self._cvx_options = solver, self.solver_options
        self.fallback_solver = fallback_solver
        if self._cvx_solver not in installed_solvers() and (solver != FAST_SOLVER or fallback_solver):
            raise ValueError(f"solver {self._cvx_solver!r} is not installed; installed: {installed_solvers()}")
        if not (np.isfinite(verify_tol) and verify_tol > 0):
            raise ValueError(f"verify_tol must be finite and > 0, got {verify_tol!r}")
        self.verify_tol = float(verify_tol)
        if not (np.isfinite(backoff) and backoff >= 0):
            raise ValueError(f"backoff must be finite and >= 0, got {backoff!r}")
        self.backoff = float(backoff)
        self.retry = bool(retry)
        self.block_names = self._block_names()
        self.warm_start = bool(warm_start)
        self.screen = bool(screen)
        self.screen_retries = 0  # screened solves re-solved with every block
        self._screen_margins: dict[str, float] | None = None  # certificate margins of the last IPM solution
        self._cvxpy = CvxpyBackend(self)  # the cvxpy path (a solver, the IPM's fallback, the infeasibility diagnosis)
        self._ipm = IPMBackend(self)

    @staticmethod
    def _defaults(solver: str) -> dict[str, Any]:
        return {"CLARABEL": CLARABEL_DEFAULTS, "SCS": SCS_DEFAULTS, FAST_SOLVER: IPM_DEFAULTS}[solver]

    @property
    def problem(self) -> Any:
        """The DPP ``cvxpy.Problem`` of the cvxpy path, or ``None`` before its first solve (verification needs no cvxpy)."""
        return self._cvxpy.cvx_problem

    @property
    def program(self) -> LMIProgram | None:
        """The IPM's :class:`~controllers.rmpc.ipm.LMIProgram` of the distinct blocks (``None`` before the first IPM solve)."""
        return self._ipm.program

    @property
    def ipm_blocks(self) -> list[int]:
        """Indices (into :attr:`block_names`) of the blocks the IPM solves: every block once (no repeats)."""
        return self._ipm.blocks

    # ------------------------------------------------------------ formulation
    def _block_names(self) -> list[str]:
        names = ["ellipsoid"]
        for j in range(len(self.vertices)):
            names.append(f"cost[{j}]")
            names += [f"state[{j},{i}]" for i in self.constrained_states]
        names += [f"input[{i}]" for i in range(self.m)]
        if self.nested:
            names.append("nesting")
        return names

    def blocks(
        self,
        bmat: Callable,
        gamma: Any,
        Q: Any,
        Y: Any,
        x_col: Any,
        Q_outer: Any = None,
        u_max2: Any = None,
        x_max2: Any = None,
    ) -> list:
        """The LMI blocks (each must be PSD), in the order of :attr:`block_names`.

        Written once for numpy (``bmat=np.block``) and cvxpy (``bmat=cp.bmat``) operands.

        :param x_col: the state as an (n, 1) column
        :param u_max2: squared input bounds as (1, 1) entries, one per input (default: ``u_max**2``)
        :param x_max2: squared state bounds as (1, 1) entries, one per constrained state
        """
        n, m = self.n, self.m
        if u_max2 is None:
            u_max2 = [np.array([[b**2]]) for b in self.u_max]
        if x_max2 is None:
            x_max2 = [np.array([[self.x_max[i] ** 2]]) for i in self.constrained_states]
        r, s = self.Lw.shape[0], self.Lr.shape[0]
        one = np.ones((1, 1))
        out = [bmat([[one, x_col.T], [x_col, Q]])]
        for A, B in self.vertices:
            M = A @ Q + B @ Y
            rows = [[Q, M.T], [M, Q]]
            tail_rows = []
            if r:
                rows[0].append((self.Lw @ Q).T)
                rows[1].append(np.zeros((n, r)))
                tail_rows.append([self.Lw @ Q, np.zeros((r, n)), gamma * np.eye(r)] + ([np.zeros((r, s))] if s else []))
            if s:
                rows[0].append((self.Lr @ Y).T)
                rows[1].append(np.zeros((n, s)))
                tail_rows.append([self.Lr @ Y, np.zeros((s, n))] + ([np.zeros((s, r))] if r else []) + [gamma * np.eye(s)])
            out.append(bmat(rows + tail_rows))
            for k, i in enumerate(self.constrained_states):
                Mi = M[i : i + 1, :]
                out.append(bmat([[x_max2[k], Mi], [Mi.T, Q]]))
        for i in range(m):
            Yi = Y[i : i + 1, :]
            out.append(bmat([[u_max2[i], Yi], [Yi.T, Q]]))
        if self.nested:
            out.append(Q_outer - Q)
        return out

    def _condition(self, block: int) -> str:
        """The certificate condition of block ``block`` (``cost[j]`` is certified as ``decrease[j]``)."""
        return self.block_names[block].replace("cost", "decrease", 1)

    # ------------------------------------------------------------------ solve
    def _solve_ipm(
        self,
        x: np.ndarray,
        Q_outer: np.ndarray | None,
        u_max2: np.ndarray,
        x_max2: np.ndarray,
        blocks: tuple[int, ...] | None = None,
    ) -> tuple[float, np.ndarray, np.ndarray, int]:
        """IPM solve of the (scaled) problem: ``(gamma, Q, Y, iterations)``, not yet certified
        (:meth:`IPMBackend.solve <controllers.rmpc.lmi_ipm.IPMBackend.solve>`); raises :class:`SDPError`."""
        return self._ipm.solve(x, Q_outer, u_max2, x_max2, blocks)

    def _solve_ipm_verified(
        self,
        x: np.ndarray,
        Q_outer: np.ndarray | None,
        x_s: np.ndarray,
        Q_outer_s: np.ndarray | None,
        u_max2: np.ndarray,
        x_max2: np.ndarray,
        s2: float,
    ) -> tuple[float, np.ndarray, np.ndarray, int, dict[str, float], np.ndarray, tuple[str, ...]]:
        """IPM solve (screened if possible, see the module docstring) and the certificate:
        ``(gamma, Q, Y, iterations, margins, K, screened_out)``, unscaled.

        :raises SDPError: the IPM failed on the full problem
        :raises LMIError: the full problem's solution does not verify
        """
        iterations = 0
        screened = self._ipm.screened_blocks(self._screen_margins)
        if screened is not None:
            out = set(self.ipm_blocks) - set(screened)
            screened_out = tuple(self._condition(b) for b in self.ipm_blocks if b in out)
            try:
                gamma, Q, Y, iterations = self._solve_ipm(x_s, Q_outer_s, u_max2, x_max2, screened)
                gamma, Q, Y = gamma * s2, Q * s2, Y * s2
                margins, K = self.verify(gamma, Q, Y, x, Q_outer)
                if all(margins[name] > 0.0 for name in screened_out):
                    self._screen_margins = margins
                    return gamma, Q, Y, iterations, margins, K, screened_out
            except (SDPError, LMIError):
                pass  # re-solved below with every block
            self.screen_retries += 1
        gamma, Q, Y, its = self._solve_ipm(x_s, Q_outer_s, u_max2, x_max2)
        gamma, Q, Y = gamma * s2, Q * s2, Y * s2
        margins, K = self.verify(gamma, Q, Y, x, Q_outer)
        self._screen_margins = margins
        return gamma, Q, Y, iterations + its, margins, K, ()

    def forget_warm_start(self) -> None:
        """Start the next IPM solve from the default point (e.g. at the start of an episode, so
        that its solutions do not depend on earlier episodes), with every block (no screening)."""
        self._ipm.forget_warm_start()
        self._screen_margins = None

    def _check_x(self, x: np.ndarray, Q_outer: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None]:
        x = np.asarray(x, dtype=float)
        if x.shape != (self.n,):
            raise ValueError(f"x must have shape ({self.n},), got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError(f"x must be finite, got {x!r}")
        if self.nested:
            if Q_outer is None:
                raise ValueError("this problem is nested: give Q_outer (n, n)")
            Q_outer = np.asarray(Q_outer, dtype=float)
            if Q_outer.shape != (self.n, self.n) or not np.all(np.isfinite(Q_outer)):
                raise ValueError(f"Q_outer must be a finite ({self.n}, {self.n}) matrix, got shape {Q_outer.shape}")
            Q_outer = 0.5 * (Q_outer + Q_outer.T)
        elif Q_outer is not None:
            raise ValueError("Q_outer given but the problem was built with nested=False")
        return x, Q_outer

    def solve(self, x: np.ndarray, Q_outer: np.ndarray | None = None) -> KothareSolution:
        """Solve for the state ``x`` (n,) and return the verified solution.

        With ``solver="IPM"``: a cold IPM solve that stalls, hits its iteration limit or breaks down
        is solved once more at :data:`~controllers.rmpc.lmi_ipm.IPM_RETRY_STEP_FRACTION` (``KothareSolution.ipm_retry`` says
        why); a failed or unverified IPM solve is then re-solved with the fallback solver
        (``KothareSolution.fallback`` says why); without a fallback it raises.

        :param Q_outer: (n, n), required iff the problem is ``nested``
        :raises LMIError: infeasible, inaccurate, or the solution fails verification
        :raises ValueError: ``x`` or ``Q_outer`` has a wrong shape or is not finite
        """
        x, Q_outer = self._check_x(x, Q_outer)
        # The LMIs are homogeneous in (gamma, Q, Y) except the bounds: solving at
        # x / s with bounds / s and scaling gamma, Q, Y back by s^2 is exactly equivalent
        # and keeps the solver's tolerances meaningful for small and large states.
        scale = float(np.linalg.norm(x))
        if scale == 0.0:
            raise LMIError(
                "x = 0: the min-gamma problem is degenerate (gamma = 0, Q = 0, K undefined)",
                constraint="ellipsoid",
                violation=0.0,
                status="degenerate",
            )
        s2 = scale**2
        x_s = x / scale
        u_max2 = (self.u_max / scale) ** 2
        x_max2 = (self.x_max[list(self.constrained_states)] / scale) ** 2
        Q_outer_s = Q_outer / s2 if Q_outer is not None else None  # not None iff nested (_check_x)
        fallback = None
        if self.solver == FAST_SOLVER:
            t0 = time.perf_counter()
            try:
                gamma, Q, Y, iterations, margins, K, screened_out = self._solve_ipm_verified(
                    x, Q_outer, x_s, Q_outer_s, u_max2, x_max2, s2
                )
                return KothareSolution(
                    gamma=gamma,
                    Q=Q,
                    Y=Y,
                    K=K,
                    status="optimal",
                    solver=FAST_SOLVER,
                    solve_time_s=time.perf_counter() - t0,
                    margins=margins,
                    iterations=iterations,
                    screened_out=screened_out,
                    ipm_retry=self._ipm.retry_reason,
                )
            except (SDPError, LMIError) as exc:
                if self.fallback_solver is None:
                    if isinstance(exc, LMIError):
                        raise
                    raise LMIError(f"{FAST_SOLVER} failed on the Kothare LMIs at x={x}: {exc}", status=exc.status) from exc
                fallback = f"{FAST_SOLVER} {getattr(exc, 'status', None) or 'error'}: {exc}"
        sol = self._cvxpy.solve(x, Q_outer, x_s, u_max2, x_max2, Q_outer_s, s2)
        if fallback is not None:
            sol = replace(sol, fallback=fallback)
        return sol

    # ------------------------------------------------------------ verification
    def block_min_eigs(
        self, gamma: float, Q: np.ndarray, Y: np.ndarray, x: np.ndarray, Q_outer: np.ndarray | None = None
    ) -> dict[str, tuple[float, float]]:
        """``{block name: (smallest eigenvalue, spectral norm)}`` of every LMI block at ``(gamma, Q, Y)``.

        A diagnostic: the decision is the certificate (:meth:`verify`)."""
        blocks = self.blocks(np.block, gamma, Q, Y, np.asarray(x, dtype=float).reshape(-1, 1), Q_outer)
        by_size: dict[int, list[int]] = {}
        for b, M in enumerate(blocks):
            by_size.setdefault(M.shape[0], []).append(b)
        lam, norm = np.empty(len(blocks)), np.empty(len(blocks))
        for index in by_size.values():  # one batched eigvalsh per block size
            stack = np.stack([blocks[b] for b in index])
            w = np.linalg.eigvalsh(0.5 * (stack + np.swapaxes(stack, -1, -2)))
            lam[index] = w[:, 0]
            norm[index] = np.maximum(np.abs(w[:, 0]), np.abs(w[:, -1]))
        return {name: (float(lam[b]), float(norm[b])) for b, name in enumerate(self.block_names)}

    def margins(
        self, gamma: float, Q: np.ndarray, Y: np.ndarray, x: np.ndarray | None, Q_outer: np.ndarray | None = None
    ) -> dict[str, float]:
        """The certificate's margins of ``(gamma, Q, Y)`` at ``x`` (see :mod:`controllers.rmpc.certificate`).

        ``decrease[j]``, ``state[j,i]``, ``input[i]``, ``ellipsoid`` (if ``x`` is given) and, with
        ``Q_outer``, ``nesting``; never raises on a negative margin.

        :raises CertificateError: ``gamma`` is not finite and > 0 or ``Q`` is not positive definite
        """
        margins = kothare_margins(self.vertices, self.Qw, self.Rw, gamma, Q, Y, x, self.u_max, self.x_max).margins
        if Q_outer is not None:
            margins["nesting"] = nesting_margin(Q_outer, Q)
        return margins

    def verify(
        self, gamma: float, Q: np.ndarray, Y: np.ndarray, x: np.ndarray | None, Q_outer: np.ndarray | None = None
    ) -> tuple[dict[str, float], np.ndarray]:
        """Certify a candidate solution in float64; return ``(margins, K)``.

        :param x: the state (n,) the solution is for (``None``: skip ``ellipsoid``)
        :param Q_outer: the outer ellipsoid of a nested problem (adds ``nesting``)
        :raises LMIError: a property has a margin below ``-verify_tol`` (``constraint`` names the
            worst, e.g. ``"decrease[2]"``; ``violation`` is its margin; ``failures`` all of them),
            a value is not finite, or ``Q`` is not positive definite / is ill conditioned
        """
        if not (np.isfinite(gamma) and np.all(np.isfinite(Q)) and np.all(np.isfinite(Y))):
            raise LMIError("verification failed: the solver returned non-finite values", status="nan")
        wq = np.linalg.eigvalsh(0.5 * (Q + Q.T))
        if wq[0] <= 0 or wq[-1] / wq[0] > MAX_Q_CONDITION:
            raise LMIError(
                f"verification failed: Q is singular or ill conditioned (eigenvalues {wq[0]:.3e} .. {wq[-1]:.3e}); "
                "is x (nearly) zero? The gain K = Y Q^-1 is then undefined.",
                constraint="Q>0",
                violation=float(wq[0] / wq[-1]) if wq[-1] > 0 else float(wq[0]),
                status="verification_failed",
            )
        try:
            margins = self.margins(gamma, Q, Y, x, Q_outer)
            Certificate(margins).check(self.verify_tol)
        except CertificateError as exc:
            raise LMIError.from_certificate(exc, "verification") from None
        K = np.linalg.solve(Q, Y.T).T
        return margins, K


def solve_kothare(
    vertices: Sequence[tuple[np.ndarray, np.ndarray]],
    x: np.ndarray,
    Q: np.ndarray,
    R: np.ndarray | float,
    u_max: np.ndarray | float,
    x_max: np.ndarray | float | None = None,
    **solver_options: Any,
) -> KothareSolution:
    """One-shot min-gamma problem of Kothare et al. (1996) at the state ``x``.

    Builds a :class:`KothareProblem` and solves it; for repeated solves keep the problem.

    :param vertices: ``[(A_j, B_j)]`` of the polytope, any state size n and input size m
    :param x: current state (n,)
    :param Q: state weight (n, n), PSD
    :param R: input weight (m, m), PSD
    :param u_max: input bounds, scalar or (m,)
    :param x_max: state bounds, scalar or (n,) (``np.inf`` = unconstrained), or ``None``
    :param solver_options: ``solver=`` (``"CLARABEL"`` default, ``"SCS"``, ``"IPM"``), ``verify_tol=``,
        and any option of the solver itself (e.g. ``max_iter=50`` for Clarabel)
    :raises LMIError: infeasible, inaccurate or unverified
    """
    solver = solver_options.pop("solver", "CLARABEL")
    verify_tol = solver_options.pop("verify_tol", DEFAULT_VERIFY_TOL)
    problem = KothareProblem(vertices, Q, R, u_max, x_max, solver=solver, solver_options=solver_options, verify_tol=verify_tol)
    return problem.solve(x)

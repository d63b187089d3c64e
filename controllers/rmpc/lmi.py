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

The problem is built **once** with :mod:`cvxpy` parameters (DPP): a new ``x`` (and, for
nested tables, ``Q_outer``) only updates parameter values. ``solver="IPM"`` instead uses
the dense primal-dual interior-point method of :mod:`controllers.rmpc.ipm`: the coefficient
matrices of the LMIs in the scalar variables ``(Q upper triangle, Y, gamma)`` (28 for the
6-state, 1-input vehicle model) are extracted once from :meth:`KothareProblem.blocks`,
so both paths solve exactly the same LMIs (the IPM without repeated blocks, e.g. a state bound
whose row is the same at every vertex; verification checks them all), each solve starting
from the previous solution (``warm_start``); a cold solve that stalls is retried once at
another step fraction (``KothareSolution.ipm_retry``); when the IPM still fails or its result
does not verify, the problem is re-solved with the cvxpy fallback solver (Clarabel) and the
solution says so (``KothareSolution.fallback``).

**Screening** (``screen=True``, IPM only; the online tracker's setting): most LMIs are far from binding (on the vehicle's
closed-loop states the state and input bounds keep margins above 0.6; only the four cost
blocks and the ellipsoid bind). After a solve, the blocks whose certificate margin exceeds
:data:`SCREEN_MARGIN` are left out of the next solve (5 of 15 blocks remain, 75 of 145 rows);
the full certificate is checked as always, and the conditions left out must hold strictly
(margin ``> 0``), else the problem is re-solved with every block. Such a solution is feasible
for the full problem, and it is optimal within the same duality gap: the reduced problem's
optimum is at most the full one's, and its dual matrices, padded with ``X_b = 0`` for the blocks
left out, are dual feasible for the full problem. ``KothareSolution.screened_out`` names them.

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
margins ``>= 0``. Clarabel and SCS stop slightly *outside* the feasible set (block eigenvalues
down to about -1e-7 at their 1e-7 tolerances, certificate margins down to -1e-5): the cvxpy path
therefore solves every block with a back-off, ``block >= backoff I`` (``backoff`` = 1e-5 on the
problem scaled to ``|x| = 1``), whose solutions certify with margins of about +1e-5 at the price
of a gamma 1e-4 to 1e-2 (relative) above the optimum: the IPM is the solver, Clarabel the fallback.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import cvxpy as cp
import numpy as np

from controllers.rmpc.certificate import CERTIFICATE_TOL, Certificate, CertificateError, kothare_margins, nesting_margin
from controllers.rmpc.ipm import LMIProgram, SDPError, SDPResult

__all__ = [
    "FAST_SOLVER",
    "SDP_SOLVERS",
    "SOLVERS",
    "KothareProblem",
    "KothareSolution",
    "LMIError",
    "rank_factor",
    "solve_kothare",
]

SDP_SOLVERS: tuple[str, ...] = ("CLARABEL", "SCS")
"""cvxpy solvers that accept the semidefinite cone (those installed are usable)."""

FAST_SOLVER: str = "IPM"
"""The dense interior-point solver of :mod:`controllers.rmpc.ipm` (no cvxpy)."""

SOLVERS: tuple[str, ...] = (FAST_SOLVER, *SDP_SOLVERS)
"""Every accepted ``solver`` name."""

_IPM_DEFAULTS: dict[str, Any] = {"tol_gap": 1e-6, "tol_feas": 1e-6, "max_iter": 60}

IPM_RETRY_STEP_FRACTION: float = 0.9
"""Step fraction of the one retry of a cold IPM solve that stalled, hit its iteration limit or broke
down (the solver's default is 0.93): the end game of an ill-conditioned problem can fail at one step
fraction and converge at another (measured: level 0 of the ``c`` = 1 table of the 25-26.25 m/s cell
stalls at 0.93 and converges at 0.85, 0.9 and 0.95). Reported in ``KothareSolution.ipm_retry``."""

_IPM_RETRY_STATUSES = ("stalled", "max_iterations", "numerical_error")

DEFAULT_VERIFY_TOL: float = CERTIFICATE_TOL
"""Allowed relative violation of a certified property after a solve (round-off only)."""

CVXPY_BACKOFF: float = 1e-5
"""cvxpy path: every LMI block is solved as ``block >= backoff I`` (scaled problem, ``|x| = 1``),
so that a solution returned within the solver's tolerances still satisfies the LMIs strictly."""

SCREEN_MARGIN: float = 0.1
"""``screen=True``: a block whose certificate margin at the previous solve exceeds this is left out
of the next IPM solve (and checked by the certificate afterwards)."""

MAX_Q_CONDITION: float = 1e12
"""Largest accepted condition number of ``Q`` (else ``K = Y Q^-1`` is meaningless)."""

_CLARABEL_DEFAULTS: dict[str, Any] = {
    "tol_gap_abs": 1e-7,
    "tol_gap_rel": 1e-7,
    "tol_feas": 1e-7,
    # Clarabel's default 1e-8 ends AlmostSolved on the vehicle tables
    "static_regularization_constant": 1e-7,
}
_CLARABEL_RETRY: dict[str, Any] = {"chordal_decomposition_enable": False}
"""Second attempt when Clarabel does not end ``optimal`` (slower, more robust)."""
_SCS_DEFAULTS: dict[str, Any] = {"eps_abs": 1e-7, "eps_rel": 1e-7, "max_iters": 20000}


class LMIError(RuntimeError):
    """An LMI problem is infeasible, was solved inaccurately, or its solution failed verification.

    :param message: what failed, naming the condition (and vertex) and the margin
    :param constraint: a certificate failure (status ``"verification_failed"``): the worst
        failing condition, e.g. ``"decrease[2]"`` (vertex 2), ``"input[0]"``, ``"nesting"``;
        an infeasible problem: the most binding LMI block, e.g. ``"cost[2]"``; if known
    :param violation: a certificate failure: the condition's margin (< 0, dimensionless, see
        :mod:`controllers.rmpc.certificate`); an infeasible problem: the uniform relaxation
        ``t > 0`` of all blocks needed to make it feasible; if known
    :param status: the solver's status string, or ``"verification_failed"``
    :param failures: a certificate failure: every failing condition and its margin
    """

    def __init__(
        self,
        message: str,
        *,
        constraint: str | None = None,
        violation: float | None = None,
        status: str | None = None,
        failures: dict[str, float] | None = None,
    ) -> None:
        super().__init__(message)
        self.constraint = constraint
        self.violation = violation
        self.status = status
        self.failures = dict(failures or {})

    def with_context(self, context: str) -> LMIError:
        """The same failure (condition, margin, status, failures), its message prefixed: ``"<context>: ..."``."""
        return type(self)(
            f"{context}: {self}",
            constraint=self.constraint,
            violation=self.violation,
            status=self.status,
            failures=self.failures,
        )

    @classmethod
    def from_certificate(cls, error: CertificateError, what: str) -> LMIError:
        """The error of a failed certificate: ``"<what> failed: ..."`` with its condition, margin and failures."""
        return cls(
            f"{what} failed: {error}",
            constraint=error.condition,
            violation=error.margin,
            status="verification_failed",
            failures=error.failures,
        )


@dataclass(frozen=True)
class KothareSolution:
    """A verified solution of the min-gamma problem.

    :param gamma: the cost bound ``gamma`` (>= 0)
    :param Q: ellipsoid matrix ``Q = gamma P^-1`` (n, n), positive definite
    :param Y: ``Y = K Q`` (m, n)
    :param K: state-feedback gain ``Y Q^-1`` (m, n)
    :param status: the solver's status (``"optimal"``)
    :param solver: which solver produced it
    :param solve_time_s: wall-clock time of the solver call (s)
    :param margins: the certificate's margins by condition (dimensionless, all ``>= -tol``;
        see :mod:`controllers.rmpc.certificate`)
    :param iterations: solver iterations, if reported
    :param fallback: why the primary solver (``"IPM"``) was not used, when this solution
        comes from the fallback solver; ``None`` otherwise
    :param screened_out: the certificate conditions whose LMI blocks the IPM left out of this
        solve (``screen=True``); each held strictly afterwards
    :param ipm_retry: why the IPM solve was repeated at :data:`IPM_RETRY_STEP_FRACTION` (its first
        failure), when this solution comes from that retry; ``None`` otherwise
    """

    gamma: float
    Q: np.ndarray
    Y: np.ndarray
    K: np.ndarray
    status: str
    solver: str
    solve_time_s: float
    margins: dict[str, float] = field(default_factory=dict)
    iterations: int | None = None
    fallback: str | None = None
    screened_out: tuple[str, ...] = ()
    ipm_retry: str | None = None

    @property
    def worst_margin(self) -> tuple[str, float]:
        """``(condition, margin)`` of the smallest certificate margin."""
        name = min(self.margins, key=self.margins.__getitem__)
        return name, self.margins[name]

    @property
    def P(self) -> np.ndarray:
        """``Q^-1`` (n, n): the ellipsoid is ``{x : x' P x <= 1}``."""
        return np.linalg.inv(self.Q)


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
        problem scaled to ``|x| = 1`` (default :data:`CVXPY_BACKOFF`; 0 = the plain LMIs, whose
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
        blocks whose certificate margin at the previous solve exceeded :data:`SCREEN_MARGIN`; the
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
            unknown = sorted(set(self.solver_options) - set(_IPM_DEFAULTS))
            if unknown:
                raise ValueError(f"unknown IPM option(s) {unknown}; valid: {sorted(_IPM_DEFAULTS)}")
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
        if self._cvx_solver not in cp.installed_solvers() and (solver != FAST_SOLVER or fallback_solver):
            raise ValueError(f"solver {self._cvx_solver!r} is not installed; installed: {cp.installed_solvers()}")
        if not (np.isfinite(verify_tol) and verify_tol > 0):
            raise ValueError(f"verify_tol must be finite and > 0, got {verify_tol!r}")
        self.verify_tol = float(verify_tol)
        if not (np.isfinite(backoff) and backoff >= 0):
            raise ValueError(f"backoff must be finite and >= 0, got {backoff!r}")
        self.backoff = float(backoff)
        self.retry = bool(retry)
        self.block_names = self._block_names()
        self.problem: cp.Problem | None = None  # built on the first solve (verification needs no cvxpy)
        self.program: LMIProgram | None = None  # the IPM's form, built on the first IPM solve
        self.ipm_blocks: list[int] = []  # indices (into block_names) of the blocks the IPM solves: no repeats
        self.warm_start = bool(warm_start)
        self._last_ipm: SDPResult | None = None  # the last successful IPM solve (of the scaled problem)
        self._last_ipm_blocks: tuple[int, ...] = ()  # the blocks _last_ipm was solved with
        self.screen = bool(screen)
        self.screen_retries = 0  # screened solves re-solved with every block
        self._screen_margins: dict[str, float] | None = None  # certificate margins of the last IPM solution
        self._ipm_retry: str | None = None  # why the last IPM solve was retried (KothareSolution.ipm_retry)
        self._programs: dict[tuple[int, ...], LMIProgram] = {}  # the IPM's programs by the blocks they hold
        self._coef: list[np.ndarray] = []  # F_bi of every block (p, s_b, s_b)

    @staticmethod
    def _defaults(solver: str) -> dict[str, Any]:
        return {"CLARABEL": _CLARABEL_DEFAULTS, "SCS": _SCS_DEFAULTS, FAST_SOLVER: _IPM_DEFAULTS}[solver]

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

    def _build(self) -> cp.Problem:
        """Build the DPP cvxpy problem (:attr:`problem`) and return it."""
        n, m = self.n, self.m
        self._gamma = cp.Variable(name="gamma")
        self._Q = cp.Variable((n, n), symmetric=True, name="Q")
        self._Y = cp.Variable((m, n), name="Y")
        self._x = cp.Parameter(n, name="x")
        self._Q_outer = cp.Parameter((n, n), symmetric=True, name="Q_outer") if self.nested else None
        # squared bounds are parameters too: solve() scales the problem so that |x| = 1
        self._u_max2 = cp.Parameter(m, nonneg=True, name="u_max2")
        self._x_max2 = cp.Parameter(len(self.constrained_states), nonneg=True, name="x_max2")
        x_col = cp.reshape(self._x, (n, 1), order="F")
        u2 = [cp.reshape(self._u_max2[i], (1, 1), order="F") for i in range(m)]
        x2 = [cp.reshape(self._x_max2[k], (1, 1), order="F") for k in range(len(self.constrained_states))]
        lmis = self.blocks(cp.bmat, self._gamma, self._Q, self._Y, x_col, self._Q_outer, u2, x2)
        constraints = [0.5 * (M + M.T) - self.backoff * np.eye(M.shape[0]) >> 0 for M in lmis]
        self.problem = cp.Problem(cp.Minimize(self._gamma), constraints)
        if not self.problem.is_dpp():  # pragma: no cover - a formulation bug, not a user error
            raise RuntimeError("the Kothare problem is not DPP: parameters would force a rebuild per solve")
        return self.problem

    def _variables(self, z: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """``(gamma, Q, Y)`` from the IPM variables ``z = [Q upper triangle (row-major), Y (row-major), gamma]``."""
        n, m = self.n, self.m
        iu = np.triu_indices(n)
        k = len(iu[0])
        Q = np.zeros((n, n))
        Q[iu] = z[:k]
        Q = Q + np.triu(Q, 1).T
        return float(z[-1]), Q, z[k : k + m * n].reshape(m, n).copy()

    def _build_program(self) -> LMIProgram:
        """Extract ``F_bi`` of every block for each scalar variable (blocks are affine in ``gamma, Q, Y``);
        sets and returns :attr:`program`."""
        n, m = self.n, self.m
        p = n * (n + 1) // 2 + m * n + 1
        zero_x = np.zeros((n, 1))
        zero_outer = np.zeros((n, n)) if self.nested else None
        zeros_u = [np.zeros((1, 1))] * m
        zeros_x = [np.zeros((1, 1))] * len(self.constrained_states)

        def at(z: np.ndarray) -> list[np.ndarray]:
            gamma, Q, Y = self._variables(z)
            return [
                np.asarray(b, dtype=float) for b in self.blocks(np.block, gamma, Q, Y, zero_x, zero_outer, zeros_u, zeros_x)
            ]

        base = at(np.zeros(p))
        coef = [np.empty((p, *b.shape)) for b in base]
        for i in range(p):
            e = np.zeros(p)
            e[i] = 1.0
            for b, (blk, b0) in enumerate(zip(at(e), base, strict=True)):
                coef[b][i] = blk - b0
        self._build_offset_map()
        self._coef = coef
        self.ipm_blocks = self._distinct_blocks(coef)
        self.program = self._program(tuple(self.ipm_blocks))
        return self.program

    def _program(self, blocks: tuple[int, ...]) -> LMIProgram:
        """The IPM's program of the blocks ``blocks`` (indices into :attr:`block_names`), built once."""
        program = self._programs.get(blocks)
        if program is None:
            c = np.zeros(self._coef[0].shape[0])
            c[-1] = 1.0  # minimize gamma
            program = self._programs[blocks] = LMIProgram(c, [self._coef[b] for b in blocks])
        return program

    def _condition(self, block: int) -> str:
        """The certificate condition of block ``block`` (``cost[j]`` is certified as ``decrease[j]``)."""
        return self.block_names[block].replace("cost", "decrease", 1)

    def _screened_blocks(self) -> tuple[int, ...] | None:
        """The blocks of the next screened solve, or ``None`` for every block (no margins yet, nothing to
        leave out, or ``screen=False``)."""
        margins = self._screen_margins
        if not self.screen or margins is None:
            return None
        kept = tuple(b for b in self.ipm_blocks if not margins[self._condition(b)] > SCREEN_MARGIN)
        return kept if 0 < len(kept) < len(self.ipm_blocks) else None  # every block slack: solve them all

    def _distinct_blocks(self, coef: list[np.ndarray]) -> list[int]:
        """Indices of the blocks that differ from every earlier block (in ``F_bi`` and in ``F_b0``).

        A repeated block is the same constraint twice: e.g. the bound on a state whose row of
        ``[A_j, B_j]`` is the same at every vertex (the vehicle's steering angle: 4 blocks, one
        constraint), or a vertex given twice. The IPM solves without repeats (fewer blocks);
        :meth:`verify` still checks every block. ``F_b0`` is compared at a random ``theta``.
        """
        rng = np.random.default_rng(0)
        n, m, nc = self.n, self.m, len(self.constrained_states)
        Q_outer = rng.standard_normal((n, n)) if self.nested else None
        probe = [b.copy() for b in self._offsets(rng.standard_normal(n), Q_outer, 1.0 + rng.random(m), 1.0 + rng.random(nc))]
        kept: list[int] = []
        for b in range(len(coef)):
            if not any(
                coef[a].shape == coef[b].shape and np.array_equal(coef[a], coef[b]) and np.array_equal(probe[a], probe[b])
                for a in kept
            ):
                kept.append(b)
        return kept

    def _build_offset_map(self) -> None:
        """Index map of the offsets ``F_b0``: affine in ``theta = [x, u_max2, x_max2, Q_outer (row-major)]``.

        Probed once from :meth:`blocks` at ``gamma, Q, Y = 0`` (one unit ``theta_k`` at a time), so
        :meth:`_offsets` only writes the few ``theta``-dependent entries (the ``x`` row and column of
        the ellipsoid block, the squared bounds, ``Q_outer``) into a preallocated copy of the constant part.
        """
        n, m, nc = self.n, self.m, len(self.constrained_states)
        q = n + m + nc + (n * n if self.nested else 0)

        def at(theta: np.ndarray) -> list[np.ndarray]:
            x_col = theta[:n].reshape(n, 1)
            u2 = [theta[n + i].reshape(1, 1) for i in range(m)]
            x2 = [theta[n + m + k].reshape(1, 1) for k in range(nc)]
            Q_outer = theta[n + m + nc :].reshape(n, n) if self.nested else None
            return [
                np.asarray(b, dtype=float)
                for b in self.blocks(np.block, 0.0, np.zeros((n, n)), np.zeros((m, n)), x_col, Q_outer, u2, x2)
            ]

        base = at(np.zeros(q))
        self._offset_base = base
        self._offset_buffer = [b.copy() for b in base]
        # per block: (flat entry indices, theta indices, coefficients) of the theta-dependent entries
        entries: list[list[tuple[int, int, float]]] = [[] for _ in base]
        for k in range(q):
            e = np.zeros(q)
            e[k] = 1.0
            for b, (blk, b0) in enumerate(zip(at(e), base, strict=True)):
                for flat in np.flatnonzero(blk.ravel() != b0.ravel()):
                    entries[b].append((int(flat), k, float(blk.ravel()[flat] - b0.ravel()[flat])))
        self._offset_map = [
            (
                b,
                np.array([f for f, _, _ in ent], dtype=int),
                np.array([k for _, k, _ in ent], dtype=int),
                np.array([v for _, _, v in ent]),
            )
            for b, ent in enumerate(entries)
            if ent
        ]

    def _offsets(self, x: np.ndarray, Q_outer: np.ndarray | None, u_max2: np.ndarray, x_max2: np.ndarray) -> list[np.ndarray]:
        """``F_b0`` of every block at ``x`` and the (squared) bounds, in a preallocated buffer (reused per call)."""
        parts = [x, u_max2, x_max2]
        if self.nested:
            assert Q_outer is not None, "a nested problem takes Q_outer (checked by _check_x)"
            parts.append(Q_outer.ravel())
        theta = np.concatenate(parts)
        for b, flat, k, coef in self._offset_map:
            buf = self._offset_buffer[b].reshape(-1)
            buf[flat] = self._offset_base[b].reshape(-1)[flat] + coef * theta[k]
        return self._offset_buffer

    def _solve_ipm(
        self,
        x: np.ndarray,
        Q_outer: np.ndarray | None,
        u_max2: np.ndarray,
        x_max2: np.ndarray,
        blocks: tuple[int, ...] | None = None,
    ) -> tuple[float, np.ndarray, np.ndarray, int]:
        """IPM solve of the (scaled) problem: ``(gamma, Q, Y, iterations)``; raises :class:`SDPError`.

        :param blocks: the blocks to solve with (indices into :attr:`block_names`); ``None``: every
            distinct block (:attr:`ipm_blocks`)
        """
        self._ipm_retry = None
        if self.program is None:
            self._build_program()
        blocks = tuple(self.ipm_blocks) if blocks is None else blocks
        program = self._program(blocks)
        offsets = self._offsets(x, Q_outer, u_max2, x_max2)
        offsets = [offsets[b] for b in blocks]
        res = None
        if self.warm_start and self._last_ipm is not None:
            try:
                res = program.solve(offsets, warm=self._warm_for(blocks), **self.solver_options)
            except SDPError:
                self._last_ipm = None  # retried below from the default start
        if res is None:
            try:
                res = program.solve(offsets, **self.solver_options)
            except SDPError as exc:
                if exc.status not in _IPM_RETRY_STATUSES:
                    raise
                res = program.solve(offsets, step_fraction=IPM_RETRY_STEP_FRACTION, **self.solver_options)
                self._ipm_retry = f"{exc.status} at the default step fraction: {exc}"
        if self.warm_start:
            self._last_ipm, self._last_ipm_blocks = res, blocks
        gamma, Q, Y = self._variables(res.z)
        return gamma, Q, Y, res.iterations

    def _warm_for(self, blocks: tuple[int, ...]) -> SDPResult:
        """The last IPM solution as a start for the program of ``blocks``: its dual matrix for every
        block it had, ``X_b = 0`` for the others (the solver shifts every ``X_b`` into the interior)."""
        last = self._last_ipm
        assert last is not None, "called only with a previous solution"
        if blocks == self._last_ipm_blocks:
            return last
        where = {b: k for k, b in enumerate(self._last_ipm_blocks)}
        X = [last.X[where[b]] if b in where else np.zeros(self._coef[b].shape[1:]) for b in blocks]
        min_eigs = np.array([last.min_eigs[where[b]] if b in where else np.nan for b in blocks])
        return replace(last, X=X, min_eigs=min_eigs)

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
        screened = self._screened_blocks()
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
        self._last_ipm = None
        self._screen_margins = None

    # ------------------------------------------------------------------ solve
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
        is solved once more at :data:`IPM_RETRY_STEP_FRACTION` (``KothareSolution.ipm_retry`` says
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
                    ipm_retry=self._ipm_retry,
                )
            except (SDPError, LMIError) as exc:
                if self.fallback_solver is None:
                    if isinstance(exc, LMIError):
                        raise
                    raise LMIError(f"{FAST_SOLVER} failed on the Kothare LMIs at x={x}: {exc}", status=exc.status) from exc
                fallback = f"{FAST_SOLVER} {getattr(exc, 'status', None) or 'error'}: {exc}"
        sol = self._solve_cvxpy(x, Q_outer, x_s, u_max2, x_max2, Q_outer_s, s2)
        if fallback is not None:
            sol = replace(sol, fallback=fallback)
        return sol

    def _solve_cvxpy(
        self,
        x: np.ndarray,
        Q_outer: np.ndarray | None,
        x_s: np.ndarray,
        u_max2: np.ndarray,
        x_max2: np.ndarray,
        Q_outer_s: np.ndarray | None,
        s2: float,
    ) -> KothareSolution:
        """The DPP cvxpy path on the problem scaled by ``s2 = |x|^2``; verified on the unscaled values."""
        problem = self.problem if self.problem is not None else self._build()
        solver, solver_options = self._cvx_solver, self._cvx_options
        self._x.value = x_s
        self._u_max2.value = u_max2
        self._x_max2.value = x_max2
        if self._Q_outer is not None:  # nested
            self._Q_outer.value = Q_outer_s
        t0 = time.perf_counter()
        attempts = [solver_options]
        if solver == "CLARABEL" and self.retry:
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
            raise self._infeasibility_error(x, Q_outer, status)
        if status != cp.OPTIMAL:
            raise LMIError(f"{solver} ended with status {status!r} at x={x} (only 'optimal' is accepted)", status=status)
        gamma_value, Q_value = self._gamma.value, self._Q.value
        assert gamma_value is not None and Q_value is not None, "an optimal solve sets the variables"
        gamma = float(gamma_value) * s2
        Q = 0.5 * (Q_value + Q_value.T) * s2
        Y = np.array(self._Y.value, dtype=float).reshape(self.m, self.n) * s2
        margins, K = self.verify(gamma, Q, Y, x, Q_outer)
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

    def _infeasibility_error(self, x: np.ndarray, Q_outer: np.ndarray | None, status: str) -> LMIError:
        """Diagnose an infeasible problem: the smallest uniform relaxation ``t`` of all blocks.

        Solves ``min t s.t. block + t I >= 0`` and names the blocks with the largest dual
        multipliers (the ones that make the problem infeasible).
        """
        n = self.n
        t = cp.Variable(name="t")
        gamma, Q, Y = cp.Variable(), cp.Variable((n, n), symmetric=True), cp.Variable((self.m, n))
        lmis = self.blocks(cp.bmat, gamma, Q, Y, x.reshape(-1, 1), Q_outer)
        cons = [0.5 * (M + M.T) + t * np.eye(M.shape[0]) >> 0 for M in lmis]
        # bound the variables so the relaxation is bounded below
        cons += [gamma <= 1e6, cp.trace(Q) <= 1e6 * n]
        relax = cp.Problem(cp.Minimize(t), cons)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)
                relax.solve(solver=self._cvx_solver, **self._cvx_options)
            duals = [float(np.trace(c.dual_value)) if c.dual_value is not None else 0.0 for c in cons[: len(lmis)]]
            order = np.argsort(duals)[::-1]
            total = sum(duals) or 1.0
            binding = [f"{self.block_names[k]} ({duals[k] / total:.0%})" for k in order[:3] if duals[k] > 1e-3 * total]
            if t.value is None:  # no solution: the same TypeError as float(None)
                raise TypeError("the relaxation has no value")
            t_val = float(t.value)
            worst = self.block_names[int(order[0])]
        except (cp.error.SolverError, TypeError, ValueError):
            binding, t_val, worst = ["unknown"], float("nan"), None
        return LMIError(
            f"the Kothare LMIs are infeasible at x={x} ({self._cvx_solver}: {status}); every block must be relaxed by "
            f"t = {t_val:.3e} to become feasible; binding constraints: {', '.join(binding)}",
            constraint=worst,
            violation=t_val,
            status=status,
        )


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

"""A small primal-dual interior-point solver for LMI problems, compiled with numba.

Solves ::

    minimize    c' z
    subject to  F_b(z) = F_b0 + sum_i z_i F_bi  >= 0      for every block b

for a few tens of variables ``z`` (p,) and blocks of size up to a few tens, e.g. the
min-gamma problem of Kothare et al. (1996) (28 variables, ~20 blocks of size <= 17).
Its dual is ``max -sum_b tr(F_b0 X_b) s.t. sum_b tr(F_bi X_b) = c_i, X_b >= 0``.

Method: the infeasible-start primal-dual path-following method with the HKM (``XZ``)
search direction and Mehrotra's predictor-corrector, as in SDPT3 (Toh, Todd & Tutuncu
1999). Each iteration solves the ``p x p`` Schur-complement system
``M_ij = sum_b tr(F_bi X_b F_bj S_b^-1)``, assembled from the sparse ``F_bi`` (COO entries,
stored once in :class:`LMIProgram`; only the offsets ``F_b0`` change between solves): per
block, ``X_b [F_bj S_b^-1]_j`` (sparse rows times ``S_b^-1``, then one matrix product), and
the entries of every ``F_bi`` gathered from it. Step lengths keep ``X`` and ``S`` positive
definite: the smallest eigenvalue of ``L^-1 dX L^-T`` over the blocks, where a block is first
tested by one Cholesky factorization of ``dX - lam X`` against the smallest value so far
(``-step_fraction`` to begin with: above it the step is full) and only the blocks that fail
it get their eigenvalue (Householder tridiagonalization and Sturm bisection, a lower bound
to a relative 1e-7, so a computed step is not longer than that bound allows); the Cholesky
test of the new point, which is what guarantees positive definiteness, halves both steps if
it fails. Equilibration, start, iterations and the final
eigenvalues run in one compiled call (:mod:`controllers.rmpc._ipm_kernels`, numba, compiled
on first use and cached on disk).

Before iterating, every block is equilibrated by a diagonal congruence and every ``F_i``
normalized (same feasible set and optimum; it matters when the data mix scales, like a
squared input bound of 1e-3 next to entries of order 1). Repeated solves of one program for
nearby offsets can start from the previous solution (``warm=``, an :class:`SDPResult`):
``z`` is kept and ``S = F(z)`` of the *new* offsets, shifted into the interior by
``_WARM_S_SHIFT`` (more if ``F(z)`` is not PSD there), and ``X`` the previous dual matrices
shifted by ``_WARM_X_SHIFT`` (``c`` and the ``F_i`` do not change, so they stay dual
feasible). Both shifts are relative to SDPT3's initial point in the equilibrated problem.
Any start is valid for this infeasible-start method: only the iteration count depends on it.

A returned ``z`` is *strictly* feasible: the final ``F_b(z)`` is recomputed from ``z`` and
Cholesky-factorized. Infeasibility is reported from a Farkas certificate (``X >= 0`` with
``tr(F_bi X) ~ 0`` and ``tr(F_b0 X) < 0``); failures raise :class:`SDPError`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NoReturn

import numpy as np

from controllers._blas import single_blas_thread
from controllers.rmpc import _ipm_kernels as _k

__all__ = ["LMIProgram", "SDPError", "SDPResult", "solve_lmi_program"]


class SDPError(RuntimeError):
    """The LMI program is infeasible, unbounded, or the solver did not converge.

    :param message: what happened
    :param status: ``"infeasible"``, ``"unbounded"``, ``"max_iterations"``, ``"stalled"`` or ``"numerical_error"``
    :param iterations: iterations done
    """

    def __init__(self, message: str, *, status: str, iterations: int = 0) -> None:
        super().__init__(message)
        self.status = status
        self.iterations = iterations


@dataclass(frozen=True)
class SDPResult:
    """A strictly feasible, (near-)optimal point of an :class:`LMIProgram`.

    :param z: the variables (p,)
    :param objective: ``c' z``
    :param gap: duality gap ``sum_b tr(X_b S_b)`` at the end (>= 0); ``c'z - gap`` bounds
        the optimum from below
    :param iterations: interior-point iterations
    :param X: the dual matrices, one (s_b, s_b) per block (a certificate of optimality)
    :param min_eigs: smallest eigenvalue of every ``F_b(z)`` (all > 0)
    """

    z: np.ndarray
    objective: float
    gap: float
    iterations: int
    X: list[np.ndarray]
    min_eigs: np.ndarray


_WARM_X_SHIFT = 0.01
"""``warm=``: the previous dual matrices are shifted by this times SDPT3's initial ``X`` scale ``xi``
(equilibrated problem)."""

_WARM_S_SHIFT = 0.05
"""``warm=``: ``S = F(z_prev) + max(_WARM_S_SHIFT * eta, -2 lambda_min F(z_prev)) I`` (``eta``: SDPT3's
initial ``S`` scale, equilibrated problem)."""

_REFINE_FRACTION = 0.01
"""The corrector's direction is refined only while its residual ``|A(dX) - rp|`` exceeds this fraction
of ``max(|rp|, tol_feas * (1 + |c|))`` (the primal residual, or its tolerance)."""

_START_SCALE = 0.1
"""Factor on SDPT3's initial point ``X = xi I, S = eta I`` (equilibrated problem) of a cold start."""


@dataclass(frozen=True)
class _SparseCoefficients:
    """The ``F_bi`` of every block as COO entries sorted by block, then variable (both triangles), in the
    layout of :mod:`controllers.rmpc._ipm_kernels` (see there).

    :param ptr: entries of ``F_bi`` are ``ptr[b * p + i]:ptr[b * p + i + 1]`` (nblocks * p + 1,)
    :param rows: row of every entry in its block (nnz,)
    :param cols: column of every entry in its block (nnz,)
    :param vals: value of every entry (nnz,)
    :param pos: position of every entry in the flat block storage, ``offs[b] + rows * s_b + cols`` (nnz,)
    """

    ptr: np.ndarray
    rows: np.ndarray
    cols: np.ndarray
    vals: np.ndarray
    pos: np.ndarray

    @classmethod
    def from_blocks(cls, blocks: list[np.ndarray]) -> _SparseCoefficients:
        """From the stacks ``[F_b1..F_bp]`` (p, s_b, s_b) of every block."""
        stacks = [(F_i, o, F.shape[1]) for F, o in zip(blocks, _flat_offsets_of(blocks)[:-1], strict=True) for F_i in F]
        nonzeros = [np.nonzero(F_i) for F_i, _, _ in stacks]  # (rows, cols) per (b, i), row-major order
        return cls(
            ptr=np.concatenate([[0], np.cumsum([r.size for r, _ in nonzeros])]).astype(np.int64),
            rows=np.concatenate([r for r, _ in nonzeros]).astype(np.int64),
            cols=np.concatenate([c for _, c in nonzeros]).astype(np.int64),
            vals=np.concatenate([F_i[nz] for (F_i, _, _), nz in zip(stacks, nonzeros, strict=True)]).astype(float),
            pos=np.concatenate([o + r * s + c for (_, o, s), (r, c) in zip(stacks, nonzeros, strict=True)]).astype(np.int64),
        )

    def kernel_args(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(ptr, rows, cols, vals, pos)``: the arguments of the kernels that read the entries."""
        return self.ptr, self.rows, self.cols, self.vals, self.pos


def _flat_offsets_of(blocks: Sequence[np.ndarray]) -> np.ndarray:
    """Start of every block in the flat storage of one (s_b, s_b) matrix per block (nblocks + 1,)."""
    return np.concatenate([[0], np.cumsum([F.shape[-1] ** 2 for F in blocks])]).astype(np.int64)


class LMIProgram:
    """``min c'z s.t. F_b0 + sum_i z_i F_bi >= 0``: fixed ``c`` and ``F_bi``, offsets ``F_b0`` per solve.

    :param c: objective (p,)
    :param coefficients: per block b, the stack ``[F_b1, ..., F_bp]`` of shape (p, s_b, s_b),
        symmetric matrices (symmetrized here)
    :raises ValueError: wrong shapes, non-finite entries, or linearly dependent ``F_i``
        (the Schur complement would be singular)
    """

    def __init__(self, c: np.ndarray, coefficients: Sequence[np.ndarray]) -> None:
        c = np.asarray(c, dtype=float)
        if c.ndim != 1 or c.size == 0 or not np.all(np.isfinite(c)):
            raise ValueError(f"c must be a finite non-empty vector, got shape {c.shape}")
        p = c.size
        if len(coefficients) == 0:
            raise ValueError("at least one LMI block is required")
        blocks = []
        for b, F in enumerate(coefficients):
            F = np.asarray(F, dtype=float)
            if F.ndim != 3 or F.shape[0] != p or F.shape[1] != F.shape[2] or F.shape[1] == 0:
                raise ValueError(f"coefficients[{b}] must have shape ({p}, s, s), got {F.shape}")
            if not np.all(np.isfinite(F)):
                raise ValueError(f"coefficients[{b}] must be finite")
            blocks.append(_symmetric(F))
        stacked = np.concatenate([F.reshape(p, -1) for F in blocks], axis=1)
        if np.linalg.matrix_rank(stacked) < p:
            raise ValueError("the coefficient matrices F_i are linearly dependent: some variable is not determined")
        self.c = c
        self.p = p
        self.sizes = [F.shape[1] for F in blocks]
        self.dim = int(sum(self.sizes))
        self._sizes = np.asarray(self.sizes, dtype=np.int64)
        self._offs = _flat_offsets_of(blocks)  # flat block storage
        self._F = _SparseCoefficients.from_blocks(blocks)
        # max_i |(F_bi)_kk| (dim,): the coefficients' part of the equilibration
        self._diag_F = np.concatenate([np.abs(np.diagonal(F, axis1=-2, axis2=-1)).max(axis=0) for F in blocks])

    # -------------------------------------------------------------- helpers
    def _flat_offsets(self, offsets: Sequence[np.ndarray]) -> np.ndarray:
        """The ``F_b0`` of every block, flat (sum_b s_b^2,), not symmetrized."""
        if len(offsets) != len(self.sizes):
            raise ValueError(f"offsets must hold {len(self.sizes)} blocks, got {len(offsets)}")
        return self._flat_blocks(offsets, "offset")

    def _flat_blocks(self, mats: Sequence[np.ndarray], what: str) -> np.ndarray:
        """Finite (s_b, s_b) matrices, one per block, flat (sum_b s_b^2,): a new array."""
        out = []
        for b, (m, s) in enumerate(zip(mats, self.sizes, strict=True)):
            m = np.asarray(m, dtype=float)
            if m.shape != (s, s):
                raise ValueError(f"{what} block {b} must be ({s}, {s}), got {m.shape}")
            out.append(m.reshape(-1))
        flat = np.concatenate(out)
        if not np.all(np.isfinite(flat)):
            raise ValueError(f"{what}s must be finite")
        return flat

    def _unflat(self, flat: np.ndarray) -> list[np.ndarray]:
        """The (s_b, s_b) blocks of a flat buffer (copies)."""
        o = self._offs
        return [flat[o[b] : o[b + 1]].reshape(s, s).copy() for b, s in enumerate(self.sizes)]

    def _evaluate_flat(self, F: _SparseCoefficients, F0: np.ndarray, z: np.ndarray) -> np.ndarray:
        """``F_b(z)`` of every block, flat."""
        out = F0.copy()
        _k.combine(F.ptr, F.pos, F.vals, self.p, z, out)
        return out

    def evaluate(self, offsets: Sequence[np.ndarray], z: np.ndarray) -> list[np.ndarray]:
        """``F_b(z)`` for every block b, in the order of the blocks."""
        F0 = self._flat_offsets(offsets)
        _k.symmetrize_blocks(F0, self._offs, self._sizes)
        return self._unflat(self._evaluate_flat(self._F, F0, np.asarray(z, dtype=float)))

    # ---------------------------------------------------------------- solve
    def solve(
        self,
        offsets: Sequence[np.ndarray],
        *,
        tol_gap: float = 1e-7,
        tol_feas: float = 1e-6,
        max_iter: int = 60,
        step_fraction: float = 0.93,
        refine: int = 1,
        warm: SDPResult | None = None,
        verbose: bool = False,
    ) -> SDPResult:
        """Solve for the offsets ``F_b0`` (one (s_b, s_b) matrix per block).

        :param tol_gap: stop when ``gap <= tol_gap * (1 + |c'z|)``
        :param tol_feas: and the residuals (of the equilibrated problem) relative to
            ``1 + ||c||`` / ``1 + ||F_0||`` are below this
        :param max_iter: iteration limit
        :param step_fraction: fraction of the step to the boundary of the PD cone
        :param refine: at most this many iterative-refinement steps of the corrector's Newton direction
            (1 by default: the Schur complement is ill-conditioned near the optimum), each only while the
            direction's residual ``|A(dX) - rp|`` exceeds ``_REFINE_FRACTION`` times the larger of
            ``|rp|`` and ``tol_feas * (1 + |c|)`` (below, a full step still cuts the primal residual
            100-fold, or the error is far below the tolerance); the predictor direction, which only
            sets the centering parameter and a second-order term, is not refined
        :param warm: a previous solution of this program (for other offsets): start from its
            ``z`` and dual matrices ``X``, shifted into the interior (see the module docstring)
            instead of SDPT3's default point; it need not be feasible for the new offsets
        :param verbose: print one line per iteration (objective, gap, residuals, step lengths), after the solve
        :raises SDPError: infeasible, unbounded, not converged or numerical breakdown
        :raises ValueError: offsets of the wrong shape or not finite
        """
        F0 = self._flat_offsets(offsets)
        if warm is None:
            z_warm, X_warm = np.zeros(self.p), np.zeros_like(F0)
        else:
            if warm.z.shape != (self.p,) or len(warm.X) != len(self.sizes):
                raise ValueError(
                    f"warm must be a solution of this program ({self.p} variables, "
                    f"{len(self.sizes)} blocks), got {warm.z.shape[0]} and {len(warm.X)}"
                )
            z_warm, X_warm = np.asarray(warm.z, dtype=float), self._flat_blocks(warm.X, "warm.X")
        F = self._F
        with single_blas_thread():  # small products: threads cost more than they give
            code, z, X, min_eigs, iterations, history = _k.solve(
                self.c, F0, self._diag_F, *F.kernel_args(), self._offs, self._sizes, z_warm, X_warm, warm is not None,
                _START_SCALE, _WARM_X_SHIFT, _WARM_S_SHIFT,
                tol_gap, tol_feas, max_iter, step_fraction, refine, _REFINE_FRACTION,
            )  # fmt: skip
        if verbose:
            _print_history(history)
        if code != _k.CONVERGED:
            if code == _k.START_NOT_PD:
                raise SDPError("the starting point is not positive definite", status="numerical_error")
            obj, gap, pinf, dinf = history[-1, :4]
            _raise_failure(_k.STATUS_NAMES[code], iterations, max_iter, obj, gap, pinf, dinf)
        if not np.all(min_eigs > 0):
            b = int(np.argmin(min_eigs))
            raise SDPError(
                f"numerical breakdown: block {b} has eigenvalue {min_eigs[b]:.3e} at the solution",
                status="numerical_error",
                iterations=iterations,
            )
        return SDPResult(
            z=z,
            objective=float(self.c @ z),
            gap=float(history[-1, 1]),
            iterations=iterations,
            X=self._unflat(X),
            min_eigs=min_eigs,
        )


def _symmetric(a: np.ndarray) -> np.ndarray:
    return 0.5 * (a + np.swapaxes(a, -1, -2))


def _print_history(history: np.ndarray) -> None:
    """One line per iteration of a :func:`_ipm_kernels.solve` history."""
    for it, (obj, gap, pinf, dinf, sigma, ap, ad) in enumerate(history):
        print(f"{it:3d} obj {obj:+.8e} gap {gap:.2e} pinf {pinf:.2e} dinf {dinf:.2e}")
        if not np.isnan(sigma):
            print(f"    sigma {sigma:.2e} step primal {ap:.3f} dual {ad:.3f}")


def _raise_failure(status: str, iterations: int, max_iter: int, obj: float, gap: float, pinf: float, dinf: float) -> NoReturn:
    """Raise the :class:`SDPError` of an iteration that ended with ``status`` (not converged)."""
    if status == "infeasible":
        raise SDPError(
            "the LMIs are infeasible: no z makes every block positive definite "
            f"(Farkas certificate found after {iterations} iterations)",
            status=status,
            iterations=iterations,
        )
    if status == "unbounded":
        raise SDPError(f"the objective is unbounded below (c'z = {obj:.3e})", status=status, iterations=iterations)
    if status == "numerical_error":
        raise SDPError(
            f"numerical breakdown after {iterations} iterations (a matrix lost definiteness)",
            status=status,
            iterations=iterations,
        )
    if status == "stalled":
        raise SDPError(
            f"stalled after {iterations} iterations: gap {gap:.2e}, primal residual {pinf:.2e}, dual residual {dinf:.2e}",
            status=status,
            iterations=iterations,
        )
    raise SDPError(
        f"not converged in {max_iter} iterations: gap {gap:.2e}, primal residual {pinf:.2e}, dual residual {dinf:.2e}",
        status=status,
        iterations=iterations,
    )


def solve_lmi_program(
    c: np.ndarray, offsets: Sequence[np.ndarray], coefficients: Sequence[np.ndarray], **options
) -> SDPResult:
    """One-shot ``min c'z s.t. F_b0 + sum_i z_i F_bi >= 0``; keep an :class:`LMIProgram` for re-solves.

    :param c: objective (p,)
    :param offsets: ``F_b0`` per block, (s_b, s_b)
    :param coefficients: ``[F_b1..F_bp]`` per block, (p, s_b, s_b)
    :param options: see :meth:`LMIProgram.solve`
    """
    return LMIProgram(c, coefficients).solve(offsets, **options)

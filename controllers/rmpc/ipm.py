"""A small dense primal-dual interior-point solver for LMI problems, in numpy.

Solves ::

    minimize    c' z
    subject to  F_b(z) = F_b0 + sum_i z_i F_bi  >= 0      for every block b

for a few tens of variables ``z`` (p,) and blocks of size up to a few tens, e.g. the
min-gamma problem of Kothare et al. (1996) (28 variables, ~20 blocks of size <= 17).
Its dual is ``max -sum_b tr(F_b0 X_b) s.t. sum_b tr(F_bi X_b) = c_i, X_b >= 0``.

Method: the infeasible-start primal-dual path-following method with the HKM (``XZ``)
search direction and Mehrotra's predictor-corrector, as in SDPT3 (Toh, Todd & Tutuncu
1999). Each iteration solves the ``p x p`` Schur-complement system
``M_ij = sum_b tr(F_bi X_b F_bj S_b^-1)``, assembled with batched BLAS products over the
blocks of equal size (the coefficient matrices ``F_bi`` are stacked once in
:class:`LMIProgram`; only the offsets ``F_b0`` change between solves). Step lengths keep
``X`` and ``S`` positive definite (smallest eigenvalue of ``L^-1 dX L^-T``).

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
from typing import NoReturn, cast

import numpy as np
from scipy.linalg.lapack import dpotrs as _potrs
from scipy.linalg.lapack import dtrtri as _trtri

from controllers._blas import single_blas_thread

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


class _Group:
    """The blocks of one size ``s``: indices into the block list and stacked ``F_bi`` (nb, p, s, s)."""

    def __init__(self, index: list[int], F: np.ndarray) -> None:
        self.index = np.asarray(index, dtype=int)
        self.F = F  # (nb, p, s, s)
        nb, p, s, _ = F.shape
        self.size = s
        self.nb = nb
        # F_p[i] = all blocks' F_bi flattened: sum_i z_i F_bi = (z @ F_p), <F_bi, W_b> summed = F_p @ W.ravel()
        self.F_p = np.ascontiguousarray(F.transpose(1, 0, 2, 3).reshape(p, nb * s * s))

    def congruence(self, A: np.ndarray, B: np.ndarray) -> np.ndarray:
        """``A_b F_bi B_b`` for stacks ``A, B`` (nb, s, s), flattened to (p, nb * s * s)."""
        # broadcast matmuls over (block, variable): no transposed copy of the (nb, p, s, s) stack in
        # between (measured 8% of an online solve faster than one GEMM per block with two transposes)
        return ((A[:, None] @ self.F) @ B[:, None]).transpose(1, 0, 2, 3).reshape(self.F_p.shape[0], -1)

    def combine(self, z: np.ndarray) -> np.ndarray:
        """``sum_i z_i F_bi`` (nb, s, s)."""
        return (z @ self.F_p).reshape(self.nb, self.size, self.size)

    def traces(self, W: np.ndarray) -> np.ndarray:
        """``(sum_b tr(F_bi W_b))_i`` (p,) for a symmetric stack ``W`` (nb, s, s)."""
        return self.F_p @ W.reshape(-1)


def _symmetric(a: np.ndarray) -> np.ndarray:
    return 0.5 * (a + np.swapaxes(a, -1, -2))


def _all_positive_definite(stacks: list[np.ndarray]) -> bool:
    try:
        for a in stacks:
            np.linalg.cholesky(a)
    except np.linalg.LinAlgError:
        return False
    return True


def _smallest_eigenvalues(V: np.ndarray) -> np.ndarray:
    """Smallest eigenvalue of every matrix of a stack ``V`` (k, s, s) of symmetric matrices (k,);
    only the lower triangles are read."""
    return np.linalg.eigvalsh(V)[:, 0]


def _triangular_inverses(L: np.ndarray) -> np.ndarray:
    """Inverses of a stack ``L`` (k, s, s) of lower-triangular matrices with zero upper triangles
    (Cholesky factors): one LAPACK ``trtri`` each (a quarter of ``np.linalg.inv``'s time on 17 x 17)."""
    out = np.empty_like(L)
    for k, lk in enumerate(L):
        out[k], info = _trtri(lk, lower=1)
        if info != 0:  # pragma: no cover - a Cholesky factor has a positive diagonal
            raise SDPError(f"LAPACK trtri failed (info {info})", status="numerical_error")
    return out


def _cholesky_solve(L: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(L L')^-1 b`` for a lower Cholesky factor ``L`` (p, p) and ``b`` (p,): one LAPACK ``potrs``."""
    x, info = _potrs(L, b, lower=1)
    if info != 0:  # pragma: no cover - only for malformed arguments
        raise SDPError(f"LAPACK potrs failed (info {info})", status="numerical_error")
    return x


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
        by_size: dict[int, list[int]] = {}
        for b, s in enumerate(self.sizes):
            by_size.setdefault(s, []).append(b)
        self.groups = [_Group(idx, np.stack([blocks[b] for b in idx])) for idx in by_size.values()]
        # max_i |(F_bi)_kk| per group (nb, s): the coefficients' part of the equilibration
        self._diag_F = [np.abs(np.diagonal(g.F, axis1=-2, axis2=-1)).max(axis=1) for g in self.groups]
        # (D, equilibrated groups, nu) of the last solve: reused while the scaling D does not change
        self._scaled_cache: tuple[list[np.ndarray], list[_Group], np.ndarray] | None = None

    # -------------------------------------------------------------- helpers
    def _group_offsets(self, offsets: Sequence[np.ndarray]) -> list[np.ndarray]:
        if len(offsets) != len(self.sizes):
            raise ValueError(f"offsets must hold {len(self.sizes)} blocks, got {len(offsets)}")
        out = []
        for g in self.groups:
            F0 = np.stack([np.asarray(offsets[b], dtype=float) for b in g.index])
            if F0.shape[1:] != (g.size, g.size):
                raise ValueError(f"offset blocks {list(g.index)} must be ({g.size}, {g.size}), got {F0.shape[1:]}")
            if not np.all(np.isfinite(F0)):
                raise ValueError("offsets must be finite")
            out.append(_symmetric(F0))
        return out

    @staticmethod
    def _evaluate(groups: list[_Group], F0: list[np.ndarray], z: np.ndarray) -> list[np.ndarray]:
        """``F_b(z)`` per group, stacks (nb, s, s)."""
        return [f0 + g.combine(z) for f0, g in zip(F0, groups, strict=True)]

    def evaluate(self, offsets: Sequence[np.ndarray], z: np.ndarray) -> list[np.ndarray]:
        """``F_b(z)`` for every block b, in the order of the blocks."""
        stacks = self._evaluate(self.groups, self._group_offsets(offsets), np.asarray(z, dtype=float))
        out: list[np.ndarray] = [np.empty(0)] * len(self.sizes)
        for g, f in zip(self.groups, stacks, strict=True):
            for k, b in enumerate(g.index):
                out[b] = f[k]
        return out

    @staticmethod
    def _trace_F(groups: list[_Group], W: list[np.ndarray]) -> np.ndarray:
        """``(sum_b tr(F_bi W_b))_i`` (p,) for symmetric ``W`` (stacks per group)."""
        # cast: sum() of a non-empty generator of arrays (there is at least one group) is an array, not 0
        return cast(np.ndarray, sum(g.traces(w) for g, w in zip(groups, W, strict=True)))

    def _scaled(self, F0: list[np.ndarray]) -> tuple[list[_Group], list[np.ndarray], list[np.ndarray], np.ndarray]:
        """Equilibrate: congruence ``D_b F_b D_b`` with ``D_b = diag(1/sqrt(max_i |(F_bi)_kk|))``
        (``i = 0..p``), then unit-norm coefficient matrices (``z_i = w_i / nu_i``).

        Same feasible set and optimum; much better conditioned when the data mix scales
        (e.g. a squared input bound 1e-3 next to entries of order 1).

        :returns: ``(scaled groups, scaled offsets, D per group (nb, s), nu (p,))``
        """
        D, F0s = [], []
        for f0, diag_F in zip(F0, self._diag_F, strict=True):
            diag = np.maximum(np.abs(np.diagonal(f0, axis1=-2, axis2=-1)), diag_F)  # (nb, s)
            d = np.where(diag > 0, 1.0 / np.sqrt(np.where(diag > 0, diag, 1.0)), 1.0)
            D.append(d)
            F0s.append(f0 * (d[:, :, None] * d[:, None, :]))
        cached = self._scaled_cache
        if cached is not None and all(np.array_equal(a, b) for a, b in zip(cached[0], D, strict=True)):
            return cached[1], F0s, D, cached[2]  # the same scaling as the previous solve (only F_0 changed)
        Fs = [g.F * (d[:, :, None] * d[:, None, :])[:, None] for g, d in zip(self.groups, D, strict=True)]
        nu = np.sqrt(sum(np.sum(F * F, axis=(0, 2, 3)) for F in Fs))
        groups = [_Group(list(g.index), F / nu[None, :, None, None]) for g, F in zip(self.groups, Fs, strict=True)]
        self._scaled_cache = (D, groups, nu)
        return groups, F0s, D, nu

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
        :param verbose: print one line per iteration (objective, gap, residuals, step lengths)
        :raises SDPError: infeasible, unbounded, not converged or numerical breakdown
        :raises ValueError: offsets of the wrong shape or not finite
        """
        F0 = self._group_offsets(offsets)
        groups, F0s, D, nu = self._scaled(F0)
        start = None
        if warm is not None:
            if warm.z.shape != (self.p,) or len(warm.X) != len(self.sizes):
                raise ValueError(
                    f"warm must be a solution of this program ({self.p} variables, "
                    f"{len(self.sizes)} blocks), got {warm.z.shape[0]} and {len(warm.X)}"
                )
            X_warm = []
            for g, d in zip(self.groups, D, strict=True):
                Xg = np.stack([np.asarray(warm.X[b], dtype=float) for b in g.index])
                if Xg.shape[1:] != (g.size, g.size) or not np.all(np.isfinite(Xg)):
                    raise ValueError(f"warm.X blocks {list(g.index)} must be finite ({g.size}, {g.size})")
                X_warm.append(_symmetric(Xg) / (d[:, :, None] * d[:, None, :]))  # X -> D^-1 X D^-1
            start = (np.asarray(warm.z, dtype=float) * nu, X_warm)
        with single_blas_thread():  # small products: threads cost more than they give
            w, Xs, iterations, gap = self._iterate(
                self.c / nu, groups, F0s, tol_gap, tol_feas, max_iter, step_fraction, refine, start, verbose
            )
        z = w / nu
        min_eigs = np.empty(len(self.sizes))
        X: list[np.ndarray] = [np.empty(0)] * len(self.sizes)
        for g, f, x, d in zip(self.groups, self._evaluate(self.groups, F0, z), Xs, D, strict=True):
            min_eigs[g.index] = np.linalg.eigvalsh(f)[:, 0]
            for k, b in enumerate(g.index):
                X[b] = d[k][:, None] * x[k] * d[k][None, :]
        if not np.all(min_eigs > 0):
            b = int(np.argmin(min_eigs))
            raise SDPError(
                f"numerical breakdown: block {b} has eigenvalue {min_eigs[b]:.3e} at the solution",
                status="numerical_error",
                iterations=iterations,
            )
        return SDPResult(z=z, objective=float(self.c @ z), gap=gap, iterations=iterations, X=X, min_eigs=min_eigs)

    def _iterate(
        self,
        c: np.ndarray,
        groups: list[_Group],
        F0: list[np.ndarray],
        tol_gap: float,
        tol_feas: float,
        max_iter: int,
        step_fraction: float,
        refine: int,
        start: tuple[np.ndarray, list[np.ndarray]] | None,
        verbose: bool,
    ) -> tuple[np.ndarray, list[np.ndarray], int, float]:
        """Mehrotra predictor-corrector iterations (HKM direction).

        Per iteration and block-size group: one inverse of the Cholesky factors of the stack
        ``[X; S]``, one Gram product for the Schur complement, one ``eigvalsh`` per step-length
        computation (predictor and corrector). The Cholesky factorization that accepts a step
        (``X`` and ``S`` positive definite) is the next iteration's.

        :param start: ``(z, X stacks)`` of a previous solution (equilibrated), or ``None`` for SDPT3's start
        :returns: ``(z, X stacks, iterations, gap)``
        """
        n = self.dim
        norm_c = 1.0 + float(np.linalg.norm(c))
        norm_F0 = 1.0 + float(np.sqrt(sum(np.sum(f * f) for f in F0)))
        eyes = [np.eye(g.size) for g in groups]
        nbs = [len(g.index) for g in groups]
        z, X, S = self._initial_point(c, groups, F0, norm_F0, eyes, nbs, start)
        try:
            chol = [np.linalg.cholesky(np.concatenate([x, s_])) for x, s_ in zip(X, S, strict=True)]
        except np.linalg.LinAlgError:
            raise SDPError("the starting point is not positive definite", status="numerical_error") from None
        gaps: list[float] = []
        status, obj, gap, pinf, dinf = "max_iterations", 0.0, np.inf, np.inf, np.inf
        it = 0
        for it in range(max_iter + 1):
            Fz = self._evaluate(groups, F0, z)
            Rd = [f - s for f, s in zip(Fz, S, strict=True)]  # F(z) - S
            rp = c - self._trace_F(groups, X)  # c - A(X)
            gap = float(sum(np.vdot(x, s) for x, s in zip(X, S, strict=True)))
            obj = float(c @ z)
            dinf = float(np.sqrt(sum(np.vdot(r, r) for r in Rd))) / norm_F0
            pinf = float(np.linalg.norm(rp)) / norm_c
            if verbose:
                print(f"{it:3d} obj {obj:+.8e} gap {gap:.2e} pinf {pinf:.2e} dinf {dinf:.2e}")
            if gap <= tol_gap * (1.0 + abs(obj)) and pinf <= tol_feas and dinf <= tol_feas and _all_positive_definite(Fz):
                return z, X, it, gap
            stop = _stop_status(c, F0, X, z, rp, obj, gap, dinf, norm_c, tol_feas, gaps)
            if stop is not None:
                status = stop
                break
            if it == max_iter:
                break
            newton = _NewtonSystem.factorize(groups, nbs, chol, X, Rd, rp)
            if newton is None:
                status = "numerical_error"
                break
            XS = [x @ s for x, s in zip(X, S, strict=True)]
            mu = gap / n
            # predictor (affine scaling direction)
            _dz_a, dS_a, dX_a = newton.direction([-xs for xs in XS], 0)  # only sets sigma and a 2nd-order term
            ap, ad = newton.steps(dX_a, dS_a, step_fraction)
            gap_a = float(sum(np.vdot(x + ap * dx, s + ad * ds) for x, dx, s, ds in zip(X, dX_a, S, dS_a, strict=True)))
            expon = max(1.0, 3.0 * min(ap, ad) ** 2)
            sigma = min(1.0, max(0.0, gap_a / gap) ** expon)
            # corrector (centering + second-order term)
            Rc = [sigma * mu * e - xs - dxa @ dsa for e, xs, dxa, dsa in zip(eyes, XS, dX_a, dS_a, strict=True)]
            dz, dS, dX = newton.direction(Rc, refine, _REFINE_FRACTION * max(float(np.linalg.norm(rp)), tol_feas * norm_c))
            ap, ad = newton.steps(dX, dS, step_fraction)
            if verbose:
                print(f"    sigma {sigma:.2e} step primal {ap:.3f} dual {ad:.3f}")
            accepted = self._accept_step(groups, F0, z, X, S, dz, dX, dS, ap, ad)
            if accepted is None:
                status = "numerical_error"
                break
            X, S, chol = accepted
            z = z + ad * dz
        _raise_failure(status, min(it, max_iter), max_iter, obj, gap, pinf, dinf)

    def _initial_point(
        self,
        c: np.ndarray,
        groups: list[_Group],
        F0: list[np.ndarray],
        norm_F0: float,
        eyes: list[np.ndarray],
        nbs: list[int],
        start: tuple[np.ndarray, list[np.ndarray]] | None,
    ) -> tuple[np.ndarray, list[np.ndarray], list[np.ndarray]]:
        """``(z, X, S)`` to start from: SDPT3's initial point (cold) or ``start`` shifted into the interior (warm)."""
        n, p = self.dim, self.p
        # SDPT3's initial point X = xi I, S = eta I, z = 0 (not feasible: the residuals vanish
        # on the way), scaled down by _START_SCALE
        col_norms = np.sqrt(sum(np.sum(g.F_p * g.F_p, axis=1) for g in groups))
        xi = _START_SCALE * max(10.0, np.sqrt(n), n * float(np.max((1.0 + np.abs(c)) / (1.0 + col_norms))))
        eta = _START_SCALE * max(10.0, np.sqrt(n), norm_F0, float(col_norms.max()))
        if start is None:
            z = np.zeros(p)
            X = [xi * np.broadcast_to(e, (nb, *e.shape)).copy() for nb, e in zip(nbs, eyes, strict=True)]
            S = [eta * np.broadcast_to(e, (nb, *e.shape)).copy() for nb, e in zip(nbs, eyes, strict=True)]
        else:
            z, X_prev = start
            X = [x + _WARM_X_SHIFT * xi * e for x, e in zip(X_prev, eyes, strict=True)]
            Fz = self._evaluate(groups, F0, z)
            lam = min(float(_smallest_eigenvalues(f).min()) for f in Fz)
            shift = max(_WARM_S_SHIFT * eta, -2.0 * lam)
            S = [f + shift * e for f, e in zip(Fz, eyes, strict=True)]
        return z, X, S

    def _accept_step(
        self,
        groups: list[_Group],
        F0: list[np.ndarray],
        z: np.ndarray,
        X: list[np.ndarray],
        S: list[np.ndarray],
        dz: np.ndarray,
        dX: list[np.ndarray],
        dS: list[np.ndarray],
        ap: float,
        ad: float,
    ) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]] | None:
        """``(X + ap dX, S + ad dS, their Cholesky factors)``, halving both steps until ``X`` and ``S``
        are positive definite (at most 30 times); ``None`` if they never are."""
        for _ in range(30):  # the eigenvalue step bound is inexact near the boundary: back off
            X_new = [x + ap * dx for x, dx in zip(X, dX, strict=True)]
            S_new = (
                self._evaluate(groups, F0, z + ad * dz) if ad == 1.0 else [s + ad * ds for s, ds in zip(S, dS, strict=True)]
            )  # at a full step: dual feasible, no drift
            try:  # the factors of the accepted point are the next iteration's
                chol = [np.linalg.cholesky(np.concatenate([x, s_])) for x, s_ in zip(X_new, S_new, strict=True)]
                return X_new, S_new, chol
            except np.linalg.LinAlgError:
                ap, ad = 0.5 * ap, 0.5 * ad
        return None


def _stop_status(
    c: np.ndarray,
    F0: list[np.ndarray],
    X: list[np.ndarray],
    z: np.ndarray,
    rp: np.ndarray,
    obj: float,
    gap: float,
    dinf: float,
    norm_c: float,
    tol_feas: float,
    gaps: list[float],
) -> str | None:
    """``"infeasible"``, ``"unbounded"`` or ``"stalled"`` if the iterations should stop there, else ``None``;
    appends this iteration's gap to ``gaps`` (the history of the stall test) unless infeasible or unbounded."""
    # Farkas certificate of infeasibility: X >= 0, A(X) ~ 0, tr(F0 X) < 0
    trF0X = float(sum(np.vdot(f, x) for f, x in zip(F0, X, strict=True)))
    if trF0X < 0 and np.linalg.norm(c - rp) <= 1e-8 * -trF0X * norm_c:
        return "infeasible"
    if obj < 0 and dinf <= tol_feas and -obj > 1e10 * norm_c * (1.0 + float(np.linalg.norm(z)) ** 0.5):
        return "unbounded"
    gaps.append(gap if dinf <= tol_feas else np.inf)
    if len(gaps) > 5 and gaps[-6] < np.inf and gap >= 0.9 * gaps[-6]:  # dual feasible, no progress
        return "stalled"
    return None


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


@dataclass(frozen=True)
class _NewtonSystem:
    """The factorized Newton equations of one iteration at ``(z, X, S)`` (HKM direction).

    :param groups: the (equilibrated) block groups
    :param nbs: blocks per group
    :param X: the dual matrices, stacks per group
    :param Rd: ``F(z) - S`` per group
    :param rp: ``c - A(X)`` (p,)
    :param L_inv: inverses of the Cholesky factors ``[L_X; L_S]`` of ``[X; S]`` per group
    :param S_inv: ``S^-1`` per group
    :param L_M: Cholesky factor of the Schur complement (p, p)
    :param XRd: ``X Rd`` per group
    """

    groups: list[_Group]
    nbs: list[int]
    X: list[np.ndarray]
    Rd: list[np.ndarray]
    rp: np.ndarray
    L_inv: list[np.ndarray]
    S_inv: list[np.ndarray]
    L_M: np.ndarray
    XRd: list[np.ndarray]

    @classmethod
    def factorize(
        cls,
        groups: list[_Group],
        nbs: list[int],
        chol: list[np.ndarray],
        X: list[np.ndarray],
        Rd: list[np.ndarray],
        rp: np.ndarray,
    ) -> _NewtonSystem | None:
        """From the Cholesky factors ``chol`` of ``[X; S]`` per group; ``None`` if the Schur complement
        is not positive definite (even with a tiny diagonal regularization)."""
        # [L_X; L_S] per group (from the step test), their inverses in one call per group
        L_X = [l[:nb] for l, nb in zip(chol, nbs, strict=True)]
        L_inv = [_triangular_inverses(l) for l in chol]
        LS_inv = [li[nb:] for li, nb in zip(L_inv, nbs, strict=True)]
        S_inv = [np.swapaxes(li, -1, -2) @ li for li in LS_inv]
        # Schur complement M_ij = sum_b tr(F_bi X F_bj S^-1) = <G_i, G_j> with G_bi = L_S^-1 F_bi L_X
        # (X = L_X L_X', S = L_S L_S'): one Gram matrix, symmetric PSD by construction
        G = np.concatenate([g.congruence(li, lx) for g, li, lx in zip(groups, LS_inv, L_X, strict=True)], axis=1)
        M = G @ G.T
        try:
            L_M = np.linalg.cholesky(M)
        except np.linalg.LinAlgError:
            M[np.diag_indices_from(M)] += 1e-12 * max(1.0, float(np.abs(np.diag(M)).max()))
            try:
                L_M = np.linalg.cholesky(M)
            except np.linalg.LinAlgError:
                return None
        XRd = [x @ rd for x, rd in zip(X, Rd, strict=True)]
        return cls(groups=groups, nbs=nbs, X=X, Rd=Rd, rp=rp, L_inv=L_inv, S_inv=S_inv, L_M=L_M, XRd=XRd)

    def direction(
        self, Rc: list[np.ndarray], refine: int, refine_tol: float = 0.0
    ) -> tuple[np.ndarray, list[np.ndarray], list[np.ndarray]]:
        """Solve ``dX S + X dS = Rc``, ``dS = sum dz_i F_i + Rd``, ``A(dX) = rp``: ``(dz, dS, dX)``.

        :param refine: at most this many iterative-refinement steps of ``dz``
        :param refine_tol: refine only while ``|A(dX) - rp| > refine_tol``
        """
        groups, rp, L_M = self.groups, self.rp, self.L_M
        # tr(F_i W) = tr(F_i sym(W)) for symmetric F_i: no symmetrization needed here
        W = [(rc - xrd) @ si for rc, xrd, si in zip(Rc, self.XRd, self.S_inv, strict=True)]
        dz = _cholesky_solve(L_M, LMIProgram._trace_F(groups, W) - rp)
        for k in range(refine + 1):  # iterative refinement of A(dX) = rp (M is ill-conditioned late)
            dS = [g.combine(dz) + rd for g, rd in zip(groups, self.Rd, strict=True)]
            dX = [_symmetric((rc - x @ ds) @ si) for rc, x, ds, si in zip(Rc, self.X, dS, self.S_inv, strict=True)]
            if k < refine:
                residual = LMIProgram._trace_F(groups, dX) - rp
                if float(np.linalg.norm(residual)) <= refine_tol:
                    break
                dz = dz + _cholesky_solve(L_M, residual)
        return dz, dS, dX

    def scaled_directions(self, dX: list[np.ndarray], dS: list[np.ndarray]) -> list[np.ndarray]:
        """``[L_X^-1 dX L_X^-T; L_S^-1 dS L_S^-T]`` per group."""
        return [li @ np.concatenate([dx, ds]) @ np.swapaxes(li, -1, -2) for li, dx, ds in zip(self.L_inv, dX, dS, strict=True)]

    def steps(self, dX: list[np.ndarray], dS: list[np.ndarray], step_fraction: float) -> tuple[float, float]:
        """Largest steps keeping ``X + a dX`` and ``S + a dS`` PD (times ``step_fraction``, <= 1)."""
        lam_p, lam_d = np.inf, np.inf
        for V, nb in zip(self.scaled_directions(dX, dS), self.nbs, strict=True):
            w = _smallest_eigenvalues(V)
            lam_p, lam_d = min(lam_p, float(w[:nb].min())), min(lam_d, float(w[nb:].min()))
        ap = np.inf if lam_p >= 0 else -1.0 / lam_p
        ad = np.inf if lam_d >= 0 else -1.0 / lam_d
        return min(1.0, step_fraction * ap), min(1.0, step_fraction * ad)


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

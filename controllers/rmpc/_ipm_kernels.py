"""The numba kernels of :mod:`controllers.rmpc.ipm`: one compiled interior-point solve.

The blocks of a program are stored flat: block ``b`` has size ``sizes[b]`` and its matrices
(``F_b0``, ``X_b``, ``S_b``, ...) occupy ``buf[offs[b]:offs[b + 1]]`` of a float buffer
(``offs[-1] = sum_b s_b^2``), row-major. The coefficient matrices ``F_bi`` are sparse
(a few percent nonzero) and held as COO entries sorted by block, then variable: the entries
of ``F_bi`` are ``ptr[b * p + i]:ptr[b * p + i + 1]`` of ``rows, cols, vals`` (both triangles), and
``pos`` is every entry's position in the flat buffer (``offs[b] + rows * s_b + cols``).

Every function is compiled on first use and cached on disk (:func:`rmpc_env._jit.compiled`, no
``fastmath``: the IEEE semantics of the step-length and definiteness tests are kept, and loops are written
in orders that vectorize without reassociation: axpys, not dot products). :func:`solve` runs a
whole solve (equilibration, start, Mehrotra iterations, final eigenvalues) without returning to
Python; the dense products of the (small) blocks are left to numba's ``@`` (BLAS).
"""

from __future__ import annotations

import numpy as np

from rmpc_env._jit import compiled

# status codes of :func:`solve` (the names are SDPError statuses)
CONVERGED, MAX_ITERATIONS, INFEASIBLE, UNBOUNDED, STALLED, NUMERICAL_ERROR, START_NOT_PD = range(7)
CONTINUE = -1
"""What :func:`stop_status` returns when the iterations go on (not a status of :func:`solve`)."""
STATUS_NAMES = ("converged", "max_iterations", "infeasible", "unbounded", "stalled", "numerical_error", "numerical_error")
HISTORY_COLUMNS = ("obj", "gap", "pinf", "dinf", "sigma", "ap", "ad")
"""Columns of :func:`solve`'s per-iteration history (``sigma, ap, ad``: NaN on the last row)."""


# ----------------------------------------------------------------------------- dense helpers
@compiled
def block(buf: np.ndarray, offs: np.ndarray, sizes: np.ndarray, b: int) -> np.ndarray:
    """The (s_b, s_b) view of block ``b`` of a flat buffer."""
    return buf[offs[b] : offs[b + 1]].reshape(sizes[b], sizes[b])


@compiled
def cholesky(A: np.ndarray, L: np.ndarray) -> bool:
    """Lower Cholesky factor of a symmetric ``A`` (s, s) (lower triangle read) into ``L`` (upper triangle
    zeroed); ``False`` if ``A`` is not numerically positive definite.

    Right-looking (outer-product) order: the updates of the trailing rows are independent axpys, which
    compile to vector instructions (a dot-product order is bound by the latency of its additions).
    """
    s = A.shape[0]
    col = np.empty(s)
    for i in range(s):
        for j in range(i + 1):
            L[i, j] = A[i, j]
        for j in range(i + 1, s):
            L[i, j] = 0.0
    for k in range(s):
        d = L[k, k]
        if not d > 0.0:  # also NaN
            return False
        d = np.sqrt(d)
        L[k, k] = d
        for i in range(k + 1, s):
            L[i, k] /= d
            col[i] = L[i, k]
        for i in range(k + 1, s):
            lik = col[i]
            for j in range(k + 1, i + 1):
                L[i, j] -= lik * col[j]
    return True


@compiled
def lower_inverse(L: np.ndarray, out: np.ndarray) -> None:
    """Inverse of a lower-triangular ``L`` (s, s) with a nonzero diagonal into ``out`` (lower triangular):
    forward substitution on the identity, by rows (axpys on the nonzero part of each row)."""
    s = L.shape[0]
    out[:, :] = 0.0
    for k in range(s):
        out[k, k] = 1.0
    for k in range(s):
        d = 1.0 / L[k, k]
        for j in range(k + 1):
            out[k, j] *= d
        for i in range(k + 1, s):
            lik = L[i, k]
            for j in range(k + 1):
                out[i, j] -= lik * out[k, j]


@compiled
def cholesky_solve(L: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(L L')^-1 b`` for a lower Cholesky factor ``L`` (p, p) and ``b`` (p,)."""
    p = L.shape[0]
    y = b.copy()
    for i in range(p):
        v = y[i]
        for k in range(i):
            v -= L[i, k] * y[k]
        y[i] = v / L[i, i]
    for i in range(p - 1, -1, -1):
        v = y[i]
        for k in range(i + 1, p):
            v -= L[k, i] * y[k]
        y[i] = v / L[i, i]
    return y


@compiled
def smallest_eigenvalue(A: np.ndarray, rtol: float = 0.0) -> float:
    """A lower bound of the smallest eigenvalue of a symmetric ``A`` (s, s) (lower triangle read;
    overwritten).

    Householder tridiagonalization, then bisection on the Sturm sequence from the Gershgorin lower bound
    and the smallest diagonal entry, until the bracket is below ``rtol`` times its largest absolute end
    or a few ulps of the Gershgorin bound of ``|A|``.
    """
    diag, off = tridiagonalize(A)
    s = diag.size
    # bracket [Gershgorin lower bound, smallest diagonal entry (a Rayleigh quotient)], then bisection
    lo, hi, norm = np.inf, np.inf, 0.0
    for k in range(s):
        r = 0.0
        if k > 0:
            r += abs(off[k])
        if k + 1 < s:
            r += abs(off[k + 1])
        lo = min(lo, diag[k] - r)
        hi = min(hi, diag[k])
        norm = max(norm, abs(diag[k]) + r)
    tol = 4.0 * 2.220446049250313e-16 * max(norm, 1e-300)
    for _ in range(200):
        if hi - lo <= max(tol, rtol * max(abs(lo), abs(hi))):
            break
        mid = 0.5 * (lo + hi)
        if _count_below(diag, off, mid) >= 1:
            hi = mid
        else:
            lo = mid
    return lo


@compiled
def _householder(A: np.ndarray, k: int, v: np.ndarray) -> float:
    """The reflector ``H = I - v v'`` (``v[k+1:]``, ``|v|^2 = 2``) with ``H A[k+1:, k] = alpha e_1``:
    returns ``alpha``; ``v`` is left zero (and ``alpha = 0``) if the column is already zero."""
    s = A.shape[0]
    alpha = 0.0
    for i in range(k + 1, s):
        v[i] = A[i, k]
        alpha += v[i] * v[i]
    alpha = np.sqrt(alpha)
    if alpha == 0.0:
        return 0.0
    if v[k + 1] > 0:
        alpha = -alpha
    v[k + 1] -= alpha
    nv = 0.0
    for i in range(k + 1, s):
        nv += v[i] * v[i]
    scale = np.sqrt(2.0 / nv)
    for i in range(k + 1, s):
        v[i] *= scale
    return alpha


@compiled
def _reflect_lower(A: np.ndarray, v: np.ndarray, w: np.ndarray, m: int) -> None:
    """``A <- H A H`` on the lower triangle of the trailing block ``A[m:, m:]``, ``H = I - v v'``
    (``w`` scratch): ``w = A v``, ``w -= (v'w / 2) v``, ``A -= v w' + w v'``."""
    s = A.shape[0]
    for i in range(m, s):
        w[i] = 0.0
    for i in range(m, s):  # w = A v from the lower triangle: row i gives w_i's dot and the others' axpy
        Ai, vi = A[i], v[i]
        acc = Ai[i] * vi
        for j in range(m, i):
            acc += Ai[j] * v[j]
            w[j] += Ai[j] * vi
        w[i] += acc
    vw = 0.0
    for i in range(m, s):
        vw += v[i] * w[i]
    for i in range(m, s):
        w[i] -= 0.5 * vw * v[i]
    for i in range(m, s):
        Ai, vi, wi = A[i], v[i], w[i]
        for j in range(m, i + 1):
            Ai[j] -= vi * w[j] + wi * v[j]


@compiled
def tridiagonalize(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Householder reduction of a symmetric ``A`` (s, s) (lower triangle read, overwritten) to a tridiagonal
    matrix with the same eigenvalues: ``(diagonal (s,), off-diagonal (s,))``, ``off[k]`` coupling ``k - 1``
    and ``k``."""
    s = A.shape[0]
    diag = np.empty(s)
    off = np.zeros(s)
    v = np.zeros(s)
    w = np.zeros(s)
    for k in range(s - 2):  # annihilate A[k+2:, k]
        off[k + 1] = _householder(A, k, v)
        if off[k + 1] != 0.0:
            _reflect_lower(A, v, w, k + 1)
    for k in range(s):
        diag[k] = A[k, k]
    if s >= 2:
        off[s - 1] = A[s - 1, s - 2]
    return diag, off


@compiled
def _count_below(diag: np.ndarray, off: np.ndarray, x: float) -> int:
    """Eigenvalues below ``x`` of the symmetric tridiagonal matrix ``(diag, off)`` (Sturm count, LDL')."""
    pivmin = 1e-300
    count = 0
    q = diag[0] - x
    if abs(q) < pivmin:
        q = -pivmin
    if q < 0:
        count += 1
    for k in range(1, diag.size):
        q = diag[k] - x - off[k] * off[k] / q
        if abs(q) < pivmin:
            q = -pivmin
        if q < 0:
            count += 1
    return count


@compiled
def congruence_lower(Linv: np.ndarray, D: np.ndarray, out: np.ndarray) -> None:
    """``Linv D Linv'`` (s, s) for a lower-triangular ``Linv`` and symmetric ``D``."""
    tmp = Linv @ D
    out[:, :] = tmp @ Linv.T


# ----------------------------------------------------------------------------- sparse data
@compiled
def combine(ptr, pos, vals, p, z, out) -> None:
    """``out_b += sum_i z_i F_bi`` for every block (flat buffer ``out``; ``pos`` the entries' flat positions)."""
    for bi in range(ptr.size - 1):
        zi = z[bi % p]
        if zi == 0.0:
            continue
        for e in range(ptr[bi], ptr[bi + 1]):
            out[pos[e]] += zi * vals[e]


@compiled
def traces(ptr, pos, vals, p, W) -> np.ndarray:
    """``(sum_b tr(F_bi W_b))_i`` (p,) for a flat buffer ``W`` (any ``W_b``; for symmetric ``F_bi``
    ``tr(F_bi W_b) = sum F_bi[r, c] W_b[r, c]``)."""
    out = np.zeros(p)
    for bi in range(ptr.size - 1):
        acc = 0.0
        for e in range(ptr[bi], ptr[bi + 1]):
            acc += vals[e] * W[pos[e]]
        out[bi % p] += acc
    return out


@compiled
def schur_complement(ptr, rows, cols, vals, pos, offs, sizes, p, X, S_inv) -> np.ndarray:
    """``M_ij = sum_b tr(F_bi X_b F_bj S_b^-1)`` (p, p) from the sparse ``F_bi``.

    Per block, over the ``q`` variables in it: ``Y = [F_bj S_b^-1]_j`` (s, s * q) (sparse rows times
    ``S_b^-1``: row axpys), then ``T = X_b Y`` (one GEMM), then ``M_ij += sum F_bi[r, c] T_j[c, r]`` for
    ``i <= j`` (the entries of ``F_bi`` gathered, into independent accumulators over ``j``).
    """
    M = np.zeros((p, p))
    active = np.empty(p, dtype=np.int64)
    acc = np.empty(p)
    for b in range(sizes.size):
        s = sizes[b]
        Sb = block(S_inv, offs, sizes, b)
        q = 0
        for j in range(p):
            if ptr[b * p + j + 1] > ptr[b * p + j]:
                active[q] = j
                q += 1
        Y = np.zeros((s, s * q))
        for jj in range(q):
            j, base = active[jj], jj * s
            for e in range(ptr[b * p + j], ptr[b * p + j + 1]):
                Yr, Sc, v = Y[rows[e]], Sb[cols[e]], vals[e]
                for a in range(s):
                    Yr[base + a] += v * Sc[a]
        T = block(X, offs, sizes, b) @ Y
        for ii in range(q):
            i = active[ii]
            acc[ii:q] = 0.0
            for e in range(ptr[b * p + i], ptr[b * p + i + 1]):
                v, Tc, r = vals[e], T[cols[e]], rows[e]
                for jj in range(ii, q):
                    acc[jj] += v * Tc[jj * s + r]
            for jj in range(ii, q):
                M[i, active[jj]] += acc[jj]
    for j in range(p):
        for i in range(j):
            M[j, i] = M[i, j]
    return M


# ----------------------------------------------------------------------------- blockwise dense
@compiled
def matmul_blocks(A: np.ndarray, B: np.ndarray, offs: np.ndarray, sizes: np.ndarray) -> np.ndarray:
    """``A_b B_b`` for every block (flat buffers)."""
    out = np.empty_like(A)
    for b in range(sizes.size):
        block(out, offs, sizes, b)[:, :] = block(A, offs, sizes, b) @ block(B, offs, sizes, b)
    return out


@compiled
def factor_blocks(A: np.ndarray, L: np.ndarray, offs: np.ndarray, sizes: np.ndarray) -> bool:
    """Cholesky factors of every block of ``A`` into ``L``; ``False`` at the first block that is not PD."""
    for b in range(sizes.size):  # noqa: SIM110 - no generators in numba
        if not cholesky(block(A, offs, sizes, b), block(L, offs, sizes, b)):
            return False
    return True


@compiled
def identity_blocks(offs: np.ndarray, sizes: np.ndarray) -> np.ndarray:
    """The identity of every block (flat buffer)."""
    out = np.zeros(offs[-1])
    for b in range(sizes.size):
        for k in range(sizes[b]):
            out[offs[b] + k * (sizes[b] + 1)] = 1.0
    return out


@compiled
def min_eigenvalues(A: np.ndarray, offs: np.ndarray, sizes: np.ndarray) -> np.ndarray:
    """Smallest eigenvalue of every (symmetric) block (nblocks,), exact to a few ulps (a lower bound)."""
    out = np.empty(sizes.size)
    for b in range(sizes.size):
        out[b] = smallest_eigenvalue(block(A, offs, sizes, b).copy())
    return out


_STEP_RTOL = 1e-7
"""Relative accuracy of the smallest eigenvalues that set the step lengths (a lower bound: safe steps)."""


@compiled
def scaled_min_eigenvalue(
    A: np.ndarray, Linv: np.ndarray, D: np.ndarray, offs: np.ndarray, sizes: np.ndarray, floor: float
) -> float:
    """``min(floor, min_b lambda_min(Linv_b D_b Linv_b'))`` for ``A_b = L_b L_b'`` (``Linv_b = L_b^-1``), the
    eigenvalues to ``_STEP_RTOL`` (a lower bound).

    ``lambda_min(L^-1 D L^-T) > lam`` if and only if ``D - lam A`` is positive definite: one Cholesky test
    per block against the smallest value so far, and the eigenvalue only of the blocks that fail it.
    """
    lam = floor
    for b in range(sizes.size):
        s = sizes[b]
        Ab, Db = block(A, offs, sizes, b), block(D, offs, sizes, b)
        L = np.empty((s, s))
        if cholesky(Db - lam * Ab, L):
            continue
        V = np.empty((s, s))
        congruence_lower(block(Linv, offs, sizes, b), Db, V)
        lam = min(lam, smallest_eigenvalue(V, _STEP_RTOL))
    return lam


# ----------------------------------------------------------------------------- the iteration
@compiled
def newton_direction(ptr, vals, pos, offs, sizes, p, X, Rd, S_inv, L_M, rp, W, refine: int, refine_tol: float):
    """Solve ``dX S + X dS = Rc``, ``dS = sum dz_i F_i + Rd``, ``A(dX) = rp``: ``(dz, dS, dX)`` from
    ``W = (Rc - X Rd) S^-1`` (flat), refining ``dz`` at most ``refine`` times while ``|A(dX) - rp| > refine_tol``.

    ``dX = sym(W - X F(dz) S^-1)`` and ``A(X F(dz) S^-1) = M dz``, so ``M dz = A(W) - rp``.
    """
    dz = cholesky_solve(L_M, traces(ptr, pos, vals, p, W) - rp)
    dS = np.empty_like(Rd)
    dX = np.empty_like(X)
    for k in range(refine + 1):
        dS[:] = 0.0
        combine(ptr, pos, vals, p, dz, dS)
        V = W - matmul_blocks(matmul_blocks(X, dS, offs, sizes), S_inv, offs, sizes)
        dS += Rd
        for b in range(sizes.size):  # dX = sym(V)
            Vb, dXb = block(V, offs, sizes, b), block(dX, offs, sizes, b)
            dXb[:, :] = 0.5 * (Vb + Vb.T)
        if k < refine:
            residual = traces(ptr, pos, vals, p, dX) - rp
            if np.sqrt(residual @ residual) <= refine_tol:
                break
            dz = dz + cholesky_solve(L_M, residual)
    return dz, dS, dX


@compiled
def step_lengths(X, S, LX_inv, LS_inv, dX, dS, offs, sizes, step_fraction: float):
    """Largest steps keeping ``X + a dX`` and ``S + a dS`` PD, times ``step_fraction``, at most 1."""
    # eigenvalues >= -step_fraction give a full step: only smaller ones need to be found
    lam_p = scaled_min_eigenvalue(X, LX_inv, dX, offs, sizes, -step_fraction)
    lam_d = scaled_min_eigenvalue(S, LS_inv, dS, offs, sizes, -step_fraction)
    # exactly 1.0 at the floor: step_fraction * (1 / step_fraction) need not round to 1 (e.g. 0.95)
    ap = 1.0 if lam_p >= -step_fraction else min(1.0, step_fraction * (-1.0 / lam_p))
    ad = 1.0 if lam_d >= -step_fraction else min(1.0, step_fraction * (-1.0 / lam_d))
    return ap, ad


@compiled
def stop_status(c, F0, X, z, rp, obj, gap, dinf, norm_c, tol_feas, gaps, n_gaps) -> int:
    """``INFEASIBLE``, ``UNBOUNDED`` or ``STALLED`` if the iterations should stop, else ``CONTINUE``;
    records this iteration's gap in ``gaps[n_gaps]`` (the stall test's history) unless infeasible or unbounded."""
    trF0X = F0 @ X
    Ax = c - rp
    if trF0X < 0 and np.sqrt(Ax @ Ax) <= 1e-8 * -trF0X * norm_c:
        return INFEASIBLE  # Farkas certificate: X >= 0, A(X) ~ 0, tr(F0 X) < 0
    if obj < 0 and dinf <= tol_feas and -obj > 1e10 * norm_c * (1.0 + np.sqrt(z @ z) ** 0.5):
        return UNBOUNDED
    gaps[n_gaps] = gap if dinf <= tol_feas else np.inf
    if n_gaps >= 5 and gaps[n_gaps - 5] < np.inf and gap >= 0.9 * gaps[n_gaps - 5]:
        return STALLED  # dual feasible, no progress in 5 iterations
    return CONTINUE


@compiled
def schur_factor(M: np.ndarray):
    """Cholesky factor of the Schur complement ``M`` (p, p), with a tiny diagonal regularization if
    needed; ``(L, ok)``."""
    p = M.shape[0]
    L = np.zeros((p, p))
    if cholesky(M, L):
        return L, True
    reg = 0.0
    for i in range(p):
        reg = max(reg, abs(M[i, i]))
    M2 = M.copy()
    for i in range(p):
        M2[i, i] += 1e-12 * max(1.0, reg)
    return L, cholesky(M2, L)


@compiled
def iterate(
    c, F0, ptr, rows, cols, vals, pos, offs, sizes, z, X, S,
    tol_gap: float, tol_feas: float, max_iter: int, step_fraction: float, refine: int, refine_fraction: float,
):  # fmt: skip
    """Mehrotra predictor-corrector iterations (HKM direction) from ``(z, X, S)`` (p,), flat, flat.

    :returns: ``(status, z, X, iterations, history)``, ``history`` (iterations + 1, 7) with the
        columns :data:`HISTORY_COLUMNS`
    """
    p, n = c.size, 0
    for b in range(sizes.size):
        n += sizes[b]
    N = offs[-1]
    norm_c = 1.0 + np.sqrt(c @ c)
    norm_F0 = 1.0 + np.sqrt(F0 @ F0)
    history = np.full((max_iter + 1, 7), np.nan)
    gaps = np.empty(max_iter + 1)
    LX, LS = np.zeros(N), np.zeros(N)
    LX_inv, LS_inv, S_inv, Fz_L = np.zeros(N), np.zeros(N), np.zeros(N), np.zeros(N)
    if not (factor_blocks(X, LX, offs, sizes) and factor_blocks(S, LS, offs, sizes)):
        return START_NOT_PD, z, X, 0, history[:1]
    status = MAX_ITERATIONS
    it = 0
    for it in range(max_iter + 1):
        Fz = F0.copy()
        combine(ptr, pos, vals, p, z, Fz)
        Rd = Fz - S
        rp = c - traces(ptr, pos, vals, p, X)
        gap = X @ S
        obj = c @ z
        dinf = np.sqrt(Rd @ Rd) / norm_F0
        pinf = np.sqrt(rp @ rp) / norm_c
        history[it, 0], history[it, 1], history[it, 2], history[it, 3] = obj, gap, pinf, dinf
        converged = gap <= tol_gap * (1.0 + abs(obj)) and pinf <= tol_feas and dinf <= tol_feas
        if converged and factor_blocks(Fz, Fz_L, offs, sizes):
            return CONVERGED, z, X, it, history[: it + 1]
        stop = stop_status(c, F0, X, z, rp, obj, gap, dinf, norm_c, tol_feas, gaps, it)
        if stop != CONTINUE:
            status = stop
            break
        if it == max_iter:
            break
        # the Newton system at (z, X, S): S^-1 from the factors, the Schur complement and its factor
        for b in range(sizes.size):
            lower_inverse(block(LX, offs, sizes, b), block(LX_inv, offs, sizes, b))
            Lb = block(LS_inv, offs, sizes, b)
            lower_inverse(block(LS, offs, sizes, b), Lb)
            block(S_inv, offs, sizes, b)[:, :] = Lb.T @ Lb
        M = schur_complement(ptr, rows, cols, vals, pos, offs, sizes, p, X, S_inv)
        L_M, ok = schur_factor(M)
        if not ok:
            status = NUMERICAL_ERROR
            break
        mu = gap / n
        # predictor (affine scaling direction, Rc = -XS): only sets sigma and a second-order term;
        # W = (Rc - X Rd) S^-1 = -X F(z) S^-1
        W_a = -matmul_blocks(matmul_blocks(X, Fz, offs, sizes), S_inv, offs, sizes)
        _dz, dS_a, dX_a = newton_direction(ptr, vals, pos, offs, sizes, p, X, Rd, S_inv, L_M, rp, W_a, 0, 0.0)
        ap, ad = step_lengths(X, S, LX_inv, LS_inv, dX_a, dS_a, offs, sizes, step_fraction)
        gap_a = (X + ap * dX_a) @ (S + ad * dS_a)
        expon = max(1.0, 3.0 * min(ap, ad) ** 2)
        sigma = min(1.0, max(0.0, gap_a / gap) ** expon)
        # corrector (centering + second-order term): Rc = sigma mu I - XS - dX_a dS_a
        W = W_a + sigma * mu * S_inv - matmul_blocks(matmul_blocks(dX_a, dS_a, offs, sizes), S_inv, offs, sizes)
        refine_tol = refine_fraction * max(np.sqrt(rp @ rp), tol_feas * norm_c)
        dz, dS, dX = newton_direction(ptr, vals, pos, offs, sizes, p, X, Rd, S_inv, L_M, rp, W, refine, refine_tol)
        ap, ad = step_lengths(X, S, LX_inv, LS_inv, dX, dS, offs, sizes, step_fraction)
        history[it, 4], history[it, 5], history[it, 6] = sigma, ap, ad
        # accept: halve both steps until X and S are PD (the eigenvalue bound is inexact near the boundary);
        # the factors of the accepted point are the next iteration's
        accepted = False
        for _ in range(30):
            X_new = X + ap * dX
            if ad == 1.0:  # at a full step: dual feasible, no drift
                S_new = F0.copy()
                combine(ptr, pos, vals, p, z + dz, S_new)
            else:
                S_new = S + ad * dS
            if factor_blocks(X_new, LX, offs, sizes) and factor_blocks(S_new, LS, offs, sizes):
                accepted = True
                break
            ap, ad = 0.5 * ap, 0.5 * ad
        if not accepted:
            status = NUMERICAL_ERROR
            break
        X, S = X_new, S_new
        z = z + ad * dz
    return status, z, X, min(it, max_iter), history[: min(it, max_iter) + 1]


# ----------------------------------------------------------------------------- one solve
@compiled
def symmetrize_blocks(A: np.ndarray, offs: np.ndarray, sizes: np.ndarray) -> None:
    """``A_b <- (A_b + A_b') / 2`` for every block, in place."""
    for b in range(sizes.size):
        Ab = block(A, offs, sizes, b)
        s = sizes[b]
        for i in range(s):
            for j in range(i):
                v = 0.5 * (Ab[i, j] + Ab[j, i])
                Ab[i, j] = v
                Ab[j, i] = v


@compiled
def equilibrate(F0, diag_F, ptr, vals, pos, offs, sizes, p):
    """The diagonal congruence ``D_b F_b D_b``, ``D_b = diag(1/sqrt(max_i |(F_bi)_kk|))`` (``i = 0..p``;
    ``diag_F`` (dim,) holds ``max_{i >= 1} |(F_bi)_kk|`` of the stacked diagonal of all blocks), then
    unit-norm coefficient matrices (``z_i = w_i / nu_i``).

    :returns: ``(scaled F0 (flat), scaled vals (nnz,), dd, nu (p,))``, ``dd`` the flat entries of ``d d'``
        of every block (the congruence is an entrywise product with it)
    """
    d = np.empty(diag_F.size)
    dd = np.empty(offs[-1])
    start = 0
    for b in range(sizes.size):
        o, s = offs[b], sizes[b]
        for k in range(s):
            v = max(abs(F0[o + k * (s + 1)]), diag_F[start + k])
            d[start + k] = 1.0 / np.sqrt(v) if v > 0 else 1.0
        for r in range(s):
            for c in range(s):
                dd[o + r * s + c] = d[start + r] * d[start + c]
        start += s
    scaled = np.empty_like(vals)
    nu = np.zeros(p)
    for b in range(sizes.size):
        for i in range(p):
            for e in range(ptr[b * p + i], ptr[b * p + i + 1]):
                v = vals[e] * dd[pos[e]]
                scaled[e] = v
                nu[i] += v * v
    nu = np.sqrt(nu)
    for b in range(sizes.size):
        for i in range(p):
            for e in range(ptr[b * p + i], ptr[b * p + i + 1]):
                scaled[e] /= nu[i]
    return F0 * dd, scaled, dd, nu


@compiled
def min_eigenvalue_floor(A: np.ndarray, offs: np.ndarray, sizes: np.ndarray, floor: float) -> float:
    """``min(floor, min_b lambda_min(A_b))``: one Cholesky test of ``A_b - lam I`` per block against the
    smallest value so far, the eigenvalue (exact to a few ulps) only of the blocks that fail it."""
    lam = floor
    for b in range(sizes.size):
        s = sizes[b]
        W = block(A, offs, sizes, b).copy()
        for k in range(s):
            W[k, k] -= lam
        L = np.empty((s, s))
        if not cholesky(W, L):
            lam = min(lam, smallest_eigenvalue(block(A, offs, sizes, b).copy()))
    return lam


@compiled
def initial_point(c, F0, ptr, vals, pos, offs, sizes, p, z_warm, X_warm, warm: bool, start_scale, warm_x, warm_s):
    """``(z, X, S)`` (p,), flat, flat to start from, in the equilibrated problem: SDPT3's initial point
    ``X = xi I, S = eta I, z = 0`` scaled by ``start_scale`` (cold), or (warm) ``z_warm``,
    ``X_warm + warm_x xi I`` and ``F(z_warm) + max(warm_s eta, -2 lambda_min F(z_warm)) I``."""
    n = 0
    for b in range(sizes.size):
        n += sizes[b]
    col_norms = np.zeros(p)
    for b in range(sizes.size):
        for i in range(p):
            for e in range(ptr[b * p + i], ptr[b * p + i + 1]):
                col_norms[i] += vals[e] * vals[e]
    col_norms = np.sqrt(col_norms)
    norm_F0 = 1.0 + np.sqrt(F0 @ F0)
    xi = start_scale * max(10.0, np.sqrt(n), n * np.max((1.0 + np.abs(c)) / (1.0 + col_norms)))
    eta = start_scale * max(10.0, np.sqrt(n), norm_F0, col_norms.max())
    eye = identity_blocks(offs, sizes)
    if not warm:
        return np.zeros(p), xi * eye, eta * eye
    Fz = F0.copy()
    combine(ptr, pos, vals, p, z_warm, Fz)
    lam = min_eigenvalue_floor(Fz, offs, sizes, -0.5 * warm_s * eta)  # above it: the shift is warm_s eta
    return z_warm.copy(), X_warm + warm_x * xi * eye, Fz + max(warm_s * eta, -2.0 * lam) * eye


@compiled
def solve(
    c, F0, diag_F, ptr, rows, cols, vals, pos, offs, sizes, z_warm, X_warm, warm: bool,
    start_scale: float, warm_x: float, warm_s: float,
    tol_gap: float, tol_feas: float, max_iter: int, step_fraction: float, refine: int, refine_fraction: float,
):  # fmt: skip
    """One solve for the offsets ``F0`` (flat): equilibrate, start (:func:`initial_point`; ``z_warm, X_warm``
    of the original problem), iterate, and undo the scaling. ``F0`` and ``X_warm`` are symmetrized in place.

    :returns: ``(status, z (p,), X (flat), min_eigs (nblocks,), iterations, history)``; ``min_eigs``
        the smallest eigenvalue of every ``F_b(z)`` (exact to a few ulps; NaN unless converged)
    """
    p = c.size
    symmetrize_blocks(F0, offs, sizes)
    symmetrize_blocks(X_warm, offs, sizes)
    F0s, svals, dd, nu = equilibrate(F0, diag_F, ptr, vals, pos, offs, sizes, p)
    cs = c / nu
    z0, X0, S0 = initial_point(
        cs, F0s, ptr, svals, pos, offs, sizes, p, z_warm * nu, X_warm / dd, warm, start_scale, warm_x, warm_s
    )
    status, w, Xs, iterations, history = iterate(
        cs, F0s, ptr, rows, cols, svals, pos, offs, sizes, z0, X0, S0,
        tol_gap, tol_feas, max_iter, step_fraction, refine, refine_fraction,
    )  # fmt: skip
    min_eigs = np.full(sizes.size, np.nan)
    z = w / nu
    if status == CONVERGED:
        Fz = F0.copy()
        combine(ptr, pos, vals, p, z, Fz)
        min_eigs = min_eigenvalues(Fz, offs, sizes)
    return status, z, Xs * dd, min_eigs, iterations, history

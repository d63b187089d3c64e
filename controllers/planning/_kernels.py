"""Compiled inner loop of the APF planner: the fused ``J_syn`` and ``J_traj`` with their gradients.

The same formulas as :mod:`controllers.planning.potentials` (``obstacle_potential``,
``lane_potential``, ``road_potential``; their tests pin the formulas, and a test pins
:func:`syn` to their sum), written as loops over the horizon and the objects and compiled
with numba, so that an evaluation of ``J_traj`` allocates nothing and costs a few
microseconds (the L-BFGS-B optimizer evaluates it some 20-250 times per replan).

The functions are compiled at import (explicit signatures) and cached on disk
(``cache=True``), so that no control step pays the compilation.

Scalar parameters travel in one float array, indexed by the ``P_*`` constants below.
"""

from __future__ import annotations

import math

import numpy as np

from rmpc_env._jit import compiled

__all__ = ["N_PARAMS", "b_zero", "cost", "syn"]

P_Y_MIN, P_Y_MAX, P_GUARD, P_A_LANE, P_D_LANE, P_ETA, P_WALL, P_A_OBS, P_C = range(9)
"""Indices of the potentials' parameters: road edges (m), ``road_guard_m``, ``A_lane``, ``d_lane_m``,
``eta``, ``road_wall_curvature``, ``A_obs``, ``c``."""
P_Q, P_R, P_RD, P_S, P_U_PREV = range(9, 14)
"""Indices of ``J_traj``'s weights ``Q, R, R_d, S`` and of the input before the horizon ``u_prev``."""
P_B_ZERO = 14
"""Index of :func:`b_zero`: the ``B`` beyond which ``exp(-B^c)`` is exactly 0.0 in double precision."""
N_PARAMS = 15


def b_zero(c: float) -> float:
    """``B`` above which ``exp(-B^c) == 0.0`` in double precision (``exp(-x) == 0.0`` for ``x >= 746``;
    ``760`` leaves a margin for the rounding of ``B^c``): an object term beyond it adds exactly nothing."""
    return 760.0 ** (1.0 / c)


_SYN_SIG = "f8(f8[::1], f8[::1], f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[::1], f8[::1])"
_COST_SIG = "f8(f8[::1], f8[::1], f8[:, ::1], f8[::1], f8[::1], f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[::1], f8[::1])"


@compiled(signature=_SYN_SIG, error_model="numpy")
def syn(
    y: np.ndarray,
    marks: np.ndarray,
    x_term: np.ndarray,
    y_obs: np.ndarray,
    inv_sig_y: np.ndarray,
    p: np.ndarray,
    dJ: np.ndarray,
) -> float:  # pragma: no cover - compiled (numba's coverage is not traced)
    """``sum_k J_syn(y_k)``; its derivative with respect to each ``y_k`` (1/m) is written into ``dJ``.

    :param y: lateral positions (m), shape (N,)
    :param marks: lane-mark positions (m), shape (K,)
    :param x_term: ``(x_k - x_obs,k)^2 / (2 sigma_x)``, shape (N, M)
    :param y_obs: object positions (m), shape (N, M)
    :param inv_sig_y: ``1 / sigma_y`` (1/m^2), shape (N, M)
    :param p: parameters (``P_*`` indices)
    :param dJ: output, shape (N,)
    """
    y_min, y_max, guard = p[P_Y_MIN], p[P_Y_MAX], p[P_GUARD]
    lo, hi = y_min + guard, y_max - guard
    A_lane, eta, wall, A_obs, c, b_far = p[P_A_LANE], p[P_ETA], p[P_WALL], p[P_A_OBS], p[P_C], p[P_B_ZERO]
    k_lane = -1.0 / p[P_D_LANE] ** 2
    n, n_obj = y.shape[0], y_obs.shape[1]
    total = 0.0
    for k in range(n):
        yk = y[k]
        d = 0.0
        # lane_potential
        for i in range(marks.shape[0]):
            diff = yk - marks[i]
            e = A_lane * math.exp(diff * diff * k_lane)
            total += e
            d += 2.0 * k_lane * diff * e
        # road_potential: the paper's formula on [lo, hi], its quadratic continuation beyond
        yc = min(max(yk, lo), hi)
        ia, ib = 1.0 / (yc - y_max), 1.0 / (yc - y_min)
        f = ia - ib
        df = ib * ib - ia * ia
        J_road, dJ_road = 0.5 * eta * f * f, eta * f * df
        if yc != yk:
            ddJ = max(eta * (df * df + f * (2.0 * ia * ia * ia - 2.0 * ib * ib * ib)), wall)
            h = yk - yc
            J_road += dJ_road * h + 0.5 * ddJ * h * h
            dJ_road += ddJ * h
        total += J_road
        d += dJ_road
        # obstacle_potential, B^c as B^(c-1) B; B >= x_term, so a term with x_term > b_far is exactly 0
        for j in range(n_obj):
            if x_term[k, j] > b_far:
                continue
            dy = yk - y_obs[k, j]
            dy_s = dy * inv_sig_y[k, j]
            B = max(x_term[k, j] + 0.5 * dy * dy_s, 1e-12)
            Bc1 = B * B if c == 3.0 else B ** (c - 1.0)  # the default c = 3 without pow
            Jo = A_obs * math.exp(-(Bc1 * B))
            total += Jo
            d -= c * Jo * Bc1 * dy_s
        dJ[k] = d
    return total


@compiled(signature=_COST_SIG, error_model="numpy")
def cost(
    u: np.ndarray,
    y_free: np.ndarray,
    G: np.ndarray,
    y_ref: np.ndarray,
    marks: np.ndarray,
    x_term: np.ndarray,
    y_obs: np.ndarray,
    inv_sig_y: np.ndarray,
    p: np.ndarray,
    grad: np.ndarray,
) -> float:  # pragma: no cover - compiled
    """``J_traj(u)`` (``y = y_free + G u`` with ``G`` lower triangular, ``du_k = u_k - u_{k-1}``,
    ``u_{-1} = u_prev``); its gradient is written into ``grad``, shape (N,)."""
    n = u.shape[0]
    q, r, rd, s = p[P_Q], p[P_R], p[P_RD], p[P_S]
    y = np.empty(n)
    for k in range(n):  # G is lower triangular
        acc = y_free[k]
        for j in range(k + 1):
            acc += G[k, j] * u[j]
        y[k] = acc
    g_y = np.empty(n)
    J_syn = syn(y, marks, x_term, y_obs, inv_sig_y, p, g_y)
    J_err = J_u = J_du = 0.0
    for k in range(n):
        err = y[k] - y_ref[k]
        J_err += err * err
        g_y[k] = 2.0 * q * err + s * g_y[k]
    u_before = p[P_U_PREV]
    for j in range(n):
        du = u[j] - u_before
        du_next = u[j + 1] - u[j] if j + 1 < n else 0.0
        J_u += u[j] * u[j]
        J_du += du * du
        grad[j] = 2.0 * r * u[j] + 2.0 * rd * (du - du_next)
        u_before = u[j]
    for k in range(n):  # grad += G^T g_y, row by row
        gk = g_y[k]
        for j in range(k + 1):
            grad[j] += G[k, j] * gk
    return q * J_err + r * J_u + rd * J_du + s * J_syn

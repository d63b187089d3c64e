"""Linear tracking-error models of the single-track vehicle (the controllers' models).

All quantities are SI: metres, seconds, radians, newtons per radian.

The continuous-time model is the lateral tracking-error model of Rajamani (2011) as
written in the paper (Eq. "error model"), with state

    xi_error = [e_y, de_y, e_psi, de_psi]     (m, m/s, rad, rad/s)

input ``delta_f`` (front road-wheel angle, rad) and measured disturbance
``psi_dot_ref`` (yaw rate of the reference path, rad/s).

From it, the discrete models of the paper are built:

========================  =============================================  ==========
model                     state                                          input
========================  =============================================  ==========
``discretize``            ``xi_error`` (4)                               ``delta_f``
``extended_model``        ``[xi_error, delta_f]`` (5)                    ``Delta u``
``augmented_model``       ``[xi_error, delta_f, psi_dot_ref]`` (6)       ``Delta u``
========================  =============================================  ==========

and the LPV polytopes of the robust designs: :func:`polytope` over the stiffness box at
one speed, :func:`speed_polytope` over the stiffness box at several speeds (the vertices
of a design that serves a speed interval, ``controllers.rmpc.speed_schedule``).

Departure from the paper: the paper's augmented model holds
``psi_dot_ref(k+1) = psi_dot_ref(k)``. That mode has eigenvalue exactly 1 and no input
reaches it, so no feedback gain can make a quadratic Lyapunov function decrease along it
and the RMPC LMIs are infeasible for any ``Q_bar > 0``. We model the reference yaw rate
as a slowly decaying signal ``psi_dot_ref(k+1) = lambda * psi_dot_ref(k)`` with
``lambda = YAW_REF_DECAY = 0.99`` (a time constant of ``Ts / (1 - lambda)`` = 5 s at
20 Hz, longer than a lane change; chosen with ``python -m benchmarks.studies.lambda_study``, see
the docs' Deviations from the paper); ``lambda = 1`` gives the paper's model exactly. The controller still
measures ``psi_dot_ref`` at every step, so the decay only shapes the feed-forward part of
the gain.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from numbers import Real

import numpy as np
from scipy.linalg import expm

__all__ = [
    "DEFAULT_SPEED_MPS",
    "DEFAULT_TS_S",
    "YAW_REF_DECAY",
    "VehicleParams",
    "augmented_model",
    "check_yaw_ref_decay",
    "discrete_error_model",
    "discretize",
    "error_dynamics",
    "extended_model",
    "polytope",
    "speed_polytope",
    "stiffness_vertices",
]

DEFAULT_SPEED_MPS: float = 15.0
"""Longitudinal speed of the paper's scenarios (m/s)."""

DEFAULT_TS_S: float = 0.05
"""Control period (s), 20 Hz."""

YAW_REF_DECAY: float = 0.99
"""Default ``lambda`` of ``psi_dot_ref(k+1) = lambda * psi_dot_ref(k)`` (paper: 1.0)."""


def check_yaw_ref_decay(value: float, allow_paper_model: bool = False) -> float:
    """``lambda`` of the augmented model's ``psi_dot_ref(k+1) = lambda * psi_dot_ref(k)``, checked: the one rule.

    A controller design needs ``0 < lambda < 1``: at the paper's ``lambda = 1`` the RMPC LMIs are
    infeasible (the module docstring); the model itself can be built at 1 (``allow_paper_model``).

    :param value: ``lambda`` (-)
    :param allow_paper_model: accept ``lambda = 1`` (the paper's model as written)
    :return: ``lambda`` as a float
    :raises ValueError: not a finite number in ``(0, 1)`` (``(0, 1]`` with ``allow_paper_model``)
    """
    allowed = "(0, 1]" if allow_paper_model else "(0, 1)"
    if isinstance(value, bool) or not isinstance(value, Real) or not math.isfinite(float(value)):
        raise ValueError(f"yaw_ref_decay must be a finite number in {allowed}, got {value!r}")
    lam = float(value)
    if not (0.0 < lam < 1.0 or (allow_paper_model and lam == 1.0)):
        paper = " (1.0, the paper's model, makes the RMPC LMIs infeasible)" if lam == 1.0 else ""
        raise ValueError(f"yaw_ref_decay must be in {allowed}, got {value!r}{paper}")
    return lam


@dataclass(frozen=True)
class VehicleParams:
    """Single-track vehicle parameters.

    :param m: total mass (kg)
    :param Iz: yaw moment of inertia (kg m^2)
    :param lf: distance from the centre of gravity to the front axle (m)
    :param lr: distance from the centre of gravity to the rear axle (m)
    :param Cf: front cornering stiffness **per tyre** (N/rad); the axle has ``2*Cf``
    :param Cr: rear cornering stiffness **per tyre** (N/rad); the axle has ``2*Cr``
    """

    m: float = 1573.0
    Iz: float = 2873.0
    lf: float = 1.10
    lr: float = 1.58
    Cf: float = 80_000.0
    Cr: float = 80_000.0

    def __post_init__(self) -> None:
        for name in ("m", "Iz", "lf", "lr", "Cf", "Cr"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"VehicleParams.{name} must be a finite positive number, got {value!r}")

    @property
    def wheelbase(self) -> float:
        """``lf + lr`` (m)."""
        return self.lf + self.lr

    def with_stiffness(self, Cf: float, Cr: float) -> VehicleParams:
        """A copy with other cornering stiffnesses (N/rad per tyre)."""
        return replace(self, Cf=float(Cf), Cr=float(Cr))


def _check_speed(vx: float) -> float:
    vx = float(vx)
    if not np.isfinite(vx) or vx <= 0:
        raise ValueError(f"longitudinal speed vx must be finite and > 0 m/s, got {vx!r}")
    return vx


def error_dynamics(params: VehicleParams, vx: float = DEFAULT_SPEED_MPS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous-time tracking-error model ``d/dt xi = A xi + B delta_f + E psi_dot_ref``.

    :param params: vehicle parameters (``Cf``, ``Cr`` per tyre)
    :param vx: longitudinal speed (m/s), > 0
    :return: ``A`` (4, 4), ``B`` (4, 1), ``E`` (4, 1) for ``xi = [e_y, de_y, e_psi, de_psi]``
    """
    vx = _check_speed(vx)
    m, Iz, lf, lr, Cf, Cr = params.m, params.Iz, params.lf, params.lr, params.Cf, params.Cr
    c_sum = 2.0 * (Cf + Cr)
    c_moment = 2.0 * (lf * Cf - lr * Cr)
    c_inertia = 2.0 * (lf**2 * Cf + lr**2 * Cr)
    A = np.array(
        [
            [0.0, 1.0, 0.0, 0.0],
            [0.0, -c_sum / (m * vx), c_sum / m, -c_moment / (m * vx)],
            [0.0, 0.0, 0.0, 1.0],
            [0.0, -c_moment / (Iz * vx), c_moment / Iz, -c_inertia / (Iz * vx)],
        ]
    )
    B = np.array([[0.0], [2.0 * Cf / m], [0.0], [2.0 * lf * Cf / Iz]])
    E = np.array([[0.0], [-c_moment / (m * vx) - vx], [0.0], [-c_inertia / (Iz * vx)]])
    return A, B, E


def discretize(
    A: np.ndarray, B: np.ndarray, E: np.ndarray, Ts: float = DEFAULT_TS_S
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretization of ``(A, B, E)`` with period ``Ts`` (s).

    Uses the matrix exponential of the block matrix ``[[A, B, E], [0, 0, 0]] * Ts``
    (inputs and disturbance both held over the period).

    :return: ``Ad`` (n, n), ``Bd`` (n, m), ``Ed`` (n, p)
    """
    Ts = float(Ts)
    if not np.isfinite(Ts) or Ts <= 0:
        raise ValueError(f"sampling period Ts must be finite and > 0 s, got {Ts!r}")
    A, B, E = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (A, B, E))
    n = A.shape[0]
    if A.shape != (n, n) or B.shape[0] != n or E.shape[0] != n:
        raise ValueError(f"shapes do not fit: A {A.shape}, B {B.shape}, E {E.shape}")
    m, p = B.shape[1], E.shape[1]
    block = np.zeros((n + m + p, n + m + p))
    block[:n, :n] = A
    block[:n, n : n + m] = B
    block[:n, n + m :] = E
    phi = expm(block * Ts)
    return phi[:n, :n], phi[:n, n : n + m], phi[:n, n + m :]


def extended_model(Ad: np.ndarray, Bd: np.ndarray, Ed: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Extended model with state ``[xi_error, u]`` and input ``Delta u = u(t) - u(t-1)``.

    ``A_ext = [[Ad, Bd], [0, I]]``, ``B_ext = [[Bd], [I]]``, ``E_ext = [[Ed], [0]]``.

    :return: ``A_ext`` (n+m, n+m), ``B_ext`` (n+m, m), ``E_ext`` (n+m, p)
    """
    n, m = Bd.shape
    p = Ed.shape[1]
    A_ext = np.block([[Ad, Bd], [np.zeros((m, n)), np.eye(m)]])
    B_ext = np.vstack([Bd, np.eye(m)])
    E_ext = np.vstack([Ed, np.zeros((m, p))])
    return A_ext, B_ext, E_ext


def augmented_model(
    A_ext: np.ndarray, B_ext: np.ndarray, E_ext: np.ndarray, yaw_ref_decay: float = YAW_REF_DECAY
) -> tuple[np.ndarray, np.ndarray]:
    """Augmented model with state ``[xi_ext, psi_dot_ref]`` and input ``Delta u``.

    ``A = [[A_ext, E_ext], [0, lambda I]]``, ``B = [[B_ext], [0]]``. The paper has
    ``lambda = 1`` (infeasible for the RMPC LMIs, see the module docstring).

    :param yaw_ref_decay: ``lambda`` in ``(0, 1]``
    :return: ``A`` (n+p, n+p), ``B`` (n+p, m)
    """
    lam = check_yaw_ref_decay(yaw_ref_decay, allow_paper_model=True)
    n, m = B_ext.shape
    p = E_ext.shape[1]
    A = np.block([[A_ext, E_ext], [np.zeros((p, n)), lam * np.eye(p)]])
    B = np.vstack([B_ext, np.zeros((p, m))])
    return A, B


def discrete_error_model(
    params: VehicleParams, vx: float = DEFAULT_SPEED_MPS, Ts: float = DEFAULT_TS_S
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``discretize(*error_dynamics(params, vx), Ts)``: ``Ad`` (4, 4), ``Bd`` (4, 1), ``Ed`` (4, 1)."""
    return discretize(*error_dynamics(params, vx), Ts)


def stiffness_vertices(params: VehicleParams, kappa: float) -> list[tuple[float, float]]:
    """The 4 corners ``(Cf, Cr)`` of ``[C/kappa, kappa*C]^2`` (N/rad per tyre).

    Order: ``(lo, lo), (lo, hi), (hi, lo), (hi, hi)``.
    """
    kappa = float(kappa)
    if not np.isfinite(kappa) or kappa < 1.0:
        raise ValueError(f"kappa must be finite and >= 1 (stiffness box [C/kappa, kappa*C]), got {kappa!r}")
    cf = (params.Cf / kappa, params.Cf * kappa)
    cr = (params.Cr / kappa, params.Cr * kappa)
    return [(f, r) for f in cf for r in cr]


def polytope(
    params: VehicleParams,
    vx: float = DEFAULT_SPEED_MPS,
    Ts: float = DEFAULT_TS_S,
    kappa: float = 1.2,
    augmented: bool = True,
    yaw_ref_decay: float = YAW_REF_DECAY,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Vertices ``[(A_j, B_j)]`` (j = 1..4) of the LPV polytope over the stiffness box.

    :param augmented: ``True``: the 6-state augmented model with input ``Delta u``
        (steering-angle increment per period, rad); ``False``: the 4-state discrete
        tracking model with input ``delta_f`` (rad).
    :param kappa: uncertainty factor, ``C/kappa <= C_{f/r} <= kappa*C``, >= 1
    :param yaw_ref_decay: ``lambda`` of the augmented ``psi_dot_ref`` state
    :return: 4 pairs, in the order of :func:`stiffness_vertices`
    """
    vertices = []
    for Cf, Cr in stiffness_vertices(params, kappa):
        Ad, Bd, Ed = discrete_error_model(params.with_stiffness(Cf, Cr), vx, Ts)
        if augmented:
            vertices.append(augmented_model(*extended_model(Ad, Bd, Ed), yaw_ref_decay=yaw_ref_decay))
        else:
            vertices.append((Ad, Bd))
    return vertices


def speed_polytope(
    params: VehicleParams,
    speeds: Sequence[float],
    Ts: float = DEFAULT_TS_S,
    kappa: float = 1.2,
    augmented: bool = True,
    yaw_ref_decay: float = YAW_REF_DECAY,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """:func:`polytope` at each speed of ``speeds``, concatenated: ``4 * len(speeds)`` vertices.

    Vertex ``4 i + j`` is stiffness corner ``j`` (:func:`stiffness_vertices`) at ``speeds[i]``.
    The discrete matrices are not affine in ``vx`` (``1/vx`` and ``vx`` enter ``A``, ``E``, and
    the matrix exponential follows), so the hull of the end speeds' vertices is not proven to
    hold the models between them: a design on these vertices is certified on a fine speed grid
    (``controllers.rmpc.speed_schedule``).

    :param speeds: longitudinal speeds (m/s), each > 0, at least one
    :return: the ``(A, B)`` pairs, speed-major
    """
    speeds = [_check_speed(v) for v in speeds]
    if not speeds:
        raise ValueError("speed_polytope needs at least one speed")
    return [
        vertex for vx in speeds for vertex in polytope(params, vx, Ts, kappa, augmented=augmented, yaw_ref_decay=yaw_ref_decay)
    ]

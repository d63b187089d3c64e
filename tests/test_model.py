"""The controllers' linear models (rmpc_env.model) against the paper and against the plant."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.signal import cont2discrete

from rmpc_env.model import (
    VehicleParams,
    augmented_model,
    discrete_error_model,
    discretize,
    error_dynamics,
    extended_model,
    polytope,
    stiffness_vertices,
)
from rmpc_env.plant import SingleTrackPlant

PARAMS = VehicleParams()
VX = 15.0
TS = 0.05


def paper_matrices(p: VehicleParams, vx: float):
    """The paper's Eq. (error model), written out term by term (independently of model.py)."""
    m, Iz, lf, lr, Cf, Cr = p.m, p.Iz, p.lf, p.lr, p.Cf, p.Cr
    A = np.zeros((4, 4))
    B = np.zeros((4, 1))
    E = np.zeros((4, 1))
    # d e_y / dt = de_y
    A[0, 1] = 1.0
    # dd e_y = 2(Cf+Cr)/m e_psi - 2(Cf+Cr)/(m vx) de_y - 2(lf Cf - lr Cr)/(m vx) de_psi
    #          - (2(lf Cf - lr Cr)/(m vx) + vx) psi_dot_ref + 2 Cf/m delta
    A[1, 2] = 2 * (Cf + Cr) / m
    A[1, 1] = -2 * (Cf + Cr) / (m * vx)
    A[1, 3] = -2 * (lf * Cf - lr * Cr) / (m * vx)
    E[1, 0] = -(2 * (lf * Cf - lr * Cr) / (m * vx) + vx)
    B[1, 0] = 2 * Cf / m
    # d e_psi / dt = de_psi
    A[2, 3] = 1.0
    # dd e_psi = 2(lf Cf - lr Cr)/Iz e_psi - 2(lf Cf - lr Cr)/(Iz vx) de_y + 2 lf Cf/Iz delta
    #            - 2(lf^2 Cf + lr^2 Cr)/(Iz vx) psi_dot_ref - 2(lf^2 Cf + lr^2 Cr)/(Iz vx) de_psi
    A[3, 2] = 2 * (lf * Cf - lr * Cr) / Iz
    A[3, 1] = -2 * (lf * Cf - lr * Cr) / (Iz * vx)
    B[3, 0] = 2 * lf * Cf / Iz
    E[3, 0] = -2 * (lf**2 * Cf + lr**2 * Cr) / (Iz * vx)
    A[3, 3] = -2 * (lf**2 * Cf + lr**2 * Cr) / (Iz * vx)
    return A, B, E


@pytest.mark.parametrize(
    "params, vx",
    [(PARAMS, VX), (PARAMS.with_stiffness(60_000.0, 95_000.0), 22.0), (VehicleParams(m=1200, Iz=1800, lf=1.2, lr=1.4), 8.0)],
)
def test_error_dynamics_matches_paper_entry_by_entry(params, vx):
    A, B, E = error_dynamics(params, vx)
    A_p, B_p, E_p = paper_matrices(params, vx)
    assert A.shape == (4, 4) and B.shape == (4, 1) and E.shape == (4, 1)
    for i, j in itertools.product(range(4), range(4)):
        assert A[i, j] == pytest.approx(A_p[i, j], rel=1e-12, abs=1e-12), f"A[{i},{j}]"
    for i in range(4):
        assert B[i, 0] == pytest.approx(B_p[i, 0], rel=1e-12, abs=1e-12), f"B[{i}]"
        assert E[i, 0] == pytest.approx(E_p[i, 0], rel=1e-12, abs=1e-12), f"E[{i}]"


def test_zoh_matches_scipy_cont2discrete():
    A, B, E = error_dynamics(PARAMS, VX)
    Ad, Bd, Ed = discretize(A, B, E, TS)
    Ad_s, BE_s, _C, _D, _dt = cont2discrete((A, np.hstack([B, E]), np.eye(4), np.zeros((4, 2))), TS, method="zoh")
    np.testing.assert_allclose(Ad, Ad_s, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(Bd, BE_s[:, :1], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(Ed, BE_s[:, 1:], rtol=1e-10, atol=1e-12)


def test_extended_and_augmented_structure():
    Ad, Bd, Ed = discrete_error_model(PARAMS, VX, TS)
    A_ext, B_ext, E_ext = extended_model(Ad, Bd, Ed)
    np.testing.assert_array_equal(A_ext[:4, :4], Ad)
    np.testing.assert_array_equal(A_ext[:4, 4:], Bd)
    np.testing.assert_array_equal(A_ext[4:, :4], np.zeros((1, 4)))
    assert A_ext[4, 4] == 1.0
    np.testing.assert_array_equal(B_ext, np.vstack([Bd, [[1.0]]]))
    np.testing.assert_array_equal(E_ext, np.vstack([Ed, [[0.0]]]))
    A, B = augmented_model(A_ext, B_ext, E_ext, yaw_ref_decay=0.95)
    assert A.shape == (6, 6) and B.shape == (6, 1)
    np.testing.assert_array_equal(A[:5, :5], A_ext)
    np.testing.assert_array_equal(A[:5, 5:], E_ext)
    assert A[5, 5] == 0.95 and np.all(A[5, :5] == 0.0) and B[5, 0] == 0.0
    # the paper's lambda = 1 is allowed (and is the identity there)
    A1, _ = augmented_model(A_ext, B_ext, E_ext, yaw_ref_decay=1.0)
    assert A1[5, 5] == 1.0
    with pytest.raises(ValueError, match="yaw_ref_decay"):
        augmented_model(A_ext, B_ext, E_ext, yaw_ref_decay=1.5)


@pytest.mark.parametrize("kappa", [1.0, 1.2, 1.5])
def test_polytope_vertices_are_the_stiffness_box_corners(kappa):
    corners = stiffness_vertices(PARAMS, kappa)
    expected = [(PARAMS.Cf / a, PARAMS.Cr / b) for a in (kappa, 1 / kappa) for b in (kappa, 1 / kappa)]
    assert len(corners) == 4
    np.testing.assert_allclose(sorted(corners), sorted(expected), rtol=1e-12)
    plain = polytope(PARAMS, VX, TS, kappa, augmented=False)
    augmented = polytope(PARAMS, VX, TS, kappa, augmented=True)
    assert len(plain) == len(augmented) == 4
    for (Cf, Cr), (Ad, Bd), (A, B) in zip(corners, plain, augmented):
        # each vertex is the model evaluated at that corner, built from scratch here
        A_c, B_c, E_c = paper_matrices(PARAMS.with_stiffness(Cf, Cr), VX)
        Ad_s, BE_s, *_ = cont2discrete((A_c, np.hstack([B_c, E_c]), np.eye(4), np.zeros((4, 2))), TS, method="zoh")
        np.testing.assert_allclose(Ad, Ad_s, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(Bd, BE_s[:, :1], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(A[:4, :4], Ad_s, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(A[:4, 5:], BE_s[:, 1:], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(B[:4], BE_s[:, :1], rtol=1e-9, atol=1e-12)
    with pytest.raises(ValueError, match="kappa"):
        stiffness_vertices(PARAMS, 0.9)


def _plant_jacobian(plant: SingleTrackPlant, eps: float = 1e-6) -> np.ndarray:
    """Central finite differences of the plant's derivatives at straight driving, (6, 6)."""
    J = np.zeros((6, 6))
    for k in range(6):
        dz = np.zeros(6)
        dz[k] = eps
        J[:, k] = (plant.derivatives(dz, 0.0) - plant.derivatives(-dz, 0.0)) / (2 * eps)
    return J


@pytest.mark.parametrize("Cf, Cr, vx", [(80_000.0, 80_000.0, 15.0), (66_000.0, 96_000.0, 15.0), (90_000.0, 70_000.0, 25.0)])
@pytest.mark.parametrize("road_mu", [1.0, 0.3])
def test_plant_linearization_equals_error_dynamics(Cf, Cr, vx, road_mu):
    """At straight driving along y = 0, xi = [y, vy + vx psi, psi, r] and input delta."""
    params = VehicleParams().with_stiffness(Cf, Cr)
    plant = SingleTrackPlant(VehicleParams(), speed_mps=vx, road_mu=road_mu, tyre="fiala")
    plant.set_stiffness(Cf, Cr)
    J = _plant_jacobian(plant)
    idx = [1, 2, 3, 4]  # y, psi, vy, r
    J_zz = J[np.ix_(idx, idx)]
    J_zd = J[idx, 5:6]
    T = np.array([[1, 0, 0, 0], [0, vx, 1, 0], [0, 1, 0, 0], [0, 0, 0, 1]], dtype=float)
    A_lin = T @ J_zz @ np.linalg.inv(T)
    B_lin = T @ J_zd
    A, B, _E = error_dynamics(params, vx)
    scale_A = np.abs(A).max()
    assert np.abs(A_lin - A).max() <= 0.01 * scale_A
    for i, j in zip(*np.nonzero(A)):
        assert A_lin[i, j] == pytest.approx(A[i, j], rel=0.01), f"A[{i},{j}]"
    np.testing.assert_allclose(B_lin, B, rtol=0.01, atol=1e-9)
    # and the steering angle integrates the steering rate
    assert plant.derivatives(np.zeros(6), 0.4)[5] == 0.4

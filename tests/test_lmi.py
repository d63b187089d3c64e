"""The Kothare (1996) min-gamma LMI core: generic, verified, DPP, clear failures."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from controllers.rmpc.lmi import KothareProblem, LMIError, rank_factor, solve_kothare

# Kothare, Balakrishnan & Morari (1996), Example 1: angular positioning system,
# theta(k+1) = theta(k) + 0.1 theta_dot(k), theta_dot(k+1) = (1 - 0.1 alpha) theta_dot(k) + 0.1 kappa u(k)
# with kappa = 0.787 and the uncertain alpha in [0.1, 10] (the two vertices below).
KOTHARE_VERTICES = [(np.array([[1.0, 0.1], [0.0, 1.0 - 0.1 * alpha]]), np.array([[0.0], [0.0787]])) for alpha in (0.1, 10.0)]
KOTHARE_Q = np.eye(2)
KOTHARE_R = np.array([[2e-5]])
KOTHARE_X0 = np.array([0.05, 0.0])


def test_textbook_example_is_solved_and_verified():
    sol = solve_kothare(KOTHARE_VERTICES, KOTHARE_X0, KOTHARE_Q, KOTHARE_R, u_max=2.0)
    assert sol.status == "optimal"
    assert sol.gamma > 0 and np.all(np.linalg.eigvalsh(sol.Q) > 0)
    np.testing.assert_allclose(sol.K, sol.Y @ np.linalg.inv(sol.Q), rtol=1e-9, atol=1e-12)
    # every certified property reported, and it holds (Clarabel solves with a back-off: no tolerance needed)
    assert set(sol.margins) == {"ellipsoid", "decrease[0]", "decrease[1]", "input[0]"}
    assert sol.worst_margin[1] >= 0.0
    # x inside its ellipsoid; the input bound holds on the whole ellipsoid
    assert KOTHARE_X0 @ sol.P @ KOTHARE_X0 <= 1 + 1e-6
    assert np.sqrt(sol.K @ sol.Q @ sol.K.T)[0, 0] <= 2.0 * (1 + 1e-6)
    # robust contraction at both vertices: Phi' P Phi - P < 0
    for A, B in KOTHARE_VERTICES:
        Phi = A + B @ sol.K
        assert np.linalg.eigvalsh(Phi.T @ sol.P @ Phi - sol.P).max() < 0


def test_textbook_closed_loop_under_random_alpha_stays_in_ellipsoid_and_converges():
    rng = np.random.default_rng(0)
    problem = KothareProblem(KOTHARE_VERTICES, KOTHARE_Q, KOTHARE_R, u_max=2.0)
    x = KOTHARE_X0.copy()
    gammas = []
    for _ in range(40):
        sol = problem.solve(x)
        gammas.append(sol.gamma)
        u = sol.K @ x
        assert abs(u[0]) <= 2.0 + 1e-9
        w = rng.uniform()
        A = w * KOTHARE_VERTICES[0][0] + (1 - w) * KOTHARE_VERTICES[1][0]
        x = A @ x + KOTHARE_VERTICES[0][1] @ u
        assert x @ sol.P @ x <= 1 + 1e-6  # x(k+1) inside E(k): Kothare's invariance
    assert np.all(np.diff(gammas) <= 1e-6 * max(gammas))  # the cost bound never increases
    assert np.linalg.norm(x) < 0.1 * np.linalg.norm(KOTHARE_X0)


def test_single_vertex_unconstrained_gamma_equals_lqr_cost():
    """With one vertex and no active constraint the LMI bound is tight: gamma = x' P_lqr x."""
    A, B = KOTHARE_VERTICES[0]
    Qw, Rw = np.diag([1.0, 0.5]), np.array([[0.1]])
    x = np.array([0.3, -0.2])
    sol = solve_kothare([(A, B)], x, Qw, Rw, u_max=1e3, solver="IPM")  # no back-off: the optimum itself
    P = scipy.linalg.solve_discrete_are(A, B, Qw, Rw)
    K_lqr = -np.linalg.solve(Rw + B.T @ P @ B, B.T @ P @ A)
    np.testing.assert_allclose(sol.gamma, x @ P @ x, rtol=1e-4)
    np.testing.assert_allclose(sol.K, K_lqr, rtol=1e-2, atol=1e-3)


def test_semidefinite_weight_is_accepted_and_rank_factor_is_exact():
    Qw = np.diag([1.0, 0.0])  # PSD, not PD
    L = rank_factor(Qw)
    assert L.shape == (1, 2)
    np.testing.assert_allclose(L.T @ L, Qw, atol=1e-12)
    sol = solve_kothare(KOTHARE_VERTICES, KOTHARE_X0, Qw, KOTHARE_R, u_max=2.0)
    assert sol.gamma > 0
    with pytest.raises(ValueError, match="positive semidefinite"):
        rank_factor(np.diag([1.0, -1.0]), "Qw")


def test_state_constraint_holds_on_predictions():
    x_max = [np.inf, 0.05]
    problem = KothareProblem(KOTHARE_VERTICES, KOTHARE_Q, KOTHARE_R, u_max=2.0, x_max=x_max)
    assert problem.constrained_states == (1,)
    sol = problem.solve(KOTHARE_X0)
    # max over the ellipsoid of |(A_j + B_j K) x|_2nd component <= 0.05 at every vertex
    for A, B in KOTHARE_VERTICES:
        row = (A + B @ sol.K)[1]
        assert np.sqrt(row @ sol.Q @ row) <= 0.05 * (1 + 1e-5)


def test_problem_is_dpp_and_built_once():
    problem = KothareProblem(KOTHARE_VERTICES, KOTHARE_Q, KOTHARE_R, u_max=2.0)
    problem.solve(KOTHARE_X0)
    built = problem.problem
    assert built.is_dpp()
    a = problem.solve(np.array([0.02, 0.1]))
    b = problem.solve(KOTHARE_X0)
    assert problem.problem is built  # a new x only updates parameters
    ref = solve_kothare(KOTHARE_VERTICES, np.array([0.02, 0.1]), KOTHARE_Q, KOTHARE_R, u_max=2.0)
    np.testing.assert_allclose(a.gamma, ref.gamma, rtol=1e-5)
    assert b.gamma != a.gamma


def test_small_and_large_states_are_scaled_not_inaccurate():
    problem = KothareProblem(KOTHARE_VERTICES, KOTHARE_Q, KOTHARE_R, u_max=2.0)
    small = problem.solve(KOTHARE_X0 * 1e-4)
    assert small.gamma > 0 and np.all(np.isfinite(small.K))


def test_verification_rejects_a_tampered_solution():
    problem = KothareProblem(KOTHARE_VERTICES, KOTHARE_Q, KOTHARE_R, u_max=2.0)
    sol = problem.solve(KOTHARE_X0)
    with pytest.raises(LMIError) as err:
        problem.verify(sol.gamma, sol.Q, sol.Y * 3.0, KOTHARE_X0)
    assert err.value.constraint is not None and err.value.violation < 0  # the margin
    assert err.value.constraint in str(err.value) and err.value.status == "verification_failed"
    assert "input[0]" in err.value.failures


@pytest.fixture(scope="module")
def certified():
    problem = KothareProblem(KOTHARE_VERTICES, KOTHARE_Q, KOTHARE_R, u_max=2.0, solver="IPM", fallback_solver=None)
    return problem, problem.solve(KOTHARE_X0)


def test_certificate_margins_match_the_properties_they_name(certified):
    """The scale-free margins against the properties in P = gamma Q^-1 form, computed directly."""
    _problem, sol = certified
    P = sol.gamma * np.linalg.inv(sol.Q)
    for j, (A, B) in enumerate(KOTHARE_VERTICES):
        Phi = A + B @ sol.K
        D = Phi.T @ P @ Phi - P + KOTHARE_Q + sol.K.T @ KOTHARE_R @ sol.K
        assert np.linalg.eigvalsh(D).max() <= 1e-9 * np.abs(P).max()  # the decrease holds
        # the margin is -lambda_max(Q^1/2 D Q^1/2) / gamma: same sign as -lambda_max(D)
        Qh = scipy.linalg.sqrtm(sol.Q).real
        assert sol.margins[f"decrease[{j}]"] == pytest.approx(-np.linalg.eigvalsh(Qh @ D @ Qh).max() / sol.gamma, abs=1e-9)
    assert sol.margins["input[0]"] == pytest.approx(1 - np.sqrt(sol.K @ sol.Q @ sol.K.T)[0, 0] / 2.0, abs=1e-12)
    assert sol.margins["ellipsoid"] == pytest.approx(1 - KOTHARE_X0 @ np.linalg.solve(sol.Q, KOTHARE_X0), abs=1e-12)
    assert sol.worst_margin[1] >= 0.0


@pytest.mark.parametrize(
    "tamper, failing",
    [
        (lambda g, Q, Y: (0.5 * g, Q, Y), {"decrease[0]", "decrease[1]"}),  # cost bound too small
        (lambda g, Q, Y: (g, 0.9 * Q, 0.9 * Y), {"ellipsoid"}),  # same K, x outside E(Q)
        (lambda g, Q, Y: (g, Q, 3.0 * Y), {"decrease[0]", "decrease[1]", "input[0]"}),  # gain three times too large
        (lambda g, Q, Y: (g, Q, Y + 1e-4 * np.abs(Y).max() * np.array([[1.0, -1.0]])), {"decrease[0]", "decrease[1]"}),
    ],
    ids=["gamma-halved", "Q-shrunk", "K-tripled", "K-perturbed"],
)
def test_perturbed_solution_is_rejected_naming_the_condition(certified, tamper, failing):
    problem, sol = certified
    gamma, Q, Y = tamper(sol.gamma, sol.Q, sol.Y)
    with pytest.raises(LMIError) as err:
        problem.verify(gamma, Q, Y, KOTHARE_X0)
    assert err.value.constraint in failing and err.value.violation < -1e-9
    assert set(err.value.failures) == failing and err.value.constraint in str(err.value)
    if err.value.constraint.startswith("decrease"):
        assert f"at vertex {err.value.constraint[9]}" in str(err.value)


def test_infeasible_constraints_raise_naming_the_constraint():
    # x far outside what a 0.001 input bound can steer back with |theta_dot| <= 1e-3
    problem = KothareProblem(KOTHARE_VERTICES, KOTHARE_Q, KOTHARE_R, u_max=1e-3, x_max=[0.01, 1e-3])
    with pytest.raises(LMIError, match="infeasible") as err:
        problem.solve(np.array([1.0, 0.0]))
    assert err.value.violation > 0
    assert err.value.constraint in problem.block_names


def test_zero_state_is_a_clear_error():
    with pytest.raises(LMIError, match="degenerate"):
        solve_kothare(KOTHARE_VERTICES, np.zeros(2), KOTHARE_Q, KOTHARE_R, u_max=2.0)


def test_scs_inaccurate_is_a_failure():
    """SCS stopped early ends inaccurate (or unverified): never accepted."""
    with pytest.raises(LMIError):
        solve_kothare(KOTHARE_VERTICES, KOTHARE_X0, KOTHARE_Q, KOTHARE_R, u_max=2.0, solver="SCS", max_iters=20)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(vertices=[]), "at least one"),
        (dict(vertices=[(np.eye(2), np.ones((3, 1)))]), "vertex 0"),
        (dict(vertices=[KOTHARE_VERTICES[0], (np.eye(3), np.ones((3, 1)))]), "vertex 1"),
        (dict(Q=np.eye(3)), "Qw must have shape"),
        (dict(Q=np.array([[1.0, 2.0], [0.0, 1.0]])), "symmetric"),
        (dict(R=np.array([[-1.0]])), "positive semidefinite"),
        (dict(u_max=-1.0), "u_max"),
        (dict(u_max=np.nan), "u_max"),
        (dict(x_max=[1.0, 2.0, 3.0]), "x_max"),
        (dict(x=np.array([0.1, 0.2, 0.3])), "x must have shape"),
        (dict(x=np.array([np.nan, 0.0])), "x must be finite"),
        (dict(solver="NOPE"), "solver must be one of"),
    ],
)
def test_bad_inputs_raise_value_error(kwargs, match):
    args = dict(vertices=KOTHARE_VERTICES, x=KOTHARE_X0, Q=KOTHARE_Q, R=KOTHARE_R, u_max=2.0, x_max=None)
    solver = kwargs.pop("solver", "CLARABEL")
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        solve_kothare(args["vertices"], args["x"], args["Q"], args["R"], args["u_max"], args["x_max"], solver=solver)

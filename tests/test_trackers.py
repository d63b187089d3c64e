"""Trackers on the linear LPV model: robust invariance (Monte Carlo), the psi_dot_ref fix, bad inputs."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import scipy.linalg

import controllers
from controllers.rmpc.invariance import lpv_monte_carlo, starts_inside, starts_with_yaw_rate
from controllers.rmpc.lmi import KothareProblem, LMIError
from controllers.rmpc.offline import geometric_states
from controllers.rmpc.speed_schedule import SPEED_GRID_MPS
from controllers.rmpc.trackers import (
    LATERAL_ACCEL_ERROR_WEIGHT,
    TABLE_CORNERING,
    TABLE_CORNERING_LADDER,
    TRACKER_NAMES,
    TrackerDesign,
    make_tracker,
    steady_state_gain,
)
from controllers.rmpc.visited_directions import VISITED_SCALE, cell_key, load_directions, visited_direction
from rmpc_env.model import VehicleParams, discrete_error_model, polytope


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    return str(tmp_path_factory.mktemp("rmpc-cache"))


@pytest.fixture(scope="module")
def offline(cache_dir):
    return make_tracker("offline", cache_dir=cache_dir)


@pytest.fixture(scope="module")
def online():
    return make_tracker("online")


def _random_mixtures(rng, batch, n_vertices):
    """Random convex weights (batch, n_vertices), uniform on the simplex."""
    return rng.dirichlet(np.ones(n_vertices), size=batch)


def test_interface_of_every_tracker(cache_dir, online):
    inputs = {}
    for name in TRACKER_NAMES:
        tr = online if name == "online" else controllers.make_tracker(name, cache_dir=cache_dir)
        assert tr.name == name
        n = 4 if name == "offline-no-am" else 6
        assert tr.model == ("tracking" if n == 4 else "augmented")
        assert tr.input_kind == ("steering_angle" if n == 4 else "steering_increment")
        xi = np.r_[0.2, np.zeros(n - 1)]
        if n == 6:
            xi[5] = 0.05  # cornering: the offset of offset-offline matters
        u = tr.control(xi)
        assert isinstance(u, float) and np.isfinite(u)
        assert u < 0  # positive lateral error -> steer back (negative)
        assert abs(u) <= tr.u_max
        for key in ("time_s", "saturated", "outside", "fallback"):
            assert key in tr.diagnostics
        assert not tr.diagnostics["fallback"] and not tr.diagnostics["outside"]
        assert tr.control(-xi) == pytest.approx(-u, rel=1e-6)  # linear in xi inside the table / ellipsoid
        tr.reset()
        assert tr.diagnostics == {}
        inputs[name] = u
    # nominal-mpc is the lqr where no constraint binds (its terminal cost is the lqr's Riccati solution)
    assert inputs.pop("nominal-mpc") == pytest.approx(inputs["lqr"], rel=1e-6)
    # the same error state, different designs: every tracker is its own controller (a wiring
    # error that gave two names the same controller fails here)
    values = sorted(inputs.values())
    assert all(b - a > 1e-4 * abs(a) for a, b in itertools.pairwise(values)), inputs


@pytest.mark.parametrize("n_traj", [1000, pytest.param(10_000, marks=pytest.mark.slow)])
def test_offline_monte_carlo_robust_invariance(offline, n_traj):
    """``n_traj`` trajectories x 300 steps, a random vertex mixture at every step, from inside the
    outermost ellipsoid: none leaves it, no input or state bound is violated, all converge."""
    table, design = offline.table, offline.design
    _u_max, x_max = design.bounds(True)
    rng = np.random.default_rng(42)
    X0 = starts_inside(rng, table.P[0], n_traj)
    result = lpv_monte_carlo(table, design.vertices(True), x_max, X0, 300, rng)
    assert (result.escapes, result.input_violations, result.state_violations) == (0, 0, 0), result
    _assert_converged(result.final, X0, design.yaw_ref_decay, 300)


def _constant_yaw_rate_run(offline, yaw_rate: float, n_traj: int, seed: int):
    """The table on the LPV model with ``psi_dot_ref`` held at ``yaw_rate`` (``lambda = 1``, outside
    the design's model), from random starts in the outermost ellipsoid with that ``psi_dot_ref``."""
    table, design = offline.table, offline.design
    _u_max, x_max = design.bounds(True)
    vertices = polytope(design.params, design.speed_mps, design.Ts, design.kappa, augmented=True, yaw_ref_decay=1.0)
    rng = np.random.default_rng(seed)
    X0 = starts_with_yaw_rate(rng, table.P[0], n_traj, yaw_rate)
    return lpv_monte_carlo(table, vertices, x_max, X0, 300, rng), X0


@pytest.mark.parametrize("yaw_rate", [0.2, -0.2])
def test_offline_table_holds_a_constant_yaw_rate_of_0_2(offline, yaw_rate):
    """Beyond the model (``psi_dot_ref`` constant, not decaying): a curve of 0.2 rad/s, the evasive
    replan's yaw rate, keeps every trajectory in the table (``benchmarks.studies.table_invariance`` finds the limit)."""
    result, X0 = _constant_yaw_rate_run(offline, yaw_rate, 1000, seed=5)
    assert np.all(X0[:, 5] == yaw_rate) and np.all(np.einsum("bi,ij,bj->b", X0, offline.table.P[0], X0) <= 1.0)
    assert (result.escapes, result.input_violations, result.state_violations) == (0, 0, 0), result
    np.testing.assert_allclose(result.final[:, 5], yaw_rate, rtol=1e-12)  # held, not decayed


def test_the_monte_carlo_finds_escapes_outside_the_polytope(offline):
    """The same run with the plant's stiffness box far wider than the design's (kappa 4 for 1.2):
    trajectories leave the table, so a 0 above is a measurement, not a tautology."""
    table, design = offline.table, offline.design
    _u_max, x_max = design.bounds(True)
    wide = polytope(design.params, design.speed_mps, design.Ts, 4.0, augmented=True, yaw_ref_decay=design.yaw_ref_decay)
    rng = np.random.default_rng(3)
    result = lpv_monte_carlo(table, wide, x_max, starts_inside(rng, table.P[0], 300), 300, rng)
    assert result.escapes > 0 and not result.holds


def _assert_converged(X: np.ndarray, X0: np.ndarray, decay: float, steps: int) -> None:
    """The controlled states (the first five) have converged to the neighbourhood the exogenous
    ``psi_dot_ref`` still holds them in; ``psi_dot_ref`` itself decays as ``decay**steps`` (no
    input reaches it, at every vertex).

    :param X: final states (B, 6); :param X0: initial states (B, 6)
    """
    X, X0 = np.atleast_2d(X), np.atleast_2d(X0)
    np.testing.assert_allclose(X[:, 5], decay**steps * X0[:, 5], rtol=1e-9, atol=1e-15)
    controlled = np.linalg.norm(X[:, :5], axis=1)
    bound = 1e-3 * np.linalg.norm(X0, axis=1) + np.abs(X[:, 5])
    assert np.all(controlled < bound), f"not converged: worst ratio {np.max(controlled / bound):.3g}"


def _online_monte_carlo(tracker, n_traj, n_steps, seed, check_convergence=False):
    """``n_traj`` LPV trajectories of ``n_steps`` under ``online`` from inside its outermost ellipsoid.

    Every step: no fallback, no saturation, the next state inside the step's ellipsoid E(k), the
    state constraints hold, the cost bound gamma does not increase; with ``check_convergence``, the final
    state has converged (:func:`_assert_converged`).
    """
    design = tracker.design
    vertices = design.vertices(True)
    u_max, x_max = design.bounds(True)
    rng = np.random.default_rng(seed)
    P0 = tracker.problem.solve(design.outermost_axis_state()).P
    solves, solver_fallbacks = 0, 0
    for x in starts_inside(rng, P0, n_traj):
        tracker.reset()
        x0 = x.copy()
        gammas, as_is = [], []
        for _ in range(n_steps):
            as_is.append(np.linalg.norm(x) >= design.min_state_norm)  # else solved at a rescaled state
            u = tracker.control(x)
            d = tracker.diagnostics
            assert not d["fallback"] and not d["saturated"], d["status"]
            assert abs(u) <= u_max * (1 + 1e-9)
            solves += 1
            solver_fallbacks += d["solver_fallback"] is not None
            sol = tracker.last_solution
            gammas.append(sol.gamma)
            w = _random_mixtures(rng, 1, len(vertices))[0]
            A = sum(wj * a for wj, (a, _) in zip(w, vertices))
            B = sum(wj * b for wj, (_, b) in zip(w, vertices))
            x_next = A @ x + B[:, 0] * u
            assert x_next @ sol.P @ x_next <= 1 + 1e-5  # x(k+1) inside E(k)
            assert np.all(np.abs(x_next) <= x_max * (1 + 1e-6))
            x = x_next
        # gamma(k) bounds the remaining cost from x(k): it does not increase from one step to the
        # next while the state is solved as is (below min_state_norm it is solved rescaled)
        both = np.array(as_is[:-1]) & np.array(as_is[1:])
        assert np.all(np.diff(gammas)[both] <= 1e-4 * gammas[0]), "the cost bound increased"
        if check_convergence:
            _assert_converged(x, x0, design.yaw_ref_decay, n_steps)
    # the dense IPM solves (nearly) every step; Clarabel only rescues its rare failures
    assert solver_fallbacks <= 0.05 * solves, f"{solver_fallbacks}/{solves} solves fell back to Clarabel"


def test_online_uses_the_ipm(online):
    online.reset()
    online.control(np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.05]))
    d = online.diagnostics
    assert d["solver"] == "IPM" and d["solver_fallback"] is None and d["iterations"] > 0


def test_online_screens_slack_blocks_and_still_certifies_every_condition(online):
    """After the first step of an episode the IPM leaves the slack state and input bounds out;
    every condition is certified, and the gain is the unscreened problem's (same optimum)."""
    design = online.design
    full = KothareProblem(design.vertices(True), *design.weights(True), online.u_max, online.x_max, solver="IPM")
    online.reset()
    xs = [np.array([0.03, 0.0, 0.0, 0.0, 0.0, 0.005]) * (1.0 - 0.1 * k) for k in range(4)]
    for k, x in enumerate(xs):
        u = online.control(x)
        sol = online.last_solution
        assert online.diagnostics["solver"] == "IPM"
        assert (sol.screened_out == ()) == (k == 0)  # the first step of an episode solves every block
        assert set(sol.margins) == {name.replace("cost", "decrease") for name in online.problem.block_names}
        assert min(sol.margins.values()) >= 0.0 and all(sol.margins[c] > 0.0 for c in sol.screened_out)
        ref = full.solve(x)
        assert sol.gamma == pytest.approx(ref.gamma, rel=1e-5)
        assert u == pytest.approx(float((ref.K @ x)[0]), rel=1e-3, abs=1e-9)
    assert "input[0]" in sol.screened_out and "decrease[0]" not in sol.screened_out


def test_online_monte_carlo_robust_invariance_250(online):
    """250 trajectories x 5 steps (1250 LMI solves): invariance, constraints, gamma decreasing."""
    _online_monte_carlo(online, n_traj=250, n_steps=5, seed=8)


@pytest.mark.slow
def test_online_monte_carlo_robust_invariance_1000(online):
    """1000 trajectories x 5 steps (5000 LMI solves, 2-7 min on 2 cores): the same checks."""
    _online_monte_carlo(online, n_traj=1000, n_steps=5, seed=11)


def test_online_monte_carlo_converges(online):
    """10 trajectories x 150 steps: the same checks, and the state norm falls below 1e-3 of its start."""
    _online_monte_carlo(online, n_traj=10, n_steps=150, seed=9, check_convergence=True)


@pytest.mark.slow
def test_online_monte_carlo_converges_100(online):
    _online_monte_carlo(online, n_traj=100, n_steps=150, seed=10, check_convergence=True)


def test_online_episode_does_not_depend_on_earlier_episodes(online):
    """The IPM warm-starts from the previous step's solution; reset() drops it, so replaying an
    episode gives the same inputs (the warm start changes iterations, not the answer)."""
    xs = [np.array([0.3, 0.0, 0.02, 0.0, 0.0, 0.05]) * (1.0 - 0.1 * k) for k in range(5)]
    online.reset()
    first = [online.control(x) for x in xs]
    warm_iterations = online.diagnostics["iterations"]
    online.control(np.array([-0.5, 0.1, 0.0, 0.0, 0.01, 0.0]))  # another episode in between
    online.reset()
    assert [online.control(x) for x in xs] == first
    online.reset()
    online.control(xs[-1])
    assert online.diagnostics["iterations"] > warm_iterations  # cold start: more iterations


def test_online_falls_back_to_last_verified_gain(online, monkeypatch):
    online.reset()
    x = np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.05])
    online.control(x)
    K_good = online.K.copy()

    def failing_solve(*args, **kwargs):
        raise LMIError("forced failure", constraint="cost[0]", violation=1.0, status="infeasible")

    monkeypatch.setattr(online.problem, "solve", failing_solve)
    u = online.control(x)
    assert online.diagnostics["fallback"] and "forced failure" in online.diagnostics["status"]
    np.testing.assert_allclose(u, float((K_good @ x)[0]))


def test_online_falls_back_when_a_solve_fails_its_certificate(online, monkeypatch):
    """An IPM result that is not a certificate goes to Clarabel; when Clarabel's fails too, the
    step keeps the last certified gain and the status names the failing condition."""
    online.reset()
    x = np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.05])
    online.control(x)
    problem = online.problem
    real_ipm, real_margins = problem._solve_ipm, problem.margins

    def tampered_ipm(*args, **kwargs):  # a gain 3x too large: input and decrease fail
        gamma, Q, Y, it = real_ipm(*args, **kwargs)
        return gamma, Q, 3.0 * Y, it

    monkeypatch.setattr(problem, "_solve_ipm", tampered_ipm)
    online.control(0.9 * x)
    d = online.diagnostics
    assert not d["fallback"] and d["solver"] == "CLARABEL" and "verification failed" in d["solver_fallback"]
    assert online.last_solution.worst_margin[1] >= 0.0  # Clarabel's solution certifies

    def failing_margins(*args, **kwargs):  # every solver's result: the decrease fails at vertex 1
        return {**real_margins(*args, **kwargs), "decrease[1]": -1e-3}

    online.control(x)
    K_last = online.K.copy()
    monkeypatch.setattr(problem, "margins", failing_margins)
    u = online.control(0.8 * x)
    d = online.diagnostics
    assert d["fallback"] and "decrease[1]" in d["status"] and "vertex 1" in d["status"]
    np.testing.assert_allclose(u, float((K_last @ (0.8 * x))[0]))
    assert np.any(K_last != 0)  # a real gain


def test_paper_psi_dot_ref_model_is_infeasible_leak_is_feasible_and_stabilizing():
    design = TrackerDesign(use_cache=False)
    Qw, Rw = design.weights(True)
    u_max, x_max = design.bounds(True)
    x_curve = np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.1])  # lateral error while cornering
    x_straight = np.array([0.5, 0.0, 0.0, 0.0, 0.0, 0.0])

    # lambda = 1 (the paper): psi_dot_ref is an uncontrollable mode with eigenvalue 1 at every
    # vertex (PBH rank test), so no gain can make a quadratic Lyapunov function decrease
    paper = polytope(VehicleParams(), kappa=1.2, yaw_ref_decay=1.0)
    for A, B in paper:
        assert np.linalg.matrix_rank(np.hstack([A - np.eye(6), B])) == 5
    for solver in ("CLARABEL", "IPM"):
        problem = KothareProblem(paper, Qw, Rw, u_max, x_max, solver=solver)
        for x in (x_curve, x_straight):  # no certificate exists; whatever a solver returns is rejected
            with pytest.raises(LMIError) as err:
                problem.solve(x)
            # Clarabel 0.11 (cvxpy 1.9) stops with a solver error on x_straight where 0.10 reported
            # infeasible or inaccurate: each is a refusal, never a certificate
            assert err.value.status in ("infeasible", "verification_failed", "optimal_inaccurate", "solver_error"), err.value

    # lambda = 0.99 (our default): feasible and robustly stabilizing at all 4 vertices
    leak = design.vertices(True)
    problem = KothareProblem(leak, Qw, Rw, u_max, x_max)
    for x in (x_curve, x_straight):
        sol = problem.solve(x)
        for A, B in leak:
            Phi = A + B @ sol.K
            assert np.abs(np.linalg.eigvals(Phi)).max() < 1
            assert np.linalg.eigvalsh(Phi.T @ sol.P @ Phi - sol.P).max() < 0


PD_WEIGHT = np.diag([1.0, 0.1, 1.0, 0.1, 0.01, 0.01])


@pytest.mark.parametrize(
    "options",
    [
        {"solver": "CLARABEL"},
        {"solver": "CLARABEL", "backoff": 0.0},
        {"solver": "IPM"},
        {"solver": "IPM", "fallback_solver": None},
    ],
    ids=["clarabel", "clarabel-no-backoff", "ipm+clarabel", "ipm-only"],
)
def test_paper_model_with_positive_definite_weight_is_rejected(options):
    """lambda = 1 with a PD weight: a solver returns an "optimal" (gamma, Q, Y) (Clarabel, before the
    certificate: gamma 86, block eigenvalues above -1e-7 of their norm), but the decrease in P form fails
    at every vertex. The certificate rejects it, naming the decrease; the IPM alone finds no solution."""
    design = TrackerDesign(use_cache=False)
    _Qw, Rw = design.weights(True)
    u_max, x_max = design.bounds(True)
    paper = polytope(VehicleParams(), kappa=1.2, yaw_ref_decay=1.0)
    problem = KothareProblem(paper, PD_WEIGHT, Rw, u_max, x_max, **options)
    with pytest.raises(LMIError) as err:
        problem.solve(np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.1]))
    if options.get("fallback_solver", "CLARABEL") is None:
        assert err.value.status == "infeasible"  # the interior-point method's own infeasibility test
        return
    assert err.value.status == "verification_failed"
    decrease = {k: v for k, v in err.value.failures.items() if k.startswith("decrease[")}
    assert len(decrease) == 4 and max(decrease.values()) < -1e-5, err.value.failures  # every vertex, >1e4 x the tolerance
    assert all(k in str(err.value) for k in decrease)
    if options.get("backoff") == 0.0:  # the plain LMIs: the decrease is the worst condition
        assert err.value.constraint.startswith("decrease[") and err.value.violation < -1e-4


def test_half_metre_lateral_error_is_inside_the_outermost_ellipsoid(offline):
    for e_y in (0.3, 0.5, -0.5):
        xi = np.array([e_y, 0.0, 0.0, 0.0, 0.0, 0.0])
        offline.control(xi)
        assert not offline.diagnostics["outside"]
    assert offline.table.states[0, 0] >= 0.5 and np.all(np.diff(offline.table.gamma) < 0)


def test_offset_steady_state_satisfies_the_condition():
    design = TrackerDesign(use_cache=False)
    xi_o = steady_state_gain(design)
    Ad, Bd, Ed = discrete_error_model(design.params, design.speed_mps, design.Ts)
    e = xi_o[:4]
    np.testing.assert_allclose(Ad @ e + Bd[:, 0] * xi_o[4] + Ed[:, 0] * 1.0, e, atol=1e-12)
    assert e[0] == 0 and abs(e[1]) < 1e-12 and abs(e[3]) < 1e-12
    assert xi_o[4] > 0  # steering into a left turn (positive yaw rate)


def test_offset_tracker_holds_a_steady_curve_without_offset(cache_dir):
    """Nominal linear model, constant psi_dot_ref: offset-offline converges to e_y = 0 exactly,
    offline (the leak model's feed-forward only) keeps a small offset."""
    final = {}
    for name in ("offset-offline", "offline"):
        tr = make_tracker(name, cache_dir=cache_dir)
        A, B = tr.design.nominal(True)
        A = A.copy()
        A[5, 5] = 1.0  # the real reference yaw rate stays constant on a circle
        x = np.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.05])
        for _ in range(600):
            x = A @ x + B[:, 0] * tr.control(x)
        final[name] = abs(x[0])
    assert final["offset-offline"] < 1e-9, final
    assert final["offline"] > 1e3 * max(final["offset-offline"], 1e-12), final  # the offset is what removes it


# constant reference yaw rate: 0.15 rad/s at 15 m/s is a 100 m radius, 2.25 m/s^2 lateral acceleration
CONSTANT_YAW_RATE = 0.15
STEADY_BOUND_M = {"offline": 0.03, "offset-offline": 0.01, "online": 0.01, "lqr": 0.015}


@pytest.mark.parametrize("name", sorted(STEADY_BOUND_M))
def test_constant_psi_dot_ref_on_the_lpv_model(cache_dir, online, name):
    """psi_dot_ref constant (not the leak's decay): a random vertex mixture at every step, 400 steps
    (20 s) from e_y = 0.3 m. The error shrinks, stays in its bounds and its steady value is below
    the tracker's bound (a tracker without feed-forward, or with a wrong sign, misses it by far)."""
    tr = online if name == "online" else make_tracker(name, cache_dir=cache_dir)
    tr.reset()
    design = tr.design
    vertices = design.vertices(True)
    _u_max, x_max = design.bounds(True)
    rng = np.random.default_rng(5)
    x = np.array([0.3, 0.0, 0.0, 0.0, 0.0, CONSTANT_YAW_RATE])
    e_y = []
    for _ in range(400):
        u = tr.control(x)
        assert not tr.diagnostics["fallback"]
        w = _random_mixtures(rng, 1, len(vertices))[0]
        A = sum(wj * a for wj, (a, _) in zip(w, vertices)).copy()
        A[5, 5] = 1.0
        B = sum(wj * b for wj, (_, b) in zip(w, vertices))
        x = A @ x + B[:, 0] * u
        assert np.all(np.abs(x[:5]) <= x_max[:5]), x  # |e_y| <= 1 m, |e_psi| <= 0.2 rad, |delta| <= angle_max
        e_y.append(abs(x[0]))
    assert x[5] == CONSTANT_YAW_RATE
    assert max(e_y) <= 0.3
    steady = max(e_y[-100:])
    print(f"\n{name:15s} constant psi_dot_ref {CONSTANT_YAW_RATE} rad/s: steady max|e_y| = {steady:.4f} m")
    assert steady < STEADY_BOUND_M[name]


def test_lqr_matches_the_riccati_solution():
    tr = make_tracker("lqr")
    A, B = tr.design.nominal(True)
    Qw, Rw = tr.design.weights(True)
    P = scipy.linalg.solve_discrete_are(A, B, Qw, Rw)
    np.testing.assert_allclose(tr.K, -np.linalg.solve(Rw + B.T @ P @ B, B.T @ P @ A))
    assert np.abs(np.linalg.eigvals(A + B @ tr.K)).max() < 1
    tr.control(np.array([5.0, 0, 0, 0, 0, 0]))
    assert tr.diagnostics["saturated"]


@pytest.mark.parametrize(
    "name, options, match",
    [
        ("nope", {}, "unknown tracker"),
        ("offline", {"bogus": 1}, "unknown tracker option"),
        ("offline", {"kappa": 0.9}, "kappa"),
        ("lqr", {"kappa": float("nan")}, "kappa"),
        ("offline", {"yaw_ref_decay": 1.0}, "yaw_ref_decay"),
        ("offline", {"Ts": -0.05}, "Ts"),
        ("offline", {"state_weights": (1.0, -1.0, 0.0, 0.0)}, "state_weights"),
        ("offline", {"table_start_m": 0.01, "table_stop_m": 0.1}, "table_stop_m"),
        ("offline", {"table_cornering": -1.0}, "table_cornering"),
        ("offline", {"table_cornering": float("inf")}, "table_cornering"),
        ("online", {"online_solver": "NOPE"}, "online_solver"),
    ],
)
def test_bad_options_raise_value_error(name, options, match):
    with pytest.raises(ValueError, match=match):
        make_tracker(name, use_cache=False, **options)


def test_default_yaw_rate_error_weight_grows_with_the_speed_squared():
    """The augmented trackers weight ``de_psi`` by ``LATERAL_ACCEL_ERROR_WEIGHT * vx^2``, ``vx`` the top of the
    speed cell (a cell's table is one design for all its speeds); the 4-state model and given weights are kept."""
    assert TrackerDesign().weights(True)[0][3, 3] == pytest.approx(LATERAL_ACCEL_ERROR_WEIGHT * 15.0**2)
    cell = TrackerDesign(speed_mps=29.0, speed_cell_mps=(28.75, 30.0))
    Qw, _ = cell.weights(True)
    np.testing.assert_allclose(np.diag(Qw), [1.0, 0.1, 1.0, 30.0**2 / 150.0, 0.0, 0.0], rtol=1e-12)
    assert TrackerDesign(speed_mps=28.75, speed_cell_mps=(28.75, 30.0)).weights(True)[0][3, 3] == Qw[3, 3]
    np.testing.assert_array_equal(np.diag(cell.weights(False)[0]), [1.0, 0.1, 1.0, 0.1])
    given = (1.0, 0.1, 1.0, 0.1, 0.0, 0.0)
    np.testing.assert_array_equal(np.diag(TrackerDesign(speed_mps=29.0, state_weights=given).weights(True)[0]), given)


def test_table_design_states_lie_in_a_curve(cache_dir):
    """``table_design="curve"``: ``x_k = s_k (e_y + c xi_o)``, lateral error ``s_k`` at the steady state of a
    curve of ``psi_dot_ref = c s_k``; the 4-state table and ``table_cornering=0`` (the paper's) along ``e_y``."""
    offline = make_tracker("offline", table_design="curve", cache_dir=cache_dir)
    design = offline.design
    assert design.table_cornering == TABLE_CORNERING > 0
    states = design.table_states(True)
    s = geometric_states([1.0], design.table_start_m, design.table_stop_m, design.table_size)[:, 0]
    xi_o = steady_state_gain(design)
    np.testing.assert_allclose(states, s[:, None] * (np.eye(6)[0] + TABLE_CORNERING * xi_o), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(states[:, 5], TABLE_CORNERING * s)  # psi_dot_ref grows with the lateral error
    assert states[0, 4] > 0  # the steady-state steering angle of the curve
    paper = TrackerDesign(table_design="curve", table_cornering=0.0)
    np.testing.assert_array_equal(paper.table_states(True), s[:, None] * np.eye(6)[0])
    np.testing.assert_array_equal(design.table_states(False), s[:, None] * np.eye(4)[0])
    # in a curve, the new table serves a state from a smaller (higher-gain) ellipsoid than the paper's
    old = make_tracker("offline", table_design="curve", table_cornering=0.0, cache_dir=cache_dir).table
    x = 0.05 * (np.eye(6)[0] + 3.0 * xi_o)  # 5 cm off the plan in a 0.15 rad/s curve
    assert offline.table.lookup(x).region > old.lookup(x).region >= 0


def test_the_curve_table_takes_the_largest_cornering_of_the_ladder_that_certifies(cache_dir):
    """``table_design="curve"``, ``table_cornering=None``: ``c = 2`` at 15 m/s; at 10 m/s its outermost state
    admits no certificate (refused when asked for explicitly), and the ladder's next ``c`` (1) is taken."""
    assert TABLE_CORNERING_LADDER[0] == TABLE_CORNERING and TABLE_CORNERING_LADDER[-1] == 0.0
    assert TrackerDesign().table_cornering is None
    curve = {"table_design": "curve", "cache_dir": cache_dir}
    assert make_tracker("offline", **curve).design.table_cornering == TABLE_CORNERING
    with pytest.raises(LMIError, match="level 0"):
        make_tracker("offline", speed_mps=10.0, table_cornering=TABLE_CORNERING, **curve)
    slow = make_tracker("offset-offline", speed_mps=10.0, **curve)
    assert slow.design.table_cornering == TABLE_CORNERING_LADDER[1]
    np.testing.assert_array_equal(slow.table.states, slow.design.table_states(True))
    assert make_tracker("offline-no-am", speed_mps=10.0, **curve).design.table_cornering is None  # e_y only
    with pytest.raises(ValueError, match="feasible_table"):
        TrackerDesign(table_design="curve").table_states(True)


def test_the_default_table_lies_along_the_visited_direction_of_its_cell(offline):
    """``table_design="visited"`` (the default): ``x_k = s_k (e_y + f (d - e_y))`` with ``d`` the measured
    direction of the design's speed cell; every cell of the schedule has one; bad settings are refused."""
    design = offline.design
    assert design.table_design == "visited" and design.table_cornering is None
    d = visited_direction((15.0, 16.25))
    assert d[0] == 1.0 and d[5] < 0 < -d[3]  # psi_dot_ref opposite to the error, with a yaw-rate error
    s = geometric_states([1.0], design.table_start_m, design.table_stop_m, design.table_size)[:, 0]
    expected = s[:, None] * (np.eye(6)[0] + VISITED_SCALE * (d - np.eye(6)[0]))
    np.testing.assert_allclose(offline.table.states, expected, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(design.table_states(False), s[:, None] * np.eye(4)[0])
    cells = load_directions()
    assert sorted(cells) == sorted(cell_key(c) for c in itertools.pairwise(SPEED_GRID_MPS))
    assert design.visited_scale == VISITED_SCALE  # the ladder's first step certifies here
    with pytest.raises(ValueError, match="visited_scale=None has no design states of its own"):
        TrackerDesign(speed_mps=29.0, speed_cell_mps=(28.75, 30.0)).table_states(True)
    with pytest.raises(ValueError, match=r"visited_scale must be None or a number in \[0, 1\]"):
        TrackerDesign(visited_scale=1.5)
    cell_design = TrackerDesign(speed_mps=29.0, speed_cell_mps=(28.75, 30.0), visited_scale=VISITED_SCALE)
    np.testing.assert_allclose(
        cell_design.table_states(True)[0] / s[0],
        np.eye(6)[0] + VISITED_SCALE * (visited_direction((28.75, 30.0)) - np.eye(6)[0]),
    )
    with pytest.raises(ValueError, match="table_design='curve'"):
        TrackerDesign(table_cornering=1.0)
    with pytest.raises(ValueError, match="table_design"):
        TrackerDesign(table_design="nope")
    with pytest.raises(ValueError, match=r"no visited-state direction for the speed cell 1-2 .*table_design='curve'"):
        visited_direction((1.0, 2.0))
    with pytest.raises(ValueError, match=r"16\.2500001"):  # edges must match a measured cell exactly
        visited_direction((15.0, 16.2500001))
    with pytest.raises(ValueError, match=r"speed_mps=36\.0 has none: pass table_design='curve'"):
        TrackerDesign(speed_mps=36.0).table_states(True)
    assert TrackerDesign(speed_mps=36.0, table_design="curve", table_cornering=0.0).table_states(True).shape == (30, 6)
    # online and lqr (no cell) take the weight at their design speed, a cell's table at the cell's top
    assert TrackerDesign(speed_mps=29.0).weights(True)[0][3, 3] == pytest.approx(29.0**2 / 150.0)


def test_the_directions_file_is_validated(tmp_path):
    """A malformed directions file is refused with its path and what is wrong, never half-read."""
    cases = {
        "cells": ('{"cells": []}', "non-empty"),
        "text": ('{"cells": {"15-16.25": {"direction": ["a", 0, 0, 0, 0, 0]}}}', "numbers"),
        "e_y": ('{"cells": {"15-16.25": {"direction": [2, 0, 0, 0, 0, 0]}}}', "e_y = 1"),
        "json": ("{", "cannot be read"),
    }
    for name, (text, what) in cases.items():
        path = tmp_path / f"{name}.json"
        path.write_text(text)
        with pytest.raises(ValueError, match=what) as info:
            load_directions(str(path))
        assert str(path) in str(info.value)


def test_constraints_that_make_the_design_infeasible_raise_lmi_error():
    with pytest.raises(LMIError, match="level 0"):
        make_tracker("offline", e_y_max=0.05, use_cache=False)  # 0.6 m design state, 5 cm bound


@pytest.mark.parametrize("xi", [np.zeros(5), np.zeros((2, 6)), np.array([0.1, 0, 0, np.nan, 0, 0]), "abc"])
def test_bad_states_raise_value_error(offline, xi):
    with pytest.raises(ValueError):
        offline.control(xi)


def test_outside_state_is_flagged_and_saturated_not_raised(offline):
    u = offline.control(np.array([5.0, 0.0, 0.0, 0.0, 0.0, 0.0]))
    assert offline.diagnostics["outside"] and offline.diagnostics["saturated"]
    assert abs(u) == pytest.approx(offline.u_max)

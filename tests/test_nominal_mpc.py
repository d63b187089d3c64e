"""The nominal MPC tracker (``nominal-mpc``): its QP against an independent cvxpy + Clarabel solution,
its constraints along closed loops at the polytope's vertices, the stated fallback on a failed QP, the
settings it refuses, and one real episode."""

from __future__ import annotations

import copy
import pickle

import cvxpy as cp
import gymnasium as gym
import numpy as np
import pytest

import controllers
import rmpc_env  # noqa: F401  (registers the env)
from controllers.rmpc.nominal_mpc import HORIZON_STEPS_RANGE, SLACK_PENALTY, NominalMPCTracker
from controllers.rmpc.trackers import TrackerDesign
from rmpc_env.config import default_config
from rmpc_env.env import control_settings
from rmpc_env.model import polytope

DESIGN = TrackerDesign()


@pytest.fixture(scope="module")
def mpc() -> NominalMPCTracker:
    tracker = controllers.make_tracker("nominal-mpc")
    assert isinstance(tracker, NominalMPCTracker)
    return tracker


@pytest.fixture(scope="module")
def patient() -> NominalMPCTracker:
    """The same QP with room for OSQP's cold starts from large errors and a tolerance below the comparison's
    (the default caps the iterations and relies on polishing for the last digits)."""
    return NominalMPCTracker(DESIGN, osqp_settings={"max_iter": 50_000, "eps_abs": 1e-6, "eps_rel": 1e-6})


def reference_qp(tracker: NominalMPCTracker, x0: np.ndarray, soft: bool = True):
    """The QP of the module docstring written from its definition in cvxpy, solved by Clarabel.

    :return: ``(first move, the state-bound constraints' multipliers (N, 2) or None, slacks or None)``
    """
    A, B = DESIGN.nominal(True)
    Qw, Rw = DESIGN.weights(True)
    u_max = DESIGN.limits.rate_max_radps * DESIGN.Ts
    N, P = tracker.N, tracker.P
    x = cp.Variable((N + 1, 6))
    du = cp.Variable(N)
    cost = 0
    cons = [x[0] == x0]
    for k in range(N):
        cons.append(x[k + 1] == A @ x[k] + B[:, 0] * du[k])
        if k > 0:
            cost += cp.quad_form(x[k], Qw)
        cost += Rw[0, 0] * cp.square(du[k])
    cost += cp.quad_form(x[N], P)
    cons += [cp.abs(du) <= u_max, cp.abs(x[1:, 4]) <= DESIGN.limits.angle_max_rad]
    bounds = np.array([DESIGN.e_y_max, DESIGN.e_psi_max])
    if soft:
        s = cp.Variable((N, 2), nonneg=True)
        state = [cp.abs(x[1:, [0, 2]]) <= np.tile(bounds, (N, 1)) + s]
        cost += SLACK_PENALTY * cp.sum(s)
    else:
        s = None
        state = [x[1:, [0, 2]] <= np.tile(bounds, (N, 1)), -x[1:, [0, 2]] <= np.tile(bounds, (N, 1))]
    problem = cp.Problem(cp.Minimize(cost), cons + state)
    problem.solve(solver=cp.CLARABEL, tol_gap_abs=1e-11, tol_gap_rel=1e-11, tol_feas=1e-11)
    assert problem.status == cp.OPTIMAL, problem.status
    multipliers = None if soft else np.abs(state[0].dual_value) + np.abs(state[1].dual_value)
    return float(du.value[0]), multipliers, None if s is None else s.value


STATES = {
    "small (no bound active)": ([0.05, 0.0, 0.01, 0.0, 0.0, 0.02], True),
    "rate bound active": ([0.6, 0.2, -0.05, 0.1, 0.05, 0.2], True),
    "near the hard bounds' feasibility edge": ([0.9, 0.2097, 0.05, 0.0451, 0.0451, 0.0], True),
    "e_psi beyond its bound (slack)": ([0.1, 0.0, 0.25, 0.05, 0.02, 0.0], False),
    "e_y beyond its bound (slack)": ([1.3, 0.5, 0.1, 0.0, -0.1, 0.0], False),
}
"""Error states ``xi`` and whether the QP with hard state bounds is feasible there."""


@pytest.mark.parametrize("label", STATES)
def test_first_move_equals_an_independent_cvxpy_clarabel_solution(patient, label):
    """The QP's first move and slacks against cvxpy + Clarabel; where the hard-bounded QP is feasible the
    soft QP uses no slack and moves as the hard one (the penalty is exact)."""
    x_list, hard_feasible = STATES[label]
    x0 = np.array(x_list)
    patient.reset()
    u = patient.control(x0)
    d = patient.diagnostics
    assert d["status"] == "solved" and not d["fallback"], d
    expected, _, slacks = reference_qp(patient, x0)
    assert d["input_request"] == pytest.approx(expected, abs=1e-6)
    assert u == pytest.approx(np.clip(expected, -patient.u_max, patient.u_max), abs=1e-6)
    assert d["slack_e_y_m"] == pytest.approx(max(slacks[:, 0].max(), 0.0), abs=1e-5)
    assert d["slack_e_psi_rad"] == pytest.approx(max(slacks[:, 1].max(), 0.0), abs=1e-5)
    assert d["outside"] == (not hard_feasible)  # a softened bound is violated along the plan
    if hard_feasible:
        hard, _, _ = reference_qp(patient, x0, soft=False)
        assert slacks.max() < 1e-7 and d["input_request"] == pytest.approx(hard, abs=1e-6)
    else:
        assert slacks.max() > 0.01
    if label == "rate bound active":
        assert abs(expected) == pytest.approx(patient.u_max, rel=1e-6)  # the case tests the bound
    # the warm-started second solve of the same state agrees too
    patient.control(x0)
    assert patient.diagnostics["input_request"] == pytest.approx(expected, abs=1e-6)


@pytest.mark.parametrize("vertex", ["nominal", 0, 1, 2, 3])
def test_constraints_hold_along_closed_loops_at_each_vertex(mpc, vertex):
    """200 steps of the linear model at a stiffness vertex (kappa 1.2), or the nominal model, from several
    initial errors: the hard bounds hold at every step (a fallback move is clipped to them too), the QP's own
    moves respect the rate bound before any clip, every non-``solved`` status is a counted fallback, and the
    loop converges. On the nominal model, a loop whose first plan needs no slack keeps the softened bounds."""
    A, B = DESIGN.nominal(True) if vertex == "nominal" else polytope(DESIGN.params, DESIGN.speed_mps, DESIGN.Ts, 1.2)[vertex]
    rng = np.random.default_rng(7 if vertex == "nominal" else vertex)
    scale = np.array([0.9, 0.3, 0.15, 0.1, 0.1, 0.1])
    for x0 in rng.uniform(-1, 1, (4, 6)) * scale:
        mpc.reset()
        x = x0.copy()
        failed = 0
        held = None  # the first plan kept the softened bounds
        for _ in range(200):
            u = mpc.control(x)
            d = mpc.diagnostics
            assert abs(u) <= mpc.u_max
            if d["status"] == "solved":
                assert not d["fallback"] and abs(d["input_request"]) <= mpc.u_max * (1 + 1e-6), d
            else:
                failed += 1
                assert d["fallback"] and d["fallback_source"] in ("plan", "lqr") and d["fallbacks"] == failed, d
            if held is None:
                held = d["status"] == "solved" and not d["outside"]
            x = A @ x + B[:, 0] * u
            assert abs(x[4]) <= DESIGN.limits.angle_max_rad + 1e-6  # hard: the steering angle
            if vertex == "nominal" and held:  # softened bounds, feasible from here on the model itself
                assert abs(x[0]) <= DESIGN.e_y_max + 1e-4 and abs(x[2]) <= DESIGN.e_psi_max + 1e-4, (x0, x)
        assert failed <= 10, failed  # cold starts from a large error may exceed the iteration cap; not more
        assert np.linalg.norm(x[:4]) < 0.05 * (np.linalg.norm(x0[:4]) + 1e-3)  # converged


def test_an_infeasible_qp_is_reported_and_the_fallback_counted(patient):
    """A steering angle past ``angle_max + rate_max Ts`` makes the hard angle bound infeasible: OSQP's status
    is reported, the move is the LQR's (no plan yet) or the last plan's next move, and each is counted."""
    infeasible = np.array([0.1, 0.0, 0.0, 0.0, 0.40, 0.0])
    patient.reset()
    u = patient.control(infeasible)
    d = patient.diagnostics
    assert d["status"].startswith("primal infeasible") and d["fallback"] and d["outside"], d
    assert d["fallback_source"] == "lqr" and d["fallbacks"] == 1
    assert d["input_request"] == pytest.approx(float(patient.K[0] @ infeasible))
    assert u == pytest.approx(np.clip(d["input_request"], -patient.u_max, patient.u_max))
    good = np.array([0.5, 0.0, 0.0, 0.0, 0.0, 0.0])
    patient.control(good)
    assert patient.diagnostics["status"] == "solved" and patient.diagnostics["fallbacks"] == 1
    plan = patient._plan.copy()
    for age in (1, 2):
        u = patient.control(infeasible)
        d = patient.diagnostics
        assert d["fallback"] and d["fallback_source"] == "plan" and d["fallbacks"] == 1 + age, d
        assert u == pytest.approx(plan[age])
    patient.reset()
    assert patient.fallbacks == 0 and patient.diagnostics == {}


def test_a_max_iteration_status_is_not_used():
    tracker = NominalMPCTracker(DESIGN, osqp_settings={"max_iter": 5, "polishing": False})
    u = tracker.control([0.6, 0.2, -0.05, 0.1, 0.05, 0.2])
    d = tracker.diagnostics
    assert d["status"] == "maximum iterations reached" and d["fallback"] and d["fallback_source"] == "lqr", d
    assert u == pytest.approx(np.clip(tracker.K[0] @ [0.6, 0.2, -0.05, 0.1, 0.05, 0.2], -tracker.u_max, tracker.u_max))


def test_copies_and_pickles_rebuild_the_solver(mpc):
    x0 = np.array(STATES["rate bound active"][0])
    mpc.reset()
    u = mpc.control(x0)
    for other in (copy.deepcopy(mpc), pickle.loads(pickle.dumps(mpc))):
        other.reset()
        assert other.control(x0) == pytest.approx(u, abs=1e-9)


def test_it_refuses_what_it_was_not_designed_for():
    lo, hi = HORIZON_STEPS_RANGE
    with pytest.raises(ValueError, match=r"control period 0\.01 s"):
        controllers.make_tracker("nominal-mpc", Ts=0.01)  # 250 steps
    with pytest.raises(ValueError, match="osqp_settings"):
        NominalMPCTracker(DESIGN, osqp_settings={"not_a_setting": 1})
    with pytest.raises(ValueError, match=r"shape \(6,\)"):
        controllers.make_tracker("nominal-mpc").control(np.zeros(4))
    policy = controllers.make("nominal-mpc")
    assert policy.action_type == "steering_rate"
    config = {**default_config(), "policy_frequency": 100, "simulation_frequency": 100}
    with pytest.raises(ValueError, match=f"serves {lo}-{hi} steps"):
        policy.reset(None, {"control": control_settings(config)})
    with pytest.raises(ValueError, match="action_type='steering_angle' is not supported"):
        policy.reset(None, {"control": control_settings({**default_config(), "action_type": "steering_angle"})})
    pinned = controllers.make("nominal-mpc", tracker=controllers.make_tracker("nominal-mpc", speed_mps=20.0))
    with pytest.raises(ValueError, match="does not match the env's settings"):
        pinned.reset(None, {"control": control_settings(default_config())})
    # designed at the env's speed
    policy.reset(None, {"control": control_settings({**default_config(), "speed": 22.0})})
    assert policy.tracker.design.speed_mps == 22.0


def test_the_policy_completes_a_normal_episode():
    env = gym.make("RmpcLaneChange-v0", config={"scenario": "normal", "road_mu": 1.0, "duration": 12.0})
    policy = controllers.make("nominal-mpc")
    obs, info = env.reset(seed=0)
    policy.reset(obs, info)
    terminated = truncated = False
    fallbacks = 0
    while not (terminated or truncated):
        obs, _, terminated, truncated, info = env.step(policy.act(obs))
        fallbacks += bool(policy.diagnostics["tracker_fallback"])
        assert policy.diagnostics["tracker_status"] == "solved"
    env.close()
    assert info["is_success"] and not info["crashed"] and not info["offroad"], info
    assert fallbacks == 0

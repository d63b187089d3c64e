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
    "small (no bound active)": [0.05, 0.0, 0.01, 0.0, 0.0, 0.02],
    "rate bound active": [0.6, 0.2, -0.05, 0.1, 0.05, 0.2],
    "angle bound active": [-0.3, 0.0, 0.0, 0.0, 0.29, 0.3],
    "e_y beyond its bound (slack)": [1.3, 0.5, 0.1, 0.0, -0.1, 0.0],
}


@pytest.mark.parametrize("label", STATES)
def test_first_move_equals_an_independent_cvxpy_clarabel_solution(mpc, label):
    x0 = np.array(STATES[label])
    mpc.reset()
    u = mpc.control(x0)
    d = mpc.diagnostics
    assert d["status"] == "solved" and not d["fallback"], d
    expected, _, slacks = reference_qp(mpc, x0)
    assert d["input_request"] == pytest.approx(expected, abs=1e-6)
    assert u == pytest.approx(np.clip(expected, -mpc.u_max, mpc.u_max), abs=1e-6)
    if label == "rate bound active":
        assert abs(expected) == pytest.approx(mpc.u_max, rel=1e-6)  # the case tests the bound
    if label == "e_y beyond its bound (slack)":
        assert slacks.max() > 0.1 and d["slack_e_y_m"] == pytest.approx(slacks[:, 0].max(), abs=1e-5)
        assert d["outside"]  # a softened bound is violated along the plan
    else:
        assert d["slack_e_y_m"] < 1e-7 and d["slack_e_psi_rad"] < 1e-7 and not d["outside"]
    # the warm-started second solve of the same state agrees too
    mpc.control(x0)
    assert mpc.diagnostics["input_request"] == pytest.approx(expected, abs=1e-6)


def test_the_penalty_is_exact_where_the_hard_bounds_are_feasible(mpc):
    """A state whose hard-constrained QP is feasible with ``e_y`` at its bound: the soft QP uses no slack and
    moves as the hard one; the bounds' multipliers are below the penalty weight (what makes it exact)."""
    x0 = np.array([0.7, 0.9, 0.05, 0.0, 0.0, 0.0])  # drifting outward at 0.9 m/s: e_y reaches 1 m
    hard, multipliers, _ = reference_qp(mpc, x0, soft=False)
    assert multipliers.max() > 1.0  # the bound binds
    assert multipliers.max() < SLACK_PENALTY / 10
    mpc.reset()
    mpc.control(x0)
    assert mpc.diagnostics["slack_e_y_m"] < 1e-7
    assert mpc.diagnostics["input_request"] == pytest.approx(hard, abs=1e-6)


@pytest.mark.parametrize("vertex", range(4))
def test_constraints_hold_along_closed_loops_at_each_vertex(mpc, vertex):
    """200 steps of the linear model at a stiffness vertex (kappa 1.2) from several initial errors."""
    A, B = polytope(DESIGN.params, DESIGN.speed_mps, DESIGN.Ts, 1.2)[vertex]
    rng = np.random.default_rng(vertex)
    scale = np.array([0.9, 0.3, 0.15, 0.1, 0.25, 0.3])
    for x0 in rng.uniform(-1, 1, (4, 6)) * scale:
        mpc.reset()
        x = x0.copy()
        requests = []
        for _ in range(200):
            u = mpc.control(x)
            d = mpc.diagnostics
            assert d["status"] == "solved" and not d["fallback"], (x0, d)
            requests.append(d["input_request"])
            x = A @ x + B[:, 0] * u
            assert abs(x[4]) <= DESIGN.limits.angle_max_rad + 1e-7  # hard: the steering angle
            assert abs(x[0]) <= DESIGN.e_y_max and abs(x[2]) <= DESIGN.e_psi_max  # softened, feasible here
        assert np.max(np.abs(requests)) <= mpc.u_max * (1 + 1e-7)  # hard: the QP's own moves, before any clip
        assert mpc.fallbacks == 0
        assert np.linalg.norm(x[:4]) < 0.05 * (np.linalg.norm(x0[:4]) + 1e-3)  # converged


def test_an_infeasible_qp_is_reported_and_the_fallback_counted(mpc):
    """A steering angle past ``angle_max + rate_max Ts`` makes the hard angle bound infeasible: OSQP's status
    is reported, the move is the LQR's (no plan yet) or the last plan's next move, and each is counted."""
    infeasible = np.array([0.1, 0.0, 0.0, 0.0, 0.40, 0.0])
    mpc.reset()
    u = mpc.control(infeasible)
    d = mpc.diagnostics
    assert d["status"] == "primal infeasible" and d["fallback"] and d["outside"], d
    assert d["fallback_source"] == "lqr" and d["fallbacks"] == 1
    assert d["input_request"] == pytest.approx(float(mpc.K[0] @ infeasible))
    assert u == pytest.approx(np.clip(d["input_request"], -mpc.u_max, mpc.u_max))
    good = np.array([0.5, 0.0, 0.0, 0.0, 0.0, 0.0])
    mpc.control(good)
    assert mpc.diagnostics["status"] == "solved" and mpc.diagnostics["fallbacks"] == 1
    plan = mpc._plan.copy()
    for age in (1, 2):
        u = mpc.control(infeasible)
        d = mpc.diagnostics
        assert d["fallback"] and d["fallback_source"] == "plan" and d["fallbacks"] == 1 + age, d
        assert u == pytest.approx(plan[age])
    mpc.reset()
    assert mpc.fallbacks == 0 and mpc.diagnostics == {}


def test_a_max_iteration_status_is_not_used():
    tracker = NominalMPCTracker(DESIGN, osqp_settings={"max_iter": 5, "polishing": False})
    u = tracker.control([0.6, 0.2, -0.05, 0.1, 0.05, 0.2])
    d = tracker.diagnostics
    assert d["status"] == "maximum iterations reached" and d["fallback"] and d["fallback_source"] == "lqr", d
    assert u == pytest.approx(np.clip(tracker.K[0] @ [0.6, 0.2, -0.05, 0.1, 0.05, 0.2], -tracker.u_max, tracker.u_max))


def test_copies_and_pickles_rebuild_the_solver(mpc):
    x0 = np.array(STATES["rate bound active"])
    mpc.reset()
    u = mpc.control(x0)
    for other in (copy.deepcopy(mpc), pickle.loads(pickle.dumps(mpc))):
        other.reset()
        assert other.control(x0) == pytest.approx(u, abs=1e-9)


def test_it_refuses_what_it_was_not_designed_for():
    lo, hi = HORIZON_STEPS_RANGE
    with pytest.raises(ValueError, match="control period 0.01 s"):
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

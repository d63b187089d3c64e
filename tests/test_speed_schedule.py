"""The offline tables scheduled over speed: the cells, the 8-vertex design of a cell, its
certificate on the check grid, robust invariance with the speed varying inside the cell,
and the cell the policies take for the env's speed."""

from __future__ import annotations

import itertools
import math
from dataclasses import replace

import numpy as np
import pytest

import controllers
from controllers.rmpc.certificate import CERTIFICATE_TOL, kothare_margins
from controllers.rmpc.lmi import LMIError
from controllers.rmpc.offline import OfflineTable
from controllers.rmpc.speed_schedule import CHECK_STEP_MPS, SPEED_GRID_MPS, check_speeds, speed_cell
from controllers.rmpc.trackers import TrackerDesign, make_tracker
from rmpc_env.model import VehicleParams, polytope, speed_polytope

CELL = (10.0, 12.5)  # two of the schedule's cells: the check and the design must hold over any cell
CURVE = "curve"  # a cell outside the schedule has no measured visited-state direction: the curve design


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    return str(tmp_path_factory.mktemp("rmpc-cache"))


@pytest.fixture(scope="module")
def cell_design(cache_dir):
    return TrackerDesign(speed_mps=11.0, speed_cell_mps=CELL, table_design=CURVE, cache_dir=cache_dir)


@pytest.fixture(scope="module")
def cell_table(cell_design):
    return cell_design.table(True)


def test_speed_cell_selects_the_cell_holding_a_speed():
    assert speed_cell(10.0) == (10.0, 11.25) and speed_cell(11.24) == (10.0, 11.25)
    assert speed_cell(11.25) == (11.25, 12.5)  # an inner edge belongs to the cell above
    assert speed_cell(15.0) == (15.0, 16.25) and speed_cell(29.9) == (28.75, 30.0)
    assert speed_cell(6.25) == (6.25, 7.5) and speed_cell(9.65) == (8.75, 10.0)  # recorded NGSIM traffic
    assert speed_cell(35.0) == (33.75, 35.0)  # the last cell is closed
    for v in np.linspace(6.25, 35.0, 231):
        lo, hi = speed_cell(v)
        assert lo <= v <= hi and hi - lo == pytest.approx(1.25)
    for v in np.linspace(2.5, 6.2, 38):  # below 6.25 m/s: cells of 0.625 m/s, hi / lo <= 1.25
        lo, hi = speed_cell(v)
        assert lo <= v <= hi and hi - lo == pytest.approx(0.625) and hi / lo <= 1.25 + 1e-12
    assert speed_cell(3.15) == (3.125, 3.75)  # the lowest speed of the braking US-101 ego
    for bad in (2.49, 35.01, math.nan, math.inf):
        with pytest.raises(ValueError, match=r"outside the scheduled range 2\.5-35 m/s"):
            speed_cell(bad)
    with pytest.raises(ValueError, match="increasing speeds"):
        speed_cell(11.0, grid=(10.0, 10.0, 12.0))
    assert speed_cell(11.0, grid=(10.0, 12.5, 15.0)) == (10.0, 12.5)
    assert SPEED_GRID_MPS[0] == 2.5 and SPEED_GRID_MPS[-1] == 35.0 and len(SPEED_GRID_MPS) == 30
    assert set(SPEED_GRID_MPS) >= {6.25 + 1.25 * i for i in range(24)}  # the cells of 6.25-35 m/s kept their edges


def test_check_speeds_cover_the_cell_at_the_step():
    speeds = check_speeds(CELL)
    assert speeds[0] == 10.0 and speeds[-1] == 12.5 and len(speeds) == 11
    assert np.all(np.diff(speeds) <= CHECK_STEP_MPS + 1e-12)
    odd = check_speeds((10.0, 10.3))
    assert len(odd) == 3 and np.all(np.diff(odd) <= CHECK_STEP_MPS)
    with pytest.raises(ValueError, match="0 < lo < hi"):
        check_speeds((12.5, 10.0))


def test_speed_polytope_is_the_stiffness_box_at_each_speed():
    params = VehicleParams()
    vertices = speed_polytope(params, CELL)
    assert len(vertices) == 8
    for i, v in enumerate(CELL):
        for (A, B), (A_ref, B_ref) in zip(vertices[4 * i : 4 * i + 4], polytope(params, v), strict=True):
            np.testing.assert_array_equal(A, A_ref)
            np.testing.assert_array_equal(B, B_ref)
    # the speed moves the model: the two ends' vertices differ
    assert not np.allclose(vertices[0][0], vertices[4][0])
    with pytest.raises(ValueError, match="at least one speed"):
        speed_polytope(params, [])
    with pytest.raises(ValueError, match="vx must be finite and > 0"):
        speed_polytope(params, [10.0, 0.0])


def test_tracker_design_validates_the_speed_cell():
    assert len(TrackerDesign(speed_mps=11.0, speed_cell_mps=CELL).vertices(True)) == 8
    assert len(TrackerDesign().vertices(True)) == 4
    with pytest.raises(ValueError, match=r"speed_mps=13\.0 is outside speed_cell_mps"):
        TrackerDesign(speed_mps=13.0, speed_cell_mps=CELL)
    with pytest.raises(ValueError, match="speed_cell_mps must be a tuple"):
        TrackerDesign(speed_mps=11.0, speed_cell_mps=(12.5, 10.0))
    # a list option (e.g. from JSON) is taken as the tuple
    tracker = make_tracker("lqr", speed_mps=11.0, speed_cell_mps=[10.0, 12.5])
    assert tracker.design.speed_cell_mps == CELL


def test_a_cell_table_is_certified_at_every_check_speed(cell_design, cell_table):
    speeds = check_speeds(CELL)
    n_check = 4 * len(speeds)
    margins = cell_table.margins
    # every level's decrease and state bounds, every interpolated pair, at every check vertex
    for k in range(cell_table.size):
        assert f"level[{k}].decrease[{n_check - 1}]" in margins
    assert f"level[{cell_table.size}].decrease[0]" not in margins
    pairs = np.flatnonzero(cell_table.interpolable)
    assert len(pairs) >= cell_table.size // 2
    for p in pairs:
        assert f"pair[{p}].interpolation[{n_check - 1}]" in margins
    assert min(margins.values()) >= -CERTIFICATE_TOL
    assert min(v for name, v in margins.items() if name.startswith("pair[")) > CERTIFICATE_TOL
    # beyond the check grid: speeds between its points hold the decrease and bounds as well
    Qw, Rw = cell_design.weights(True)
    u_max, x_max = cell_design.bounds(True)
    for v in (10.1, 11.13, 12.37):
        vertices = polytope(cell_design.params, v, cell_design.Ts, cell_design.kappa)
        for k in range(cell_table.size):
            cert = kothare_margins(
                vertices, Qw, Rw, cell_table.gamma[k], cell_table.Q[k], cell_table.Y[k], None, np.atleast_1d(u_max), x_max
            )
            assert cert.worst[1] >= -CERTIFICATE_TOL, (v, k, cert.worst)


def test_one_table_serves_every_speed_of_its_cell(cell_design, cell_table):
    other = replace(cell_design, speed_mps=12.4).table(True)
    assert other.key == cell_table.key and other.loaded_from_cache
    neighbour = replace(cell_design, speed_mps=13.0, speed_cell_mps=(12.5, 15.0)).table(True)
    assert neighbour.key != cell_table.key


def test_a_table_that_does_not_hold_over_its_cell_is_refused(cell_design, monkeypatch):
    """The single-speed table of 10 m/s, served for the cell 10-12.5 m/s, fails the check grid."""
    point = replace(cell_design, speed_mps=10.0, speed_cell_mps=None).table(True)
    monkeypatch.setattr(OfflineTable, "load_or_build", classmethod(lambda cls, *a, **k: point))
    with pytest.raises(LMIError, match=r"speed cell \(10.0, 12.5\) m/s fails its certificate at 1[0-2][.0-9]* m/s"):
        cell_design.table(True)


def test_cell_table_monte_carlo_with_the_speed_varying_inside_the_cell(cell_design, cell_table):
    """1000 LPV trajectories x 200 steps; every step a random speed of the cell (0.05 m/s grid, finer
    than the check) and a random stiffness mixture: no state leaves the outermost ellipsoid, no
    input or state constraint is violated, and the states converge."""
    speeds = np.linspace(*CELL, 51)
    vertices = [
        polytope(cell_design.params, v, cell_design.Ts, cell_design.kappa, yaw_ref_decay=cell_design.yaw_ref_decay)
        for v in speeds
    ]
    A = np.array([[a for a, _ in vs] for vs in vertices])  # (speeds, 4, 6, 6)
    B = np.array([[b for _, b in vs] for vs in vertices])
    _u_max, x_max = cell_design.bounds(True)
    rng = np.random.default_rng(7)
    P0 = cell_table.P[0]
    d = rng.normal(size=(1000, 6))
    X = X0 = d * np.sqrt(rng.uniform(0.05, 1.0, 1000) / np.einsum("bi,ij,bj->b", d, P0, d))[:, None]
    for _ in range(200):
        U, region, _alpha, saturated = cell_table.lookup_batch(X)
        assert np.all(region >= 0) and not saturated.any()
        s = rng.integers(len(speeds), size=len(X))
        w = rng.dirichlet(np.ones(4), size=len(X))
        X = np.einsum("bj,bjkl,bl->bk", w, A[s], X) + np.einsum("bj,bjkl,bl->bk", w, B[s], U)
        assert np.all(np.abs(X) <= x_max * (1 + 1e-6)), "a state constraint was violated"
        assert np.all(np.einsum("bi,ij,bj->b", X, P0, X) <= 1 + 1e-6), "a state left the outermost ellipsoid"
    assert np.all(np.linalg.norm(X[:, :5], axis=1) < 0.05 * np.linalg.norm(X0, axis=1) + np.abs(X[:, 5]))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["offline", "offset-offline", "offline-no-am"])
def test_every_cell_of_the_schedule_certifies(name, cache_dir):
    """The tables of all 29 cells (2.5-35 m/s) build, certify at their check speeds, and serve a speed inside."""
    for lo, hi in itertools.pairwise(SPEED_GRID_MPS):
        tracker = make_tracker(name, speed_mps=0.5 * (lo + hi), speed_cell_mps=(lo, hi), cache_dir=cache_dir)
        assert min(tracker.table.margins.values()) >= -CERTIFICATE_TOL
        n = 4 if name == "offline-no-am" else 6
        u = tracker.control(np.r_[0.2, np.zeros(n - 1)])
        assert u < 0 and not tracker.diagnostics["outside"]


@pytest.mark.parametrize("name", ["offline", "offset-offline", "offline-no-am"])
def test_the_low_speed_cells_certify_with_the_first_visited_scale_that_does(name, cache_dir):
    """Below 6.25 m/s (cells of 0.625 m/s): every table builds and certifies at its check speeds; the visited design
    takes ``f`` = 0.5 where that certifies (5.625-6.25 m/s) and 0 (the ``e_y`` axis) below, where 0.5's outermost
    state admits no certificate (an LMIError at the outermost level, not a relaxed solution)."""
    from controllers.rmpc.lmi import LMIError

    for lo, hi in itertools.pairwise(SPEED_GRID_MPS[:7]):
        tracker = make_tracker(name, speed_mps=0.5 * (lo + hi), speed_cell_mps=(lo, hi), cache_dir=cache_dir)
        assert min(tracker.table.margins.values()) >= -CERTIFICATE_TOL
        n = 4 if name == "offline-no-am" else 6
        u = tracker.control(np.r_[0.2, np.zeros(n - 1)])
        assert u < 0 and not tracker.diagnostics["outside"]
        if name != "offline-no-am":
            assert tracker.design.visited_scale == (0.5 if lo >= 5.625 else 0.0)
    if name == "offline":
        with pytest.raises(LMIError, match="level 0"):
            make_tracker(name, speed_mps=2.8, speed_cell_mps=(2.5, 3.125), visited_scale=0.5, cache_dir=cache_dir)


@pytest.mark.parametrize(("speed", "cell"), [(12.0, (11.25, 12.5)), (30.0, (30.0, 31.25)), (35.0, (33.75, 35.0))])
def test_the_table_policies_take_the_cell_of_the_env_speed(speed, cell, cache_dir):
    import gymnasium as gym

    import rmpc_env  # noqa: F401

    env = gym.make("RmpcLaneChange-v0", config={"speed": speed, "duration": 1.0})
    obs, info = env.reset(seed=0)
    policy = controllers.make("offline", cache_dir=cache_dir)
    policy.reset(obs, info)
    design = policy.tracker.design
    assert design.speed_mps == speed and design.speed_cell_mps == cell
    assert len(design.vertices(True)) == 8
    lqr = controllers.make("lqr")
    lqr.reset(obs, info)
    assert lqr.tracker.design.speed_mps == speed and lqr.tracker.design.speed_cell_mps is None
    assert policy.act(obs).shape == (1,)


def test_a_policy_with_a_given_speed_cell_serves_its_speeds_and_refuses_others(cache_dir):
    import gymnasium as gym

    import rmpc_env  # noqa: F401

    policy = controllers.make(
        "offline", speed_cell_mps=CELL, table_design=CURVE, cache_dir=cache_dir
    )  # built before any reset
    assert policy.tracker.design.speed_cell_mps == CELL
    env = gym.make("RmpcLaneChange-v0", config={"speed": 11.0, "duration": 1.0})
    obs, info = env.reset(seed=0)
    policy.reset(obs, info)
    assert policy.tracker.design.speed_mps == 11.0 and policy.tracker.design.speed_cell_mps == CELL
    env = gym.make("RmpcLaneChange-v0", config={"speed": 20.0, "duration": 1.0})
    obs, info = env.reset(seed=0)
    with pytest.raises(ValueError, match=r"speed_mps=20\.0 is outside speed_cell_mps=\(10\.0, 12\.5\)"):
        policy.reset(obs, info)
    # speed_cell_mps=None: the table designed at the env's speed only
    point = controllers.make("offline", speed_cell_mps=None, cache_dir=cache_dir)
    point.reset(obs, info)
    assert point.tracker.design.speed_cell_mps is None and len(point.tracker.design.vertices(True)) == 4

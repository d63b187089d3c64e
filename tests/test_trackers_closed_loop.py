"""Every tracker follows a quintic lane change on the env's nonlinear plant (15 m/s, mu 1.0/0.5/0.3).

Run with ``-s`` to see the max |e_y| per tracker and mu.
"""

from __future__ import annotations

import numpy as np
import pytest

from controllers.planning.trajectory import quintic_lane_change, tracking_error
from controllers.rmpc.trackers import make_tracker
from rmpc_env.model import VehicleParams
from rmpc_env.plant import SingleTrackPlant

TS = 0.05
SPEED = 15.0
LANE_CHANGE_S = 4.0
START_S = 0.5
MAX_LATERAL_ERROR_M = 0.15
FINAL_LATERAL_ERROR_M = 0.02


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    return str(tmp_path_factory.mktemp("rmpc-cache-cl"))


@pytest.fixture(scope="module")
def trackers(cache_dir):
    built = {}

    def get(name):
        if name not in built:
            built[name] = make_tracker(name, cache_dir=cache_dir)
        return built[name]

    return get


def follow_lane_change(tracker, road_mu: float, y1: float = 4.0) -> dict:
    """Closed loop: nonlinear plant + tracker on a quintic lane change to ``y1`` (m)."""
    traj = quintic_lane_change(0.0, 0.0, y1, SPEED, LANE_CHANGE_S, TS, horizon_s=LANE_CHANGE_S + 4.0, t_start_s=START_S)
    plant = SingleTrackPlant(VehicleParams(), speed_mps=SPEED, road_mu=road_mu)
    plant.reset()
    tracker.reset()
    e_y, outside = [], 0
    for _ in range(int((START_S + LANE_CHANGE_S + 2.0) / TS)):
        s = plant.state
        err = tracking_error(np.r_[s, SPEED], traj)
        if tracker.input_kind == "steering_increment":
            u = tracker.control(np.r_[err[:4], s[5], err[4]])
            plant.step(u / TS, TS, mode="steering_rate")
        else:
            u = tracker.control(err[:4])
            plant.step(u, TS, mode="steering_angle")
        assert np.isfinite(u)
        outside += bool(tracker.diagnostics.get("outside", False))
        e_y.append(err[0])
    e_y = np.abs(np.array(e_y))
    return {
        "max_e_y": float(e_y.max()),
        "final_e_y": float(e_y[-20:].max()),
        "outside": outside,
        "y_end": float(plant.state[1]),
    }


CASES = [(name, mu) for name in ("offline", "offset-offline", "offline-no-am", "lqr") for mu in (1.0, 0.5, 0.3)]
ONLINE_FAST = [("online", 0.3)]
ONLINE_SLOW = [("online", 1.0), ("online", 0.5)]


def _check(result, name, mu):
    print(
        f"\n{name:15s} mu={mu:.1f}  max|e_y|={result['max_e_y']:.3f} m  final|e_y|={result['final_e_y']:.4f} m  "
        f"outside={result['outside']}"
    )
    assert result["max_e_y"] < MAX_LATERAL_ERROR_M
    assert result["final_e_y"] < FINAL_LATERAL_ERROR_M
    assert abs(result["y_end"] - 4.0) < FINAL_LATERAL_ERROR_M
    if name != "lqr":
        assert result["outside"] == 0


@pytest.mark.parametrize("name, mu", CASES + ONLINE_FAST)
def test_tracker_follows_lane_change(trackers, name, mu):
    _check(follow_lane_change(trackers(name), mu), name, mu)


@pytest.mark.slow
@pytest.mark.parametrize("name, mu", ONLINE_SLOW)
def test_online_follows_lane_change_slow(trackers, name, mu):
    _check(follow_lane_change(trackers(name), mu), name, mu)

"""The ``unexpected`` pedestrian emerges and enters the road during the lane change."""

from __future__ import annotations

import gymnasium as gym
import pytest

import controllers
import rmpc_env  # noqa: F401  (registers the env)
from rmpc_env.scenarios import AFTER_LANE_CHANGE, RANDOMIZATION_RANGES
from rmpc_env.spec import Ego

RANGES = RANDOMIZATION_RANGES["unexpected"]
CORNERS = [  # earliest emergence with the quickest entry, latest emergence with the slowest
    {"pedestrian_delay_after_warning_s": RANGES["pedestrian_delay_after_warning_s"][0], "pedestrian_speed_mps": 1.8},
    {"pedestrian_delay_after_warning_s": RANGES["pedestrian_delay_after_warning_s"][1], "pedestrian_speed_mps": 1.2},
]


def changing_lanes(y: float, y_start: float, y_target: float, tolerance: float) -> bool:
    """The definition of :mod:`rmpc_env.scenarios`: the ego's centre is more than 0.5 m from
    its start-lane centre and more than ``lane_change_tolerance_m`` from the target's."""
    return abs(y - y_start) > 0.5 and abs(y - y_target) > tolerance


def pedestrian_events(mu: float, seed: int, overrides: dict | None = None) -> list[tuple[str, float, bool]]:
    """Run ``offline`` until the pedestrian is in the road: (event, time, ego changing lanes)."""
    config = {"scenario": "unexpected", "road_mu": mu, "randomize_scenario": True, "vehicles_count": 0}
    if overrides:
        config["scenario_params"] = overrides
    env = gym.make("RmpcLaneChange-v0", config=config)
    policy = controllers.make("offline")
    obs, info = env.reset(seed=seed)
    policy.reset(obs, info)
    core = env.unwrapped
    ped = core.pedestrians[0]
    y_start, y_target, tol = 4.0, core.target_lane_y, core.config["lane_change_tolerance_m"]
    y_min, y_max = core.road_edges
    events: list[tuple[str, float, bool]] = []
    seen = entered = False
    while not entered:
        obs, _, terminated, truncated, info = env.step(policy.act(obs))
        assert not (terminated or truncated), info
        moving = changing_lanes(float(obs["ego"][Ego.Y]), y_start, y_target, tol)
        if not seen and info["pedestrian_visible"]:
            seen = True
            events.append(("visible", info["time_s"], moving))
        if y_min <= float(ped.position[1]) <= y_max:
            entered = True
            events.append(("enters road", info["time_s"], moving))
    return events


@pytest.mark.parametrize("mu", [1.0, 0.5, 0.3])
def test_pedestrian_emerges_and_enters_during_the_lane_change(mu):
    for seed in range(4):
        events = pedestrian_events(mu, seed)
        assert [e[0] for e in events] == ["visible", "enters road"]
        assert all(e[2] for e in events), (mu, seed, events)
    for corner in CORNERS:
        events = pedestrian_events(mu, 0, corner)
        assert all(e[2] for e in events), (mu, corner, events)


def test_the_earlier_timing_is_an_option():
    env = gym.make("RmpcLaneChange-v0", config={"scenario": "unexpected", "scenario_params": AFTER_LANE_CHANGE})
    env.reset(seed=0)
    ped = env.unwrapped.pedestrians[0]
    assert ped.start_time_s == 5.5 and ped.x == pytest.approx(15.0 * (5.5 + 4.0))

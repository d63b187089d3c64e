"""rmpc_env.observation.LaneChangeObservation: the env's observation type, layout and content."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from highway_env.envs.common.observation import ObservationType

import rmpc_env  # noqa: F401  (registers the env)
from rmpc_env.observation import LaneChangeObservation
from rmpc_env.spec import EGO_FEATURES, OBJECT_FEATURES, V2X, V2X_FEATURES, Ego, Kind, Obj


def make(**config) -> gym.Env:
    return gym.make("RmpcLaneChange-v0", config=config)


def zero() -> np.ndarray:
    return np.zeros(1, dtype=np.float32)


def test_env_observation_type_is_a_highway_env_observation_type():
    env = make(observation_objects=5, lanes_count=4, perception_range=80.0, steering_angle_max=0.25)
    obs, _ = env.reset(seed=0)
    core = env.unwrapped
    assert isinstance(core.observation_type, ObservationType)
    assert isinstance(core.observation_type, LaneChangeObservation)
    assert core.observation_type.space() == env.observation_space
    space = env.observation_space
    assert space["ego"].shape == (len(EGO_FEATURES),) and space["objects"].shape == (5, len(OBJECT_FEATURES))
    assert space["road"].shape == (4 + 2,) and space["v2x"].shape == (len(V2X_FEATURES),)
    assert space["ego"].low[Ego.VX] == 0.0 and space["ego"].high[Ego.VX] == 60.0
    assert space["ego"].high[Ego.DELTA] == np.float32(0.25) and space["ego"].high[Ego.PSI] == np.float32(math.pi)
    assert np.all(space["objects"].high[:, Obj.DX] == 80.0) and np.all(space["objects"].high[:, Obj.KIND] == max(Kind))
    assert space["v2x"].high[V2X.TIME_SINCE_WARNING] == 1000.0 and space["v2x"].low[V2X.TARGET_LANE_Y] == -100.0
    again = core.observation_type.observe()  # observe() is the observation the env returned
    assert all(again[k].tobytes() == obs[k].tobytes() for k in obs)


def test_observation_space_is_kept_across_resets_and_rebuilt_on_a_new_shape():
    env = make()
    env.reset(seed=0)
    space = env.unwrapped.observation_space
    env.reset(seed=1)
    assert env.unwrapped.observation_space is space
    obs, _ = env.reset(seed=1, options={"config": {"observation_objects": 3}})
    assert env.unwrapped.observation_space is not space and obs["objects"].shape == (3, 8)
    assert env.unwrapped.observation_space.contains(obs)


def test_heading_is_wrapped_exactly_like_atan2():
    env = make(vehicles_count=0)
    env.reset(seed=0)
    core = env.unwrapped
    for psi in (2 * math.pi + 0.1, -3 * math.pi + 1e-9, 1e-9, math.pi):
        core.plant.reset(np.array([0.0, 4.0, psi, 0.0, 0.0, 0.0]))
        obs = core.observation_type.observe()
        assert obs["ego"][Ego.PSI] == np.float32(math.atan2(math.sin(psi), math.cos(psi)))


def test_v2x_warning_and_observation_content():
    env = make(scenario="normal", vehicles_count=0)
    obs, info = env.reset(seed=0)
    assert not info["v2x_warning"] and obs["v2x"][V2X.WARNING] == 0.0
    np.testing.assert_allclose(obs["road"], [0.0, 4.0, 8.0, -2.0, 10.0])
    np.testing.assert_allclose(obs["ego"], [0.0, 4.0, 0.0, 0.0, 0.0, 0.0, 15.0])
    # the obstacle: 100 m ahead in the ego lane, static
    row = obs["objects"][0]
    np.testing.assert_allclose(row, [1.0, 100.0, 0.0, 0.0, 0.0, 4.5, 2.0, Kind.OBSTACLE])
    assert np.all(obs["objects"][1:] == 0.0)
    for _ in range(15):  # warning at 0.75 s
        obs, _, _, _, info = env.step(zero())
    assert info["v2x_warning"] and obs["v2x"][V2X.WARNING] == 1.0 and obs["v2x"][V2X.TARGET_LANE_Y] == 0.0
    assert obs["v2x"][V2X.TIME_SINCE_WARNING] == pytest.approx(0.0, abs=1e-6)
    obs, _, _, _, _ = env.step(zero())
    assert obs["v2x"][V2X.TIME_SINCE_WARNING] == pytest.approx(0.05, abs=1e-6)


def test_aggressive_fast_vehicle_is_observed_with_its_velocity():
    env = make(scenario="aggressive", vehicles_count=0)
    obs, _ = env.reset(seed=0)
    rows = obs["objects"][obs["objects"][:, Obj.PRESENT] == 1.0]
    fast = rows[rows[:, Obj.DX] < 0]
    assert len(fast) == 1
    np.testing.assert_allclose(
        fast[0][[Obj.DX, Obj.DY, Obj.VX, Obj.VY, Obj.KIND]], [-30.0, -4.0, 24.0, 0.0, Kind.VEHICLE], atol=1e-4
    )


def test_objects_are_nearest_first_within_the_perception_range():
    env = make(vehicles_count=8, perception_range=60.0, observation_objects=4)
    rng = np.random.default_rng(0)
    env.reset(seed=4)
    for _ in range(30):
        obs, *_ = env.step(rng.uniform(-0.2, 0.2, size=1).astype(np.float32))
        rows = obs["objects"][obs["objects"][:, Obj.PRESENT] == 1.0]
        d = np.hypot(rows[:, Obj.DX], rows[:, Obj.DY])
        assert np.all(np.diff(d) >= -1e-4) and np.all(d <= 60.0 + 1e-4)
        assert np.all(obs["objects"][len(rows) :] == 0.0)


def test_hidden_pedestrian_appears_only_once_visible():
    env = make(scenario="unexpected", vehicles_count=0)
    obs, info = env.reset(seed=0)
    ped_start = env.unwrapped.scenario.pedestrian_emerges_s
    seen = []
    for _ in range(int(ped_start * 20) + 5):
        obs, _, _, _, info = env.step(zero())
        visible_row = bool(np.any(obs["objects"][:, Obj.KIND] == Kind.PEDESTRIAN))
        assert visible_row == info["pedestrian_visible"]
        seen.append((info["time_s"], visible_row))
    assert all(not v for t, v in seen if t < ped_start - 1e-9)
    assert all(v for t, v in seen if t >= ped_start)


def test_the_v2x_message_carries_the_road_adhesion_estimate():
    space = make().observation_space["v2x"]
    assert V2X_FEATURES[V2X.ROAD_MU_ESTIMATE] == "road_mu_estimate"
    assert space.low[V2X.ROAD_MU_ESTIMATE] == 0.0 and space.high[V2X.ROAD_MU_ESTIMATE] == 2.0
    env = make(road_mu=0.3)
    obs, _ = env.reset(seed=0)
    assert obs["v2x"][V2X.ROAD_MU_ESTIMATE] == np.float32(0.3)  # exact by default
    obs, *_ = env.step(zero())
    assert obs["v2x"][V2X.ROAD_MU_ESTIMATE] == np.float32(0.3)
    # a relative estimate error, drawn per episode from the seed
    noisy = make(road_mu=0.5, road_mu_estimate_error=0.2)
    estimates = {float(noisy.reset(seed=s)[0]["v2x"][V2X.ROAD_MU_ESTIMATE]) for s in range(6)}
    assert len(estimates) == 6 and all(0.4 - 1e-6 <= e <= 0.6 + 1e-6 for e in estimates)
    assert float(noisy.reset(seed=3)[0]["v2x"][V2X.ROAD_MU_ESTIMATE]) == float(
        noisy.reset(seed=3)[0]["v2x"][V2X.ROAD_MU_ESTIMATE]
    )
    assert noisy.observation_space.contains(noisy.reset(seed=1)[0])
    for bad in (-0.1, 0.6, float("nan")):
        with pytest.raises(ValueError, match="road_mu_estimate_error"):
            make(road_mu_estimate_error=bad)

"""rmpc_env.action.SteeringAction: the env's action type, mapping, clipping, validation."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from highway_env.envs.common.action import ActionType

import rmpc_env  # noqa: F401  (registers the env)
from rmpc_env.action import SteeringAction
from rmpc_env.traffic import EgoVehicle


def make(**config) -> gym.Env:
    return gym.make("RmpcLaneChange-v0", config=config)


@pytest.mark.parametrize("action_type", ["steering_rate", "steering_angle"])
def test_env_action_type_is_a_highway_env_action_type(action_type):
    env = make(action_type=action_type, steering_rate_max=0.5, steering_angle_max=0.2)
    env.reset(seed=0)
    core = env.unwrapped
    assert isinstance(core.action_type, ActionType) and isinstance(core.action_type, SteeringAction)
    assert core.action_type.command == action_type
    assert core.action_type.scale == (0.5 if action_type == "steering_rate" else 0.2)
    assert core.action_type.space() == env.action_space == gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    assert core.action_type.vehicle_class is EgoVehicle and isinstance(core.vehicle, EgoVehicle)
    assert core.action_type.controlled_vehicle is core.vehicle


def test_act_maps_clips_and_commands_the_ego():
    env = make(steering_rate_max=0.5)
    env.reset(seed=0)
    act = env.unwrapped.action_type
    assert (act.last_action, act.previous_action, act.last_command, act.last_clipped) == (0.0, 0.0, 0.0, False)
    act.act(np.array([0.4], np.float32))
    assert act.last_action == pytest.approx(0.4) and act.last_command == pytest.approx(0.2) and not act.last_clipped
    assert env.unwrapped.vehicle.command == act.last_command
    act.act(-7.0)  # a scalar is accepted
    assert (act.last_action, act.last_command, act.last_clipped) == (-1.0, -0.5, True)
    assert act.previous_action == pytest.approx(0.4)
    assert SteeringAction.normalized(np.array([1.5])) == (1.0, True)
    assert SteeringAction.normalized([0.25]) == (0.25, False)


def test_action_mapping_clipping_and_actuator_flags():
    env = make(steering_rate_max=0.5, steering_angle_max=0.2)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.5], dtype=np.float32))
    assert info["steering_cmd"] == pytest.approx(0.25) and not info["action_clipped"]
    assert info["steering_rate_applied"] == pytest.approx(0.25)
    assert info["steering_angle"] == pytest.approx(0.25 * 0.05)
    _, _, _, _, info = env.step(np.array([3.0], dtype=np.float32))
    assert info["action_clipped"] and info["steering_cmd"] == pytest.approx(0.5)
    assert info["steering_rate_applied"] == pytest.approx(0.5)

    env = make(action_type="steering_angle", steering_rate_max=0.5, steering_angle_max=0.2)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([1.0], dtype=np.float32))  # 0.2 rad in one step: rate-limited
    assert info["steering_cmd"] == info["steering_angle_cmd"] == pytest.approx(0.2)
    assert info["steering_rate_cmd"] == pytest.approx(0.2 / 0.05)
    assert info["rate_limited"] and info["servo_rate_saturated"] and not info["angle_limited"]
    assert info["steering_angle"] == pytest.approx(0.5 * 0.05)
    for _ in range(20):
        _, _, _, _, info = env.step(np.array([1.0], dtype=np.float32))
    assert info["steering_angle"] == pytest.approx(0.2, abs=1e-6) and not info["rate_limited"]

    env = make(steering_rate_max=0.6, steering_angle_max=0.05, road_mu=0.3)
    env.reset(seed=0)
    infos = [env.step(np.array([1.0], dtype=np.float32))[4] for _ in range(3)]
    # 0.03 rad after one period; the second asks for 0.06 rad > 0.05 rad
    assert [i["angle_limited"] for i in infos] == [False, True, True]
    assert [i["servo_angle_saturated"] for i in infos] == [False, True, True]
    assert infos[1]["steering_angle_cmd"] == pytest.approx(0.06)
    assert not any(i["rate_limited"] for i in infos)  # a rate of exactly steering_rate_max is allowed


@pytest.mark.parametrize(
    "bad", [np.array([np.nan], np.float32), np.array([np.inf], np.float32), np.zeros(2, np.float32), np.zeros((1, 1, 1))]
)
def test_bad_actions_raise_and_leave_the_env_unchanged(bad):
    env = make()
    env.reset(seed=0)
    env.step(np.array([0.3], np.float32))
    core = env.unwrapped
    before = (core.time, core.steps, core.plant.state_tuple, core.action_type.last_action)
    with pytest.raises(ValueError, match="action"):
        env.step(bad)
    with pytest.raises(ValueError, match="action"):
        SteeringAction.normalized(bad)
    assert (core.time, core.steps, core.plant.state_tuple, core.action_type.last_action) == before
    _, _, _, _, info = env.step(np.array([0.0], np.float32))
    assert info["time_s"] == pytest.approx(0.1)


def test_unknown_command_raises():
    env = make()
    with pytest.raises(ValueError, match="command"):
        SteeringAction(env.unwrapped, command="throttle")

"""The ego's longitudinal layer (``ego_speed_control``): IDM car following, its limits, the plant's varying ``vx``,
and the policies' re-scheduling on the ego's current speed."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from highway_env.vehicle.kinematics import Vehicle

import rmpc_env  # noqa: F401  (registers the env)
from rmpc_env.longitudinal import BRAKE_FRICTION_SHARE, JERK_MAX_MPS3, MIN_SPEED_MPS, ego_speed_control
from rmpc_env.model import VehicleParams
from rmpc_env.plant import SingleTrackPlant
from rmpc_env.spec import GRAVITY_MPS2, Ego


class BrakingLeader(Vehicle):
    """A vehicle that brakes at ``decel`` (m/s^2) from ``t_brake`` s until ``v_end`` m/s, then holds it."""

    def __init__(self, road, position, speed: float, decel: float, t_brake: float, v_end: float) -> None:
        super().__init__(road, position, heading=0.0, speed=speed)
        self.decel, self.t_brake, self.v_end, self.t = decel, t_brake, v_end, 0.0

    def act(self, action=None) -> None:
        braking = self.t >= self.t_brake and self.speed > self.v_end
        self.action = {"steering": 0.0, "acceleration": -self.decel if braking else 0.0}

    def step(self, dt: float) -> None:
        self.t += dt
        super().step(dt)
        self.speed = max(self.speed, self.v_end)


def _follow(mu: float, steps: int = 240) -> dict[str, np.ndarray]:
    """A straight road, no obstacle nor warning: the ego (15 m/s, IDM) behind a leader 30 m ahead that brakes
    at 6 m/s^2 from 1 s on to 4 m/s; zero steering. The series of speed, acceleration and clearance."""
    env = gym.make(
        "RmpcLaneChange-v0",
        config={
            "ego_speed_control": "idm",
            "vehicles_count": 0,
            "road_mu": mu,
            "duration": steps / 20,
            "scenario_params": {"obstacle_distance_m": 900.0, "warning_time_s": 600.0},
        },
    )
    env.reset(seed=0)
    u = env.unwrapped
    u.road.vehicles.append(BrakingLeader(u.road, [30.0, u.vehicle.position[1]], 15.0, 6.0, 1.0, 4.0))
    rows = []
    for _ in range(steps):
        obs, _, terminated, truncated, info = env.step(np.zeros(1, dtype=np.float32))
        rows.append(
            (obs["ego"][Ego.VX], info["ego_speed_mps"], info["longitudinal_acceleration_mps2"], info["min_distance_m"])
        )
        assert not terminated, "the ego crashed"
        if truncated:
            break
    env.close()
    obs_vx, vx, ax, clearance = np.array(rows).T
    return {"obs_vx": obs_vx, "vx": vx, "ax": ax, "clearance": clearance}


@pytest.mark.parametrize("mu", [1.0, 0.5])
def test_the_idm_ego_follows_a_braking_leader_within_its_limits(mu):
    run = _follow(mu)
    assert run["clearance"].min() > 2.0  # no collision, and a gap
    assert abs(run["vx"][-1] - 4.0) < 0.3  # settled behind the leader at its speed
    np.testing.assert_allclose(run["obs_vx"], run["vx"], rtol=1e-6)  # the observation reports the true vx
    assert run["ax"].min() >= -BRAKE_FRICTION_SHARE * mu * GRAVITY_MPS2 - 1e-9
    assert run["ax"].min() < -1.0  # it did brake
    assert np.max(np.abs(np.diff(run["ax"]))) <= JERK_MAX_MPS3 * 0.05 + 1e-9
    assert run["vx"].min() >= MIN_SPEED_MPS


def test_the_speed_control_defaults_by_scenario_and_refuses_a_bad_value():
    assert ego_speed_control(None, "normal") == "constant" and ego_speed_control(None, "commonroad") == "idm"
    assert ego_speed_control("idm", "normal") == "idm"
    with pytest.raises(ValueError, match=r"config\['ego_speed_control'\] must be None or one of \('constant', 'idm'\)"):
        gym.make("RmpcLaneChange-v0", config={"ego_speed_control": "brake"})
    env = gym.make("RmpcLaneChange-v0")
    env.reset(seed=1)
    assert env.unwrapped.ego_speed_control == "constant" and env.unwrapped.vehicle.speed_control is None
    env.close()


def test_constant_control_is_the_default_trajectory():
    def run(config):
        env = gym.make("RmpcLaneChange-v0", config=config)
        obs, _ = env.reset(seed=5)
        out = [obs["ego"].copy()]
        for k in range(60):
            obs, _, terminated, truncated, _ = env.step(np.array([0.2 * math.sin(0.2 * k)], dtype=np.float32))
            out.append(obs["ego"].copy())
            if terminated or truncated:
                break
        env.close()
        return np.array(out)

    np.testing.assert_array_equal(
        run({"scenario": "aggressive"}), run({"scenario": "aggressive", "ego_speed_control": "constant"})
    )


def test_the_plant_integrates_the_held_acceleration_and_derates_the_lateral_force():
    plant = SingleTrackPlant(VehicleParams(), speed_mps=10.0, road_mu=0.5)
    plant.set_longitudinal_acceleration(-3.0)
    x0 = plant.state[0]
    for _ in range(20):
        plant.step(0.0, 0.05)
    assert plant.speed_mps == pytest.approx(7.0, rel=1e-12)
    assert plant.state[0] - x0 == pytest.approx(10.0 * 1.0 - 0.5 * 3.0 * 1.0, rel=1e-9)  # straight: x = v0 t + a t^2 / 2
    assert plant.lateral_force_share() == pytest.approx(math.sqrt(1 - (3.0 / (0.5 * GRAVITY_MPS2)) ** 2))
    with pytest.raises(ValueError, match="road_mu \\* g"):
        plant.set_longitudinal_acceleration(-5.0)  # beyond mu g = 4.9 m/s^2
    plant.set_longitudinal_acceleration(-4.0)
    with pytest.raises(ValueError, match="stops the plant"):
        plant.step(0.0, 2.0)


def test_the_policy_reschedules_its_tracker_on_the_current_speed():
    import controllers
    from controllers.rmpc.speed_schedule import speed_cell

    env = gym.make(
        "RmpcLaneChange-v0",
        config={
            "ego_speed_control": "idm",
            "vehicles_count": 0,
            "duration": 8.0,
            "scenario_params": {"obstacle_distance_m": 900.0, "warning_time_s": 600.0},
        },
    )
    obs, info = env.reset(seed=0)
    u = env.unwrapped
    u.road.vehicles.append(BrakingLeader(u.road, [30.0, u.vehicle.position[1]], 15.0, 4.0, 0.5, 6.0))
    policy = controllers.make("offline")
    policy.reset(obs, info)
    cells = set()
    done = False
    while not done:
        vx = float(obs["ego"][Ego.VX])
        action = policy.act(obs)
        cell = policy.tracker.design.speed_cell_mps  # the design that acted on obs
        assert cell[0] - 1e-3 <= vx <= cell[1] + 1e-3, (vx, cell)
        cells.add(cell)
        obs, _, terminated, truncated, info = env.step(action)
        done = terminated or truncated
    env.close()
    assert not info["crashed"]
    assert speed_cell(6.1) in cells and speed_cell(15.0) in cells and len(cells) >= 5

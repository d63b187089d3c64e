"""Fixed-seed trajectories of ``RmpcLaneChange-v0`` against a stored reference, bit for bit.

The reference ``tests/data/env_trajectories.npz`` was written by this module's
:func:`write_reference` (``python -m tests.test_env_trajectory``) from the env's code at
commit 660758b (before the env speed-ups of issue 15). Any change to the env's numerics
(plant RK4, tyre, traffic, clearance, observation, reward, info) shows up here; a change
that is meant to alter them must say why in the README and regenerate the file.
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import rmpc_env  # noqa: F401  (registers the env)
from rmpc_env.spec import REWARD_TERMS

REFERENCE = Path(__file__).parent / "data" / "env_trajectories.npz"
STEPS = 160
"""Steps per case (8 s at 20 Hz: past the warning, through the lane change)."""

CASES: dict[str, tuple[int, dict]] = {
    "normal_rate": (3, {"scenario": "normal"}),
    "aggressive_tv": (
        11,
        {"scenario": "aggressive", "randomize_scenario": True, "stiffness_mode": "time_varying", "road_mu": 0.5},
    ),
    "unexpected_angle": (
        42,
        {
            "scenario": "unexpected",
            "randomize_scenario": True,
            "action_type": "steering_angle",
            "human_lane_changes": True,
            "vehicles_count": 6,
        },
    ),
    "normal_normalized_linear": (
        7,
        {"scenario": "normal", "observation_mode": "normalized", "tyre": "linear", "road_mu_estimate_error": 0.1},
    ),
}
"""Case name -> (seed, env config)."""

INFO_NUMBERS = (
    "time_s",
    "plant_Cf",
    "plant_Cr",
    "road_mu",
    "target_lane_y",
    "steering_cmd",
    "steering_angle_cmd",
    "steering_rate_cmd",
    "steering_rate_applied",
    "steering_angle",
    "min_distance_m",
    "lateral_acceleration_mps2",
)
INFO_FLAGS = (
    "v2x_warning",
    "crashed",
    "offroad",
    "pedestrian_visible",
    "action_clipped",
    "rate_limited",
    "angle_limited",
    "servo_rate_saturated",
    "servo_angle_saturated",
    "lane_change_completed",
    "is_success",
)


def _action(env: gym.Env, noise: float) -> np.ndarray:
    """A lane-keeping / lane-changing steering law on the plant state plus ``noise`` (so the
    episode goes through the lane change), with some actions beyond [-1, 1] (clipping)."""
    u = env.unwrapped
    _x, y, psi, vy, _r, delta = u.plant.state_tuple
    cfg = u.config
    y_ref = u.target_lane_y if u.v2x_warning else cfg["ego_lane"] * cfg["lane_width"]
    delta_des = min(max(0.03 * (y_ref - y) - 0.4 * psi - 0.02 * vy, -0.08), 0.08)
    if cfg["action_type"] == "steering_angle":
        a = delta_des / cfg["steering_angle_max"]
    else:
        a = (delta_des - delta) * cfg["policy_frequency"] / cfg["steering_rate_max"]
    return np.array([a + noise], dtype=np.float32)


def rollout(seed: int, config: dict, steps: int = STEPS) -> dict[str, np.ndarray]:
    """Observations, rewards, info numbers and flags, plant state and traffic state per step.

    Row 0 is the reset; the rollout stops at termination/truncation. ``traffic`` holds
    ``x, y, heading, speed`` of every road user of ``road.vehicles + road.objects`` (m, m,
    rad, m/s) in float64.
    """
    env = gym.make("RmpcLaneChange-v0", config=config)
    obs, info = env.reset(seed=seed)
    rows: dict[str, list] = {k: [] for k in ("obs", "reward", "info", "flags", "rewards", "plant", "traffic")}

    def record(obs: dict, reward: float, info: dict) -> None:
        u = env.unwrapped
        rows["obs"].append(np.concatenate([v.ravel() for v in obs.values()]))
        rows["reward"].append(reward)
        rows["info"].append([info[k] for k in INFO_NUMBERS])
        rows["flags"].append([info[k] for k in INFO_FLAGS])
        rows["rewards"].append([info["rewards"][k] for k in REWARD_TERMS])
        rows["plant"].append(u.plant.state)
        rows["traffic"].append(
            [
                [float(v.position[0]), float(v.position[1]), float(v.heading), float(v.speed)]
                for v in u.road.vehicles + u.road.objects
            ]
        )

    record(obs, 0.0, info)
    noise = np.random.default_rng(seed).normal(0.0, 0.3, size=steps)
    for k in range(steps):
        obs, reward, terminated, truncated, info = env.step(_action(env, float(noise[k])))
        record(obs, reward, info)
        if terminated or truncated:
            break
    env.close()
    return {
        "obs": np.array(rows["obs"], dtype=np.float32),
        "reward": np.array(rows["reward"], dtype=np.float64),
        "info": np.array(rows["info"], dtype=np.float64),
        "flags": np.array(rows["flags"], dtype=bool),
        "rewards": np.array(rows["rewards"], dtype=np.float64),
        "plant": np.array(rows["plant"], dtype=np.float64),
        "traffic": np.array(rows["traffic"], dtype=np.float64),
    }


def write_reference(path: Path = REFERENCE) -> None:
    """Write the reference file from the current code (see the module docstring)."""
    arrays = {f"{case}/{key}": value for case, (seed, cfg) in CASES.items() for key, value in rollout(seed, cfg).items()}
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **arrays)


@pytest.fixture(scope="module")
def reference() -> dict[str, np.ndarray]:
    with np.load(REFERENCE) as data:
        return {k: data[k] for k in data.files}


@pytest.mark.parametrize("case", list(CASES))
def test_trajectory_is_bit_identical_to_the_reference(case: str, reference: dict[str, np.ndarray]) -> None:
    seed, config = CASES[case]
    got = rollout(seed, config)
    for key, value in got.items():
        expected = reference[f"{case}/{key}"]
        assert value.shape == expected.shape, f"{case}/{key}: shape {value.shape} != reference {expected.shape}"
        if value.tobytes() != expected.tobytes():
            bad = np.argwhere(value != expected)
            step = int(bad[0][0])
            raise AssertionError(
                f"{case}/{key} differs from the reference first at step {step} "
                f"(max abs difference {np.max(np.abs(value.astype(float) - expected.astype(float))):.3g})"
            )


def test_reference_cases_cover_the_behaviour() -> None:
    """The reference exercises what it should: warnings, lane changes, clipping, saturation, pedestrians."""
    with np.load(REFERENCE) as data:
        flags = np.concatenate([data[f"{case}/flags"] for case in CASES])
        lengths = [len(data[f"{case}/reward"]) for case in CASES]
    for name in ("v2x_warning", "action_clipped", "servo_rate_saturated", "lane_change_completed", "pedestrian_visible"):
        assert flags[:, INFO_FLAGS.index(name)].any(), name
    assert min(lengths) > 50


if __name__ == "__main__":
    write_reference()
    with np.load(REFERENCE) as data:
        for key in data.files:
            print(key, data[key].shape)

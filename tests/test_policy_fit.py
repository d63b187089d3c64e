"""Controllers designed for the env they drive: ``info["control"]``, designs per setting,
refusals, and vector envs through gymnasium's autoresets."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import controllers
import controllers.hierarchical as hierarchical
import rmpc_env  # noqa: F401  (registers the env)
from controllers.hierarchical import HierarchicalPolicy, PolicyBatch, is_first_step
from rmpc_env.spec import CONTROL_INFO_KEY, CONTROL_SETTINGS, ENV_ID


def make_env(duration=2.0, **config):
    config = {"scenario": "normal", "duration": duration, "randomize_scenario": False, **config}
    steps = round(duration * config.get("policy_frequency", 20))
    return gym.make(ENV_ID, config=config, max_episode_steps=steps, disable_env_checker=True)


def test_info_reports_the_control_settings_at_reset_and_every_step():
    env = make_env(policy_frequency=10, steering_rate_max=0.4, speed=20.0, road_mu=0.5)
    _, info = env.reset(seed=0)
    control = info[CONTROL_INFO_KEY]
    assert tuple(control) == CONTROL_SETTINGS
    assert control["control_period_s"] == pytest.approx(0.1)
    assert control["steering_rate_max_radps"] == 0.4 and control["speed_mps"] == 20.0
    assert control["action_type"] == "steering_rate" and control["road_mu"] == 0.5
    assert control["lanes_count"] == env.unwrapped.config["lanes_count"]
    _, _, _, _, info = env.step(np.zeros(1, np.float32))
    assert info[CONTROL_INFO_KEY] == control


def test_the_tracker_and_planner_are_designed_for_the_env_and_designs_are_cached():
    env = make_env(policy_frequency=10, steering_rate_max=0.5)
    obs, info = env.reset(seed=0)
    policy = controllers.make("lqr")
    policy.reset(obs, info)
    design = policy.tracker.design
    assert design.Ts == pytest.approx(0.1) and design.limits.rate_max_radps == 0.5 and design.speed_mps == 15.0
    assert policy.Ts == pytest.approx(0.1) and policy.planner.config.Ts == pytest.approx(0.1)
    assert policy.planner.config.n_traj == 20  # the 2 s horizon
    n_designs = len(hierarchical._TRACKERS)
    other = controllers.make("lqr")
    other.reset(obs, info)
    assert len(hierarchical._TRACKERS) == n_designs and other.tracker is not policy.tracker
    np.testing.assert_array_equal(other.tracker.K, policy.tracker.K)
    action = policy.act(obs)
    assert action.shape == (1,)


@pytest.mark.parametrize(
    ("name", "config", "match"),
    [
        ("lqr", {"action_type": "steering_angle"}, "action_type='steering_angle' is not supported by 'lqr'"),
        ("offline-no-am", {}, "action_type='steering_rate' is not supported by 'offline-no-am'.*'steering_angle'"),
        ("lqr", {"speed": 36.0}, r"speed=36 m/s is outside the range 'lqr' is validated for: 2.5-35 m/s"),
        ("lqr", {"speed": 2.0}, r"speed=2 m/s is outside"),
        ("offline", {"speed": 35.5}, r"speed=35.5 m/s is outside the range 'offline' is validated for: 2.5-35 m/s"),
        (
            "offline-no-am",
            {"action_type": "steering_angle", "steering_servo_time_constant_s": 0.1},
            r"steering_servo_time_constant_s=0.1 s is not supported by 'offline-no-am'.*<= 0.03 s",
        ),
    ],
)
def test_reset_refuses_settings_the_controller_cannot_serve(name, config, match):
    env = make_env(**config)
    obs, info = env.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        controllers.make(name).reset(obs, info)


@pytest.mark.parametrize("name", ["lqr", "offline", "offline-no-am"])
def test_controllers_that_read_the_physical_observation_refuse_the_normalized_one(name):
    config = {"observation_mode": "normalized"}
    if name == "offline-no-am":
        config["action_type"] = "steering_angle"
    env = make_env(**config)
    obs, info = env.reset(seed=0)
    assert info[CONTROL_INFO_KEY]["observation_mode"] == "normalized"
    message = rf"observation_mode='normalized' is not supported by '{name}'.*observation_mode='physical'"
    with pytest.raises(ValueError, match=message):
        controllers.make(name).reset(obs, info)


def test_the_planner_refuses_a_normalized_observation_naming_the_mode():
    from controllers.planning import APFPlanner

    obs, _ = make_env(observation_mode="normalized").reset(seed=0)
    with pytest.raises(ValueError, match=r"observation_mode='normalized'\) is not supported.*observation_mode='physical'"):
        APFPlanner().reset(obs)


def test_reset_without_control_info_and_pinned_designs_refuse():
    env = make_env(policy_frequency=10)
    obs, info = env.reset(seed=0)
    with pytest.raises(ValueError, match="info\\['control'\\]"):
        controllers.make("lqr").reset(obs, None)
    with pytest.raises(ValueError, match=r"control period 0.1 s .* differs from the 0.05 s"):
        HierarchicalPolicy("lqr", Ts=0.05).reset(obs, info)
    with pytest.raises(ValueError, match="speed=15 m/s differs from the tracker option speed_mps=20"):
        controllers.make("lqr", speed_mps=20.0).reset(obs, info)


def test_act_before_reset_and_a_new_episode_without_reset_raise():
    env = make_env()
    obs, info = env.reset(seed=0)
    policy = controllers.make("lqr")
    with pytest.raises(RuntimeError, match="before act"):
        policy.act(obs)
    assert is_first_step(obs)
    policy.reset(obs, info)
    for _ in range(3):
        obs, *_ = env.step(policy.act(obs))
        assert not is_first_step(obs)
    obs, info = env.reset(seed=1)
    with pytest.raises(RuntimeError, match="first step of a new episode"):
        policy.act(obs)
    policy.reset(obs, info)
    policy.act(obs)


# --------------------------------------------------------------------------- vector envs

SEEDS = (3, 4, 5)
DURATION_S = (0.5, 0.65, 0.8)  # different episode lengths: the sub-envs autoreset at different steps
EPISODES = 4  # >= 3 autoresets per sub-env


def single_env_actions(seed, duration):
    """Per episode, the actions of a correctly reset single env (autoreset seeds: gymnasium's, none after the first)."""
    env = make_env(duration)
    policy = controllers.make("lqr")
    episodes = []
    for k in range(EPISODES):
        obs, info = env.reset(seed=seed) if k == 0 else env.reset()
        policy.reset(obs, info)
        actions, done = [], False
        while not done:
            action = policy.act(obs)
            actions.append(action)
            obs, _, terminated, truncated, _ = env.step(action)
            done = terminated or truncated
        episodes.append(np.array(actions))
    return episodes


@pytest.fixture(scope="module")
def reference_actions():
    return [single_env_actions(s, d) for s, d in zip(SEEDS, DURATION_S, strict=True)]


@pytest.mark.parametrize(
    ("mode", "batched"),
    [(AutoresetMode.NEXT_STEP, "policy"), (AutoresetMode.SAME_STEP, "policy"), (AutoresetMode.NEXT_STEP, "policy_batch")],
)
def test_vector_env_actions_equal_single_env_runs_through_autoresets(reference_actions, mode, batched):
    vec = gym.vector.SyncVectorEnv([lambda d=d: make_env(d) for d in DURATION_S], autoreset_mode=mode)
    obs, infos = vec.reset(seed=list(SEEDS))
    policy = controllers.make("lqr") if batched == "policy" else PolicyBatch([controllers.make("lqr") for _ in SEEDS])
    policy.reset(obs, infos)  # the README's idiom: reset once, then predict; no episode_start needed
    n = len(SEEDS)
    applied: list[list[list[np.ndarray]]] = [[[]] for _ in range(n)]
    autoreset_next = np.zeros(n, bool)  # NEXT_STEP: this step resets the sub-env and ignores its action
    while min(len(episodes) for episodes in applied) <= EPISODES:
        actions, _ = policy.predict(obs)
        obs, _, terminated, truncated, _ = vec.step(actions)
        done = terminated | truncated
        for i in range(n):
            if not autoreset_next[i]:
                applied[i][-1].append(actions[i])
            if done[i]:
                applied[i].append([])
        autoreset_next = done if mode == AutoresetMode.NEXT_STEP else np.zeros(n, bool)
    vec.close()
    for i in range(n):
        for k in range(EPISODES):
            np.testing.assert_array_equal(np.array(applied[i][k]), reference_actions[i][k], err_msg=f"env {i} ep {k}")

"""RL baseline: PPO training end to end, the saved file format, the policy interface."""

from __future__ import annotations

import dataclasses
import json
import math
import zipfile
from typing import Any, cast

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import controllers
import rmpc_env  # noqa: F401  (registers RmpcLaneChange-v0)
from controllers import rl
from controllers.rl import cli as rl_cli
from controllers.rl.loading import load_normalizer
from controllers.rl.train import normalizer_path
from rmpc_env.spec import EGO_LENGTH_M, EGO_WIDTH_M, ENV_ID, GRAVITY_MPS2, Ego, Kind, Obj, object_rows

TINY = dict(n_steps=256, batch_size=128, n_epochs=2, progress_bar=False, final_eval_episodes=0)


def _observations(n: int, seed: int = 3, scenario: str = "normal") -> list[dict]:
    """Observations of one episode under random actions (varied inputs for the policy)."""
    env = gym.make(ENV_ID, config={"scenario": scenario, "road_mu": 1.0})
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    out = [obs]
    while len(out) < n:
        obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
        out.append(obs)
        if terminated or truncated:
            obs, _ = env.reset()
    env.close()
    return out


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A few thousand steps of real PPO training, with evaluation and checkpoints."""
    out = tmp_path_factory.mktemp("rl")
    result = rl.train(
        total_timesteps=2048, n_envs=1, seed=7, output_dir=out, eval_freq=1024, n_eval_episodes=1, checkpoint_freq=1024, **TINY
    )
    return result


def test_training_is_reproducible_for_a_seed(tmp_path):
    """The same seed and options train the same policy: network weights and VecNormalize
    statistics bit-identical (what makes the shipped policy's one command reproducible)."""
    import torch

    options = dict(total_timesteps=512, n_envs=2, eval_freq=0, checkpoint_freq=0, **TINY)
    runs = [rl.train(seed=11, output_dir=tmp_path / f"run{k}", **options) for k in range(2)]
    first, second = (run.model.policy.state_dict() for run in runs)
    assert first.keys() == second.keys()
    assert all(torch.equal(first[name], second[name]) for name in first)
    optimizers = [run.model.policy.optimizer.state_dict()["state"] for run in runs]
    assert optimizers[0].keys() == optimizers[1].keys() and optimizers[0]
    for key, state in optimizers[0].items():
        assert all(torch.equal(state[name], optimizers[1][key][name]) for name in state)
    normalizers = [run.vec_normalize for run in runs]
    for stat in ("mean", "var"):
        assert np.array_equal(getattr(normalizers[0].obs_rms, stat), getattr(normalizers[1].obs_rms, stat))
    assert np.array_equal(normalizers[0].ret_rms.var, normalizers[1].ret_rms.var)
    other = rl.train(seed=12, output_dir=tmp_path / "other", **options)
    assert not all(torch.equal(first[name], other.model.policy.state_dict()[name]) for name in first)


def test_training_writes_model_metadata_best_and_checkpoints(trained):
    out = trained.path.parent
    assert trained.path == out / "rl_ppo.zip" and trained.model.num_timesteps >= 2048
    meta = json.loads((out / "rl_ppo.json").read_text())
    assert meta["seed"] == 7 and meta["total_timesteps"] == trained.model.num_timesteps
    assert meta["library_versions"]["stable-baselines3"] and meta["training_time_s"] > 0
    assert meta["scenarios"] == list(rl.TRAIN_SCENARIOS) and meta["road_mus"] == list(rl.TRAIN_ROAD_MUS)
    assert (out / "eval" / "evaluations.npz").is_file()
    checkpoints = sorted((out / "checkpoints").glob("rl_ppo_*_steps.zip"))
    assert len(checkpoints) == 2
    # every saved file carries the normalization statistics and loads as a policy
    for path in [trained.path, out / "best" / "best_model.zip", *checkpoints]:
        with zipfile.ZipFile(path) as archive:
            stats = json.loads(archive.read(rl.STATS_MEMBER))
        assert stats["observation_layout"]["objects"] == [64] and stats["features_version"] == rl.FEATURES_VERSION
        rl.RLPolicy(path)
    assert trained.path.stat().st_size < 1_000_000


def test_reloaded_policy_acts_exactly_like_the_trained_model(trained):
    policy = rl.RLPolicy(trained.path)
    vec_normalize = trained.vec_normalize
    assert not np.allclose(vec_normalize.obs_rms.var, 1.0)  # statistics were learned
    export = load_normalizer(normalizer_path(trained.path))  # the data-only export next to the model
    observations = _observations(40)
    policy.reset(observations[0], _default_info())
    for obs in observations:
        features = vec_normalize.normalize_obs(rl.observation_features(obs)[None])
        np.testing.assert_array_equal(export.normalize_obs(rl.observation_features(obs)[None]), features)
        expected, _ = trained.model.predict(features, deterministic=True)
        action = policy.act(obs)
        assert action.shape == (1,) and action.dtype == np.float32
        np.testing.assert_array_equal(action, np.clip(expected[0], -1, 1).astype(np.float32))
    # two loads agree, and predict is the SB3-style wrapper of the same action
    again = rl.RLPolicy(trained.path)
    for obs in observations[:10]:
        action, state = again.predict(obs, state="s", episode_start=np.array([False]))
        np.testing.assert_array_equal(action, policy.act(obs))
        assert state == "s"


def test_stochastic_policy_samples_around_the_deterministic_one(trained):
    obs = _observations(1)[0]
    policy = rl.RLPolicy(trained.path, deterministic=False)
    samples = np.array([policy.act(obs)[0] for _ in range(30)])
    assert np.all(np.abs(samples) <= 1.0) and np.std(samples) > 1e-3
    deterministic = policy.predict(obs, deterministic=True)[0]
    assert np.all(deterministic == policy.predict(obs, deterministic=True)[0])


def test_missing_file_names_the_file(tmp_path):
    missing = tmp_path / "nowhere.zip"
    with pytest.raises(FileNotFoundError, match=r"nowhere\.zip.*stable-baselines3 PPO"):
        controllers.make("rl-ppo", path=missing)


def test_not_a_zip_is_rejected(tmp_path):
    bad = tmp_path / "model.zip"
    bad.write_text("not a model")
    with pytest.raises(ValueError, match=r"model\.zip is not a zip file"):
        rl.RLPolicy(bad)


def test_bare_sb3_save_without_statistics_is_rejected(trained, tmp_path):
    bare = tmp_path / "bare.zip"
    trained.model.save(bare)
    with pytest.raises(ValueError, match=r"bare\.zip has no rmpc_rl\.json"):
        rl.RLPolicy(bare)


def test_model_with_another_action_space_is_rejected(trained, tmp_path):
    from stable_baselines3 import PPO

    other = tmp_path / "pendulum.zip"
    PPO("MlpPolicy", "Pendulum-v1", n_steps=64, device="cpu").save(other)
    with zipfile.ZipFile(trained.path) as archive, zipfile.ZipFile(other, "a") as target:
        target.writestr(rl.STATS_MEMBER, archive.read(rl.STATS_MEMBER))
    with pytest.raises(ValueError, match=r"pendulum.zip: action space .* expected Box\(-1.0, 1.0"):
        rl.RLPolicy(other)


def _default_info(**config):
    from rmpc_env.config import default_config, validate_config
    from rmpc_env.env import control_settings

    return {"control": control_settings(validate_config({**default_config(), **config}))}


@pytest.mark.parametrize(
    ("config", "message"),
    [
        ({"action_type": "steering_angle"}, r"action_type='steering_angle' is not supported by the RL policy"),
        ({"policy_frequency": 10}, r"control_period_s=0.1 is not supported"),
        ({"speed": 20.0}, r"speed_mps=20.0 is not supported"),
        ({"steering_rate_max": 0.3}, r"steering_rate_max_radps=0.3 is not supported"),
        ({"observation_mode": "normalized"}, r"observation_mode='normalized' is not supported by the RL policy"),
    ],
)
def test_an_env_the_policy_was_not_trained_for_is_refused_at_reset(trained, config, message):
    policy = rl.RLPolicy(trained.path)
    obs = _observations(1)[0]
    policy.reset(obs, _default_info())  # the training settings are accepted
    with pytest.raises(ValueError, match=message):
        policy.reset(obs, _default_info(**config))
    with pytest.raises(ValueError, match=r"needs the env's reset info"):
        policy.reset(obs, {})
    # a model trained on other settings says so (on an observation of that env: 20 m/s)
    fast_obs, fast_info = gym.make(ENV_ID, config={"speed": 20.0}).reset(seed=0)
    rl.RLPolicy(trained.path, control={**rl.TRAINED_CONTROL, "speed_mps": 20.0}).reset(fast_obs, fast_info)
    with pytest.raises(ValueError, match=r"'speed_mps'\]=20 m/s contradicts the observation's ego speed"):
        rl.RLPolicy(trained.path, control={**rl.TRAINED_CONTROL, "speed_mps": 20.0}).reset(obs, fast_info)


def test_the_normalized_observation_is_refused_naming_the_mode(trained):
    """Its layout differs too, but the refusal names the setting to change."""
    env = gym.make(ENV_ID, config={"observation_mode": "normalized"})
    obs, info = env.reset(seed=0)
    with pytest.raises(ValueError, match=r"observation_mode='normalized' is not supported.*'observation_mode': 'physical'"):
        rl.RLPolicy(trained.path).reset(obs, info)


def test_observation_of_another_layout_is_rejected(trained):
    policy = rl.RLPolicy(trained.path)
    obs = _observations(1)[0]
    fewer_objects = {**obs, "objects": obs["objects"][:32]}
    with pytest.raises(ValueError, match=r"observation\['objects'\] has shape \(32,\).*trained on \(64,\)"):
        policy.reset(fewer_objects, _default_info())
    with pytest.raises(ValueError, match="lacks 'v2x'"):
        policy.act({k: v for k, v in obs.items() if k != "v2x"})


def test_episode_sampler_draws_reproducibly_and_configures_the_env():
    env = rl.EpisodeSampler(
        gym.make(ENV_ID), scenarios=("normal", "aggressive"), road_mus=(1.0, 0.3), warning_time_s=(1.0, 2.0), seed=5
    )

    def draw():
        out = []
        for episode in range(12):
            _, info = env.reset(seed=100 if episode == 0 else None)
            out.append((info["scenario"], float(info["road_mu"]), env.unwrapped.scenario.warning_time_s))
        return out

    drawn = draw()
    assert {d[:2] for d in drawn} == {("normal", 1.0), ("normal", 0.3), ("aggressive", 1.0), ("aggressive", 0.3)}
    warnings = np.array([d[2] for d in drawn])
    assert np.all((warnings >= 1.0) & (warnings <= 2.0)) and np.ptp(warnings) > 0.3
    assert draw() == drawn
    # the end of an episode reports is_success for SB3's EvalCallback
    done = False
    while not done:
        _, _, terminated, truncated, info = env.step(np.zeros(1, dtype=np.float32))
        done = terminated or truncated
    assert info["is_success"] is False  # driving straight never changes lane
    env.close()


def test_prewarning_penalty_charges_leaving_the_lane_before_the_warning_only():
    config = {"scenario": "normal", "scenario_params": {"warning_time_s": 1.0}}
    shaped = rl.PreWarningPenalty(gym.make(ENV_ID, config=config), weight=5.0)
    plain = gym.make(ENV_ID, config=config)
    obs, _ = shaped.reset(seed=0)
    plain.reset(seed=0)
    y0, width = float(obs["ego"][1]), float(obs["road"][1] - obs["road"][0])
    penalties = []
    for k in range(26):  # a steering pulse towards the target lane from t = 0
        action = np.array([-0.3 if k < 5 else 0.3 if k < 10 else 0.0], dtype=np.float32)
        obs, reward, terminated, _, info = shaped.step(action)
        _, plain_reward, _, _, _ = plain.step(action)
        expected = 0.0 if obs["v2x"][0] else 5.0 * min(abs(float(obs["ego"][1]) - y0) / width, 1.0)
        assert info["prewarning_penalty"] == pytest.approx(expected)
        assert reward == pytest.approx(plain_reward - expected) and not terminated
        penalties.append(info["prewarning_penalty"])
    assert max(penalties[:19]) > 0.0 and penalties[19:] == [0.0] * 7  # warning at 1 s = step 20
    shaped.close()
    plain.close()


def test_bad_arguments_raise_value_errors(tmp_path):
    with pytest.raises(ValueError, match="unknown scenario 'icy'"):
        rl.EpisodeSampler(gym.make(ENV_ID), scenarios=("icy",))
    with pytest.raises(ValueError, match="warning_time_s must satisfy"):
        rl.EpisodeSampler(gym.make(ENV_ID), warning_time_s=(2.0, 1.0))
    with pytest.raises(ValueError, match="road_mu must be in"):
        rl.make_env(0, road_mus=(0.0,))
    with pytest.raises(ValueError, match="shaping must be a RewardShaping or None, got dict"):
        rl.make_env(0, shaping={"clearance_penalty": 1.0})
    with pytest.raises(ValueError, match="n_envs must be an integer >= 1"):
        rl.train(total_timesteps=10, n_envs=0, output_dir=tmp_path)


def test_a_stronger_rear_approach_penalty_outweighs_the_lane_term_seconds_before_the_fast_vehicle():
    """Cutting in at once in `aggressive`: with the earlier weighting (1, 2 s) the target lane's lane term
    (0.6) outweighs the rear-approach term until the fast car is < 0.8 s away; with the recipe's (3, 3 s), from
    the trial of results/rl/recipe-trials, the term outweighs it as soon as the body reaches in, while the car
    is > 2 s away."""
    config = {"scenario": "aggressive", "scenario_params": {"warning_time_s": 0.5}}
    env = gym.make(ENV_ID, config=config)
    default = rl.RearApproachPenalty(env, weight=1.0, time_gap_s=2.0)
    trial = rl.RearApproachPenalty(env, weight=rl.TRAIN_REAR_APPROACH_PENALTY, time_gap_s=rl.TRAIN_REAR_APPROACH_TIME_GAP_S)
    assert (trial.weight, trial.time_gap_s) == (3.0, 3.0)
    obs, _ = env.reset(seed=0)
    net_default, net_trial, taus = [], [], []
    for k in range(25):
        obs, _, terminated, _, info = env.step(np.array([-0.5 if k < 10 else 0.5 if k < 20 else 0.0], dtype=np.float32))
        assert not terminated and not info["crashed"]
        if trial.penalty(obs, info) > 0.0:
            lane_term = cast(Any, env.unwrapped).config["lane_reward"] * info["rewards"]["lane"]
            rear_gap, closing, _, _ = rl.target_lane_gaps(obs)
            taus.append(-float(rear_gap) / float(closing))
            net_default.append(lane_term - default.penalty(obs, info))
            net_trial.append(lane_term - trial.penalty(obs, info))
    assert len(taus) >= 8 and min(taus) > 1.8  # in the target lane, the fast car still seconds away
    assert all(net > 0.1 for net in net_default)  # the earlier weighting still pays for the cut-in
    assert all(net < -0.3 for net in net_trial)  # the recipe's charges it
    env.close()


def test_cli_trains_with_two_subprocess_envs_and_records_the_command(tmp_path):
    argv = [
        "--total-timesteps",
        "256",
        "--n-envs",
        "2",
        "--n-steps",
        "64",
        "--batch-size",
        "64",
        "--n-epochs",
        "1",
        "--seed",
        "3",
        "--output-dir",
        str(tmp_path),
        "--eval-freq",
        "0",
        "--checkpoint-freq",
        "0",
        "--final-eval-episodes",
        "0",
        "--no-progress-bar",
    ]
    assert rl_cli.main(argv) == 0
    meta = json.loads((tmp_path / "rl_ppo.json").read_text())
    assert meta["command"].startswith("rmpc-train-rl --total-timesteps 256 --n-envs 2")
    assert meta["n_envs"] == 2 and meta["seed"] == 3 and meta["total_timesteps"] == 256
    rl.RLPolicy(tmp_path / "rl_ppo.zip")


def test_the_final_evaluation_runs_on_the_training_scenario_distribution(tmp_path, monkeypatch):
    """The final evaluation uses the training env_config (randomized scenarios), not the env's fixed defaults."""
    import importlib

    train_module = importlib.import_module("controllers.rl.train")  # controllers.rl.train is also the function
    calls = []

    def recording_evaluate(policy, **kwargs):
        calls.append(kwargs)
        return [{"scenario": "normal", "road_mu": 1.0, "success_rate": 1.0}]

    monkeypatch.setattr(train_module, "evaluate", recording_evaluate)
    options = {**TINY, "final_eval_episodes": 3}
    rl.train(total_timesteps=256, n_envs=1, seed=4, output_dir=tmp_path, eval_freq=0, checkpoint_freq=0, **options)
    assert len(calls) == 1 and calls[0]["env_config"] == {"randomize_scenario": True} and calls[0]["n_episodes"] == 3
    meta = json.loads((tmp_path / "rl_ppo.json").read_text())
    assert meta["evaluation_env_config"] == {"randomize_scenario": True}


def test_a_policy_trained_on_an_older_observation_layout_is_refused(trained, tmp_path):
    """A model of features version 1 (obs['v2x'] without the road adhesion estimate) must be retrained."""

    def older(text: str) -> str:
        stats = json.loads(text)
        stats["observation_layout"]["v2x"] = [3]
        stats["features_version"] = 1
        return json.dumps(stats)

    with pytest.raises(ValueError) as error:
        rl.RLPolicy(_with_stats(trained, tmp_path, older))
    message = str(error.value)
    assert "edited.zip" in message and "retrain" in message
    assert "'v2x': [3]" in message and "'v2x': [4]" in message and "road_mu_estimate" in message


@pytest.mark.parametrize(("scenario", "mu", "seed"), [("aggressive", 0.5, 7), ("unexpected", 0.3, 8)])
def test_the_shipped_policy_completes_randomized_lane_changes(scenario, mu, seed):
    """The shipped policy loads on the current observation and drives a randomized episode to success."""
    meta = json.loads(rl.DEFAULT_MODEL_PATH.with_suffix(".json").read_text())
    assert meta["command"].startswith("rmpc-train-rl") and meta["algorithm"] == "ppo"
    assert meta["clearance_penalty"] > 0 and meta["rear_approach_penalty"] > 0
    policy = controllers.make("rl-ppo")  # refuses a model of another features version
    env = gym.make(ENV_ID, config={"scenario": scenario, "road_mu": mu, "randomize_scenario": True})
    obs, info = env.reset(seed=seed)
    policy.reset(obs, info)
    done, clearance = False, float(info["min_distance_m"])
    while not done:
        obs, _, terminated, truncated, info = env.step(policy.act(obs))
        done, clearance = terminated or truncated, min(clearance, float(info["min_distance_m"]))
    assert info["is_success"] and not info["crashed"] and clearance >= rl.CLEARANCE_THRESHOLD_M


def _with_stats(trained, tmp_path, edit) -> object:
    """A copy of the trained model whose statistics member is ``edit(text)``."""
    target = tmp_path / "edited.zip"
    with zipfile.ZipFile(trained.path) as source, zipfile.ZipFile(target, "w") as out:
        for item in source.infolist():
            data = source.read(item)
            out.writestr(item, edit(data.decode()) if item.filename == rl.STATS_MEMBER else data)
    return target


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda text: text[: len(text) // 2], r"edited\.zip: rmpc_rl\.json is not valid JSON"),
        (lambda text: "[1, 2]", r"edited\.zip: rmpc_rl\.json must hold a JSON object"),
        (lambda text: text.replace('"obs_var": [', '"obs_var": [-1.0, ', 1), r"edited\.zip.*'obs_var'"),
        (lambda text: text.replace('"obs_mean": [', '"obs_mean": ["x", ', 1), r"edited\.zip.*'obs_mean'"),
        (lambda text: text.replace('"obs_mean": [', '"obs_mean": [NaN, ', 1), r"edited\.zip.*'obs_mean'"),
        (lambda text: text.replace('"clip_obs": 10.0', '"clip_obs": "ten"'), r"edited\.zip.*'clip_obs'"),
        (lambda text: text.replace('"epsilon": 1e-08', '"epsilon": -1'), r"edited\.zip.*'epsilon'"),
        (
            lambda text: text.replace('"observation_layout": {', '"observation_layout": {"x": 1, ', 1),
            r"edited\.zip.*'observation_layout'",
        ),
    ],
)
def test_broken_normalization_statistics_name_the_file_and_the_key(trained, tmp_path, edit, match):
    path = _with_stats(trained, tmp_path, edit)
    with pytest.raises(ValueError, match=match):
        rl.RLPolicy(path)


def test_non_finite_observations_are_rejected_naming_the_key(trained):
    policy = rl.RLPolicy(trained.path)
    obs = _observations(1)[0]
    for key, value in (("ego", np.inf), ("objects", np.nan), ("v2x", -np.inf)):
        bad = {k: v.copy() for k, v in obs.items()}
        bad[key].reshape(-1)[0] = value
        with pytest.raises(ValueError, match=rf"observation\['{key}'\] contains NaN or inf"):
            policy.act(bad)


def test_a_training_env_runs_as_long_as_its_duration():
    env = rl.make_env(
        seed=0,
        scenarios=("normal",),
        road_mus=(1.0,),
        env_config={
            "duration": 30.0,
            "policy_frequency": 40,
            "simulation_frequency": 40,
            "vehicles_count": 0,
            "scenario_params": {"obstacle_distance_m": 1000.0},
        },
    )()
    env.reset(seed=0)
    steps, truncated, terminated = 0, False, False
    while not (truncated or terminated):
        _, _, terminated, truncated, _ = env.step(np.zeros(1, dtype=np.float32))
        steps += 1
    assert truncated and not terminated and steps == 30 * 40


def test_features_give_the_road_and_the_target_lane_relative_to_the_ego():
    """Features version 3: shifting the whole scene sideways changes ego.y only."""
    env = gym.make(ENV_ID, config={"scenario": "normal"})
    space = rl.FeatureObservation(env).observation_space
    for obs in _observations(60):
        features = rl.observation_features(obs)
        assert space.contains(features)
        shifted = {key: np.array(value, dtype=np.float32) for key, value in obs.items()}
        shifted["ego"][1] += 2.0
        shifted["road"] += 2.0
        shifted["v2x"][1] += 2.0
        moved = rl.observation_features(shifted)
        assert moved[0] == pytest.approx(features[0] + 2.0)
        np.testing.assert_allclose(moved[1:], features[1:], atol=1e-5)
        road = features[6 + 8 * 8 : 6 + 8 * 8 + 5]
        np.testing.assert_allclose(road, obs["road"] - obs["ego"][1], atol=1e-5)
        assert features[-7] == pytest.approx(obs["v2x"][1] - obs["ego"][1], abs=1e-5)
    env.close()


def test_road_edge_penalty_charges_the_bodys_last_margin_before_the_road_edge():
    """Steering off the road on the target-lane side: 0 while the ego's body is more than the
    margin inside the road, then weight * (1 - d / margin) of the body's distance d to the edge,
    capped at the weight, until the centre leaves the road."""
    config = {"scenario": "normal", "vehicles_count": 0}
    shaped = rl.RoadEdgePenalty(gym.make(ENV_ID, config=config), weight=2.0, margin_m=0.5)
    obs, _ = shaped.reset(seed=0)
    y_min, y_max = (float(v) for v in obs["road"][-2:])
    assert (y_min, y_max) == shaped.unwrapped.road_edges
    penalties, terminated, info = [], False, {}
    while not terminated:
        action = np.array([-0.2 if len(penalties) < 10 else 0.0], dtype=np.float32)  # a constant heading to the right
        obs, _, terminated, _, info = shaped.step(action)
        y = float(obs["ego"][Ego.Y])
        side = min(y - y_min, y_max - y) - 0.5 * EGO_WIDTH_M
        assert info["road_edge_penalty"] == pytest.approx(2.0 * min(1.0, max(0.0, 1.0 - side / 0.5)), abs=1e-5)
        penalties.append(info["road_edge_penalty"])
    assert info["offroad"] and penalties[-1] == pytest.approx(2.0)  # past the edge: the whole weight
    assert penalties[0] == 0.0 and 0.0 < min(p for p in penalties if p > 0) < 2.0
    with pytest.raises(ValueError, match="road_edge_margin_m must be finite and > 0"):
        rl.RewardShaping(road_edge_margin_m=0.0)
    shaped.close()


def test_friction_use_penalty_charges_the_band_below_the_friction_limit():
    """A steering pulse at mu 0.3 takes the lateral acceleration to the limit: the term is
    weight * (u - threshold) / (1 - threshold) of the share u = |a_y| / (mu g), 0 below the threshold;
    the offline policy's normal lane change at mu 0.3 is never charged at the recipe's threshold."""
    config = {"scenario": "normal", "road_mu": 0.3, "vehicles_count": 0}
    shaped = rl.FrictionUsePenalty(gym.make(ENV_ID, config=config), weight=2.0, threshold=0.8)
    shaped.reset(seed=0)
    shares, penalties = [], []
    for k in range(40):
        _, _, terminated, _, info = shaped.step(np.array([1.0 if k < 8 else 0.0], dtype=np.float32))
        share = min(abs(info["lateral_acceleration_mps2"]) / (0.3 * GRAVITY_MPS2), 1.0)
        assert info["friction_use_penalty"] == pytest.approx(2.0 * max(0.0, (share - 0.8) / 0.2))
        shares.append(share)
        penalties.append(info["friction_use_penalty"])
        if terminated:
            break
    assert max(shares) > 0.95 and max(penalties) > 1.5 and penalties[0] == 0.0
    offline = controllers.make("offline")  # its normal lane change at mu 0.3 peaks below 0.9 of the limit
    shaped = rl.FrictionUsePenalty(gym.make(ENV_ID, config={"scenario": "normal", "road_mu": 0.3}), weight=2.0, threshold=0.9)
    obs, info = shaped.reset(seed=0)
    offline.reset(obs, info)
    for _ in range(120):
        obs, _, _, _, info = shaped.step(offline.act(obs))
        assert info["friction_use_penalty"] == 0.0
    with pytest.raises(ValueError, match=r"friction_use_threshold must be in \(0, 1\)"):
        rl.RewardShaping(friction_use_threshold=1.0)
    with pytest.raises(ValueError, match="friction_use_penalty must be finite and >= 0"):
        rl.TrainConfig(friction_use_penalty=-1.0)


def test_reward_shaping_stacks_the_terms_of_nonzero_weight_in_order():
    """The training env of the recipe applies every term of TrainConfig's non-zero weights, and
    a weight of 0 leaves its wrapper out."""

    def penalties(env):
        """The penalty wrappers of ``env``, outermost first."""
        found = []
        while isinstance(env, gym.Wrapper):
            if type(env).__name__.endswith("Penalty"):
                found.append(env)
            env = env.env
        return found

    recipe = rl.make_wrapped_env(0, **rl.TrainConfig().env_kwargs())
    assert [type(w).__name__ for w in penalties(recipe)] == [
        "FrictionUsePenalty",
        "RoadEdgePenalty",
        "RearApproachPenalty",
        "ClearancePenalty",
        "PreWarningPenalty",
    ]
    assert penalties(rl.make_wrapped_env(0)) == []
    recipe.close()
    shaping = rl.RewardShaping(
        prewarning_penalty=1.5,
        clearance_penalty=2.5,
        clearance_margin_m=1.25,
        rear_approach_penalty=3.5,
        rear_approach_time_gap_s=2.75,
        pedestrian_approach_penalty=4.5,
        pedestrian_approach_time_gap_s=1.75,
        road_edge_penalty=5.5,
        road_edge_margin_m=0.75,
        friction_use_penalty=6.5,
        friction_use_threshold=0.8,
    )
    names = ("weight", "margin_m", "time_gap_s", "threshold")
    found = {
        type(w).__name__: {k: v for k, v in vars(w).items() if k in names} for w in penalties(shaping.wrap(gym.make(ENV_ID)))
    }
    assert found["PreWarningPenalty"] == {"weight": 1.5}
    assert found["ClearancePenalty"] == {"weight": 2.5, "margin_m": 1.25}
    assert found["RearApproachPenalty"] == {"weight": 3.5, "time_gap_s": 2.75}
    assert found["PedestrianApproachPenalty"] == {"weight": 4.5, "time_gap_s": 1.75}
    assert found["RoadEdgePenalty"] == {"weight": 5.5, "margin_m": 0.75}
    assert found["FrictionUsePenalty"] == {"weight": 6.5, "threshold": 0.8}


def test_reward_shaping_with_weights_only_gives_each_term_its_wrappers_default_scale():
    """A term switched on by its weight alone has the margin, time gap or threshold its wrapper has
    when built with the weight alone."""
    from controllers.rl import wrappers

    env = gym.make(ENV_ID)
    weights = ("clearance", "rear_approach", "pedestrian_approach", "road_edge", "friction_use")
    wrapped, found = rl.RewardShaping(**{f"{term}_penalty": 1.0 for term in weights}).wrap(env), {}
    while isinstance(wrapped, gym.Wrapper):
        found[type(wrapped)] = wrapped
        wrapped = wrapped.env
    for cls, scale in (
        (wrappers.ClearancePenalty, "margin_m"),
        (wrappers.RearApproachPenalty, "time_gap_s"),
        (wrappers.PedestrianApproachPenalty, "time_gap_s"),
        (wrappers.RoadEdgePenalty, "margin_m"),
        (wrappers.FrictionUsePenalty, "threshold"),
    ):
        assert getattr(found[cls], scale) == getattr(cls(env, weight=1.0), scale), cls.__name__
    env.close()


def test_clearance_penalty_charges_the_last_metre_before_contact_linearly():
    """Driving straight into the obstacle: 0 while the clearance is above the margin, then
    weight * (1 - d / margin) from the env's own true-shape clearance."""
    config = {"scenario": "normal", "scenario_params": {"warning_time_s": 30.0}}
    shaped = rl.ClearancePenalty(gym.make(ENV_ID, config=config), weight=2.0, margin_m=1.5)
    plain = gym.make(ENV_ID, config=config)
    shaped.reset(seed=0)
    plain.reset(seed=0)
    straight = np.zeros(1, dtype=np.float32)
    penalties, terminated = [], False
    while not terminated:
        _, reward, terminated, truncated, info = shaped.step(straight)
        _, plain_reward, _, _, plain_info = plain.step(straight)
        d = plain_info["min_distance_m"]
        expected = 2.0 * max(0.0, 1.0 - d / 1.5)
        assert info["clearance_penalty"] == pytest.approx(expected)
        assert reward == pytest.approx(plain_reward - expected)
        penalties.append(info["clearance_penalty"])
        assert not truncated
    assert info["crashed"] and penalties[-1] == pytest.approx(2.0)  # contact: d = 0
    assert penalties[0] == 0.0 and 0.0 < max(penalties[:-1]) < 2.0
    with pytest.raises(ValueError, match="clearance margin must be finite and > 0"):
        rl.ClearancePenalty(gym.make(ENV_ID), margin_m=0.0)
    with pytest.raises(ValueError, match="clearance_penalty must be finite and >= 0"):
        rl.RewardShaping(clearance_penalty=-1.0)
    shaped.close()
    plain.close()


def test_the_evaluation_reports_the_true_shape_clearance_of_each_episode():
    """clearance_ok_rate and min_clearance_m come from the smallest info['min_distance_m'] of each episode."""

    class Straight:
        action_type = "steering_rate"

        def reset(self, obs, info):
            pass

        def act(self, obs):
            return np.zeros(1, dtype=np.float32)

    rows = rl.evaluate(Straight(), scenarios=("normal",), road_mus=(1.0,), n_episodes=2, seed=5)
    (row,) = rows
    # driving straight ends in the obstacle: contact, clearance 0, no lane change
    assert row["collision_rate"] == 1.0 and row["success_rate"] == 0.0
    assert row["min_clearance_m"] == 0.0 and row["clearance_ok_rate"] == 0.0 and row["median_clearance_m"] == 0.0


def test_sac_trains_saves_and_loads_as_the_rl_policy(tmp_path):
    result = rl.train(
        algorithm="sac",
        total_timesteps=300,
        learning_starts=100,
        batch_size=64,
        buffer_size=1000,
        n_envs=1,
        seed=2,
        output_dir=tmp_path,
        eval_freq=0,
        checkpoint_freq=0,
        progress_bar=False,
    )
    assert result.path == tmp_path / "rl_sac.zip" and type(result.model).__name__ == "SAC"
    meta = json.loads((tmp_path / "rl_sac.json").read_text())
    assert meta["algorithm"] == "sac" and meta["hyperparameters"]["buffer_size"] == 1000
    assert "n_epochs" not in meta["hyperparameters"]
    policy = rl.RLPolicy(result.path)
    observations = _observations(20)
    policy.reset(observations[0], _default_info())
    for obs in observations:
        features = result.vec_normalize.normalize_obs(rl.observation_features(obs)[None])
        expected, _ = result.model.predict(features, deterministic=True)
        np.testing.assert_array_equal(policy.act(obs), np.clip(expected[0], -1, 1).astype(np.float32))
    with pytest.raises(ValueError, match="algorithm must be one of ppo, sac, got 'td3'"):
        rl.TrainConfig(algorithm="td3")


def test_the_linear_learning_rate_schedule_reaches_zero_at_the_last_update(trained, tmp_path):
    """``learning_rate_schedule="linear"`` anneals Adam's rate with the remaining progress: two PPO updates of a
    512-step run use 1.5e-4 and then 0; the constant schedule (the fixture) ends at the rate it started with."""
    assert trained.model.policy.optimizer.param_groups[0]["lr"] == pytest.approx(3e-4)
    assert trained.metadata["hyperparameters"]["learning_rate_schedule"] == "constant"
    result = rl.train(
        total_timesteps=512,
        n_envs=1,
        seed=5,
        output_dir=tmp_path,
        eval_freq=0,
        checkpoint_freq=0,
        learning_rate_schedule="linear",
        **TINY,
    )
    rates = [result.model.lr_schedule(progress) for progress in (1.0, 0.5, 0.0)]
    assert rates == pytest.approx([3e-4, 1.5e-4, 0.0])
    assert result.model.policy.optimizer.param_groups[0]["lr"] == 0.0
    meta = json.loads((tmp_path / "rl_ppo.json").read_text())
    assert meta["hyperparameters"]["learning_rate"] == 3e-4
    assert meta["hyperparameters"]["learning_rate_schedule"] == "linear"
    args = rl_cli.parser().parse_args(["--learning-rate-schedule", "linear"])
    assert rl_cli.config_from_args(args).learning_rate_schedule == "linear"
    with pytest.raises(ValueError, match="learning_rate_schedule must be one of constant, linear, got 'cosine'"):
        rl.TrainConfig(learning_rate_schedule="cosine")


def test_target_lane_gaps_find_the_fast_vehicle_behind_and_nothing_ahead():
    """In `aggressive` the fast car starts behind the ego in the target lane: the rear gap is
    its centre distance, the closing speed its speed minus the ego's; the ego-lane obstacle and
    the traffic of the third lane do not count."""
    env = gym.make(ENV_ID, config={"scenario": "aggressive", "road_mu": 1.0})
    obs, _ = env.reset(seed=0)
    unwrapped = env.unwrapped
    target_y = float(obs["v2x"][1])
    for _ in range(40):
        gaps = rl.target_lane_gaps(obs)
        ego = unwrapped.vehicle
        lane = [
            v
            for v in unwrapped.road.vehicles + unwrapped.road.objects
            if v is not ego and abs(v.position[1] - target_y) < 2.0 and np.hypot(*(v.position - ego.position)) <= 150.0
        ]
        behind = [v for v in lane if v.position[0] < ego.position[0]]
        assert len(behind) == 1 and not [v for v in lane if v.position[0] >= ego.position[0]]
        (fast,) = behind
        assert gaps[0] == pytest.approx(fast.position[0] - ego.position[0], abs=1e-3)
        assert gaps[1] == pytest.approx(fast.velocity[0] - float(obs["ego"][6]), abs=1e-3) and gaps[1] > 5.0
        assert gaps[2] == rl.features.EMPTY_GAP_M and gaps[3] == 0.0
        obs, *_ = env.step(np.zeros(1, dtype=np.float32))
    env.close()


def test_rear_approach_penalty_charges_cutting_in_front_of_the_fast_vehicle():
    """A lane change started at once in `aggressive`: no term in the ego lane, then
    weight * (1 - tau / gap) with tau = -rear_gap / closing once the body reaches into the target lane."""
    config = {"scenario": "aggressive", "scenario_params": {"warning_time_s": 0.5}}
    shaped = rl.RearApproachPenalty(gym.make(ENV_ID, config=config), weight=2.0, time_gap_s=2.0)
    obs, _ = shaped.reset(seed=0)
    target_y = float(obs["v2x"][1])
    charged = []
    for k in range(30):
        action = np.array([-0.5 if k < 10 else 0.5 if k < 20 else 0.0], dtype=np.float32)
        obs, _, terminated, _, info = shaped.step(action)
        assert not terminated
        rear_gap, closing, _, _ = rl.target_lane_gaps(obs)
        inside = abs(float(obs["ego"][1]) - target_y) < 2.0 + 0.5 * EGO_WIDTH_M  # half a lane + half the ego's width
        expected = 2.0 * max(0.0, 1.0 - (-rear_gap / closing) / 2.0) if inside and closing > 0 else 0.0
        assert info["rear_approach_penalty"] == pytest.approx(expected, rel=1e-5, abs=1e-9)
        charged.append(info["rear_approach_penalty"] > 0.0)
    assert not any(charged[:15]) and all(charged[24:])
    assert rl.RearApproachPenalty.EGO_HALF_WIDTH_M == 0.5 * EGO_WIDTH_M  # the spec's ego, not a copy
    with pytest.raises(ValueError, match="rear_approach_time_gap_s must be finite and > 0"):
        rl.RewardShaping(rear_approach_time_gap_s=0.0)
    shaped.close()


def test_pedestrian_approach_penalty_charges_heading_for_the_pedestrian_not_passing_it():
    """`unexpected`: steering straight for the target-lane centre puts the ego on a course at the
    pedestrian, charged weight * (1 - tau / gap) seconds before contact; the offline policy's path
    around it is never charged."""
    config = {"scenario": "unexpected", "road_mu": 1.0}
    weight, gap = 3.0, 2.0

    def run(policy_step):
        shaped = rl.PedestrianApproachPenalty(gym.make(ENV_ID, config=config), weight=weight, time_gap_s=gap)
        obs, info = shaped.reset(seed=0)
        charges, contact = [], False
        for _ in range(200):
            obs, _, terminated, truncated, info = shaped.step(policy_step(obs, info))
            charges.append(info["pedestrian_approach_penalty"])
            expected = 0.0
            speed = float(obs["ego"][Ego.VX]) * np.cos(float(obs["ego"][Ego.PSI])) - float(obs["ego"][Ego.VY]) * np.sin(
                float(obs["ego"][Ego.PSI])
            )
            for row in object_rows(obs):  # the term's formula, on the observation's pedestrians
                if row[Obj.PRESENT] < 0.5 or round(row[Obj.KIND]) != Kind.PEDESTRIAN:
                    continue
                bumper_gap = row[Obj.DX] - 0.5 * (EGO_LENGTH_M + row[Obj.LENGTH])
                closing = speed - row[Obj.VX]
                if abs(row[Obj.DY]) < 0.5 * (EGO_WIDTH_M + row[Obj.WIDTH]) + 0.3 and bumper_gap > 0 and closing > 0:
                    expected = max(expected, weight * max(0.0, 1.0 - bumper_gap / closing / gap))
            assert charges[-1] == pytest.approx(expected, rel=1e-5, abs=1e-6)
            contact |= bool(info["crashed"])
            if terminated or truncated:
                break
        shaped.close()
        return np.asarray(charges), contact

    def offline_step(policy, hide_pedestrians: bool):
        started = []

        def step(obs, info):
            if hide_pedestrians:  # the planner does not see the pedestrian: it drives to the target-lane centre
                obs = dict(obs)
                rows = object_rows(obs).copy()
                rows[rows[:, Obj.KIND] == Kind.PEDESTRIAN] = 0.0
                obs["objects"] = rows.reshape(-1)
            if not started:
                policy.reset(obs, info)
                started.append(True)
            return policy.act(obs)

        return step

    charges, contact = run(offline_step(controllers.make("offline"), hide_pedestrians=False))
    assert not contact and np.all(charges == 0.0)

    charges, _ = run(offline_step(controllers.make("offline"), hide_pedestrians=True))
    charged = np.flatnonzero(charges > 0.0)
    assert charged.size >= 10 and charges.max() > 0.5 * weight and charges.max() <= weight
    with pytest.raises(ValueError, match="pedestrian_approach_time_gap_s must be finite and > 0"):
        rl.RewardShaping(pedestrian_approach_time_gap_s=0.0)
    with pytest.raises(ValueError, match="pedestrian_approach_penalty must be finite and >= 0"):
        rl.TrainConfig(pedestrian_approach_penalty=-1.0)


def test_the_zoo_ppo_hyperparameters_are_the_recipes():
    """controllers/rl/zoo/ppo.yml states it holds TrainConfig's PPO values and env configuration: each one equal."""
    yaml = pytest.importorskip("yaml")
    from controllers.rl.zoo import hyperparams_path

    zoo = yaml.safe_load(hyperparams_path("ppo").read_text())[ENV_ID]
    config = rl.TrainConfig()
    for name, value in config.algorithm_kwargs().items():
        assert zoo[name] == pytest.approx(value), name
    assert zoo["n_envs"] == config.n_envs and zoo["n_timesteps"] == config.total_timesteps
    assert f"pi=[{', '.join(map(str, config.net_arch))}]" in zoo["policy_kwargs"]
    assert zoo["env_kwargs"]["config"] == dict(config.env_config)


def test_the_rl_policy_refuses_an_ego_whose_speed_left_the_trained_one():
    """Trained at a constant 15 m/s: an observed vx away from it (an IDM ego) is refused, naming both speeds."""
    env = gym.make(ENV_ID, config={"scenario": "normal"})
    obs, info = env.reset(seed=0)
    policy = controllers.make("rl-ppo")
    policy.reset(obs, info)
    policy.act(obs)
    slower = {**obs, "ego": obs["ego"].copy()}
    slower["ego"][Ego.VX] = 12.0
    with pytest.raises(ValueError, match=r"drives at 12 m/s, the policy .* trained at the constant speed 15 m/s"):
        policy.act(slower)
    env.close()


@pytest.mark.parametrize(
    ("bounds", "text", "inside", "outside"),
    [
        ((0.0, 1.0, True, True), "in (0, 1)", (1e-9, 0.5, 1 - 1e-9), (0.0, 1.0, math.nan, math.inf)),
        ((0.0, 1.0, False, False), "in [0, 1]", (0.0, 1.0), (-1e-9, 1 + 1e-9, math.nan)),
        ((0.0, 1.0, True, False), "in (0, 1]", (1.0,), (0.0,)),
        ((0.0, math.inf, False, False), ">= 0", (0.0, 1e300), (-1e-9, math.inf, math.nan)),
        ((0.0, math.inf, True, False), "> 0", (1e-9,), (0.0, math.inf)),
    ],
)
def test_a_range_reads_as_its_check_decides(bounds, text, inside, outside):
    """range_text's words and in_range's decision describe the same range, open and closed ends, infinities and NaN."""
    from controllers.rl.common import range_text
    from rmpc_env.settings import in_range

    assert range_text(*bounds) == text
    assert all(in_range(value, *bounds) for value in inside)
    assert not any(in_range(value, *bounds) for value in outside)


@pytest.mark.parametrize("value", ["0", "1", "1.5", "nan"])
def test_the_cli_refuses_a_friction_use_threshold_outside_the_open_unit_interval(value, capsys):
    with pytest.raises(SystemExit) as exit_:
        rl_cli.parser().parse_args(["--friction-use-threshold", value])
    assert exit_.value.code == 2
    assert f"invalid value '{value}': expected a finite number in (0, 1)" in capsys.readouterr().err
    args = rl_cli.parser().parse_args(["--friction-use-threshold", "0.95", "--road-edge-margin", "0.25"])
    config = rl_cli.config_from_args(args)
    assert config.shaping().friction_use_threshold == 0.95 and config.shaping().road_edge_margin_m == 0.25


SHAPING_FLAGS = {
    "--prewarning-penalty": "prewarning_penalty",
    "--clearance-penalty": "clearance_penalty",
    "--clearance-margin": "clearance_margin_m",
    "--rear-approach-penalty": "rear_approach_penalty",
    "--rear-approach-time-gap": "rear_approach_time_gap_s",
    "--pedestrian-approach-penalty": "pedestrian_approach_penalty",
    "--pedestrian-approach-time-gap": "pedestrian_approach_time_gap_s",
    "--road-edge-penalty": "road_edge_penalty",
    "--road-edge-margin": "road_edge_margin_m",
    "--friction-use-penalty": "friction_use_penalty",
    "--friction-use-threshold": "friction_use_threshold",
}
"""The documented ``rmpc-train-rl`` flag of each RewardShaping field (the recipe commands use them)."""


def test_each_reward_term_flag_sets_its_own_field_and_the_defaults_are_the_recipes():
    assert set(SHAPING_FLAGS.values()) == {f.name for f in dataclasses.fields(rl.RewardShaping)}
    assert rl_cli.config_from_args(rl_cli.parser().parse_args([])).shaping() == rl.TrainConfig().shaping()
    values = {flag: 0.01 * (i + 1) for i, flag in enumerate(SHAPING_FLAGS)}  # a distinct value per flag
    argv = [arg for flag, value in values.items() for arg in (flag, str(value))]
    shaping = rl_cli.config_from_args(rl_cli.parser().parse_args(argv)).shaping()
    assert {flag: getattr(shaping, field) for flag, field in SHAPING_FLAGS.items()} == pytest.approx(values)


@pytest.mark.parametrize(
    ("flag", "value", "expected"),
    [(flag, "-1", "a finite number >= 0") for flag, field in SHAPING_FLAGS.items() if field.endswith("_penalty")]
    + [(flag, "0", "a finite number > 0") for flag, field in SHAPING_FLAGS.items() if field.endswith(("_m", "_s"))],
)
def test_the_cli_refuses_a_negative_weight_and_a_zero_margin_or_time_gap(flag, value, expected, capsys):
    with pytest.raises(SystemExit) as exit_:
        rl_cli.parser().parse_args([flag, value])
    assert exit_.value.code == 2
    error = capsys.readouterr().err
    assert flag in error and f"invalid value '{value}': expected {expected}" in error


@pytest.mark.parametrize(
    ("field", "value", "expected"),
    [
        ("learning_rate", 0.0, "learning_rate must be a finite number > 0, got 0.0"),
        ("ent_coef", -0.5, "ent_coef must be a finite number >= 0, got -0.5"),
        ("gamma", 0.0, r"gamma must be a finite number in \(0, 1\], got 0.0"),
        ("gae_lambda", 1.5, r"gae_lambda must be a finite number in \[0, 1\], got 1.5"),
    ],
)
def test_train_config_names_the_allowed_range_of_a_refused_hyperparameter(field, value, expected):
    with pytest.raises(ValueError, match=expected):
        rl.TrainConfig(**{field: value})

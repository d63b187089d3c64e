"""The shipped rl-ppo policy across observation layouts: same features, same actions, bit for bit."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import controllers
import rmpc_env  # noqa: F401  (registers RmpcLaneChange-v0)
from controllers.rl.features import FEATURES_VERSION, current_layout, observation_features
from rmpc_env.spec import ENV_ID

PINNED_FILE = Path(__file__).parent / "data" / "rl_ppo_pinned.json"
PINNED = json.loads(PINNED_FILE.read_text())["episodes"]
"""Recorded by ``python tests/test_rl_layout.py`` (after shipping a new model; a layout change must not change it)."""


def _drive_shipped(scenario: str, road_mu: float, seed: int, steps: int, features_step: int):
    """rl-ppo on a seeded episode for up to ``steps`` steps: its actions (float32 as float), the feature
    vector at ``features_step`` and the step the episode ended at (``None`` if it ran on)."""
    env = gym.make(ENV_ID, config={"scenario": scenario, "road_mu": road_mu})
    policy = controllers.make("rl-ppo")
    obs, info = env.reset(seed=seed)
    policy.reset(obs, info)
    actions, features, ended = [], None, None
    for step in range(steps):
        if step == features_step:
            features = observation_features(obs)
        action = policy.act(obs)
        actions.append(float(action[0]))
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            ended = step
            break
    env.close()
    return actions, features, ended


@pytest.mark.parametrize("episode", PINNED, ids=lambda e: f"{e['scenario']}-{e['road_mu']}-{e['seed']}")
def test_shipped_policy_drives_the_pinned_episode_bit_identically(episode):
    """rl-ppo's action at every step of a seeded episode, and the feature vector the network
    sees at one step, equal those recorded before the observation layout changed."""
    steps = len(episode["actions"])
    actions, features, ended = _drive_shipped(
        episode["scenario"], episode["road_mu"], episode["seed"], steps, episode["features_step"]
    )
    assert features is not None and features.dtype == np.float32
    assert features.tolist() == episode["features"]
    assert ended is None or ended == steps - 1
    assert actions == episode["actions"]


def _shipped_with_stats(tmp_path: Path, edit) -> Path:
    """A copy of the shipped model whose statistics member is ``edit(stats)``."""
    from controllers.rl.policy import DEFAULT_MODEL_PATH, STATS_MEMBER

    tmp_path.mkdir(parents=True, exist_ok=True)
    target = tmp_path / "edited.zip"
    with zipfile.ZipFile(DEFAULT_MODEL_PATH) as source, zipfile.ZipFile(target, "w") as out:
        for item in source.infolist():
            data = source.read(item)
            if item.filename == STATS_MEMBER:
                data = json.dumps(edit(json.loads(data))).encode()
            out.writestr(item, data)
    return target


def _as_version(version: int, objects: list[int]):
    """An edit of a model's statistics member: its layout stated in features ``version`` with ``objects``."""

    def edit(stats):
        return {
            **stats,
            "features_version": version,
            "observation_layout": {**stats["observation_layout"], "objects": objects},
        }

    return edit


def test_a_model_of_the_previous_layout_loads_in_the_flat_one(tmp_path):
    """A file that says features_version 3 with objects [8, 8] checks observations against (64,)."""
    from controllers.rl.policy import RLPolicy

    assert FEATURES_VERSION == 4 and current_layout({"objects": [8, 8]}, 3)["objects"] == [64]
    policy = RLPolicy(_shipped_with_stats(tmp_path, _as_version(3, [8, 8])))
    assert policy._layout == {"ego": (7,), "objects": (64,), "road": (5,), "v2x": (4,)}
    obs, info = gym.make(ENV_ID).reset(seed=0)
    policy.reset(obs, info)
    table = {**obs, "objects": obs["objects"].reshape(8, 8)}  # the previous layout itself is no observation now
    with pytest.raises(ValueError, match=r"observation\['objects'\] has shape \(8, 8\).*trained on \(64,\)"):
        policy.act(table)


def test_the_translated_and_the_current_layout_give_the_same_policy(tmp_path):
    """The shipped file stated in features version 3 (objects [8, 8]) and in version 4 (objects [64]) act
    exactly alike."""
    from controllers.rl.policy import RLPolicy

    env = gym.make(ENV_ID, config={"scenario": "aggressive"})
    obs, info = env.reset(seed=5)
    previous = RLPolicy(_shipped_with_stats(tmp_path / "v3", _as_version(3, [8, 8])))
    current = RLPolicy(_shipped_with_stats(tmp_path / "v4", _as_version(4, [64])))
    for policy in (previous, current):
        policy.reset(obs, info)
    for _ in range(40):
        action = current.act(obs)
        assert previous.act(obs).tobytes() == action.tobytes()
        obs, *_ = env.step(action)


@pytest.mark.parametrize(
    ("version", "objects"),
    [(3, [8, 7]), (3, [64]), (4, [8, 8]), (4, [63]), (2, [8, 8]), (True, [8, 8]), (None, [8, 8])],
)
def test_a_layout_that_cannot_be_translated_is_refused_with_the_retrain_message(tmp_path, version, objects):
    from controllers.rl.policy import RLPolicy

    def edited(stats):
        return {
            **stats,
            "features_version": version,
            "observation_layout": {**stats["observation_layout"], "objects": objects},
        }

    with pytest.raises(ValueError, match=r"edited\.zip was trained on the observation layout .*retrain the policy") as error:
        RLPolicy(_shipped_with_stats(tmp_path, edited))
    assert f"features_version {version!r}" in str(error.value) and f"'objects': {objects}" in str(error.value)
    if objects != [63]:
        assert "this code's observation has the layout {'ego': [7], 'objects': [64]" in str(error.value)


def record_pinned_episodes() -> None:
    """Write :data:`PINNED_FILE`: the shipped policy's actions over the pinned episodes and its features at one step."""
    episodes = []
    for scenario, road_mu, seed in (("aggressive", 0.5, 3), ("unexpected", 0.3, 7)):
        actions, features, _ended = _drive_shipped(scenario, road_mu, seed, steps=300, features_step=60)
        assert features is not None
        episodes.append(
            {
                "scenario": scenario,
                "road_mu": road_mu,
                "seed": seed,
                "actions": actions,
                "features_step": 60,
                "features": features.tolist(),
            }
        )
    about = (
        "controllers.make('rl-ppo') on gym.make('RmpcLaneChange-v0', config={'scenario': s, 'road_mu': mu}), "
        "reset(seed=seed): its action at every step (float32 as float) and observation_features(obs) at step 60, "
        f"features_version {FEATURES_VERSION}; written by python tests/test_rl_layout.py"
    )
    PINNED_FILE.write_text(json.dumps({"about": about, "episodes": episodes}) + "\n")


if __name__ == "__main__":
    record_pinned_episodes()

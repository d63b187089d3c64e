"""rmpc_env.config: defaults, reward weights keyed by the reward terms, renamed keys."""

from __future__ import annotations

import gymnasium as gym
import pytest

import rmpc_env  # noqa: F401  (registers the env)
from rmpc_env.config import RENAMED_KEYS, default_config, validate_config
from rmpc_env.spec import ACTION_TYPES, REWARD_TERMS, STIFFNESS_MODES, TYRES


def test_defaults_validate_and_reward_weights_are_keyed_by_the_terms():
    config = validate_config(default_config())
    weights = {term: config[f"{term}_reward"] for term in REWARD_TERMS}
    assert weights == {
        "lane": 0.6, "heading": 0.2, "steering": -0.2, "completion": 1.0, "collision": -1.0, "offroad": -1.0,
    }  # fmt: skip
    assert config["action_type"] in ACTION_TYPES and config["stiffness_mode"] in STIFFNESS_MODES
    assert config["tyre"] in TYRES


def test_old_steering_penalty_key_is_rejected_with_its_new_name():
    assert RENAMED_KEYS == {"steering_penalty": "steering_reward"}
    with pytest.raises(ValueError, match="'steering_penalty' was renamed 'steering_reward'"):
        validate_config({**default_config(), "steering_penalty": 0.2})
    with pytest.raises(ValueError, match="steering_reward"):
        gym.make("RmpcLaneChange-v0", config={"steering_penalty": 0.1})


@pytest.mark.parametrize(
    "key, value",
    [("steering_reward", 0.2), ("collision_reward", 1.0), ("offroad_reward", 0.5), ("lane_reward", -0.1)],
)
def test_reward_weight_signs_are_checked(key, value):
    with pytest.raises(ValueError, match=key):
        validate_config({**default_config(), key: value})


@pytest.mark.parametrize("key, choices", [("action_type", ACTION_TYPES), ("stiffness_mode", STIFFNESS_MODES), ("tyre", TYRES)])
def test_choices_are_the_spec_names(key, choices):
    for choice in choices:
        assert validate_config({**default_config(), key: choice})[key] == choice
    with pytest.raises(ValueError, match=key):
        validate_config({**default_config(), key: "other"})

"""RL lane-change baseline: stable-baselines3 PPO on ``RmpcLaneChange-v0``.

- :mod:`~controllers.rl.features`: the observation features (:class:`FeatureObservation`);
- :mod:`~controllers.rl.wrappers`: the training distribution (:class:`EpisodeSampler`,
  :class:`PreWarningPenalty`) and :func:`make_env`;
- :mod:`~controllers.rl.train`: :func:`train` with its :class:`TrainConfig`, :func:`save_model`;
- :mod:`~controllers.rl.policy`: :class:`RLPolicy` (``controllers.make("rl-ppo", path=...)``);
- :mod:`~controllers.rl.evaluation`: :func:`evaluate`;
- :mod:`~controllers.rl.cli`: the console script ``rmpc-train-rl``.

stable-baselines3 and torch are imported only when a model is trained or loaded.
"""

from controllers.rl.evaluation import evaluate
from controllers.rl.features import FEATURES_VERSION, FeatureObservation, observation_features, observation_layout
from controllers.rl.policy import DEFAULT_MODEL_PATH, STATS_MEMBER, TRAINED_CONTROL, RLPolicy
from controllers.rl.train import (
    TRAIN_ENV_CONFIG,
    TRAIN_PREWARNING_PENALTY,
    TRAIN_WARNING_TIME_S,
    TrainConfig,
    TrainingResult,
    save_model,
    train,
)
from controllers.rl.wrappers import EpisodeSampler, PreWarningPenalty, make_env, make_wrapped_env

__all__ = [
    "DEFAULT_MODEL_PATH",
    "FEATURES_VERSION",
    "STATS_MEMBER",
    "TRAINED_CONTROL",
    "TRAIN_ENV_CONFIG",
    "TRAIN_PREWARNING_PENALTY",
    "TRAIN_WARNING_TIME_S",
    "EpisodeSampler",
    "FeatureObservation",
    "PreWarningPenalty",
    "RLPolicy",
    "TrainConfig",
    "TrainingResult",
    "evaluate",
    "make_env",
    "make_wrapped_env",
    "observation_features",
    "observation_layout",
    "save_model",
    "train",
]

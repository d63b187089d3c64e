"""RL lane-change baseline: stable-baselines3 PPO (or SAC) on ``RmpcLaneChange-v0``.

- :mod:`~controllers.rl.features`: the observation features (:class:`FeatureObservation`);
- :mod:`~controllers.rl.wrappers`: the training distribution (:class:`EpisodeSampler`), the
  RL-side reward terms (:class:`RewardShaping`: :class:`PreWarningPenalty`, :class:`ClearancePenalty`,
  :class:`RearApproachPenalty`, :class:`PedestrianApproachPenalty`, :class:`RoadEdgePenalty`,
  :class:`FrictionUsePenalty`) and :func:`make_env`;
- :mod:`~controllers.rl.train`: :func:`train` with its :class:`TrainConfig`, :func:`save_model`;
- :mod:`~controllers.rl.policy`: :class:`RLPolicy` (``controllers.make("rl-ppo", path=...)``);
- :mod:`~controllers.rl.evaluation`: :func:`evaluate`;
- :mod:`~controllers.rl.cli`: the console script ``rmpc-train-rl``.

stable-baselines3 and torch are imported only when a model is trained or loaded.
"""

from controllers.rl.evaluation import CLEARANCE_THRESHOLD_M, evaluate
from controllers.rl.features import (
    FEATURES_VERSION,
    TARGET_LANE_FEATURES,
    FeatureObservation,
    observation_features,
    observation_layout,
    target_lane_gaps,
)
from controllers.rl.policy import DEFAULT_MODEL_PATH, STATS_MEMBER, TRAINED_ALGORITHMS, TRAINED_CONTROL, RLPolicy
from controllers.rl.train import (
    ALGORITHMS,
    LEARNING_RATE_SCHEDULES,
    TRAIN_CLEARANCE_MARGIN_M,
    TRAIN_CLEARANCE_PENALTY,
    TRAIN_ENV_CONFIG,
    TRAIN_FRICTION_USE_PENALTY,
    TRAIN_FRICTION_USE_THRESHOLD,
    TRAIN_PEDESTRIAN_APPROACH_PENALTY,
    TRAIN_PEDESTRIAN_APPROACH_TIME_GAP_S,
    TRAIN_PREWARNING_PENALTY,
    TRAIN_REAR_APPROACH_PENALTY,
    TRAIN_REAR_APPROACH_TIME_GAP_S,
    TRAIN_ROAD_EDGE_MARGIN_M,
    TRAIN_ROAD_EDGE_PENALTY,
    TRAIN_ROAD_MUS,
    TRAIN_SCENARIOS,
    TRAIN_WARNING_TIME_S,
    TrainConfig,
    TrainingResult,
    save_model,
    train,
)
from controllers.rl.wrappers import (
    ClearancePenalty,
    EpisodeSampler,
    FrictionUsePenalty,
    PedestrianApproachPenalty,
    PreWarningPenalty,
    RearApproachPenalty,
    RewardShaping,
    RoadEdgePenalty,
    make_env,
    make_wrapped_env,
)

__all__ = [
    "ALGORITHMS",
    "CLEARANCE_THRESHOLD_M",
    "DEFAULT_MODEL_PATH",
    "FEATURES_VERSION",
    "LEARNING_RATE_SCHEDULES",
    "STATS_MEMBER",
    "TARGET_LANE_FEATURES",
    "TRAINED_ALGORITHMS",
    "TRAINED_CONTROL",
    "TRAIN_CLEARANCE_MARGIN_M",
    "TRAIN_CLEARANCE_PENALTY",
    "TRAIN_ENV_CONFIG",
    "TRAIN_FRICTION_USE_PENALTY",
    "TRAIN_FRICTION_USE_THRESHOLD",
    "TRAIN_PEDESTRIAN_APPROACH_PENALTY",
    "TRAIN_PEDESTRIAN_APPROACH_TIME_GAP_S",
    "TRAIN_PREWARNING_PENALTY",
    "TRAIN_REAR_APPROACH_PENALTY",
    "TRAIN_REAR_APPROACH_TIME_GAP_S",
    "TRAIN_ROAD_EDGE_MARGIN_M",
    "TRAIN_ROAD_EDGE_PENALTY",
    "TRAIN_ROAD_MUS",
    "TRAIN_SCENARIOS",
    "TRAIN_WARNING_TIME_S",
    "ClearancePenalty",
    "EpisodeSampler",
    "FeatureObservation",
    "FrictionUsePenalty",
    "PedestrianApproachPenalty",
    "PreWarningPenalty",
    "RLPolicy",
    "RearApproachPenalty",
    "RewardShaping",
    "RoadEdgePenalty",
    "TrainConfig",
    "TrainingResult",
    "evaluate",
    "make_env",
    "make_wrapped_env",
    "observation_features",
    "observation_layout",
    "save_model",
    "target_lane_gaps",
    "train",
]

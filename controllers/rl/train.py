"""Training of the RL lane-change baseline (PPO or SAC) on ``RmpcLaneChange-v0`` (stable-baselines3).

:func:`train` takes a :class:`TrainConfig` (the hyperparameters and the training
distribution, with their defaults defined once, there) and writes the model with its
normalization statistics (:func:`save_model`, format in :mod:`controllers.rl.policy`), and the
statistics again as the data-only ``VecNormalize`` export next to it (``<model>_vecnormalize.json``,
:func:`controllers.rl.loading.export_normalizer`: what ``--vecnormalize`` of ``rmpc-bench`` reads).
No pickle is written.

Training distribution (the RL side; the evaluation uses the env's defaults and reward):
each episode draws the scenario (a name repeated in ``scenarios`` is drawn more often),
``road_mu`` (likewise; :data:`TRAIN_ROAD_MUS`), and the V2X warning time in :data:`TRAIN_WARNING_TIME_S`; the env's own
``randomize_scenario`` draws the obstacle distance, the fast car and the pedestrian. The
reward is the env's plus the RL-side terms of :mod:`controllers.rl.wrappers`
(:meth:`TrainConfig.shaping`):
:class:`~controllers.rl.wrappers.PreWarningPenalty` (leaving the ego lane before the warning
costs; without it PPO starts the lane change before the warning because it sees the obstacle
from the start), :class:`~controllers.rl.wrappers.ClearancePenalty` (closing within a margin of
any road user costs), :class:`~controllers.rl.wrappers.RearApproachPenalty` (cutting into
the target lane in front of a faster car closing within a time gap costs),
:class:`~controllers.rl.wrappers.RoadEdgePenalty` (the body's last half metre before a road edge
costs) and :class:`~controllers.rl.wrappers.FrictionUsePenalty` (a lateral acceleration above
0.9 of the friction limit costs).

Observation: the Dict observation goes through
:func:`~controllers.rl.features.observation_features`, then through SB3's ``VecNormalize``
(running mean/variance of the observation and of the discounted return, as SB3's
documentation recommends). The action space of the env is already the normalized
``Box(-1, 1, (1,))`` that SB3 recommends.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import platform
import shlex
import sys
import time
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from controllers.rl.common import range_text
from controllers.rl.evaluation import evaluate
from controllers.rl.features import FEATURES_VERSION, observation_layout
from controllers.rl.loading import export_normalizer
from controllers.rl.policy import STATS_MEMBER, RLPolicy
from controllers.rl.wrappers import (
    MONITOR_INFO_KEYWORDS,
    RewardShaping,
    check_choices,
    check_warning_range,
    make_env,
    make_wrapped_env,
)
from rmpc_env._optional import require
from rmpc_env.settings import in_range
from rmpc_env.spec import ROAD_MUS, SCENARIOS

__all__ = [
    "ALGORITHMS",
    "LEARNING_RATE_SCHEDULES",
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
    "TrainConfig",
    "TrainingResult",
    "normalizer_path",
    "save_model",
    "train",
]

TRAIN_SCENARIOS: tuple[str, ...] = ("normal", "aggressive", "aggressive", "unexpected")
"""Scenarios drawn per training episode: ``aggressive`` twice as often as the others."""
TRAIN_ROAD_MUS: tuple[float, ...] = (1.0, 0.5, 0.3, 0.3)
"""Road adhesion drawn per training episode: the env's ``mu`` values, ``0.3`` twice as often
(drawn independently of the scenario, so ``aggressive`` at ``mu`` 0.3 makes 1/4 of the episodes)."""
TRAIN_WARNING_TIME_S: tuple[float, float] = (0.5, 2.0)
"""Range of the V2X warning time drawn per training episode (s); the env default is 0.75 s."""
TRAIN_PREWARNING_PENALTY: float = 5.0
"""Weight of the RL-side :class:`~controllers.rl.wrappers.PreWarningPenalty` during training."""
TRAIN_CLEARANCE_PENALTY: float = 3.0
"""Weight of the RL-side :class:`~controllers.rl.wrappers.ClearancePenalty` during training (per step at contact)."""
TRAIN_CLEARANCE_MARGIN_M: float = 1.5
"""Margin of :class:`~controllers.rl.wrappers.ClearancePenalty` during training (m)."""
TRAIN_REAR_APPROACH_PENALTY: float = 3.0
"""Weight of the RL-side :class:`~controllers.rl.wrappers.RearApproachPenalty` during training (per step)."""
TRAIN_REAR_APPROACH_TIME_GAP_S: float = 3.0
"""Time gap of :class:`~controllers.rl.wrappers.RearApproachPenalty` during training (s)."""
TRAIN_PEDESTRIAN_APPROACH_PENALTY: float = 0.0
"""Weight of the RL-side :class:`~controllers.rl.wrappers.PedestrianApproachPenalty` during training (per step)."""
TRAIN_PEDESTRIAN_APPROACH_TIME_GAP_S: float = 2.0
"""Time gap of :class:`~controllers.rl.wrappers.PedestrianApproachPenalty` during training (s)."""
TRAIN_ROAD_EDGE_PENALTY: float = 3.0
"""Weight of the RL-side :class:`~controllers.rl.wrappers.RoadEdgePenalty` during training (per step at the edge)."""
TRAIN_ROAD_EDGE_MARGIN_M: float = 0.5
"""Margin of :class:`~controllers.rl.wrappers.RoadEdgePenalty` during training (m)."""
TRAIN_FRICTION_USE_PENALTY: float = 3.0
"""Weight of the RL-side :class:`~controllers.rl.wrappers.FrictionUsePenalty` during training (per step at the limit)."""
TRAIN_FRICTION_USE_THRESHOLD: float = 0.9
"""Threshold of :class:`~controllers.rl.wrappers.FrictionUsePenalty` during training (share of the friction limit)."""
TRAIN_ENV_CONFIG: Mapping[str, Any] = {"randomize_scenario": True}
"""Env configuration of training: scenario parameters drawn per episode from the env's
documented ranges (obstacle distance, warning time, fast car, pedestrian), so the policy
does not memorize one geometry. Evaluation uses the env's defaults."""

ALGORITHMS: tuple[str, ...] = ("ppo", "sac")
"""The stable-baselines3 algorithms :func:`train` trains (``TrainConfig.algorithm``)."""

LEARNING_RATE_SCHEDULES: tuple[str, ...] = ("constant", "linear")
"""``TrainConfig.learning_rate_schedule``: ``"constant"`` keeps ``learning_rate`` for the whole run,
``"linear"`` anneals it to 0 over ``total_timesteps``: each update runs at ``learning_rate`` times the share
of the run left after its rollout (stable-baselines3's ``LinearSchedule`` of the remaining progress)."""

VEC_NORMALIZE: Mapping[str, Any] = {"norm_obs": True, "norm_reward": True, "clip_obs": 10.0}
"""``VecNormalize`` options of the training envs (the evaluation env normalizes observations only)."""


@dataclass(frozen=True)
class TrainConfig:
    """Options of :func:`train` (``rmpc-train-rl`` takes the same, with ``--dashed-names``).

    :param total_timesteps: env steps summed over all envs
    :param n_envs: parallel envs (``SubprocVecEnv`` if > 1, else ``DummyVecEnv``)
    :param seed: seed of the algorithm, of the envs and of the scenario/``mu`` draws
    :param output_dir: directory of the outputs (created)
    :param scenarios: scenarios drawn per episode (default :data:`TRAIN_SCENARIOS`)
    :param road_mus: road adhesion values drawn per episode (default :data:`TRAIN_ROAD_MUS`)
    :param env_config: extra env configuration of the training and evaluation envs
        (default :data:`TRAIN_ENV_CONFIG`: scenario parameters drawn per episode); the final
        evaluation uses it too (stored as ``evaluation_env_config``)
    :param warning_time_s: range of the per-episode warning-time draw (s), ``None`` keeps
        the env's (default :data:`TRAIN_WARNING_TIME_S`)
    :param prewarning_penalty: weight of :class:`~controllers.rl.wrappers.PreWarningPenalty`
        (0 = not applied; default :data:`TRAIN_PREWARNING_PENALTY`)
    :param clearance_penalty: weight of :class:`~controllers.rl.wrappers.ClearancePenalty`
        (0 = not applied; default :data:`TRAIN_CLEARANCE_PENALTY`)
    :param clearance_margin_m: its margin (m, default :data:`TRAIN_CLEARANCE_MARGIN_M`)
    :param rear_approach_penalty: weight of :class:`~controllers.rl.wrappers.RearApproachPenalty`
        (0 = not applied; default :data:`TRAIN_REAR_APPROACH_PENALTY`)
    :param rear_approach_time_gap_s: its time gap (s, default :data:`TRAIN_REAR_APPROACH_TIME_GAP_S`)
    :param pedestrian_approach_penalty: weight of :class:`~controllers.rl.wrappers.PedestrianApproachPenalty`
        (0 = not applied; default :data:`TRAIN_PEDESTRIAN_APPROACH_PENALTY`)
    :param pedestrian_approach_time_gap_s: its time gap (s, default :data:`TRAIN_PEDESTRIAN_APPROACH_TIME_GAP_S`)
    :param road_edge_penalty: weight of :class:`~controllers.rl.wrappers.RoadEdgePenalty`
        (0 = not applied; default :data:`TRAIN_ROAD_EDGE_PENALTY`)
    :param road_edge_margin_m: its margin (m, default :data:`TRAIN_ROAD_EDGE_MARGIN_M`)
    :param friction_use_penalty: weight of :class:`~controllers.rl.wrappers.FrictionUsePenalty`
        (0 = not applied; default :data:`TRAIN_FRICTION_USE_PENALTY`)
    :param friction_use_threshold: its threshold (share of the friction limit, default
        :data:`TRAIN_FRICTION_USE_THRESHOLD`)
    :param algorithm: ``"ppo"`` or ``"sac"`` (:data:`ALGORITHMS`); the fields below marked
        PPO or SAC apply to that algorithm only
    :param n_steps: PPO rollout length per env between updates
    :param batch_size: minibatch size (PPO and SAC)
    :param n_epochs: PPO epochs per update
    :param learning_rate: Adam learning rate (PPO and SAC), at the start of the run
    :param learning_rate_schedule: ``"constant"`` or ``"linear"`` (to 0 at the end of the run,
        :data:`LEARNING_RATE_SCHEDULES`)
    :param gamma: discount factor (also of ``VecNormalize``'s return statistics)
    :param gae_lambda: PPO GAE lambda
    :param clip_range: PPO clipping parameter
    :param ent_coef: PPO entropy coefficient (SAC tunes its own, ``"auto"``)
    :param buffer_size: SAC replay buffer size (transitions)
    :param learning_starts: SAC transitions collected before the first update
    :param tau: SAC target-network soft-update coefficient
    :param train_freq: SAC env steps (per env) between updates
    :param gradient_steps: SAC gradient steps per update
    :param net_arch: hidden layer sizes of both the policy and the value (PPO) or Q (SAC) MLPs
    :param eval_freq: env steps (summed over envs) between evaluations; 0 disables
    :param n_eval_episodes: episodes per evaluation (drawn like training, other seeds)
    :param checkpoint_freq: env steps (summed over envs) between checkpoints; 0 disables
    :param tensorboard: write TensorBoard logs in ``output_dir/tb``
    :param progress_bar: show a tqdm progress bar
    :param final_eval_episodes: if > 0, evaluate the final policy on that many episodes of
        every (scenario, mu) pair, with ``env_config``, and store the rates in ``rl_ppo.json``
    :param verbose: SB3 verbosity (0, 1, 2)
    :raises ValueError: a value out of range (naming the option)
    """

    total_timesteps: int = 2_000_000
    n_envs: int = 2
    seed: int = 0
    output_dir: str | os.PathLike = "runs/rl-ppo"
    scenarios: tuple[str, ...] = TRAIN_SCENARIOS
    road_mus: tuple[float, ...] = TRAIN_ROAD_MUS
    env_config: Mapping[str, Any] | None = field(default_factory=lambda: dict(TRAIN_ENV_CONFIG))
    warning_time_s: tuple[float, float] | None = TRAIN_WARNING_TIME_S
    prewarning_penalty: float = TRAIN_PREWARNING_PENALTY
    clearance_penalty: float = TRAIN_CLEARANCE_PENALTY
    clearance_margin_m: float = TRAIN_CLEARANCE_MARGIN_M
    rear_approach_penalty: float = TRAIN_REAR_APPROACH_PENALTY
    rear_approach_time_gap_s: float = TRAIN_REAR_APPROACH_TIME_GAP_S
    pedestrian_approach_penalty: float = TRAIN_PEDESTRIAN_APPROACH_PENALTY
    pedestrian_approach_time_gap_s: float = TRAIN_PEDESTRIAN_APPROACH_TIME_GAP_S
    road_edge_penalty: float = TRAIN_ROAD_EDGE_PENALTY
    road_edge_margin_m: float = TRAIN_ROAD_EDGE_MARGIN_M
    friction_use_penalty: float = TRAIN_FRICTION_USE_PENALTY
    friction_use_threshold: float = TRAIN_FRICTION_USE_THRESHOLD
    algorithm: str = "ppo"
    n_steps: int = 1024
    batch_size: int = 256
    n_epochs: int = 10
    learning_rate: float = 3e-4
    learning_rate_schedule: str = "constant"
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.005
    buffer_size: int = 300_000
    learning_starts: int = 10_000
    tau: float = 0.005
    train_freq: int = 1
    gradient_steps: int = 1
    net_arch: tuple[int, ...] = (64, 64)
    eval_freq: int = 50_000
    n_eval_episodes: int = 30
    checkpoint_freq: int = 100_000
    tensorboard: bool = False
    progress_bar: bool = True
    final_eval_episodes: int = 0
    verbose: int = 0

    def __post_init__(self) -> None:
        scenarios, road_mus = check_choices(self.scenarios, self.road_mus)
        object.__setattr__(self, "scenarios", scenarios)
        object.__setattr__(self, "road_mus", road_mus)
        object.__setattr__(self, "warning_time_s", check_warning_range(self.warning_time_s))
        object.__setattr__(self, "net_arch", tuple(self.net_arch))
        for name, choices in (("algorithm", ALGORITHMS), ("learning_rate_schedule", LEARNING_RATE_SCHEDULES)):
            if getattr(self, name) not in choices:
                raise ValueError(f"{name} must be one of {', '.join(choices)}, got {getattr(self, name)!r}")
        positive: tuple[str, ...] = ("total_timesteps", "n_envs", "n_steps", "batch_size", "n_epochs")
        positive += ("buffer_size", "train_freq", "gradient_steps")
        for name in positive:
            value = getattr(self, name)
            if int(value) != value or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        for name in ("eval_freq", "checkpoint_freq", "final_eval_episodes", "learning_starts"):
            value = getattr(self, name)
            if int(value) != value or value < 0:
                raise ValueError(f"{name} must be an integer >= 0, got {value!r}")
        for name, lo, hi, lo_open in (
            ("learning_rate", 0.0, math.inf, True),
            ("gamma", 0.0, 1.0, True),
            ("gae_lambda", 0.0, 1.0, False),
            ("clip_range", 0.0, math.inf, True),
            ("ent_coef", 0.0, math.inf, False),
            ("tau", 0.0, 1.0, True),
        ):
            value = getattr(self, name)
            number = isinstance(value, (int, float)) and not isinstance(value, bool)
            if not number or not in_range(value, lo, hi, lo_open):
                raise ValueError(f"{name} must be a finite number {range_text(lo, hi, lo_open)}, got {value!r}")
        if self.env_config is not None and not isinstance(self.env_config, Mapping):
            raise ValueError(f"env_config must be a mapping of env config keys, got {self.env_config!r}")
        if not self.net_arch or any(int(h) < 1 for h in self.net_arch):
            raise ValueError(f"net_arch must be a non-empty list of positive layer sizes, got {list(self.net_arch)!r}")
        self.shaping()  # refuses a bad weight, margin, time gap or threshold

    def shaping(self) -> RewardShaping:
        """The RL-side reward terms of this configuration (its fields of the same names)."""
        return RewardShaping(**{f.name: getattr(self, f.name) for f in dataclasses.fields(RewardShaping)})

    def env_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of :func:`~controllers.rl.wrappers.make_wrapped_env` (without the seed)."""
        return {
            "scenarios": self.scenarios,
            "road_mus": self.road_mus,
            "env_config": dict(self.env_config or {}),
            "warning_time_s": self.warning_time_s,
            "shaping": self.shaping(),
        }

    def algorithm_kwargs(self) -> dict[str, Any]:
        """The hyperparameters of :attr:`algorithm`, as keyword arguments of ``stable_baselines3.PPO`` or ``SAC``
        (and stored in the metadata)."""
        shared = {"batch_size": self.batch_size, "learning_rate": self.learning_rate, "gamma": self.gamma}
        if self.algorithm == "sac":
            return {
                **shared,
                "buffer_size": self.buffer_size,
                "learning_starts": self.learning_starts,
                "tau": self.tau,
                "train_freq": self.train_freq,
                "gradient_steps": self.gradient_steps,
            }
        return {
            **shared,
            "n_steps": self.n_steps,
            "n_epochs": self.n_epochs,
            "gae_lambda": self.gae_lambda,
            "clip_range": self.clip_range,
            "ent_coef": self.ent_coef,
        }

    def learning_rate_argument(self) -> Any:
        """The ``learning_rate`` argument of the algorithm: the float, or a ``LinearSchedule`` of it down to 0."""
        if self.learning_rate_schedule == "constant":
            return self.learning_rate
        from stable_baselines3.common.utils import LinearSchedule

        return LinearSchedule(start=self.learning_rate, end=0.0, end_fraction=1.0)

    def policy_kwargs(self) -> dict[str, Any]:
        """``policy_kwargs`` of the algorithm: :attr:`net_arch` for the actor and the critic."""
        critic = "qf" if self.algorithm == "sac" else "vf"
        return {"net_arch": {"pi": list(self.net_arch), critic: list(self.net_arch)}}

    @property
    def model_name(self) -> str:
        """Stem of the saved model and metadata files: ``rl_ppo`` or ``rl_sac``."""
        return f"rl_{self.algorithm}"


def _normalization_stats(vec_normalize) -> dict[str, Any]:
    rms = vec_normalize.obs_rms
    return {
        "obs_mean": np.asarray(rms.mean, dtype=float).tolist(),
        "obs_var": np.asarray(rms.var, dtype=float).tolist(),
        "clip_obs": float(vec_normalize.clip_obs),
        "epsilon": float(vec_normalize.epsilon),
        "norm_obs": bool(vec_normalize.norm_obs),
    }


def _embed_stats(zip_path: Path, stats: Mapping[str, Any]) -> None:
    with zipfile.ZipFile(zip_path, "a") as archive:
        if STATS_MEMBER in archive.namelist():  # never happens for a fresh SB3 save
            raise ValueError(f"{zip_path} already holds {STATS_MEMBER}")
        archive.writestr(STATS_MEMBER, json.dumps(stats))


def normalizer_path(model_path: str | os.PathLike) -> Path:
    """The data-only ``VecNormalize`` export :func:`save_model` writes next to ``model_path``: ``<stem>_vecnormalize.json``."""
    model_path = Path(model_path)
    return model_path.with_name(f"{model_path.stem}_vecnormalize.json")


def save_model(model, vec_normalize, dict_space: gym.spaces.Dict, path: str | os.PathLike) -> Path:
    """Save a PPO or SAC model with its ``VecNormalize`` statistics in one ``.zip`` (and in :func:`normalizer_path`).

    :param model: the trained ``stable_baselines3.PPO`` or ``SAC``
    :param vec_normalize: the training ``VecNormalize`` wrapper
    :param dict_space: the env's Dict observation space (its layout is stored)
    :param path: destination, ``.zip`` appended if missing
    :return: the written path
    """
    path = Path(path)
    if path.suffix != ".zip":
        path = path.with_name(path.name + ".zip")
    path.parent.mkdir(parents=True, exist_ok=True)
    model.save(path)
    stats = {"features_version": FEATURES_VERSION, "observation_layout": observation_layout(dict_space)}
    stats.update(_normalization_stats(vec_normalize))
    _embed_stats(path, stats)
    export_normalizer(vec_normalize, normalizer_path(path))
    return path


def _stats_callbacks(dict_space: gym.spaces.Dict):
    """SB3 callbacks that add the normalization statistics to best models and checkpoints."""
    from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback

    layout = {"features_version": FEATURES_VERSION, "observation_layout": observation_layout(dict_space)}

    class EmbedStatsOnNewBest(BaseCallback):
        """Called by ``EvalCallback`` right after it saved ``best_model.zip``."""

        def __init__(self, best_path: Path) -> None:
            super().__init__()
            self.best_path = best_path

        def _on_step(self) -> bool:
            _embed_stats(self.best_path, {**layout, **_normalization_stats(self.model.get_vec_normalize_env())})
            return True

    class CheckpointWithStats(CheckpointCallback):
        """``CheckpointCallback`` whose checkpoints carry the normalization statistics."""

        def _on_step(self) -> bool:
            result = super()._on_step()
            if self.n_calls % self.save_freq == 0:
                path = Path(self._checkpoint_path(extension="zip"))
                _embed_stats(path, {**layout, **_normalization_stats(self.model.get_vec_normalize_env())})
            return result

    return EmbedStatsOnNewBest, CheckpointWithStats


def _progress_bar_callback():
    """A tqdm progress bar over the timesteps (SB3's own needs ``rich``, not a dependency)."""
    from stable_baselines3.common.callbacks import BaseCallback
    from tqdm.auto import tqdm

    class ProgressBar(BaseCallback):
        def _on_training_start(self) -> None:
            self.pbar = tqdm(
                total=self.locals["total_timesteps"] - self.model.num_timesteps, unit="step", smoothing=0.05, mininterval=1.0
            )

        def _on_step(self) -> bool:
            self.pbar.update(self.training_env.num_envs)
            return True

        def _on_training_end(self) -> None:
            self.pbar.refresh()
            self.pbar.close()

    return ProgressBar()


def _library_versions() -> dict[str, str]:
    import highway_env
    import stable_baselines3
    import torch

    return {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "gymnasium": gym.__version__,
        "highway-env": getattr(highway_env, "__version__", "unknown"),
        "stable-baselines3": stable_baselines3.__version__,
        "torch": torch.__version__,
    }


@dataclass
class TrainingResult:
    """What :func:`train` produced.

    :param model: the trained ``stable_baselines3.PPO`` or ``SAC``
    :param vec_normalize: the training ``VecNormalize`` (closed envs, statistics kept)
    :param path: the saved ``rl_ppo.zip`` or ``rl_sac.zip``
    :param metadata: the content of ``rl_ppo.json`` or ``rl_sac.json``
    """

    model: Any
    vec_normalize: Any
    path: Path
    metadata: dict[str, Any]


def train(config: TrainConfig | None = None, *, command: str | None = None, **options: Any) -> TrainingResult:
    """Train PPO or SAC on ``RmpcLaneChange-v0`` and save the policy.

    Writes in ``config.output_dir``: ``rl_<algorithm>.zip`` (final model with its normalization
    statistics), ``rl_<algorithm>.json`` (command, seed, timesteps, hyperparameters, library
    versions, training time, throughput, evaluation), ``best/best_model.zip`` and
    ``eval/evaluations.npz`` (``EvalCallback``), ``checkpoints/`` (``CheckpointCallback``)
    and, with ``tensorboard``, ``tb/``.

    :param config: the options (default :class:`TrainConfig`)
    :param command: command line to record (default: this process's ``sys.argv``)
    :param options: :class:`TrainConfig` fields overriding ``config`` (e.g. ``total_timesteps=10_000``)
    :raises MissingExtraError: torch, stable-baselines3 (or, with ``tensorboard``, tensorboard) is not
        installed (the ``rl`` extra)
    :raises ValueError: an unknown option or a value out of range
    """
    require("torch", "rl", "training the RL baseline")
    require("stable_baselines3", "rl", "training the RL baseline")
    import torch
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import CallbackList, EvalCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

    config = config or TrainConfig()
    if options:
        valid = {f.name for f in dataclasses.fields(TrainConfig)}
        unknown = sorted(set(options) - valid)
        if unknown:
            raise ValueError(f"unknown training option(s) {unknown}; valid: {', '.join(sorted(valid))}")
        config = dataclasses.replace(config, **options)
    cfg = config
    if cfg.tensorboard:
        require("tensorboard", "rl", "TensorBoard logging (tensorboard=True, --tensorboard)")
    output_dir = Path(cfg.output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)  # a 2x64 MLP gains nothing from threads; envs need the cores

    # make_vec_env wraps each env in Monitor (outermost, so it records the shaped reward and
    # is_success) and seeds sub-env i with seed + i at its first reset.
    env_kwargs = cfg.env_kwargs()
    venv = make_vec_env(
        partial(make_wrapped_env, **env_kwargs),
        n_envs=cfg.n_envs,
        seed=cfg.seed,
        vec_env_cls=SubprocVecEnv if cfg.n_envs > 1 else DummyVecEnv,
        monitor_kwargs={"info_keywords": MONITOR_INFO_KEYWORDS},
    )
    dict_space = venv.get_attr("dict_space", indices=0)[0]
    venv = VecNormalize(venv, gamma=cfg.gamma, **VEC_NORMALIZE)

    algorithm_class = SAC if cfg.algorithm == "sac" else PPO
    model = algorithm_class(
        "MlpPolicy",
        venv,
        **{**cfg.algorithm_kwargs(), "learning_rate": cfg.learning_rate_argument()},
        policy_kwargs=cfg.policy_kwargs(),
        tensorboard_log=str(output_dir / "tb") if cfg.tensorboard else None,
        seed=cfg.seed,
        device="cpu",
        verbose=cfg.verbose,
    )

    callbacks: list[Any] = []
    eval_venv: VecNormalize | None = None
    EmbedStatsOnNewBest, CheckpointWithStats = _stats_callbacks(dict_space)
    if cfg.eval_freq > 0:
        eval_seed = cfg.seed + 10_000_000
        eval_base = DummyVecEnv([make_env(eval_seed, **env_kwargs)])
        eval_base.seed(eval_seed)
        eval_venv = VecNormalize(
            eval_base, training=False, norm_obs=True, norm_reward=False, clip_obs=VEC_NORMALIZE["clip_obs"], gamma=cfg.gamma
        )
        best_dir = output_dir / "best"
        callbacks.append(
            EvalCallback(
                eval_venv,
                n_eval_episodes=cfg.n_eval_episodes,
                eval_freq=max(cfg.eval_freq // cfg.n_envs, 1),
                best_model_save_path=str(best_dir),
                log_path=str(output_dir / "eval"),
                deterministic=True,
                callback_on_new_best=EmbedStatsOnNewBest(best_dir / "best_model.zip"),
                verbose=cfg.verbose,
            )
        )
    if cfg.checkpoint_freq > 0:
        callbacks.append(
            CheckpointWithStats(
                save_freq=max(cfg.checkpoint_freq // cfg.n_envs, 1),
                save_path=str(output_dir / "checkpoints"),
                name_prefix=cfg.model_name,
            )
        )
    if cfg.progress_bar:
        callbacks.append(_progress_bar_callback())

    start = time.perf_counter()
    try:
        model.learn(total_timesteps=cfg.total_timesteps, callback=CallbackList(callbacks), tb_log_name=cfg.algorithm)
    finally:
        training_time_s = time.perf_counter() - start
        venv.close()
        if eval_venv is not None:
            eval_venv.close()
    model_path = save_model(model, venv, dict_space, output_dir / f"{cfg.model_name}.zip")

    metadata: dict[str, Any] = {
        "command": command if command is not None else shlex.join([Path(sys.argv[0]).name, *sys.argv[1:]]),
        "algorithm": cfg.algorithm,
        "seed": cfg.seed,
        "total_timesteps": int(model.num_timesteps),
        "n_envs": cfg.n_envs,
        "scenarios": list(cfg.scenarios),
        "road_mus": list(cfg.road_mus),
        "env_config": dict(cfg.env_config or {}),
        "warning_time_s": list(cfg.warning_time_s) if cfg.warning_time_s is not None else None,
        **dataclasses.asdict(cfg.shaping()),
        "hyperparameters": {
            **cfg.algorithm_kwargs(),
            "learning_rate_schedule": cfg.learning_rate_schedule,
            "net_arch": list(cfg.net_arch),
            "vec_normalize": dict(VEC_NORMALIZE),
        },
        "training_time_s": round(training_time_s, 1),
        "steps_per_s": round(model.num_timesteps / training_time_s, 1),
        "library_versions": _library_versions(),
        "machine": {"cpu_count": os.cpu_count(), "platform": platform.platform()},
    }
    if cfg.final_eval_episodes > 0:
        policy = RLPolicy(model_path)
        metadata["evaluation_env_config"] = dict(cfg.env_config or {})
        metadata["evaluation"] = evaluate(
            policy,
            scenarios=SCENARIOS,
            road_mus=ROAD_MUS,
            n_episodes=cfg.final_eval_episodes,
            seed=cfg.seed + 20_000_000,
            env_config=metadata["evaluation_env_config"],
        )
    (output_dir / f"{cfg.model_name}.json").write_text(json.dumps(metadata, indent=2) + "\n")
    return TrainingResult(model=model, vec_normalize=venv, path=model_path, metadata=metadata)

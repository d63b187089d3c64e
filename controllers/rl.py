"""RL lane-change baseline: stable-baselines3 PPO on ``RmpcLaneChange-v0``.

- :func:`train` (console script ``rmpc-train-rl``, :func:`main`) trains PPO with the
  scenario and the road adhesion ``road_mu`` drawn per episode, vectorized envs, periodic
  evaluation, checkpoints, a progress bar and optional TensorBoard logs.
- :class:`RLPolicy` (``controllers.make("rl-ppo", path=...)``) acts on the env's Dict
  observation with the same interface as the RMPC policies.
- :func:`evaluate` measures success, collision, off-road and input-limit rates per
  scenario and ``mu``.

Training distribution (the RL side; the evaluation uses the env's defaults and reward):
each episode draws the scenario (a name repeated in ``scenarios`` is drawn more often),
``road_mu``, and the V2X warning time in :data:`TRAIN_WARNING_TIME_S`; the env's own
``randomize_scenario`` draws the obstacle distance, the fast car and the pedestrian. The
reward is the env's plus :class:`PreWarningPenalty` (leaving the ego lane before the
warning costs), without which PPO learns to start the lane change before the warning
because it sees the obstacle from the start.

Observation: the Dict observation goes through :func:`observation_features` (the
flattened Dict without the absolute longitudinal position ``ego.x``, which grows without
bound and says nothing about the manoeuvre), then through SB3's ``VecNormalize`` (running
mean/variance of the observation and of the discounted return, as SB3's documentation
recommends for PPO). The action space of the env is already the normalized
``Box(-1, 1, (1,))`` that SB3 recommends.

File format: a model file is SB3's own PPO ``.zip`` with one extra member,
``rmpc_rl.json``, that holds the ``VecNormalize`` observation statistics and the layout of
the Dict observation the policy was trained on, so a single file carries everything the
policy needs (SB3 ignores the extra member when it loads the zip).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import sys
import time
import zipfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

__all__ = [
    "DEFAULT_MODEL_PATH",
    "ENV_ID",
    "ROAD_MUS",
    "SCENARIOS",
    "EpisodeSampler",
    "FeatureObservation",
    "PreWarningPenalty",
    "RLPolicy",
    "TrainingResult",
    "evaluate",
    "main",
    "make_env",
    "observation_features",
    "save_model",
    "train",
]

ENV_ID = "RmpcLaneChange-v0"
SCENARIOS: tuple[str, ...] = ("normal", "aggressive", "unexpected")
ROAD_MUS: tuple[float, ...] = (1.0, 0.5, 0.3)
DEFAULT_MODEL_PATH = Path(__file__).resolve().parent / "policies" / "rl_ppo.zip"
"""The shipped policy (trained with the command recorded in ``rl_ppo.json`` next to it)."""

STATS_MEMBER = "rmpc_rl.json"
"""Name of the zip member holding the normalization statistics and observation layout."""
FEATURES_VERSION = 1
OBS_KEYS: tuple[str, ...] = ("ego", "objects", "road", "v2x")
TRAIN_WARNING_TIME_S: tuple[float, float] = (0.5, 2.0)
"""Range of the V2X warning time drawn per training episode (s); the env default is 0.75 s."""
TRAIN_PREWARNING_PENALTY: float = 5.0
"""Weight of the RL-side :class:`PreWarningPenalty` during training."""
TRAIN_ENV_CONFIG: dict[str, Any] = {"randomize_scenario": True}
"""Env configuration of training: scenario parameters drawn per episode from the env's
documented ranges (obstacle distance, warning time, fast car, pedestrian), so the policy
does not memorize one geometry. Evaluation uses the env's defaults."""


# --------------------------------------------------------------------------- observation


def observation_features(obs: Mapping[str, np.ndarray]) -> np.ndarray:
    """Flatten the env's Dict observation into the policy's feature vector.

    Keeps every entry except ``ego.x`` (absolute longitudinal position, m): ``ego[1:]``,
    ``objects`` row by row, ``road``, ``v2x``. Leading batch dimensions are kept.

    :param obs: Dict observation with keys ``ego`` (..., 7), ``objects`` (..., N, 8),
        ``road`` (..., L + 2), ``v2x`` (..., 3)
    :return: float32 array (..., 6 + 8 N + L + 2 + 3)
    """
    missing = [key for key in OBS_KEYS if key not in obs]
    if missing:
        raise ValueError(f"observation lacks key(s) {missing}; expected keys {list(OBS_KEYS)}")
    ego = np.asarray(obs["ego"], dtype=np.float32)
    objects = np.asarray(obs["objects"], dtype=np.float32)
    batch = ego.shape[:-1]
    parts = [
        ego[..., 1:],
        objects.reshape(batch + (-1,)),
        np.asarray(obs["road"], dtype=np.float32),
        np.asarray(obs["v2x"], dtype=np.float32),
    ]
    return np.concatenate(parts, axis=-1)


def observation_layout(space: gym.spaces.Dict) -> dict[str, list[int]]:
    """Shapes of the Dict observation space, as stored with a model: ``{key: shape}``."""
    return {key: list(space[key].shape) for key in OBS_KEYS}


def _features_space(space: gym.spaces.Dict) -> gym.spaces.Box:
    low = observation_features({key: space[key].low for key in OBS_KEYS})
    high = observation_features({key: space[key].high for key in OBS_KEYS})
    return gym.spaces.Box(low=low, high=high, dtype=np.float32)


class FeatureObservation(gym.ObservationWrapper):
    """Replace the Dict observation by :func:`observation_features` (a float32 ``Box``)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        if not isinstance(env.observation_space, gym.spaces.Dict):
            raise ValueError(f"FeatureObservation needs a Dict observation space, got {env.observation_space}")
        self.dict_space = env.observation_space
        self.observation_space = _features_space(env.observation_space)

    def observation(self, observation: Mapping[str, np.ndarray]) -> np.ndarray:
        return observation_features(observation)


# --------------------------------------------------------------------------- episode sampling


def _check_choices(scenarios: Sequence[str], road_mus: Sequence[float]) -> tuple[tuple[str, ...], tuple[float, ...]]:
    scenarios = tuple(scenarios)
    road_mus = tuple(float(mu) for mu in road_mus)
    if not scenarios:
        raise ValueError(f"scenarios must not be empty; valid: {', '.join(SCENARIOS)}")
    for scenario in scenarios:
        if scenario not in SCENARIOS:
            raise ValueError(f"unknown scenario {scenario!r}; valid: {', '.join(SCENARIOS)}")
    if not road_mus:
        raise ValueError("road_mus must not be empty; give values in (0, 1.2]")
    for mu in road_mus:
        if not (np.isfinite(mu) and 0.0 < mu <= 1.2):
            raise ValueError(f"road_mu must be in (0, 1.2] (the env's range), got {mu!r}")
    return scenarios, road_mus


def _check_warning_range(warning_time_s: Sequence[float] | None) -> tuple[float, float] | None:
    if warning_time_s is None:
        return None
    try:
        low, high = (float(v) for v in warning_time_s)
    except (TypeError, ValueError):
        raise ValueError(f"warning_time_s must be None or a (low, high) pair of times (s), got {warning_time_s!r}") from None
    if not (np.isfinite(low) and np.isfinite(high) and 0.0 <= low <= high <= 600.0):
        raise ValueError(f"warning_time_s must satisfy 0 <= low <= high <= 600 s, got {warning_time_s!r}")
    return low, high


class EpisodeSampler(gym.Wrapper):
    """Draw the scenario, ``road_mu`` and (optionally) the V2X warning time of each episode.

    The draw uses the wrapper's own generator, seeded by ``seed`` at construction and
    re-seeded whenever ``reset(seed=...)`` is called, so a seeded run is reproducible.
    The chosen values are passed to the env as ``options={"config": {...}}`` (highway-env
    style); the warning time as ``scenario_params={"warning_time_s": ...}``. Drawing the
    warning time over a wider range than the env's own randomization (0.5-1 s) makes the
    policy wait for the warning instead of anticipating a fixed instant. On the last step
    of an episode ``info["is_success"]`` is set (a lane change completed and neither a
    collision nor leaving the road), which SB3's ``EvalCallback`` reports as the success
    rate.

    :param env: an ``RmpcLaneChange-v0`` env
    :param scenarios: scenarios drawn uniformly (repeat a name to draw it more often)
    :param road_mus: road adhesion values drawn uniformly
    :param warning_time_s: ``(low, high)`` range of the uniform warning-time draw (s), or
        ``None`` to keep the env's own
    :param seed: seed of the draw
    """

    def __init__(
        self,
        env: gym.Env,
        scenarios: Sequence[str] = SCENARIOS,
        road_mus: Sequence[float] = ROAD_MUS,
        warning_time_s: tuple[float, float] | None = None,
        seed: int | None = None,
    ) -> None:
        super().__init__(env)
        self.scenarios, self.road_mus = _check_choices(scenarios, road_mus)
        self.warning_time_s = _check_warning_range(warning_time_s)
        self._rng = np.random.default_rng(seed)
        self._completed = False
        self._failed = False

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        config: dict[str, Any] = {
            "scenario": self.scenarios[self._rng.integers(len(self.scenarios))],
            "road_mu": self.road_mus[self._rng.integers(len(self.road_mus))],
        }
        if self.warning_time_s is not None:
            config["scenario_params"] = {"warning_time_s": float(self._rng.uniform(*self.warning_time_s))}
        options = dict(options or {})
        options["config"] = {**config, **options.get("config", {})}
        self._completed = self._failed = False
        return self.env.reset(seed=seed, options=options)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._completed |= bool(info.get("lane_change_completed", False))
        self._failed |= bool(info.get("crashed", False)) or bool(info.get("offroad", False))
        if terminated or truncated:
            info = dict(info)
            info["is_success"] = self._completed and not self._failed
        return obs, reward, terminated, truncated, info


class PreWarningPenalty(gym.Wrapper):
    """RL-side reward term: hold the ego lane until the V2X warning.

    Subtracts ``weight * min(|y - y_0| / w, 1)`` from the reward at every step before the
    warning, with ``y_0`` the ego's lateral position at reset (its lane centre) and ``w``
    the lane width (from ``obs["road"]``). Why: the obstacle is inside the perception
    range from the start, and the env's own pre-warning term (``lane_reward * (1 -
    |y - y_ref| / w)``, 0.6 per lane width) is far smaller than what an early start earns
    after the warning, so PPO learns to start the lane change ~0.5 s *before* the V2X
    warning. The task is a V2X-triggered lane change, so training adds this term; the
    evaluation uses the env's reward and metrics unchanged. The term is in
    ``info["prewarning_penalty"]``.

    :param env: an env with the ``RmpcLaneChange-v0`` Dict observation
    :param weight: penalty per step for one lane width of deviation (>= 0)
    """

    def __init__(self, env: gym.Env, weight: float = 5.0) -> None:
        super().__init__(env)
        if not (np.isfinite(weight) and weight >= 0.0):
            raise ValueError(f"prewarning penalty weight must be finite and >= 0, got {weight!r}")
        self.weight = float(weight)
        self._y0 = 0.0
        self._lane_width = 1.0

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._y0 = float(obs["ego"][1])
        road = np.asarray(obs["road"], dtype=float)
        self._lane_width = float(road[1] - road[0]) if road.size > 3 and road[1] > road[0] else 1.0
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        penalty = 0.0
        if obs["v2x"][0] < 0.5:
            penalty = self.weight * min(abs(float(obs["ego"][1]) - self._y0) / self._lane_width, 1.0)
        info = dict(info)
        info["prewarning_penalty"] = penalty
        return obs, float(reward) - penalty, terminated, truncated, info


def make_env(
    seed: int,
    scenarios: Sequence[str] = SCENARIOS,
    road_mus: Sequence[float] = ROAD_MUS,
    env_config: Mapping[str, Any] | None = None,
    warning_time_s: tuple[float, float] | None = None,
    prewarning_penalty: float = 0.0,
) -> Callable[[], gym.Env]:
    """Factory of one training env: ``RmpcLaneChange-v0`` -> :class:`EpisodeSampler` ->
    (:class:`PreWarningPenalty`) -> :class:`FeatureObservation` -> SB3 ``Monitor``.
    Picklable (for ``SubprocVecEnv``).

    :param seed: seed of the episode draws (the env itself is seeded by the VecEnv)
    :param env_config: extra env configuration (the scenario and ``road_mu`` are drawn)
    :param warning_time_s: range of the warning-time draw (s), see :class:`EpisodeSampler`
    :param prewarning_penalty: weight of :class:`PreWarningPenalty`, 0 = not applied
    """
    _check_choices(scenarios, road_mus)
    if not (np.isfinite(prewarning_penalty) and prewarning_penalty >= 0.0):
        raise ValueError(f"prewarning_penalty must be finite and >= 0, got {prewarning_penalty!r}")
    return _EnvFactory(
        seed,
        tuple(scenarios),
        tuple(road_mus),
        dict(env_config or {}),
        _check_warning_range(warning_time_s),
        float(prewarning_penalty),
    )


class _EnvFactory:
    def __init__(
        self,
        seed: int,
        scenarios: tuple[str, ...],
        road_mus: tuple[float, ...],
        env_config: dict,
        warning_time_s: tuple[float, float] | None,
        prewarning_penalty: float,
    ) -> None:
        self.seed, self.scenarios, self.road_mus, self.env_config = seed, scenarios, road_mus, env_config
        self.warning_time_s, self.prewarning_penalty = warning_time_s, prewarning_penalty

    def __call__(self) -> gym.Env:
        from stable_baselines3.common.monitor import Monitor

        import rmpc_env  # noqa: F401  (registers RmpcLaneChange-v0)

        env = gym.make(ENV_ID, config=self.env_config) if self.env_config else gym.make(ENV_ID)
        env = EpisodeSampler(env, self.scenarios, self.road_mus, self.warning_time_s, seed=self.seed)
        if self.prewarning_penalty > 0.0:
            env = PreWarningPenalty(env, self.prewarning_penalty)
        env = FeatureObservation(env)
        return Monitor(env, info_keywords=("is_success",))


# --------------------------------------------------------------------------- saving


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


def save_model(model, vec_normalize, dict_space: gym.spaces.Dict, path: str | os.PathLike) -> Path:
    """Save a PPO model with its ``VecNormalize`` statistics in one ``.zip``.

    :param model: the trained ``stable_baselines3.PPO``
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


# --------------------------------------------------------------------------- training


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

    :param model: the trained ``stable_baselines3.PPO``
    :param vec_normalize: the training ``VecNormalize`` (closed envs, statistics kept)
    :param path: the saved ``rl_ppo.zip``
    :param metadata: the content of ``rl_ppo.json``
    """

    model: Any
    vec_normalize: Any
    path: Path
    metadata: dict[str, Any]


def train(
    total_timesteps: int = 300_000,
    n_envs: int = 2,
    seed: int = 0,
    output_dir: str | os.PathLike = "runs/rl-ppo",
    scenarios: Sequence[str] = SCENARIOS,
    road_mus: Sequence[float] = ROAD_MUS,
    env_config: Mapping[str, Any] | None = TRAIN_ENV_CONFIG,
    warning_time_s: tuple[float, float] | None = TRAIN_WARNING_TIME_S,
    prewarning_penalty: float = TRAIN_PREWARNING_PENALTY,
    n_steps: int = 1024,
    batch_size: int = 256,
    n_epochs: int = 10,
    learning_rate: float = 3e-4,
    gamma: float = 0.99,
    gae_lambda: float = 0.95,
    clip_range: float = 0.2,
    ent_coef: float = 0.0,
    net_arch: Sequence[int] = (64, 64),
    eval_freq: int = 20_000,
    n_eval_episodes: int = 18,
    checkpoint_freq: int = 50_000,
    tensorboard: bool = False,
    progress_bar: bool = True,
    final_eval_episodes: int = 0,
    command: str | None = None,
    verbose: int = 0,
) -> TrainingResult:
    """Train PPO on ``RmpcLaneChange-v0`` and save the policy.

    Writes in ``output_dir``: ``rl_ppo.zip`` (final model with its normalization
    statistics), ``rl_ppo.json`` (command, seed, timesteps, hyperparameters, library
    versions, training time, throughput, evaluation), ``best/best_model.zip`` and
    ``eval/evaluations.npz`` (``EvalCallback``), ``checkpoints/`` (``CheckpointCallback``)
    and, with ``tensorboard``, ``tb/``.

    :param total_timesteps: env steps summed over all envs
    :param n_envs: parallel envs (``SubprocVecEnv`` if > 1, else ``DummyVecEnv``)
    :param seed: seed of PPO, of the envs and of the scenario/``mu`` draws
    :param output_dir: directory of the outputs (created)
    :param scenarios: scenarios drawn per episode
    :param road_mus: road adhesion values drawn per episode
    :param env_config: extra env configuration of the training and evaluation envs
        (default :data:`TRAIN_ENV_CONFIG`); the final evaluation uses the env's defaults
    :param warning_time_s: range of the per-episode warning-time draw (s), ``None`` keeps
        the env's (default :data:`TRAIN_WARNING_TIME_S`)
    :param prewarning_penalty: weight of :class:`PreWarningPenalty` (0 = env reward only;
        default :data:`TRAIN_PREWARNING_PENALTY`)
    :param n_steps: rollout length per env between updates
    :param net_arch: hidden layer sizes of both the policy and the value MLP
    :param eval_freq: env steps (summed over envs) between evaluations; 0 disables
    :param n_eval_episodes: episodes per evaluation (drawn like training, other seeds)
    :param checkpoint_freq: env steps (summed over envs) between checkpoints; 0 disables
    :param tensorboard: write TensorBoard logs in ``output_dir/tb``
    :param progress_bar: show a tqdm progress bar
    :param final_eval_episodes: if > 0, evaluate the final policy on that many episodes of
        every (scenario, mu) pair and store the rates in ``rl_ppo.json``
    :param command: command line to record (default: this process's ``sys.argv``)
    :param verbose: SB3 verbosity (0, 1, 2)
    """
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import CallbackList, EvalCallback
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

    scenarios, road_mus = _check_choices(scenarios, road_mus)
    for name, value in (
        ("total_timesteps", total_timesteps),
        ("n_envs", n_envs),
        ("n_steps", n_steps),
        ("batch_size", batch_size),
        ("n_epochs", n_epochs),
    ):
        if int(value) != value or value < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    for name, value in (
        ("eval_freq", eval_freq),
        ("checkpoint_freq", checkpoint_freq),
        ("final_eval_episodes", final_eval_episodes),
    ):
        if int(value) != value or value < 0:
            raise ValueError(f"{name} must be an integer >= 0, got {value!r}")
    if not net_arch or any(int(h) < 1 for h in net_arch):
        raise ValueError(f"net_arch must be a non-empty list of positive layer sizes, got {list(net_arch)!r}")
    output_dir = Path(output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)  # a 2x64 MLP gains nothing from threads; envs need the cores

    warning_time_s = _check_warning_range(warning_time_s)
    factories = [
        make_env(seed + 1000 * rank, scenarios, road_mus, env_config, warning_time_s, prewarning_penalty)
        for rank in range(n_envs)
    ]
    venv = SubprocVecEnv(factories) if n_envs > 1 else DummyVecEnv(factories)
    venv.seed(seed)
    dict_space = venv.get_attr("dict_space", indices=0)[0]
    venv = VecNormalize(venv, norm_obs=True, norm_reward=True, clip_obs=10.0, gamma=gamma)

    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=n_steps,
        batch_size=batch_size,
        n_epochs=n_epochs,
        learning_rate=learning_rate,
        gamma=gamma,
        gae_lambda=gae_lambda,
        clip_range=clip_range,
        ent_coef=ent_coef,
        policy_kwargs={"net_arch": {"pi": list(net_arch), "vf": list(net_arch)}},
        tensorboard_log=str(output_dir / "tb") if tensorboard else None,
        seed=seed,
        device="cpu",
        verbose=verbose,
    )

    callbacks = []
    eval_venv = None
    if eval_freq > 0:
        EmbedStatsOnNewBest, CheckpointWithStats = _stats_callbacks(dict_space)
        eval_venv = DummyVecEnv(
            [make_env(seed + 10_000_000, scenarios, road_mus, env_config, warning_time_s, prewarning_penalty)]
        )
        eval_venv.seed(seed + 10_000_000)
        eval_venv = VecNormalize(eval_venv, training=False, norm_obs=True, norm_reward=False, clip_obs=10.0, gamma=gamma)
        best_dir = output_dir / "best"
        callbacks.append(
            EvalCallback(
                eval_venv,
                n_eval_episodes=n_eval_episodes,
                eval_freq=max(eval_freq // n_envs, 1),
                best_model_save_path=str(best_dir),
                log_path=str(output_dir / "eval"),
                deterministic=True,
                callback_on_new_best=EmbedStatsOnNewBest(best_dir / "best_model.zip"),
                verbose=verbose,
            )
        )
    if checkpoint_freq > 0:
        _, CheckpointWithStats = _stats_callbacks(dict_space)
        callbacks.append(
            CheckpointWithStats(
                save_freq=max(checkpoint_freq // n_envs, 1), save_path=str(output_dir / "checkpoints"), name_prefix="rl_ppo"
            )
        )
    if progress_bar:
        callbacks.append(_progress_bar_callback())

    start = time.perf_counter()
    try:
        model.learn(total_timesteps=total_timesteps, callback=CallbackList(callbacks), tb_log_name="ppo")
    finally:
        training_time_s = time.perf_counter() - start
        venv.close()
        if eval_venv is not None:
            eval_venv.close()
    model_path = save_model(model, venv, dict_space, output_dir / "rl_ppo.zip")

    metadata: dict[str, Any] = {
        "command": command if command is not None else shlex.join([Path(sys.argv[0]).name] + sys.argv[1:]),
        "seed": seed,
        "total_timesteps": int(model.num_timesteps),
        "n_envs": n_envs,
        "scenarios": list(scenarios),
        "road_mus": list(road_mus),
        "env_config": dict(env_config or {}),
        "warning_time_s": list(warning_time_s) if warning_time_s is not None else None,
        "prewarning_penalty": prewarning_penalty,
        "hyperparameters": {
            "n_steps": n_steps,
            "batch_size": batch_size,
            "n_epochs": n_epochs,
            "learning_rate": learning_rate,
            "gamma": gamma,
            "gae_lambda": gae_lambda,
            "clip_range": clip_range,
            "ent_coef": ent_coef,
            "net_arch": list(net_arch),
            "vec_normalize": {"norm_obs": True, "norm_reward": True, "clip_obs": 10.0},
        },
        "training_time_s": round(training_time_s, 1),
        "steps_per_s": round(model.num_timesteps / training_time_s, 1),
        "library_versions": _library_versions(),
        "machine": {"cpu_count": os.cpu_count(), "platform": platform.platform()},
    }
    if final_eval_episodes > 0:
        policy = RLPolicy(model_path)
        metadata["evaluation"] = evaluate(
            policy, scenarios=SCENARIOS, road_mus=ROAD_MUS, n_episodes=final_eval_episodes, seed=seed + 20_000_000
        )
    (output_dir / "rl_ppo.json").write_text(json.dumps(metadata, indent=2) + "\n")
    return TrainingResult(model=model, vec_normalize=venv, path=model_path, metadata=metadata)


# --------------------------------------------------------------------------- evaluation


def evaluate(
    policy,
    scenarios: Sequence[str] = ("normal",),
    road_mus: Sequence[float] = (1.0,),
    n_episodes: int = 50,
    seed: int = 0,
    env_config: Mapping[str, Any] | None = None,
) -> list[dict[str, Any]]:
    """Run ``policy`` on ``n_episodes`` seeds of every (scenario, mu) pair.

    An episode succeeds when a lane change completes and the ego neither collides nor
    leaves the road (the benchmark's definition). ``input_limit_rate`` is the fraction of
    episodes in which the steering rate or angle limit was active at least once,
    ``input_limit_step_rate`` the fraction of steps at which it was.
    ``mean_prewarning_deviation_m`` is the mean over episodes of the largest lateral
    deviation from the start position before the V2X warning (m).

    :param policy: an object with ``reset(obs, info)`` and ``act(obs)``
    :param seed: episode ``i`` is reset with ``seed + i``
    :return: one dict per pair: ``scenario``, ``road_mu``, ``episodes``, ``success_rate``,
        ``collision_rate``, ``offroad_rate``, ``input_limit_rate``, ``input_limit_step_rate``,
        ``mean_return``, ``mean_prewarning_deviation_m``
    """
    import rmpc_env  # noqa: F401

    scenarios, road_mus = _check_choices(scenarios, road_mus)
    if int(n_episodes) != n_episodes or n_episodes < 1:
        raise ValueError(f"n_episodes must be an integer >= 1, got {n_episodes!r}")
    rows = []
    for scenario in scenarios:
        for mu in road_mus:
            config = {**dict(env_config or {}), "scenario": scenario, "road_mu": mu}
            env = gym.make(ENV_ID, config=config)
            successes = collisions = offroads = limited_episodes = limited_steps = steps = 0
            returns, prewarning = [], []
            for i in range(n_episodes):
                obs, info = env.reset(seed=seed + i)
                policy.reset(obs, info)
                completed = crashed = offroad = limited = False
                total, done, y0, early = 0.0, False, float(obs["ego"][1]), 0.0
                while not done:
                    obs, reward, terminated, truncated, info = env.step(policy.act(obs))
                    total += float(reward)
                    steps += 1
                    step_limited = bool(info.get("rate_limited")) or bool(info.get("angle_limited"))
                    limited_steps += step_limited
                    limited |= step_limited
                    completed |= bool(info.get("lane_change_completed"))
                    crashed |= bool(info.get("crashed"))
                    offroad |= bool(info.get("offroad"))
                    if obs["v2x"][0] < 0.5:
                        early = max(early, abs(float(obs["ego"][1]) - y0))
                    done = terminated or truncated
                prewarning.append(early)
                successes += completed and not crashed and not offroad
                collisions += crashed
                offroads += offroad
                limited_episodes += limited
                returns.append(total)
            env.close()
            rows.append(
                {
                    "scenario": scenario,
                    "road_mu": mu,
                    "episodes": n_episodes,
                    "success_rate": successes / n_episodes,
                    "collision_rate": collisions / n_episodes,
                    "offroad_rate": offroads / n_episodes,
                    "input_limit_rate": limited_episodes / n_episodes,
                    "input_limit_step_rate": limited_steps / max(steps, 1),
                    "mean_return": float(np.mean(returns)),
                    "mean_prewarning_deviation_m": float(np.mean(prewarning)),
                }
            )
    return rows


# --------------------------------------------------------------------------- policy


class RLPolicy:
    """A trained PPO lane-change policy acting on the env's Dict observation.

    Same interface as the RMPC policies: :meth:`reset`, :meth:`act`, :meth:`predict`,
    :attr:`diagnostics`, :attr:`action_type`.

    :param path: model ``.zip`` saved by :func:`train` / :func:`save_model`; default the
        shipped policy :data:`DEFAULT_MODEL_PATH`
    :param deterministic: act with the mean action (``True``) or sample from the policy
    :raises FileNotFoundError: the file does not exist
    :raises ValueError: the file is not such a model, or was trained on another
        observation/action space
    """

    action_type = "steering_rate"

    def __init__(self, path: str | os.PathLike | None = None, deterministic: bool = True) -> None:
        self.path = Path(path) if path is not None else DEFAULT_MODEL_PATH
        self.deterministic = bool(deterministic)
        self._stats = self._read_stats(self.path)
        self.model = self._load_model(self.path)
        n_features = int(self.model.observation_space.shape[0])
        self._layout = {key: tuple(shape) for key, shape in self._stats["observation_layout"].items()}
        expected = observation_features({key: np.zeros(shape) for key, shape in self._layout.items()}).shape[0]
        mean = np.asarray(self._stats["obs_mean"], dtype=np.float64)
        if n_features != expected or mean.shape != (expected,):
            raise ValueError(
                f"{self.path}: the model has {n_features} input features and {mean.shape[0]} normalization means, "
                f"but its observation layout {self._layout} gives {expected} features"
            )
        self._mean = mean
        self._std = np.sqrt(np.asarray(self._stats["obs_var"], dtype=np.float64) + self._stats["epsilon"])
        self._clip = float(self._stats["clip_obs"])
        self.diagnostics: dict[str, Any] = {}

    @staticmethod
    def _read_stats(path: Path) -> dict[str, Any]:
        expected = "a stable-baselines3 PPO .zip saved by controllers.rl.train (rmpc-train-rl)"
        if not path.is_file():
            raise FileNotFoundError(f"RL policy file {path} does not exist; expected {expected}")
        try:
            with zipfile.ZipFile(path) as archive:
                names = archive.namelist()
                if STATS_MEMBER not in names:
                    raise ValueError(
                        f"{path} has no {STATS_MEMBER} member (observation normalization statistics); "
                        f"expected {expected}, not a bare model.save()"
                    )
                stats = json.loads(archive.read(STATS_MEMBER))
        except zipfile.BadZipFile as error:
            raise ValueError(f"{path} is not a zip file ({error}); expected {expected}") from None
        if stats.get("features_version") != FEATURES_VERSION:
            raise ValueError(f"{path}: features_version {stats.get('features_version')!r}, this code reads {FEATURES_VERSION}")
        for key in ("observation_layout", "obs_mean", "obs_var", "clip_obs", "epsilon"):
            if key not in stats:
                raise ValueError(f"{path}: {STATS_MEMBER} lacks {key!r}")
        return stats

    @staticmethod
    def _load_model(path: Path):
        from stable_baselines3 import PPO

        try:
            model = PPO.load(path, device="cpu")
        except Exception as error:  # SB3 raises KeyError/ValueError/RuntimeError on foreign zips
            raise ValueError(f"{path} could not be loaded as a stable-baselines3 PPO model: {error!r}") from None
        space = model.action_space
        if not (
            isinstance(space, gym.spaces.Box)
            and space.shape == (1,)
            and np.all(space.low == -1.0)
            and np.all(space.high == 1.0)
        ):
            raise ValueError(f"{path}: action space {space}, expected Box(-1.0, 1.0, (1,), float32)")
        if not (isinstance(model.observation_space, gym.spaces.Box) and len(model.observation_space.shape) == 1):
            raise ValueError(f"{path}: observation space {model.observation_space}, expected a 1-D Box of features")
        return model

    def _check_observation(self, obs: Mapping[str, np.ndarray]) -> None:
        for key, shape in self._layout.items():
            if key not in obs:
                raise ValueError(f"observation lacks {key!r}; the policy {self.path} expects keys {list(self._layout)}")
            got = np.shape(obs[key])
            if got[-len(shape) :] != shape:
                raise ValueError(
                    f"observation[{key!r}] has shape {got}, the policy {self.path} was trained on {shape} "
                    f"(layout {self._layout}); use the env configuration it was trained with"
                )

    def _normalize(self, features: np.ndarray) -> np.ndarray:
        return np.clip((features - self._mean) / self._std, -self._clip, self._clip).astype(np.float32)

    def reset(self, obs: Mapping[str, np.ndarray], info: Mapping[str, Any] | None = None) -> None:
        """Start an episode (the policy is memoryless; this checks the observation layout)."""
        self._check_observation(obs)
        self.diagnostics = {}

    def predict(
        self,
        obs: Mapping[str, np.ndarray],
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool | None = None,
    ) -> tuple[np.ndarray, Any]:
        """SB3-style prediction; ``deterministic=None`` uses the constructor's choice.

        :return: ``(action, state)``: action float32 (..., 1) in [-1, 1], ``state`` unchanged
        """
        self._check_observation(obs)
        deterministic = self.deterministic if deterministic is None else bool(deterministic)
        start = time.perf_counter()
        features = self._normalize(observation_features(obs))
        raw, _ = self.model.predict(features, deterministic=deterministic)
        raw = np.asarray(raw, dtype=np.float32)
        action = np.clip(raw, -1.0, 1.0).astype(np.float32)
        elapsed = time.perf_counter() - start
        self.diagnostics = {
            "xi": None,
            "trajectory": None,
            "planner_time_s": 0.0,
            "tracker_time_s": elapsed,
            "raw_action": raw.copy(),
            "saturated": bool(np.any(np.abs(raw) >= 1.0)),
            "outside": False,
            "fallback": False,
        }
        return action, state

    def act(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        """Normalized steering-rate command, float32 shape (1,) in [-1, 1]."""
        action, _ = self.predict(obs)
        return action.reshape(1)


# --------------------------------------------------------------------------- CLI


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rmpc-train-rl", description="Train the PPO lane-change baseline on RmpcLaneChange-v0.")
    p.add_argument("--total-timesteps", type=int, default=300_000, help="env steps over all envs (default %(default)s)")
    p.add_argument("--n-envs", type=int, default=2, help="parallel envs, SubprocVecEnv if > 1 (default %(default)s)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--output-dir", default="runs/rl-ppo", help="output directory (default %(default)s)")
    p.add_argument("--scenarios", nargs="+", default=list(SCENARIOS), choices=SCENARIOS)
    p.add_argument("--road-mus", nargs="+", type=float, default=list(ROAD_MUS))
    p.add_argument(
        "--env-config",
        type=json.loads,
        default=TRAIN_ENV_CONFIG,
        help=f"extra env configuration as JSON (default {json.dumps(TRAIN_ENV_CONFIG)})",
    )
    p.add_argument(
        "--warning-time",
        type=float,
        nargs=2,
        default=list(TRAIN_WARNING_TIME_S),
        metavar=("LOW", "HIGH"),
        help="range of the per-episode V2X warning time (s) (default %(default)s)",
    )
    p.add_argument("--env-warning-time", action="store_true", help="keep the env's own warning time instead")
    p.add_argument(
        "--prewarning-penalty",
        type=float,
        default=TRAIN_PREWARNING_PENALTY,
        help="weight of the RL-side penalty on leaving the ego lane before the V2X warning, 0 = off (default %(default)s)",
    )
    p.add_argument("--n-steps", type=int, default=1024, help="rollout length per env (default %(default)s)")
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--n-epochs", type=int, default=10)
    p.add_argument("--learning-rate", type=float, default=3e-4)
    p.add_argument("--gamma", type=float, default=0.99)
    p.add_argument("--gae-lambda", type=float, default=0.95)
    p.add_argument("--clip-range", type=float, default=0.2)
    p.add_argument("--ent-coef", type=float, default=0.0)
    p.add_argument("--net-arch", type=int, nargs="+", default=[64, 64], help="hidden layer sizes (default 64 64)")
    p.add_argument("--eval-freq", type=int, default=20_000, help="env steps between evaluations, 0 = off")
    p.add_argument("--eval-episodes", type=int, default=18, help="episodes per evaluation")
    p.add_argument("--checkpoint-freq", type=int, default=50_000, help="env steps between checkpoints, 0 = off")
    p.add_argument(
        "--final-eval-episodes", type=int, default=50, help="episodes per (scenario, mu) in the final evaluation, 0 = off"
    )
    p.add_argument("--tensorboard", action="store_true", help="write TensorBoard logs to OUTPUT_DIR/tb")
    p.add_argument("--no-progress-bar", action="store_true")
    p.add_argument("--verbose", type=int, default=0)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``rmpc-train-rl``."""
    args = _parser().parse_args(argv)
    command = shlex.join(["rmpc-train-rl"] + list(sys.argv[1:] if argv is None else argv))
    result = train(
        total_timesteps=args.total_timesteps,
        n_envs=args.n_envs,
        seed=args.seed,
        output_dir=args.output_dir,
        scenarios=args.scenarios,
        road_mus=args.road_mus,
        env_config=args.env_config,
        warning_time_s=None if args.env_warning_time else tuple(args.warning_time),
        prewarning_penalty=args.prewarning_penalty,
        n_steps=args.n_steps,
        batch_size=args.batch_size,
        n_epochs=args.n_epochs,
        learning_rate=args.learning_rate,
        gamma=args.gamma,
        gae_lambda=args.gae_lambda,
        clip_range=args.clip_range,
        ent_coef=args.ent_coef,
        net_arch=args.net_arch,
        eval_freq=args.eval_freq,
        n_eval_episodes=args.eval_episodes,
        checkpoint_freq=args.checkpoint_freq,
        tensorboard=args.tensorboard,
        progress_bar=not args.no_progress_bar,
        final_eval_episodes=args.final_eval_episodes,
        command=command,
        verbose=args.verbose,
    )
    path, metadata = result.path, result.metadata
    print(
        f"saved {path} ({path.stat().st_size / 1e6:.2f} MB) after {metadata['total_timesteps']} steps "
        f"in {metadata['training_time_s']:.0f} s ({metadata['steps_per_s']:.0f} steps/s)"
    )
    for row in metadata.get("evaluation", []):
        print(
            f"  {row['scenario']:<10} mu={row['road_mu']:.1f}  success {row['success_rate']:.0%}  "
            f"collision {row['collision_rate']:.0%}  off-road {row['offroad_rate']:.0%}  "
            f"input-limit {row['input_limit_rate']:.0%} of episodes, {row['input_limit_step_rate']:.1%} of steps"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""The trained PPO lane-change policy: :class:`RLPolicy` (``controllers.make("rl-ppo")``).

File format: a model file is SB3's own PPO ``.zip`` with one extra member,
:data:`STATS_MEMBER`, holding the ``VecNormalize`` observation statistics and the layout of
the Dict observation the policy was trained on, so a single file carries everything the
policy needs (SB3 ignores the extra member when it loads the zip). It is written by
:func:`controllers.rl.train.save_model`. A file of a features version of
:data:`~controllers.rl.features.TRANSLATED_VERSIONS` (the current features, with ``objects`` stored as
``[N, 8]``) loads with its layout read as the current one; any other features version is refused.

Loading unpickles nothing unless ``allow_pickle=True`` (:func:`controllers.rl.loading.load_sb3_model`):
the model's observation space is the ``Box`` of the stored layout's features, its action space
the env's normalized ``Box(-1, 1, (1,))``, the weights load with ``weights_only=True``.
"""

from __future__ import annotations

import json
import math
import os
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from controllers.base import PolicyDiagnostics
from controllers.binding import BindablePolicy, EnvBinding, split_batch
from controllers.rl.common import check_trained_setting, timed_prediction
from controllers.rl.external import detect_algorithm
from controllers.rl.features import FEATURES_VERSION, OBS_KEYS, TRANSLATED_VERSIONS, current_layout, observation_features
from controllers.rl.loading import load_sb3_model, read_sb3_data, stored_bounds, stored_shape, stored_space_type
from rmpc_env._optional import require
from rmpc_env.settings import DEFAULT_CONTROL, ControlSettings, control_settings_of, speed_departure
from rmpc_env.spec import EGO_FEATURES, OBJECT_FEATURES, V2X_FEATURES

__all__ = ["DEFAULT_MODEL_PATH", "STATS_MEMBER", "TRAINED_ALGORITHMS", "TRAINED_CONTROL", "RLPolicy", "is_trained_model"]

TRAINED_CONTROL: dict[str, Any] = {
    key: DEFAULT_CONTROL[key]
    for key in (
        "action_type",
        "control_period_s",
        "steering_angle_max_rad",
        "steering_rate_max_radps",
        "speed_mps",
        "observation_mode",
    )
}
"""The ``info["control"]`` settings ``rmpc-train-rl`` trains with (the default env's,
:data:`~rmpc_env.settings.DEFAULT_CONTROL`): the ones an RL policy is refused without (pass
``control=`` for a model trained on other settings)."""

DEFAULT_MODEL_PATH = Path(__file__).resolve().parent.parent / "policies" / "rl_ppo.zip"
"""The shipped policy (trained with the command recorded in ``rl_ppo.json`` next to it)."""

TRAINED_ALGORITHMS: tuple[str, ...] = ("PPO", "SAC")
"""The stable-baselines3 algorithms of :func:`controllers.rl.train.train` (``TrainConfig.algorithm``), which RLPolicy loads."""

STATS_MEMBER = "rmpc_rl.json"
"""Name of the zip member holding the normalization statistics and observation layout."""


def is_trained_model(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a zip file with a :data:`STATS_MEMBER` member: a model of :func:`controllers.rl.train.train`
    (``rmpc-train-rl``), which :class:`RLPolicy` loads (it is not checked further here)."""
    try:
        with zipfile.ZipFile(path) as archive:
            return STATS_MEMBER in archive.namelist()
    except (OSError, zipfile.BadZipFile):
        return False


class _SubEnvEpisode:
    """A bound :class:`RLPolicy`'s record of one sub-env's episode: its settings and the steps acted since it began."""

    def __init__(self) -> None:
        self.settings: ControlSettings | None = None
        self._steps = 0


class RLPolicy(BindablePolicy):
    """A trained PPO lane-change policy acting on the env's Dict observation.

    Same interface as the RMPC policies: :meth:`reset`, :meth:`act`, :meth:`predict`,
    :attr:`diagnostics`, :attr:`action_type`.

    :param path: model ``.zip`` saved by :func:`train` / :func:`save_model`; default the
        shipped policy :data:`DEFAULT_MODEL_PATH`
    :param control: the ``info["control"]`` settings the model was trained for (keys of
        :data:`TRAINED_CONTROL`; default: the default env's); :meth:`reset` refuses an env with others
    :param deterministic: act with the mean action (``True``) or sample from the policy
    :param allow_pickle: unpickle the zip's pickled fields as SB3 does (warned: the file can run code);
        by default nothing is unpickled
    :raises MissingExtraError: stable-baselines3 is not installed (the ``rl`` extra)
    :raises FileNotFoundError: the file does not exist
    :raises controllers.rl.loading.PickleRefused: the file needs unpickling and ``allow_pickle`` is false
    :raises ValueError: the file is not such a model, or was trained on another
        observation/action space
    """

    action_type = "steering_rate"

    def __init__(
        self,
        path: str | os.PathLike | None = None,
        deterministic: bool = True,
        control: Mapping[str, Any] | None = None,
        allow_pickle: bool = False,
    ) -> None:
        require("stable_baselines3", "rl", "the PPO policy (controllers.make('rl-ppo'))")
        self.path = Path(path) if path is not None else DEFAULT_MODEL_PATH
        self.deterministic = bool(deterministic)
        self.control: dict[str, Any] = dict(TRAINED_CONTROL if control is None else control)
        unknown = sorted(set(self.control) - set(TRAINED_CONTROL))
        if unknown:
            raise ValueError(f"control has unknown key(s) {unknown}; allowed: {sorted(TRAINED_CONTROL)}")
        self._stats = self._read_stats(self.path)
        self._layout = {key: tuple(shape) for key, shape in self._check_layout(self.path, self._stats).items()}
        expected = observation_features({key: np.zeros(shape) for key, shape in self._layout.items()}).shape[0]
        self.model = self._load_model(self.path, expected, allow_pickle)
        n_features = int(self.model.observation_space.shape[0])
        mean = np.asarray(self._stats["obs_mean"], dtype=np.float64)
        if n_features != expected or mean.shape != (expected,):
            raise ValueError(
                f"{self.path}: the model has {n_features} input features and {mean.shape[0]} normalization means, "
                f"but its observation layout {self._layout} gives {expected} features"
            )
        var = np.asarray(self._stats["obs_var"], dtype=np.float64)
        if var.shape != (expected,):
            raise ValueError(f"{self.path}: {STATS_MEMBER} 'obs_var' has {var.size} entries, expected {expected}")
        self._mean = mean
        self._std = np.sqrt(var + self._stats["epsilon"])
        self._clip = float(self._stats["clip_obs"])
        self.diagnostics: PolicyDiagnostics = {}
        self._binding: EnvBinding | None = None
        self._copies: list[Any] | None = None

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
                        f"expected {expected}, not a bare model.save() (load one of those with "
                        "controllers.load_policy(path, vecnormalize=...))"
                    )
                raw = archive.read(STATS_MEMBER)
        except zipfile.BadZipFile as error:
            raise ValueError(f"{path} is not a zip file ({error}); expected {expected}") from None
        try:
            stats = json.loads(raw)
        except (json.JSONDecodeError, UnicodeDecodeError) as error:
            raise ValueError(f"{path}: {STATS_MEMBER} is not valid JSON ({error})") from None
        if not isinstance(stats, dict):
            raise ValueError(f"{path}: {STATS_MEMBER} must hold a JSON object, got {type(stats).__name__}")
        for key in ("observation_layout", "obs_mean", "obs_var", "clip_obs", "epsilon"):
            if key not in stats:
                raise ValueError(f"{path}: {STATS_MEMBER} lacks {key!r}")
        RLPolicy._check_statistics(path, stats)
        return stats

    @staticmethod
    def _check_layout(path: Path, stats: Mapping[str, Any]) -> dict[str, list[int]]:
        """The stored observation layout, as the current layout (:func:`~controllers.rl.features.current_layout`).

        :raises ValueError: the layout is malformed, or of a features version that is neither this code's
            nor one of :data:`~controllers.rl.features.TRANSLATED_VERSIONS`, or not this code's observation
        """
        layout = stats["observation_layout"]
        if not (
            isinstance(layout, dict)
            and set(layout) == set(OBS_KEYS)
            and all(
                isinstance(shape, list) and all(isinstance(n, int) and not isinstance(n, bool) and n > 0 for n in shape)
                for shape in layout.values()
            )
            and len(layout["objects"]) in (1, 2)
            and len(layout["road"]) == 1
        ):
            raise ValueError(
                f"{path}: {STATS_MEMBER} 'observation_layout' must map {list(OBS_KEYS)} to shapes, got {layout!r}"
            )
        version = stats.get("features_version")
        translated = current_layout(layout, version)
        rows = max(layout["objects"][0] // len(OBJECT_FEATURES), 1) if len(layout["objects"]) == 1 else layout["objects"][0]
        wanted = {
            "ego": [len(EGO_FEATURES)],
            "objects": [rows * len(OBJECT_FEATURES)],
            "road": list(layout["road"]),
            "v2x": [len(V2X_FEATURES)],
        }
        if translated != wanted:
            raise ValueError(
                f"{path} was trained on the observation layout {layout} (features_version {version!r}); this code's "
                f"observation has the layout {wanted} (features_version {FEATURES_VERSION}, which also loads the "
                f"layouts of versions {list(TRANSLATED_VERSIONS)}; v2x = {list(V2X_FEATURES)}): "
                "retrain the policy on the current env (rmpc-train-rl)"
            )
        return translated

    @staticmethod
    def _check_statistics(path: Path, stats: Mapping[str, Any]) -> None:
        """The normalization statistics must be finite numbers (variances >= 0, clip and epsilon > 0)."""
        for key in ("obs_mean", "obs_var"):
            try:
                values = np.asarray(stats[key], dtype=np.float64)
            except (TypeError, ValueError):
                values = None
            if values is None or values.ndim != 1 or not np.all(np.isfinite(values)):
                raise ValueError(f"{path}: {STATS_MEMBER} {key!r} must be a list of finite numbers")
            if key == "obs_var" and np.any(values < 0):
                raise ValueError(f"{path}: {STATS_MEMBER} 'obs_var' has negative variances")
        for key in ("clip_obs", "epsilon"):
            value = stats[key]
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
                raise ValueError(f"{path}: {STATS_MEMBER} {key!r} must be a finite number > 0, got {value!r}")

    @staticmethod
    def _load_model(path: Path, n_features: int, allow_pickle: bool):
        import stable_baselines3

        algorithm = detect_algorithm(path)
        if algorithm not in TRAINED_ALGORITHMS:
            raise ValueError(
                f"{path} is a {algorithm} model; RLPolicy loads the algorithms rmpc-train-rl trains "
                f"({', '.join(TRAINED_ALGORITHMS)}); load others with controllers.load_policy(path, vecnormalize=...)"
            )
        stored = read_sb3_data(path).get("action_space")
        if (
            stored_space_type(stored) not in (None, "Box")
            or stored_shape(stored) not in (None, (1,))
            or (stored_bounds(stored) not in (None, ([-1.0], [1.0])))
        ):
            keys = (":type:", "_shape", "low", "high", "n")
            shown = {key: stored.get(key) for key in keys} if isinstance(stored, dict) else stored
            raise ValueError(f"{path}: action space {shown}, expected Box(-1.0, 1.0, (1,), float32)")
        # the features the policy computes itself, normalized and clipped (prediction reads only the shape)
        features = gym.spaces.Box(-np.inf, np.inf, shape=(n_features,), dtype=np.float32)
        action = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        try:
            model = load_sb3_model(getattr(stable_baselines3, algorithm), path, features, action, allow_pickle)
        except ValueError:
            raise
        except Exception as error:  # SB3 raises KeyError/ValueError/RuntimeError on foreign zips
            raise ValueError(f"{path} could not be loaded as a stable-baselines3 {algorithm} model: {error!r}") from None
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
            try:
                finite = bool(np.all(np.isfinite(np.asarray(obs[key], dtype=np.float64))))
            except (TypeError, ValueError):
                raise ValueError(f"observation[{key!r}] must be an array of numbers") from None
            if not finite:
                raise ValueError(f"observation[{key!r}] contains NaN or inf values; the policy {self.path} needs finite ones")

    def _check_speed(self, obs: Mapping[str, np.ndarray]) -> None:
        """Refuse an observed ego speed away from the trained constant one (an ego under ``ego_speed_control="idm"``)."""
        trained_speed = self.control.get("speed_mps")
        if trained_speed is None:
            return
        off = speed_departure(obs, float(trained_speed))
        if off is not None:
            raise ValueError(
                f"the ego drives at {off[1]:.3g} m/s, the policy {self.path} was trained at the constant "
                f"speed {float(trained_speed):g} m/s (ego_speed_control='idm' varies it); supported: "
                "ego_speed_control='constant' at that speed"
            )

    def _normalize(self, features: np.ndarray) -> np.ndarray:
        return np.clip((features - self._mean) / self._std, -self._clip, self._clip).astype(np.float32)

    def reset(self, obs: Mapping[str, np.ndarray], info: Mapping[str, Any] | None = None) -> None:
        """Start an episode: check the observation layout and that the env is the one the policy was trained for.

        The policy's action is a normalized steering *rate* learned at one control period,
        steering limits and speed: ``info["control"]`` (the env's reset info) must match
        :data:`TRAINED_CONTROL` (the default env's settings, or ``control=`` of the constructor),
        ``observation_mode`` included (checked first: the normalized observation has another layout).

        :raises ValueError: no ``info["control"]``, a setting that differs, naming it, or an ``info`` that
            contradicts ``obs`` (:meth:`~rmpc_env.settings.ControlSettings.check_observation`)
        """
        who = f"RLPolicy.reset(obs, info) of {self.path}"
        settings = control_settings_of(info, who=who)
        owner = f"the RL policy {self.path}"
        if "observation_mode" in self.control:  # before the layout check, which would not name it
            check_trained_setting(settings, self.control, "observation_mode", owner)
        self._check_observation(obs)
        for key in self.control:
            check_trained_setting(settings, self.control, key, owner)
        settings.check_observation(obs, who)
        self.diagnostics = {}

    def bind(self, env: Any) -> RLPolicy:
        """Bind the policy to ``env``: :meth:`predict` then checks the env's settings itself at each episode start
        (its first call, ``episode_start``, an episode's first observation) as :meth:`reset` does.

        :param env: the ``gymnasium.Env``, ``gymnasium.vector.VectorEnv`` or stable-baselines3 ``VecEnv`` it drives
        :return: the policy itself
        :raises ValueError: ``env`` is none of them
        """
        return super().bind(env)

    def _new_copy(self, batched: bool) -> _SubEnvEpisode:
        return _SubEnvEpisode()  # the policy is memoryless: one record per sub-env, one model for all

    def _check_bound_env(self, obs: Mapping[str, np.ndarray], episode_start: np.ndarray | bool | None) -> None:
        """:meth:`reset` of every sub-env at an episode start, with the bound env's settings."""
        if self._binding is None:
            return
        batched = np.ndim(obs["ego"]) == 2
        singles = split_batch(obs) if batched else [dict(obs)]
        for (record, info), single in zip(
            self._bound_copies(singles, batched, episode_start, f"RLPolicy.predict of {self.path}"), singles, strict=True
        ):
            if info is not None:
                self.reset(single, info)
                record.settings, record._steps = control_settings_of(info), 0
            record._steps += 1

    def predict(
        self,
        observation: Mapping[str, np.ndarray],
        state: Any = None,
        episode_start: np.ndarray | bool | None = None,
        deterministic: bool | None = None,
    ) -> tuple[np.ndarray, Any]:
        """SB3-style prediction; ``deterministic=None`` uses the constructor's choice.

        :param observation: one Dict observation, or a batch (leading axis = sub-env)
        :param state: returned unchanged (the policy is memoryless)
        :param episode_start: bound (:meth:`bind`): the sub-envs whose settings are checked before acting;
            unbound: unused (the policy is memoryless)
        :raises ValueError: bound, and the env's settings are not the ones the policy was trained for
        :return: ``(action, state)``: action float32 (..., 1) in [-1, 1], ``state`` unchanged
        """
        obs = observation
        self._check_observation(obs)
        self._check_bound_env(obs, episode_start)
        self._check_speed(obs)
        deterministic = self.deterministic if deterministic is None else bool(deterministic)
        features = self._normalize(observation_features(obs))
        action, self.diagnostics = timed_prediction(self.model, features, deterministic)
        return action, state

    def act(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        """Normalized steering-rate command, float32 shape (1,) in [-1, 1]."""
        action, _ = self.predict(obs)
        return action.reshape(1)

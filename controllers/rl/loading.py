"""Loading stable-baselines3 files as data: model zips and ``VecNormalize`` statistics that run no code.

An SB3 model ``.zip`` stores some of its fields (the spaces, the policy class, the schedules,
buffers) as cloudpickle strings in its JSON ``data`` member, and ``VecNormalize.save`` writes
a pickle: unpickling either runs whatever code the file holds. By default nothing here
unpickles:

- :func:`load_sb3_model` replaces every ``:serialized:`` field of the zip's ``data`` (SB3's
  ``custom_objects``): the observation and action spaces come from the env the model will
  drive, the policy class is SB3's built-in one of the same name; the training state (buffers,
  last observations, episode buffers, action noise, env) is ``None``; the other fields
  (``policy_kwargs`` with an optimizer or activation class, schedules, ``train_freq``) are
  decoded by an unpickler that builds only classes of :data:`DATA_CLASS_MODULES` and calls no
  function (a field it cannot decode: a schedule becomes a constant, ``policy_kwargs`` is
  refused). The loaded model is for prediction, not further training. The weights load with
  ``weights_only=True`` (SB3 does so for every ``.pth`` member).
- :func:`load_normalizer` reads the data-only JSON export of the statistics
  (:data:`NORMALIZER_FORMAT`, written by :func:`export_normalizer` / ``rmpc-train-rl`` /
  ``rmpc-bench export-vecnormalize``).

``allow_pickle=True`` unpickles as SB3 does, with a :class:`UnsafeLoadWarning`: only for
files you trust.
"""

from __future__ import annotations

import base64
import binascii
import io
import json
import math
import os
import pickle
import re
import warnings
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

__all__ = [
    "DATA_CLASS_MODULES",
    "NORMALIZER_FORMAT",
    "NORMALIZER_VERSION",
    "ObservationNormalizer",
    "PickleRefused",
    "UnsafeLoadWarning",
    "decode_field",
    "export_normalizer",
    "load_normalizer",
    "load_sb3_model",
    "normalizer_from_vecnormalize",
    "read_sb3_data",
    "serialized_fields",
    "stored_bounds",
    "stored_shape",
    "stored_space_type",
    "unpickle_vecnormalize",
]

NORMALIZER_FORMAT = "rmpc-vecnormalize"
"""``format`` of the data-only export of ``VecNormalize`` statistics (a JSON object)."""
NORMALIZER_VERSION = 1
"""``version`` of that export."""

_DROPPED = (
    "env",
    "_last_obs",
    "_last_episode_starts",
    "_last_original_obs",
    "ep_info_buffer",
    "ep_success_buffer",
    "rollout_buffer_class",
    "replay_buffer_class",
    "action_noise",
)
"""Fields set to ``None`` whatever the file says (training state; ``env`` would be ``gym.make``-d)."""
_SCHEDULES = ("lr_schedule", "learning_rate", "clip_range", "clip_range_vf")
"""Schedule fields replaced by a constant when they cannot be decoded (the one the file shows in readable form)."""
_CONSTANT = re.compile(r"ConstantSchedule\(val=([-+0-9.eE]+)\)")
_TRAIN_FREQ = (1, "step")
"""``train_freq`` of an off-policy model whose field cannot be decoded (not used by prediction)."""

DATA_CLASS_MODULES: tuple[str, ...] = (
    "torch.nn.modules.activation",
    "torch.optim",
    "stable_baselines3.common.torch_layers",
    "stable_baselines3.common.type_aliases",
    "stable_baselines3.common.utils",
)
"""Modules whose classes (never functions) the data unpickler of serialized fields may build."""


class _DataUnpickler(pickle.Unpickler):
    """An unpickler that resolves only classes of :data:`DATA_CLASS_MODULES` and ``extra_classes`` (no
    function, so it runs no code of the file)."""

    def __init__(self, file: io.BytesIO, extra_classes: tuple[type, ...] = ()) -> None:
        super().__init__(file)
        self.extra = {(cls.__module__, cls.__qualname__): cls for cls in extra_classes}

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) in self.extra:
            return self.extra[module, name]
        if any(module == allowed or module.startswith(allowed + ".") for allowed in DATA_CLASS_MODULES):
            found = super().find_class(module, name)
            if isinstance(found, type):
                return found
        raise pickle.UnpicklingError(f"{module}.{name} is not a class of {', '.join(DATA_CLASS_MODULES)}")


def decode_field(item: Mapping[str, Any], extra_classes: tuple[type, ...] = ()) -> Any:
    """The value of a serialized SB3 field, decoded by the data unpickler (classes of :data:`DATA_CLASS_MODULES`
    and ``extra_classes`` only).

    :raises pickle.UnpicklingError: the pickle needs another global (it is not decoded)
    :raises ValueError: not base64
    """
    try:
        raw = base64.b64decode(str(item[":serialized:"]).encode(), validate=True)
    except (binascii.Error, ValueError) as error:
        raise ValueError(f"not base64 ({error})") from None
    return _DataUnpickler(io.BytesIO(raw), extra_classes).load()


class UnsafeLoadWarning(UserWarning):
    """A file is being unpickled (``allow_pickle=True``): it can run any code it holds."""


class PickleRefused(ValueError):
    """Loading the file needs unpickling it, which was not allowed (``allow_pickle=False``)."""


def _warn_pickle(path: Path) -> None:
    warnings.warn(
        f"unpickling {path} (allow_pickle=True): a pickle can run any code it holds; load only files you trust",
        UnsafeLoadWarning,
        stacklevel=3,
    )


def read_sb3_data(path: str | os.PathLike) -> dict[str, Any]:
    """The JSON ``data`` member of the SB3 zip ``path`` (decoded, nothing unpickled).

    :raises ValueError: no zip, no ``data`` member, or not JSON
    """
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as archive:
            raw = archive.read("data")
        data = json.loads(raw)
    except (zipfile.BadZipFile, KeyError, json.JSONDecodeError, UnicodeDecodeError) as error:
        raise ValueError(f"{path}: no JSON 'data' member of a stable-baselines3 zip ({error})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: its 'data' member is not a JSON object")
    return data


def serialized_fields(data: Mapping[str, Any]) -> list[str]:
    """The fields of an SB3 ``data`` member stored as pickles (``{":serialized:": ...}``)."""
    return [key for key, value in data.items() if isinstance(value, dict) and ":serialized:" in value]


def stored_space_type(item: Any) -> str | None:
    """The class name of a serialized space of an SB3 ``data`` member from its readable ``:type:`` (``"Box"``,
    ``"Dict"``), if it has one."""
    if isinstance(item, dict) and isinstance(item.get(":type:"), str):
        match = re.search(r"\.(\w+)'>$", item[":type:"])
        return match.group(1) if match else None
    return None


def stored_shape(item: Any) -> tuple[int, ...] | None:
    """The shape of a serialized space of an SB3 ``data`` member from its readable ``_shape``, if it has one."""
    if not isinstance(item, dict) or not isinstance(item.get("_shape"), str):
        return None
    try:
        shape = json.loads(item["_shape"])
    except json.JSONDecodeError:
        return None
    return tuple(shape) if isinstance(shape, list) and all(isinstance(n, int) for n in shape) else None


def stored_bounds(item: Any) -> tuple[list[float], list[float]] | None:
    """The ``low`` and ``high`` of a serialized ``Box`` of an SB3 ``data`` member from their readable form (short
    arrays only: numpy abbreviates long ones), if it has them."""
    number = r"[-+]?(?:inf|nan|\d+\.?\d*(?:e[-+]?\d+)?|\.\d+(?:e[-+]?\d+)?)"
    if not isinstance(item, dict) or not all(isinstance(item.get(key), str) for key in ("low", "high")):
        return None
    if "..." in item["low"] or "..." in item["high"]:
        return None
    low, high = (re.findall(number, item[key], flags=re.IGNORECASE) for key in ("low", "high"))
    return [float(v) for v in low], [float(v) for v in high]


def _check_space(path: Path, name: str, item: Any, space: gym.Space) -> None:
    """The space given for the field ``name`` must be of the type and shape the file shows in readable form."""
    kind = stored_space_type(item)
    if kind is not None and kind != type(space).__name__:
        raise ValueError(f"{path}: the model's {name} is a {kind}, the env's is {space} (trained on another observation form)")
    shape = stored_shape(item)
    if shape is not None and space.shape is not None and shape != tuple(space.shape):
        raise ValueError(f"{path}: the model's {name} has shape {shape}, the env's {space} has {space.shape}")


def _policy_class(path: Path, algorithm_cls: Any, item: Any) -> Any:
    """The policy class of the file, decoded only if it is one of ``algorithm_cls``'s built-in policies."""
    builtin = tuple(algorithm_cls.policy_aliases.values())
    try:
        found = decode_field(item, extra_classes=builtin)
    except Exception as error:  # another global, or a damaged pickle
        found = error
    if isinstance(found, type) and found in builtin:
        return found
    names = ", ".join(sorted(f"{c.__module__}.{c.__name__}" for c in builtin))
    raise PickleRefused(
        f"{path}: its policy class is not one of {algorithm_cls.__name__}'s built-in policies ({names}): {found}; "
        "a custom policy class loads only by unpickling: pass allow_pickle=True (--allow-pickle) if you trust the file"
    )


def _constant(item: Any) -> float:
    """The constant of a serialized schedule (``ConstantSchedule(val=...)`` in its readable form), else 0."""
    if isinstance(item, (int, float)) and not isinstance(item, bool):
        return float(item)
    text = " ".join(str(v) for v in item.values()) if isinstance(item, dict) else ""
    match = _CONSTANT.search(text)
    return float(match.group(1)) if match else 0.0


def custom_objects(
    path: Path, algorithm_cls: Any, data: Mapping[str, Any], observation_space: gym.Space, action_space: gym.Space
) -> dict[str, Any]:
    """SB3 ``custom_objects`` replacing every ``:serialized:`` field of ``data`` (see the module docstring).

    :raises PickleRefused: a field that cannot be replaced without unpickling (a custom policy
        class, pickled ``policy_kwargs``)
    """
    replaced: dict[str, Any] = {key: None for key in _DROPPED}
    for key in serialized_fields(data):
        item = data[key]
        if key == "observation_space":
            _check_space(path, key, item, observation_space)
            replaced[key] = observation_space
        elif key == "action_space":
            _check_space(path, key, item, action_space)
            replaced[key] = action_space
        elif key == "policy_class":
            replaced[key] = _policy_class(path, algorithm_cls, item)
        elif key not in _DROPPED:
            try:
                replaced[key] = decode_field(item)
            except Exception as error:  # a global outside the data classes, or a damaged pickle
                if key == "policy_kwargs":
                    raise PickleRefused(
                        f"{path}: its policy_kwargs hold more than SB3/torch classes ({error}); they load only by "
                        "unpickling: pass allow_pickle=True (--allow-pickle) if you trust the file"
                    ) from None
                replaced[key] = _constant(item) if key in _SCHEDULES else _TRAIN_FREQ if key == "train_freq" else None
    for key in ("observation_space", "action_space"):
        replaced.setdefault(key, observation_space if key == "observation_space" else action_space)
    return replaced


def load_sb3_model(
    algorithm_cls: Any,
    path: str | os.PathLike,
    observation_space: gym.Space,
    action_space: gym.Space,
    allow_pickle: bool = False,
) -> Any:
    """``algorithm_cls.load(path)`` on the CPU, unpickling nothing unless ``allow_pickle``.

    :param algorithm_cls: ``stable_baselines3.PPO``, ``SAC``, ...
    :param path: the model zip
    :param observation_space: the observation space of the env the model drives (replaces the file's)
    :param action_space: the env's action space (replaces the file's)
    :param allow_pickle: unpickle the file's fields as SB3 does (warns: the file can run code);
        the model's spaces are then the file's
    :raises PickleRefused: the file needs unpickling and ``allow_pickle`` is false
    :raises ValueError: the file is not such a model, or its weights do not fit the spaces
    """
    path = Path(path)
    if allow_pickle:
        _warn_pickle(path)
        return algorithm_cls.load(path, device="cpu")
    data = read_sb3_data(path)
    objects = custom_objects(path, algorithm_cls, data, observation_space, action_space)
    try:
        return algorithm_cls.load(path, device="cpu", custom_objects=objects)
    except RuntimeError as error:  # torch: the state dict does not fit the network the spaces give
        raise ValueError(
            f"{path}: its weights do not fit the env's observation space {observation_space} and action space "
            f"{action_space} (trained on another env configuration?): {str(error)[:300]}"
        ) from None


class ObservationNormalizer:
    """The observation normalization of ``VecNormalize`` (``normalize_obs``), from plain arrays.

    :param obs_rms: ``{"mean", "var", "count"}`` arrays, or one such mapping per key of a Dict observation
    :param clip_obs: clip of the normalized observation
    :param epsilon: added to the variance
    :param norm_obs: normalize at all
    :param norm_obs_keys: the keys of a Dict observation that are normalized
    """

    def __init__(
        self,
        obs_rms: Mapping[str, Any],
        clip_obs: float,
        epsilon: float,
        norm_obs: bool = True,
        norm_obs_keys: list[str] | None = None,
    ) -> None:
        self.obs_rms = obs_rms
        self.clip_obs = float(clip_obs)
        self.epsilon = float(epsilon)
        self.norm_obs = bool(norm_obs)
        self.norm_obs_keys = norm_obs_keys

    def _one(self, obs: np.ndarray, rms: Mapping[str, np.ndarray]) -> np.ndarray:
        scaled = (obs - rms["mean"]) / np.sqrt(rms["var"] + self.epsilon)
        return np.clip(scaled, -self.clip_obs, self.clip_obs)

    def normalize_obs(self, obs: Any) -> Any:
        """``VecNormalize.normalize_obs``: ``clip((obs - mean) / sqrt(var + epsilon), +-clip_obs)``, float32."""
        if not self.norm_obs:
            return obs
        if isinstance(obs, Mapping):
            out = dict(obs)
            for key in self.norm_obs_keys or []:
                out[key] = self._one(obs[key], self.obs_rms[key]).astype(np.float32)
            return out
        return self._one(obs, self.obs_rms).astype(np.float32)

    def shapes(self) -> Any:
        """The observation shape(s) of the statistics: a tuple, or ``{key: tuple}`` for a Dict observation."""
        if self.norm_obs_keys is not None:
            return {key: tuple(np.shape(self.obs_rms[key]["mean"])) for key in self.norm_obs_keys}
        return tuple(np.shape(self.obs_rms["mean"]))


def _rms_data(rms: Any) -> dict[str, Any]:
    return {
        "mean": np.asarray(rms.mean, dtype=np.float64).tolist(),
        "var": np.asarray(rms.var, dtype=np.float64).tolist(),
        "count": float(rms.count),
    }


def normalizer_from_vecnormalize(vec_normalize: Any) -> dict[str, Any]:
    """The data-only export (:data:`NORMALIZER_FORMAT`) of a ``VecNormalize``'s statistics and options."""
    obs_rms = vec_normalize.obs_rms
    keys = getattr(vec_normalize, "norm_obs_keys", None)
    if isinstance(obs_rms, dict):
        stats: Any = {key: _rms_data(value) for key, value in obs_rms.items()}
    else:
        stats, keys = _rms_data(obs_rms), None
    return {
        "format": NORMALIZER_FORMAT,
        "version": NORMALIZER_VERSION,
        "obs_rms": stats,
        "ret_rms": _rms_data(vec_normalize.ret_rms),
        "norm_obs_keys": list(keys) if keys is not None else None,
        "clip_obs": float(vec_normalize.clip_obs),
        "clip_reward": float(vec_normalize.clip_reward),
        "epsilon": float(vec_normalize.epsilon),
        "gamma": float(vec_normalize.gamma),
        "norm_obs": bool(vec_normalize.norm_obs),
        "norm_reward": bool(vec_normalize.norm_reward),
    }


def export_normalizer(vec_normalize: Any, out: str | os.PathLike) -> Path:
    """Write :func:`normalizer_from_vecnormalize` of ``vec_normalize`` to the JSON file ``out``; return its path."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(normalizer_from_vecnormalize(vec_normalize), indent=1), encoding="utf-8")
    return out


def unpickle_vecnormalize(path: str | os.PathLike, allow_pickle: bool = False) -> Any:
    """The ``VecNormalize`` pickled in ``path`` (``VecNormalize.save``), only with ``allow_pickle`` (warned).

    :raises PickleRefused: ``allow_pickle`` is false
    :raises ValueError: the file holds no ``VecNormalize``
    """
    from stable_baselines3.common.vec_env import VecNormalize

    path = Path(path)
    if not allow_pickle:
        raise PickleRefused(_pickle_refusal(path))
    _warn_pickle(path)
    try:
        with path.open("rb") as handle:
            normalizer = pickle.load(handle)
    except Exception as error:  # pickle raises many kinds on a foreign file
        raise ValueError(f"{path} is not the pickled VecNormalize of VecNormalize.save: {error!r}") from None
    if not isinstance(normalizer, VecNormalize):
        raise ValueError(f"{path} holds a {type(normalizer).__name__}, not a VecNormalize")
    return normalizer


def _pickle_refusal(path: Path) -> str:
    return (
        f"{path} is a pickle (VecNormalize.save), and unpickling can run any code it holds, so it is not loaded by "
        f"default. Convert it once, if you trust it, to the data-only export: rmpc-bench export-vecnormalize {path} "
        f"{path.with_suffix('.json')} --allow-pickle (then pass the .json), or load it as is with allow_pickle=True "
        "(--allow-pickle)"
    )


def _finite_array(path: Path, where: str, value: Any) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        array = np.array([np.nan])
    if array.ndim == 0 or not np.all(np.isfinite(array)):
        raise ValueError(f"{path}: {where} must be an array of finite numbers")
    return array


def _rms(path: Path, where: str, value: Any) -> dict[str, np.ndarray]:
    if not isinstance(value, dict) or not {"mean", "var"} <= set(value):
        raise ValueError(f"{path}: {where} must be an object with 'mean' and 'var' arrays")
    mean = _finite_array(path, f"{where}.mean", value["mean"])
    var = _finite_array(path, f"{where}.var", value["var"])
    if mean.shape != var.shape or np.any(var < 0):
        raise ValueError(f"{path}: {where}: 'var' must be >= 0 and of the shape of 'mean' {mean.shape}, got {var.shape}")
    return {"mean": mean, "var": var}


def _positive(path: Path, data: Mapping[str, Any], key: str) -> float:
    value = data.get(key)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
        raise ValueError(f"{path}: {key!r} must be a finite number > 0, got {value!r}")
    return float(value)


def _is_pickle(path: Path) -> bool:
    with path.open("rb") as handle:
        return handle.read(1) == b"\x80"  # the PROTO opcode every pickle of protocol >= 2 starts with


def load_normalizer(path: str | os.PathLike, allow_pickle: bool = False) -> ObservationNormalizer:
    """The observation normalizer of a statistics file: the JSON export, or (``allow_pickle``) a ``VecNormalize`` pickle.

    :raises FileNotFoundError: no such file
    :raises PickleRefused: a pickle without ``allow_pickle`` (the message says how to convert it)
    :raises ValueError: neither form, or statistics that are not finite numbers
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"VecNormalize statistics file {path} does not exist; expected the JSON export ({NORMALIZER_FORMAT})"
        )
    if _is_pickle(path):
        vec = unpickle_vecnormalize(path, allow_pickle)
        data = json.loads(json.dumps(normalizer_from_vecnormalize(vec)))
    else:
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as error:
            raise ValueError(
                f"{path} is neither the JSON export of VecNormalize statistics ({NORMALIZER_FORMAT}) nor a pickle: {error}"
            ) from None
    if not isinstance(data, dict) or data.get("format") != NORMALIZER_FORMAT:
        raise ValueError(f'{path}: not the JSON export of VecNormalize statistics (no "format": {NORMALIZER_FORMAT!r})')
    if data.get("version") != NORMALIZER_VERSION:
        raise ValueError(f"{path}: export version {data.get('version')!r}, this code reads {NORMALIZER_VERSION}")
    keys = data.get("norm_obs_keys")
    if keys is None:
        obs_rms: Any = _rms(path, "obs_rms", data.get("obs_rms"))
    else:
        stats = data.get("obs_rms")
        if not (isinstance(keys, list) and all(isinstance(k, str) for k in keys) and isinstance(stats, dict)):
            raise ValueError(f"{path}: 'norm_obs_keys' must be a list of keys of the 'obs_rms' object")
        obs_rms = {key: _rms(path, f"obs_rms[{key!r}]", stats.get(key)) for key in keys}
    return ObservationNormalizer(
        obs_rms,
        clip_obs=_positive(path, data, "clip_obs"),
        epsilon=_positive(path, data, "epsilon"),
        norm_obs=bool(data.get("norm_obs", True)),
        norm_obs_keys=keys,
    )

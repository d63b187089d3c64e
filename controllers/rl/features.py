"""The RL policy's observation: the env's Dict observation flattened into a feature vector.

:func:`observation_features` keeps every entry except ``ego.x`` (the absolute longitudinal
position, which grows without bound and says nothing about the manoeuvre);
:class:`FeatureObservation` applies it as a Gymnasium wrapper. A model file records the
layout of the Dict observation it was trained on (:func:`observation_layout`) and the
features' version (:data:`FEATURES_VERSION`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import cast

import gymnasium as gym
import numpy as np

from rmpc_env.spec import Ego

__all__ = [
    "FEATURES_VERSION",
    "OBS_KEYS",
    "FeatureObservation",
    "features_space",
    "observation_features",
    "observation_layout",
]

FEATURES_VERSION = 2
"""Version of :func:`observation_features` stored with a model (a model of another version is refused).

2: ``obs["v2x"]`` carries the road adhesion estimate (4 entries, :data:`rmpc_env.spec.V2X_FEATURES`);
1: ``v2x`` had 3 entries."""

OBS_KEYS: tuple[str, ...] = ("ego", "objects", "road", "v2x")
"""Keys of the env's Dict observation, in the order of the features."""


def observation_features(obs: Mapping[str, np.ndarray]) -> np.ndarray:
    """Flatten the env's Dict observation into the policy's feature vector.

    Keeps every entry except ``ego.x`` (absolute longitudinal position, m): ``ego[Ego.Y:]``,
    ``objects`` row by row, ``road``, ``v2x``. Leading batch dimensions are kept.

    :param obs: Dict observation with keys ``ego`` (..., 7), ``objects`` (..., N, 8),
        ``road`` (..., L + 2), ``v2x`` (..., 4)
    :return: float32 array (..., 6 + 8 N + L + 2 + 4)
    """
    missing = [key for key in OBS_KEYS if key not in obs]
    if missing:
        raise ValueError(f"observation lacks key(s) {missing}; expected keys {list(OBS_KEYS)}")
    ego = np.asarray(obs["ego"], dtype=np.float32)
    objects = np.asarray(obs["objects"], dtype=np.float32)
    batch = ego.shape[:-1]
    parts = [
        ego[..., Ego.X + 1 :],
        objects.reshape((*batch, -1)),
        np.asarray(obs["road"], dtype=np.float32),
        np.asarray(obs["v2x"], dtype=np.float32),
    ]
    return np.concatenate(parts, axis=-1)


def _box(space: gym.spaces.Dict, key: str) -> gym.spaces.Box:
    """The sub-space ``key`` of the observation space: every entry of it is a ``Box``
    (:class:`rmpc_env.observation` builds them; ``Dict.__getitem__`` is typed as any ``Space``)."""
    return cast(gym.spaces.Box, space[key])


def observation_layout(space: gym.spaces.Dict) -> dict[str, list[int]]:
    """Shapes of the Dict observation space, as stored with a model: ``{key: shape}``."""
    return {key: list(_box(space, key).shape) for key in OBS_KEYS}


def features_space(space: gym.spaces.Dict) -> gym.spaces.Box:
    """The ``Box`` of :func:`observation_features` for the Dict observation space ``space``."""
    low = observation_features({key: _box(space, key).low for key in OBS_KEYS})
    high = observation_features({key: _box(space, key).high for key in OBS_KEYS})
    return gym.spaces.Box(low=low, high=high, dtype=np.float32)


class FeatureObservation(gym.ObservationWrapper):
    """Replace the Dict observation by :func:`observation_features` (a float32 ``Box``)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        if not isinstance(env.observation_space, gym.spaces.Dict):
            raise ValueError(f"FeatureObservation needs a Dict observation space, got {env.observation_space}")
        self.dict_space = env.observation_space
        self.observation_space = features_space(env.observation_space)

    def observation(self, observation: Mapping[str, np.ndarray]) -> np.ndarray:
        return observation_features(observation)

"""What the RL modules share: for the policies (:class:`~controllers.rl.policy.RLPolicy`,
:class:`~controllers.rl.external.SB3Policy`), the check of the env's settings (read by
:func:`rmpc_env.settings.control_settings_of`) against the ones a model was trained for and one timed model
call; for training's checks (:class:`~controllers.rl.train.TrainConfig`, ``rmpc-train-rl``), how an allowed
range (decided by :func:`rmpc_env.settings.in_range`) reads in a refusal."""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from controllers.base import PolicyDiagnostics
from rmpc_env.settings import ControlSettings

__all__ = ["check_trained_setting", "range_text", "timed_prediction"]


def check_trained_setting(settings: ControlSettings, control: Mapping[str, Any], key: str, owner: str) -> None:
    """Raise ``ValueError`` naming ``key`` when ``settings[key]`` differs from the trained ``control[key]``.

    :param settings: the env's ``info["control"]`` (:func:`rmpc_env.settings.control_settings_of`)
    :param control: the settings the model was trained for (strings compared exactly, numbers with ``np.isclose``)
    :param key: the setting to check
    :param owner: the model, for the message (e.g. ``"the RL policy runs/model.zip"``)
    """
    value, trained = settings.get(key), control[key]
    same = value == trained if isinstance(trained, str) else value is not None and np.isclose(float(value), trained)
    if not same:
        raise ValueError(
            f"{key}={value!r} is not supported by {owner}: it was trained with {key}={trained!r}; supported: {dict(control)}"
        )


def timed_prediction(model: Any, model_input: Any, deterministic: bool) -> tuple[np.ndarray, PolicyDiagnostics]:
    """``model.predict`` (SB3) clipped to the env's action bounds, timed.

    :param model: a stable-baselines3 model
    :param model_input: its observation (normalized as it was trained)
    :param deterministic: act with the mean action
    :return: ``(action, diagnostics)``: action float32 in [-1, 1] of the model's output shape;
        ``tracker_time_s`` is the model call's time (s), ``saturated`` the raw action reached the bounds
    """
    start = time.perf_counter()
    raw, _ = model.predict(model_input, deterministic=deterministic)
    raw = np.asarray(raw, dtype=np.float32)
    action = np.clip(raw, -1.0, 1.0).astype(np.float32)
    diagnostics = PolicyDiagnostics(
        xi=None,
        trajectory=None,
        planner_time_s=0.0,
        tracker_time_s=time.perf_counter() - start,
        raw_action=raw.copy(),
        saturated=bool(np.any(np.abs(raw) >= 1.0)),
        outside=False,
        fallback=False,
    )
    return action, diagnostics


def range_text(lo: float, hi: float = math.inf, lo_open: bool = False, hi_open: bool = False) -> str:
    """How the range of a refused number reads: ``in [lo, hi]`` (``(`` / ``)`` at an open end), or ``>= lo``
    (``> lo`` if ``lo_open``) without an upper bound."""
    if not math.isfinite(hi):
        return f"{'>' if lo_open else '>='} {lo:g}"
    return f"in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"

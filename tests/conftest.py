"""Fixtures shared by the test files: fake episode records.

A fake record has the structure of what :func:`benchmarks.harness.run_episode` returns (the
:class:`~benchmarks.records.EpisodeRecord` keys), built from an
:class:`~benchmarks.harness.EpisodeTask` without running the env, so that the sweep, the
store, the CLI and the report can be tested in milliseconds.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import pytest

from benchmarks.harness import EpisodeTask

FAKE_METRICS: dict[str, Any] = {
    "steps": 3,
    "success": True,
    "collision": False,
    "step_time_mean_ms": 1.0,
    "step_time_max_ms": 2.0,
    "tracker_time_mean_ms": 0.5,
    "tracker_time_max_ms": 0.7,
    "planner_time_mean_ms": 0.4,
    "planner_time_max_ms": 0.6,
    "step_time_p99_ms": 2.0,
}
"""The metrics of a finished fake episode: a 3-step success."""

FAKE_ERROR = "not run (test)"
"""The error line of a failed fake episode."""


def fake_episode_record(
    task: EpisodeTask, *, failed: bool = False, metrics: Mapping[str, Any] | None = None
) -> dict[str, Any]:
    """The record of ``task`` as ``run_episode`` returns it, without running the env.

    :param task: the episode (its key and env config are copied into the record)
    :param failed: a failed episode (status ``"failed"``, error :data:`FAKE_ERROR`, no metrics)
    :param metrics: the metrics of a finished episode (default :data:`FAKE_METRICS`)
    """
    return {
        "controller": task.controller,
        "scenario": task.scenario,
        "mu": task.mu,
        "seed": task.seed,
        "env_config": dict(task.env_config),
        "status": "failed" if failed else "ok",
        "error": FAKE_ERROR if failed else None,
        "series": None,
        "snapshot": None,
        "metrics": None if failed else dict(FAKE_METRICS if metrics is None else metrics),
        "wall_time_s": 0.0,
    }


@pytest.fixture()
def fake_episode() -> Callable[..., dict[str, Any]]:
    """:func:`fake_episode_record`: ``fake_episode(task)`` is a finished episode, ``fake_episode(task,
    failed=True)`` a failed one; a drop-in for ``benchmarks.executors.run_episode``."""
    return fake_episode_record

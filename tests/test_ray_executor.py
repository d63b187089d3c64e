"""The Ray executor runs the same episodes as the local one, with the same results."""

from __future__ import annotations

import pytest

ray = pytest.importorskip("ray", reason="the ray executor needs the 'ray' extra")

from benchmarks.executors import local_executor, make_executor  # noqa: E402
from benchmarks.harness import EpisodeTask  # noqa: E402

SHORT = {"duration": 1.5}


def _comparable(record: dict) -> tuple:
    metrics = {k: v for k, v in record["metrics"].items() if "time_" not in k and k != "deadline_misses"}  # wall clock
    series = {k: v for k, v in (record["series"] or {}).items() if k != "act_time_s"}
    return (record["controller"], record["scenario"], record["mu"], record["seed"]), metrics, series


def test_a_small_sweep_on_local_ray_equals_the_local_executor():
    tasks = [EpisodeTask("lqr", scenario, mu, 0, env_config=SHORT) for scenario, mu in (("normal", 1.0), ("aggressive", 0.3))]
    on_ray = sorted(_comparable(r) for r in make_executor("ray", workers=2)(tasks))
    assert not ray.is_initialized()  # the executor shut down the instance it started
    local = sorted(_comparable(r) for r in local_executor(1)(tasks))
    assert [r[0] for r in on_ray] == [r[0] for r in local]
    assert all(r[1]["steps"] == 30 for r in on_ray)
    assert on_ray == local

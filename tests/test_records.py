"""Episode records: compact arrays, the JSONL round trip, the append-only store."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from benchmarks.records import (
    SERIES_QUANTA,
    TIMING_SERIES,
    ResultsStore,
    decode_array,
    decode_record,
    decode_series,
    decode_timings,
    encode_array,
    encode_record,
    jsonable,
    record_key,
)

RESULTS = Path(__file__).resolve().parents[1] / "results"


def _same(a: Any, b: Any) -> bool:
    """Deep equality where NaN equals NaN and a tuple equals the list JSON makes of it."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return type(a) is type(b) and a == b


def _series(steps: int = 120) -> dict[str, np.ndarray]:
    """Per-step series of the shapes run_episode stores, with a road user that appears late."""
    rng = np.random.default_rng(7)
    t = np.arange(steps) * 0.05
    users_xy = np.stack([np.stack([15.0 * t + 40.0 * k, np.full(steps, 4.0 * k)], 1) for k in range(3)], axis=1)
    users_xy[:30, 2] = np.nan
    return {
        "t": t,
        "steering_angle": 0.05 * np.sin(t),
        "steering_rate": 0.05 * np.cos(t),
        "steering_angle_cmd": 0.05 * np.sin(t + 0.05),
        "steering_rate_cmd": 0.9 * np.cos(t),
        "rate_limited": np.abs(0.9 * np.cos(t)) > 0.6,
        "angle_limited": np.zeros(steps, bool),
        "action_clipped": t > 5.0,
        "servo_rate_saturated": np.abs(np.cos(t)) > 0.5,
        "xi": rng.normal(scale=0.1, size=(steps, 4)),
        "ego_xy": np.stack([15.0 * t, 4.0 - np.clip(t, 0.0, 4.0)], axis=1),
        "users_xy": users_xy,
        "act_time_s": rng.uniform(1e-4, 2e-2, size=steps),
        "min_distance_m": np.linspace(30.0, 2.0, steps),
        "lateral_acceleration_mps2": 3.0 * np.sin(t),
        "planner_time_s": rng.uniform(1e-4, 2e-2, size=steps),
        "tracker_time_s": np.full(steps, np.nan),  # a policy that reports no tracker time
    }


def _record(series: dict[str, np.ndarray]) -> dict[str, Any]:
    """A record as run_episode builds it: numpy scalars inside, NaN and inf values."""
    stored: dict[str, Any] = {name: encode_array(series[name], quantum) for name, quantum in SERIES_QUANTA.items()}
    stored |= {"users_kind": ["obstacle", "vehicle", "pedestrian"], "users_size": [[4.5, 2.0], [5.0, 2.0], [0.8, 0.8]]}
    return {
        "controller": "offline",
        "scenario": "unexpected",
        "mu": np.float64(0.3),
        "seed": np.int64(4),
        "env_config": {"duration": 6.0, "stiffness_factors": (1.1, 0.9)},
        "status": "ok",
        "error": None,
        "metrics": {
            "steps": np.int64(120),
            "rms_e_y": np.float64(0.02),
            "planner_time_mean_ms": math.nan,
            "success": np.bool_(True),
        },
        "series": stored,
        "timings": {name: encode_array(series[name]) for name in TIMING_SERIES},
        "snapshot": {"event": "pedestrian", "time_s": 5.55, "obs": {"ego": np.arange(7.0), "v2x": [1.0, 0.0, 4.8]}},
        "xi_source": "policy",
        "xi_max": [1.0, math.inf, 0.2, math.inf],
        "wall_time_s": 1.25,
    }


def test_encode_array_round_trip_is_float32_exact():
    array = np.random.default_rng(0).normal(size=(30, 4, 2))
    array[3, 1, 0] = np.nan
    decoded = decode_array(encode_array(array))
    assert decoded.shape == array.shape
    np.testing.assert_array_equal(decoded, array.astype(np.float32).astype(float))


def test_quantized_encoding_is_exact_to_half_a_quantum_and_keeps_nan():
    t = np.arange(300) * 0.05
    tracks = np.stack([np.stack([15.0 * t, 4.0 - 0.5 * np.sin(t)], axis=1)] * 3, axis=1)  # (300, 3, 2)
    tracks[:40, 2, :] = np.nan  # a road user that appears later
    encoded = encode_array(tracks, quantum=1e-3)
    decoded = decode_array(encoded)
    assert decoded.shape == tracks.shape
    np.testing.assert_array_equal(np.isnan(decoded), np.isnan(tracks))
    finite = np.isfinite(tracks)
    assert np.max(np.abs(decoded[finite] - tracks[finite])) <= 0.5e-3 + 1e-9
    assert len(encoded["zlib_b64"]) < len(encode_array(tracks)["zlib_b64"]) / 3
    with pytest.raises(ValueError, match="quantum"):
        encode_array(tracks, quantum=0.0)


def test_a_record_survives_the_jsonl_round_trip(tmp_path: Path):
    series = _series()
    record = _record(series)
    store = ResultsStore(tmp_path / "episodes.jsonl")
    store.append(jsonable(record))
    store.append(jsonable(record) | {"seed": 5, "status": "failed", "error": "RuntimeError: x\ny", "metrics": None})

    first, second = store.load()
    assert "\n" not in encode_record(first) and _same(decode_record(encode_record(first)), first)
    # every field comes back as plain Python, equal to what was written (NaN, inf, tuples as lists)
    assert _same(first, jsonable(record))
    assert type(first["mu"]) is float and type(first["seed"]) is int and first["metrics"]["success"] is True
    assert math.isnan(first["metrics"]["planner_time_mean_ms"]) and first["xi_max"][1] == math.inf
    assert record_key(first) == ("offline", "unexpected", 0.3, 4) and record_key(second)[3] == 5
    assert second["status"] == "failed" and second["metrics"] is None and second["error"] == "RuntimeError: x\ny"
    # the series decode to the arrays, exact to half their storage quantum, NaN where they were NaN
    decoded = decode_series(first)
    assert decoded is not None
    for name, quantum in SERIES_QUANTA.items():
        assert decoded[name].shape == series[name].shape, name
        np.testing.assert_array_equal(np.isnan(decoded[name]), np.isnan(series[name]), err_msg=name)
        finite = np.isfinite(series[name])
        assert np.max(np.abs(decoded[name][finite] - series[name][finite])) <= quantum / 2 * (1 + 1e-6), name
    assert decoded["users_kind"] == ["obstacle", "vehicle", "pedestrian"] and decoded["users_size"][2] == [0.8, 0.8]
    assert decode_series(second | {"series": None}) is None
    # every step's times come back float32-exact, NaN kept; a record without them (older) gives None
    timings = decode_timings(first)
    assert timings is not None and set(timings) == set(TIMING_SERIES)
    for name in TIMING_SERIES:
        np.testing.assert_array_equal(timings[name], series[name].astype(np.float32).astype(float), err_msg=name)
    assert decode_timings({k: v for k, v in first.items() if k != "timings"}) is None


def _minimal(seed: int, **fields: Any) -> dict[str, Any]:
    """The smallest valid record: its key, env config, status and the required metrics."""
    record = {"controller": "lqr", "scenario": "normal", "mu": 1.0, "seed": seed, "env_config": {}, "status": "ok"}
    return record | {"error": None, "metrics": {"success": True, "steps": 10}} | fields


def test_failed_episodes_are_kept_unless_retried(tmp_path: Path):
    store = ResultsStore(tmp_path / "episodes.jsonl")
    store.append(_minimal(0, status="failed", error="boom", metrics=None))
    assert store.finished_keys() == {("lqr", "normal", 1.0, 0)}
    assert store.finished_keys(retry_failed=True) == set()


def test_an_append_after_a_truncated_line_starts_a_new_line(tmp_path: Path):
    store = ResultsStore(tmp_path / "episodes.jsonl")
    store.append(_minimal(0))
    with store.path.open("a") as handle:
        handle.write('{"controller": "lqr", "scen')  # the process died in the middle of a line
    store.append(_minimal(1))
    assert [r["seed"] for r in store.load()] == [0, 1]


@pytest.mark.parametrize("folder", ["default", "stress", "rl"])
def test_the_committed_results_files_still_load(folder: str):
    """Every episode of the committed run (its run.json: controllers x scenarios x mu x seeds) loads, once."""
    run = json.loads((RESULTS / folder / "run.json").read_text())
    count = len(run["controllers"]) * len(run["scenarios"]) * len(run["mu"]) * len(run["seeds"])
    records = ResultsStore(RESULTS / folder / "episodes.jsonl").load()
    assert len(records) == count and len({record_key(r) for r in records}) == count
    with_series = [r for r in records if r["series"]]
    for record in with_series[:5]:
        series = decode_series(record)
        assert series is not None and record["metrics"] is not None
        steps = record["metrics"]["steps"]
        assert series["t"].shape == (steps,) and series["xi"].shape == (steps, 4)
        assert series["users_xy"].shape == (steps, len(series["users_kind"]), 2)

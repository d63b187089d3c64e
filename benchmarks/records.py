"""The episode record of the benchmark and its JSONL file: defined once.

:func:`benchmarks.harness.run_episode` returns one :class:`EpisodeRecord` per episode,
:class:`ResultsStore` appends it as one line of ``episodes.jsonl``, and
:mod:`benchmarks.report` and :mod:`benchmarks.cli` read it back. A record is a plain
JSON object (a :class:`~typing.TypedDict` here), so the file stays readable with any JSON
tool. Non-finite floats are written as JSON's ``NaN`` / ``Infinity`` extensions (Python's
``json`` default).

Per-step series are stored compactly by :func:`encode_array` (zlib + base64, optionally
quantized to :data:`SERIES_QUANTA`) and read back by :func:`decode_series`.
"""

from __future__ import annotations

import base64
import json
import os
import warnings
import zlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal, NotRequired, TypedDict, cast

import numpy as np

__all__ = [
    "SERIES_QUANTA",
    "TIMING_SERIES",
    "EncodedArray",
    "EpisodeRecord",
    "Metrics",
    "RecordKey",
    "ResultsStore",
    "Snapshot",
    "decode_array",
    "decode_record",
    "decode_series",
    "decode_timings",
    "encode_array",
    "encode_record",
    "jsonable",
    "record_key",
]

RecordKey = tuple[str, str, float, int]
"""``(controller, scenario, mu, seed)``: what identifies an episode of a sweep."""

Metrics = dict[str, float | int | bool]
"""Flat metrics of one episode, as :func:`benchmarks.metrics.episode_metrics` returns them
(times in ms, distances in m, angles in rad, counts of control steps, flags)."""

Status = Literal["ok", "failed"]


class EncodedArray(TypedDict):
    """A numpy array as JSON text (see :func:`encode_array`)."""

    dtype: Literal["float32", "delta_int32"]
    shape: list[int]
    zlib_b64: str
    quantum: NotRequired[float]
    """Resolution of a ``delta_int32`` array (unit of the array)."""
    nan_mask_b64: NotRequired[str]
    """Bit mask of the NaN entries of a ``delta_int32`` array (row-major order)."""


class Snapshot(TypedDict):
    """The observation of one step, kept for the report's APF heat map.

    ``event`` is the furthest of ``"start"`` < ``"warning"`` (V2X warning received) <
    ``"pedestrian"`` (pedestrian visible) that the episode reached, and ``obs`` (the env's
    Dict observation as lists) and ``time_s`` (s) are of the first step that reached it.
    """

    event: str
    time_s: float
    obs: dict[str, list[Any]]


class EpisodeRecord(TypedDict):
    """One episode of the benchmark, as one line of ``episodes.jsonl``.

    The key fields (``controller``, ``scenario``, ``mu``, ``seed``) and ``env_config``
    say what ran; ``status`` is ``"ok"`` or ``"failed"`` (then ``error`` holds the
    exception and a short traceback, and ``metrics`` and ``series`` are None).

    ``series``, when kept, maps each name of :data:`SERIES_QUANTA` to an
    :class:`EncodedArray` of one row per control step (``t``, ``steering_angle``,
    ``steering_rate`` (applied), ``steering_angle_cmd``, ``steering_rate_cmd``
    (commanded), the 0/1 flags ``rate_limited``, ``angle_limited``, ``action_clipped``,
    ``servo_rate_saturated``, ``act_time_s``, ``min_distance_m``, ``lateral_acceleration_mps2``
    (absent in older records): shape (T,); ``xi`` (T, 4);
    ``ego_xy`` (T, 2); ``users_xy`` (T, M, 2) for M road users, NaN while absent), plus
    ``users_kind`` (M strings: ``vehicle``, ``pedestrian``, ``obstacle``) and
    ``users_size`` (M ``[length, width]`` in m).
    """

    controller: str
    design: NotRequired[str | None]
    """The RMPC design of a built-in controller (``"paper"``, ``"project"``), ``None`` for any other (absent in
    older records)."""
    scenario: str
    mu: float
    seed: int
    env_config: dict[str, Any]
    status: Status
    error: str | None
    metrics: Metrics | None
    series: dict[str, Any] | None
    snapshot: Snapshot | None
    wall_time_s: float
    """Wall-clock time of the whole episode (s), env construction included; NaN if unknown."""
    xi_source: NotRequired[str]
    """``"policy"`` (the policy's own plan) or how the error state was measured instead."""
    xi_max: NotRequired[list[float]]
    """Bounds ``|xi_j| <= xi_max_j`` the state violations were counted against (m, m/s, rad, rad/s)."""
    video: NotRequired[str]
    """Path of the episode's GIF, if one was recorded."""
    timings: NotRequired[dict[str, EncodedArray]]
    """The per-step computation times of every episode (also without ``series``): each name of
    :data:`TIMING_SERIES` -> a float32 :class:`EncodedArray` of shape (T,) (s, NaN where
    unknown), so the report's percentiles pool every step exactly; absent in records made
    before they were stored (:func:`decode_timings` then returns None)."""
    actuator: NotRequired[dict[str, Any]]
    """What the limit flags were judged against: ``action_type``, ``Ts`` (s),
    ``steering_rate_max`` (rad/s), ``steering_angle_max`` (rad),
    ``steering_servo_time_constant_s`` (s); see :func:`benchmarks.metrics.limit_flags`."""


def record_key(record: Mapping[str, Any]) -> RecordKey:
    """The ``(controller, scenario, mu, seed)`` key of a record."""
    return (str(record["controller"]), str(record["scenario"]), float(record["mu"]), int(record["seed"]))


def is_record(value: Any) -> bool:
    """Whether a decoded JSON value has the shape of an episode record (its key fields and status)."""
    if not isinstance(value, dict):
        return False
    try:
        record_key(value)
    except (KeyError, TypeError, ValueError):
        return False
    metrics = value.get("metrics")
    return isinstance(value.get("status"), str) and (metrics is None or isinstance(metrics, dict))


# --------------------------------------------------------------------------- compact arrays


def _pack(data: bytes) -> str:
    return base64.b64encode(zlib.compress(data, 9)).decode("ascii")


def _unpack(text: str) -> bytes:
    return zlib.decompress(base64.b64decode(text))


def encode_array(array: np.ndarray, quantum: float | None = None) -> EncodedArray:
    """Encode an array compactly as JSON-friendly text (zlib-compressed, base64).

    :param array: any shape; the first axis is time
    :param quantum: None: store float32. Else store ``round(x / quantum)`` as int32
        differences along the first axis (smooth per-step series then compress ~10x),
        exact to ``quantum / 2``; NaN entries are kept in a bit mask.
    :raises ValueError: if ``quantum`` is not finite and > 0, or a value is too large for it
    """
    values = np.asarray(array, dtype=float)
    if quantum is None:
        data = np.ascontiguousarray(values.astype(np.float32))
        return {"dtype": "float32", "shape": list(data.shape), "zlib_b64": _pack(data.tobytes())}
    if not (np.isfinite(quantum) and quantum > 0):
        raise ValueError(f"quantum must be finite and > 0, got {quantum!r}")
    nan = ~np.isfinite(values)
    steps = np.round(np.where(nan, 0.0, values) / quantum)
    if steps.size and np.max(np.abs(steps)) >= 2**30:
        raise ValueError(f"values up to {np.max(np.abs(values[~nan])):.3g} are too large for quantum {quantum}")
    deltas = np.diff(steps, axis=0, prepend=0.0) if steps.ndim and steps.shape[0] else steps
    encoded: EncodedArray = {
        "dtype": "delta_int32",
        "quantum": float(quantum),
        "shape": list(values.shape),
        "zlib_b64": _pack(np.ascontiguousarray(deltas.astype(np.int32)).tobytes()),
    }
    if nan.any():
        encoded["nan_mask_b64"] = _pack(np.packbits(nan.ravel()).tobytes())
    return encoded


def decode_array(encoded: Mapping[str, Any]) -> np.ndarray:
    """Inverse of :func:`encode_array` (returns float64 of the stored shape)."""
    shape = tuple(encoded["shape"])
    if encoded["dtype"] == "float32":
        return np.frombuffer(_unpack(encoded["zlib_b64"]), dtype=np.float32).reshape(shape).astype(float)
    deltas = np.frombuffer(_unpack(encoded["zlib_b64"]), dtype=np.int32).reshape(shape).astype(np.int64)
    values = (np.cumsum(deltas, axis=0) if deltas.ndim and shape[0] else deltas) * float(encoded["quantum"])
    if "nan_mask_b64" in encoded:
        size = int(np.prod(shape))
        mask = np.unpackbits(np.frombuffer(_unpack(encoded["nan_mask_b64"]), dtype=np.uint8))[:size].astype(bool)
        values = np.where(mask.reshape(shape), np.nan, values)
    return values


SERIES_QUANTA: dict[str, float] = {
    "t": 1e-4,  # s
    "steering_angle": 1e-6,  # rad, applied at the end of the control period
    "steering_rate": 1e-6,  # rad/s, applied, mean over the control period
    "steering_angle_cmd": 1e-8,  # rad, commanded over the control period
    "steering_rate_cmd": 1e-7,  # rad/s, commanded over the control period
    "rate_limited": 1.0,  # 0/1 flags of the env's info (per control period)
    "angle_limited": 1.0,
    "action_clipped": 1.0,
    "servo_rate_saturated": 1.0,
    "xi": 1e-5,  # m, m/s, rad, rad/s
    "ego_xy": 1e-3,  # m
    "users_xy": 1e-3,  # m
    "act_time_s": 1e-6,  # s
    "min_distance_m": 1e-3,  # m
    "lateral_acceleration_mps2": 1e-5,  # m/s^2, the plant's a_y at the end of the period
}
"""The per-step series kept in a record (figures, recomputing the counts), with their
storage resolution; a series too large for its quantum is stored as float32."""


def decode_series(record: Mapping[str, Any]) -> dict[str, Any] | None:
    """The per-step series of a record: encoded arrays as numpy arrays, other entries as
    stored (``users_kind``, ``users_size``); None if the record has no series."""
    series = record.get("series")
    if not series:
        return None
    decoded: dict[str, Any] = {}
    for name, value in series.items():
        decoded[name] = decode_array(value) if isinstance(value, Mapping) and "zlib_b64" in value else value
    return decoded


TIMING_SERIES: tuple[str, ...] = ("act_time_s", "planner_time_s", "tracker_time_s")
"""The per-step times (s) kept in every record's ``timings``: the timed ``policy.act`` call
(the whole step), and the planner's and the tracker's share as the policy reports them."""


def decode_timings(record: Mapping[str, Any]) -> dict[str, np.ndarray] | None:
    """The per-step times of a record (:data:`TIMING_SERIES` -> float arrays (T,), s), or
    None if the record has none (a failed episode, or a record made before they were stored)."""
    timings = record.get("timings")
    if not timings:
        return None
    return {name: decode_array(timings[name]) for name in TIMING_SERIES if name in timings}


# --------------------------------------------------------------------------- JSON lines


def jsonable(value: Any) -> Any:
    """``value`` with numpy scalars and arrays (also inside mappings and sequences) as plain
    Python; mapping keys become strings, tuples lists, NaN stays NaN."""
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value


def encode_record(record: Mapping[str, Any]) -> str:
    """One record as one JSON line (no trailing newline); NaN and inf as ``NaN`` / ``Infinity``."""
    return json.dumps(record, allow_nan=True)


def decode_record(line: str) -> EpisodeRecord:
    """Inverse of :func:`encode_record`.

    :raises json.JSONDecodeError: if ``line`` is not one complete JSON value
    """
    return cast(EpisodeRecord, json.loads(line))


class ResultsStore:
    """Append-only JSONL file of episode records, one flushed line per episode.

    :param path: the JSONL file (created with its directory on first append)
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)

    def load(self) -> list[EpisodeRecord]:
        """All complete records in file order.

        A line that is not an episode record (a truncated line of an interrupted write, a
        corrupt line, valid JSON of another shape) is skipped with one ``UserWarning`` that
        counts them and names their line numbers.
        """
        if not self.path.exists():
            return []
        records = []
        skipped: list[int] = []
        with self.path.open("r", encoding="utf-8", errors="replace") as handle:
            for number, line in enumerate(handle, start=1):
                line = line.strip()
                if not line:
                    continue
                try:
                    record = decode_record(line)
                except json.JSONDecodeError:
                    skipped.append(number)
                    continue
                if not is_record(record):
                    skipped.append(number)
                    continue
                records.append(record)
        if skipped:
            shown = ", ".join(map(str, skipped[:10])) + (", ..." if len(skipped) > 10 else "")
            warnings.warn(
                f"{self.path}: skipped {len(skipped)} line(s) that are not episode records "
                f"(truncated, corrupt or of another shape; line {shown}); their episodes count as not run",
                UserWarning,
                stacklevel=2,
            )
        return records

    def finished_keys(self, retry_failed: bool = False) -> set[RecordKey]:
        """Keys of the episodes already recorded (failed ones too, unless ``retry_failed``)."""
        return {record_key(r) for r in self.load() if not (retry_failed and r.get("status") != "ok")}

    def append(self, record: Mapping[str, Any]) -> None:
        """Write one record as one line and flush it to disk (after a newline if the file
        ends in a truncated line)."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        needs_newline = self.path.exists() and self.path.stat().st_size > 0 and not self._ends_with_newline()
        with self.path.open("a", encoding="utf-8") as handle:
            if needs_newline:
                handle.write("\n")
            handle.write(encode_record(record) + "\n")
            handle.flush()
            os.fsync(handle.fileno())

    def _ends_with_newline(self) -> bool:
        with self.path.open("rb") as handle:
            handle.seek(-1, os.SEEK_END)
            return handle.read(1) == b"\n"

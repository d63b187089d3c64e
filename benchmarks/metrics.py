"""Per-episode metrics of the benchmark, as pure functions on numpy arrays.

Every function takes the per-step series of one episode (shape ``(T,)`` or ``(T, k)``,
one row per control step) and returns plain Python numbers, so the results serialize to
JSON directly. Missing quantities (for example the error state of a policy without a
planner) are ``NaN`` and are skipped by the statistics (a statistic with no finite
input is ``NaN``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from controllers.base import INTERVENTION_REASONS
from rmpc_env.model import DEFAULT_TS_S

__all__ = [
    "DEFAULT_STATE_MAX",
    "ERROR_STATE_NAMES",
    "count_steps",
    "deadline_misses",
    "episode_metrics",
    "error_state_stats",
    "input_vibration",
    "intervention_metrics",
    "lateral_jerk",
    "limit_flags",
    "max_abs",
    "pooled_intervention_rate",
    "rms",
    "rms_above",
    "sign_reversals",
    "state_violations",
    "time_to_complete",
    "timing_stats",
    "total_variation",
]

ERROR_STATE_NAMES: tuple[str, ...] = ("e_y", "de_y", "e_psi", "de_psi")
"""Names of the four tracking-error states, in the order of ``xi[:, :4]``."""

DEFAULT_STATE_MAX: tuple[float, float, float, float] = (1.0, math.inf, 0.2, math.inf)
"""State-constraint bounds ``|xi| <= xi_max`` for ``e_y`` (m), ``de_y`` (m/s), ``e_psi`` (rad)
and ``de_psi`` (rad/s): the RMPC design constraints of ``controllers.rmpc.TrackerDesign``
(``e_y_max``, ``e_psi_max``; the rates are unconstrained), applied to every controller."""


def _as_float_array(values: Sequence[float] | np.ndarray, name: str) -> np.ndarray:
    array = np.asarray(values, dtype=float)
    if array.ndim != 1:
        raise ValueError(f"{name} must be one-dimensional (T,), got shape {array.shape}")
    return array


def timing_stats(times_s: Sequence[float] | np.ndarray) -> dict[str, float]:
    """Mean, maximum and 99th percentile of per-step computation times.

    :param times_s: per-step times (s), shape (T,); NaN entries are ignored
    :return: ``{"mean_ms", "max_ms", "p99_ms"}`` in milliseconds (NaN if no finite entry)
    """
    times = _as_float_array(times_s, "times_s")
    finite = times[np.isfinite(times)]
    if finite.size == 0:
        return {"mean_ms": float("nan"), "max_ms": float("nan"), "p99_ms": float("nan")}
    return {
        "mean_ms": float(np.mean(finite) * 1e3),
        "max_ms": float(np.max(finite) * 1e3),
        "p99_ms": float(np.percentile(finite, 99) * 1e3),
    }


def rms(values: Sequence[float] | np.ndarray) -> float:
    """Root mean square of ``values`` (shape (T,)); NaN if empty or all NaN."""
    array = _as_float_array(values, "values")
    finite = array[np.isfinite(array)]
    return float(np.sqrt(np.mean(finite**2))) if finite.size else float("nan")


def max_abs(values: Sequence[float] | np.ndarray) -> float:
    """Largest magnitude of ``values`` (shape (T,)); NaN if empty or all NaN."""
    array = _as_float_array(values, "values")
    finite = array[np.isfinite(array)]
    return float(np.max(np.abs(finite))) if finite.size else float("nan")


def error_state_stats(xi: np.ndarray) -> dict[str, float]:
    """RMS and maximum magnitude of each tracking-error state.

    :param xi: error states, shape (T, >=4), columns ``e_y`` (m), ``de_y`` (m/s),
        ``e_psi`` (rad), ``de_psi`` (rad/s); extra columns are ignored
    :return: ``{"rms_e_y", "max_e_y", "rms_de_y", ...}``
    """
    xi = np.asarray(xi, dtype=float)
    if xi.ndim != 2 or xi.shape[1] < 4:
        raise ValueError(f"xi must have shape (T, >=4), got {xi.shape}")
    stats: dict[str, float] = {}
    for j, name in enumerate(ERROR_STATE_NAMES):
        stats[f"rms_{name}"] = rms(xi[:, j])
        stats[f"max_{name}"] = max_abs(xi[:, j])
    return stats


def input_vibration(steering_rate_radps: Sequence[float] | np.ndarray) -> float:
    """Input vibration: ``sum_k |rate(k) - rate(k-1)|`` (rad/s), 0 for fewer than 2 steps."""
    rate = _as_float_array(steering_rate_radps, "steering_rate_radps")
    if rate.size < 2:
        return 0.0
    return float(np.nansum(np.abs(np.diff(rate))))


HIGH_FREQUENCY_HZ: float = 2.0
"""Lower edge of the band counted as steering vibration by :func:`rms_above` (Hz)."""

SIGN_DEADBAND_RADPS: float = 1e-3
"""Rates smaller than this (rad/s) have no sign for :func:`sign_reversals` (its default dead band)."""

REVERSAL_DEAD_BANDS_RADPS: tuple[float, ...] = (0.0, 1e-3, 1e-2)
"""The dead bands (rad/s) at which :func:`episode_metrics` counts the commanded rate's sign reversals: metric
``steering_rate_cmd_reversals_db{band:g}`` (:func:`reversals_metric`)."""

INPUT_REQUEST_RTOL: float = 1e-9
"""A control law's request counts as over its limit when ``|request| > limit (1 + INPUT_REQUEST_RTOL)``."""


def reversals_metric(dead_band_radps: float) -> str:
    """The metric key of the rate reversals at ``dead_band_radps``: ``steering_rate_cmd_reversals_db0.001``."""
    return f"steering_rate_cmd_reversals_db{dead_band_radps:g}"


def over_limit_steps(requests: Sequence[float] | np.ndarray, limits: Sequence[float] | np.ndarray) -> int | float:
    """Steps whose request exceeded its limit, ``|request| > limit (1 + INPUT_REQUEST_RTOL)``; NaN when no step has a
    request (a policy that does not report one)."""
    request = _as_float_array(requests, "requests")
    limit = _as_float_array(limits, "limits")
    known = np.isfinite(request) & np.isfinite(limit)
    if not known.any():
        return float("nan")
    return int(np.count_nonzero(np.abs(request[known]) > limit[known] * (1.0 + INPUT_REQUEST_RTOL)))


def total_variation(values: Sequence[float] | np.ndarray) -> float:
    """Total variation ``sum_k |v(k) - v(k-1)|`` of a series (its unit), 0 for fewer than 2 steps.

    Applied to the commanded steering angle (rad): how far the command travels in total.
    """
    array = _as_float_array(values, "values")
    return float(np.nansum(np.abs(np.diff(array)))) if array.size >= 2 else 0.0


def rms_above(values: Sequence[float] | np.ndarray, period_s: float, cutoff_hz: float = HIGH_FREQUENCY_HZ) -> float:
    """RMS of the part of a series above ``cutoff_hz`` (its unit), from its periodogram.

    The one-sided periodogram of the mean-removed series (``scipy.signal.periodogram``,
    boxcar window, sampled every ``period_s``) integrated over ``f > cutoff_hz`` is the
    mean square the components above the cutoff contribute (Parseval); its square root is
    returned. Applied to the commanded steering rate (rad/s) with the 2 Hz cutoff: the
    steering vibration a driver would feel, independent of the episode's length. NaN
    entries are dropped; 0 for fewer than 4 samples.

    :param values: series sampled every ``period_s``, shape (T,)
    :param period_s: sampling period (s), > 0
    :param cutoff_hz: lower edge of the band (Hz), >= 0
    """
    from scipy.signal import periodogram

    array = _as_float_array(values, "values")
    array = array[np.isfinite(array)]
    if not (period_s > 0 and cutoff_hz >= 0):
        raise ValueError(f"period_s must be > 0 and cutoff_hz >= 0, got {period_s!r}, {cutoff_hz!r}")
    if array.size < 4:
        return 0.0
    freqs, psd = periodogram(array, fs=1.0 / period_s, window="boxcar", detrend="constant", scaling="density")
    df = freqs[1] - freqs[0]
    return float(np.sqrt(np.sum(psd[freqs > cutoff_hz]) * df))


def sign_reversals(values: Sequence[float] | np.ndarray, deadband: float = SIGN_DEADBAND_RADPS) -> int:
    """Number of sign changes of a series, ignoring samples with ``|v| < deadband``.

    Applied to the commanded steering rate (rad/s): how often the steering reverses.
    """
    array = _as_float_array(values, "values")
    signs = np.sign(array[np.isfinite(array) & (np.abs(array) >= deadband)])
    return int(np.count_nonzero(signs[1:] != signs[:-1])) if signs.size >= 2 else 0


def _checked_period(period_s: float) -> float:
    """``period_s`` if it is a finite number > 0 (s), else a ValueError naming it."""
    if not (math.isfinite(period_s) and period_s > 0):
        raise ValueError(f"period_s must be finite and > 0 s, got {period_s!r}")
    return period_s


def deadline_misses(times_s: Sequence[float] | np.ndarray, period_s: float) -> int:
    """Number of steps whose computation time exceeded the control period, ``time > period_s``.

    Applied to the timed ``policy.act`` call (``act_time_s``) with the env's control period
    (``info["control"]["control_period_s"]``): the steps whose command would have come late on
    a real-time loop. NaN entries never count.

    :param times_s: per-step times (s), shape (T,)
    :param period_s: the control period (s), finite and > 0
    """
    times = _as_float_array(times_s, "times_s")
    period_s = _checked_period(period_s)
    with np.errstate(invalid="ignore"):
        return int(np.count_nonzero(times > period_s))


def time_to_complete(
    time_s: Sequence[float] | np.ndarray,
    warning_onset_s: Sequence[float] | np.ndarray,
    completed: Sequence[bool] | np.ndarray,
) -> float:
    """Seconds from the V2X warning onset to the first step at which the lane change is complete.

    :param time_s: env time at the end of each step (s), shape (T,)
    :param warning_onset_s: the warning's onset as known at the end of each step (s; NaN
        while no warning is on), shape (T,): ``time_s - v2x[TIME_SINCE_WARNING]`` of the
        physical observation
    :param completed: the env's ``lane_change_completed`` after each step, shape (T,)
    :return: ``time_s[k] - onset`` for the first completed step ``k`` and the first known
        onset; NaN if the lane change never completed (or no warning was seen)
    """
    times = _as_float_array(time_s, "time_s")
    onsets = _as_float_array(warning_onset_s, "warning_onset_s")
    done = np.asarray(completed, dtype=bool)
    if not (times.shape == onsets.shape == done.shape):
        raise ValueError(
            f"time_s, warning_onset_s and completed must have one shape, got {times.shape}, {onsets.shape}, {done.shape}"
        )
    known = np.flatnonzero(np.isfinite(onsets))
    finished = np.flatnonzero(done)
    if known.size == 0 or finished.size == 0:
        return float("nan")
    return float(times[finished[0]] - onsets[known[0]])


def lateral_jerk(lateral_acceleration_mps2: Sequence[float] | np.ndarray, period_s: float) -> np.ndarray:
    """Lateral jerk (m/s^3): the finite difference ``(a_y(k) - a_y(k-1)) / period_s`` of the
    lateral acceleration sampled once per control period, shape (T - 1,) (empty for T < 2).

    :param lateral_acceleration_mps2: ``a_y`` at the end of each step (m/s^2), shape (T,)
    :param period_s: the control period (s), finite and > 0
    """
    a_y = _as_float_array(lateral_acceleration_mps2, "lateral_acceleration_mps2")
    return np.diff(a_y) / _checked_period(period_s)


def count_steps(flags: Sequence[bool] | np.ndarray) -> int:
    """Number of steps where ``flags`` (shape (T,)) is true."""
    return int(np.count_nonzero(np.asarray(flags, dtype=bool)))


def limit_flags(
    steering_rate_cmd: Sequence[float] | np.ndarray,
    steering_angle_cmd: Sequence[float] | np.ndarray,
    action_clipped: Sequence[bool] | np.ndarray,
    action_type: str,
    rate_max: float,
    angle_max: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The env's per-control-period limit flags, recomputed from the commanded series.

    ``rate_limited = |rate_cmd| > rate_max or (rate mode and action_clipped)`` and
    ``angle_limited = |angle_cmd| > angle_max or (angle mode and action_clipped)``
    (``RmpcLaneChangeEnv`` docstring, Info): the command asked for more than the limit
    over the control period.

    :param steering_rate_cmd: commanded rate over each period (rad/s), (T,)
    :param steering_angle_cmd: commanded angle over each period (rad), (T,)
    :param action_clipped: the action was outside ``[-1, 1]``, (T,)
    :param action_type: ``"steering_rate"`` or ``"steering_angle"``
    :param rate_max: steering-rate limit (rad/s)
    :param angle_max: steering-angle limit (rad)
    :return: ``(rate_limited, angle_limited)``, boolean (T,)
    """
    rate = _as_float_array(steering_rate_cmd, "steering_rate_cmd")
    angle = _as_float_array(steering_angle_cmd, "steering_angle_cmd")
    clipped = np.asarray(action_clipped, dtype=bool)
    rate_mode = action_type == "steering_rate"
    with np.errstate(invalid="ignore"):
        rate_limited = (np.abs(rate) > rate_max) | (clipped & rate_mode)
        angle_limited = (np.abs(angle) > angle_max) | (clipped & (not rate_mode))
    return rate_limited, angle_limited


def state_violations(xi: np.ndarray, xi_max: Sequence[float] = DEFAULT_STATE_MAX) -> int:
    """Number of steps where any error state exceeds its bound, ``|xi_j| > xi_max_j``.

    :param xi: error states, shape (T, >=4); NaN entries never count as violations
    :param xi_max: bounds for the first ``len(xi_max)`` columns, each > 0 (``inf`` = none)
    """
    xi = np.asarray(xi, dtype=float)
    bounds = np.asarray(xi_max, dtype=float)
    if bounds.ndim != 1 or bounds.size == 0 or np.any(~(bounds > 0)):
        raise ValueError(f"xi_max must be a non-empty sequence of positive bounds, got {list(xi_max)}")
    if xi.ndim != 2 or xi.shape[1] < bounds.size:
        raise ValueError(f"xi must have shape (T, >={bounds.size}), got {xi.shape}")
    with np.errstate(invalid="ignore"):
        outside = np.abs(xi[:, : bounds.size]) > bounds
    return int(np.count_nonzero(np.any(outside, axis=1)))


def pooled_intervention_rate(metrics: Sequence[Mapping[str, Any]]) -> float:
    """Share of the control steps a safety filter replaced, pooled over episodes (0-1; NaN without steps).

    :param metrics: the episodes' metrics, each with ``steps`` and ``interventions`` (:func:`intervention_metrics`)
    """
    steps = sum(int(m["steps"]) for m in metrics)
    return sum(int(m["interventions"]) for m in metrics) / steps if steps else math.nan


def intervention_metrics(series: Mapping[str, np.ndarray]) -> dict[str, float | int]:
    """A safety filter's interventions in one episode, or ``{}`` for a policy without a filter.

    :param series: ``intervened`` (T,) and ``intervened_<reason>`` (T,) for each reason of
        :data:`~controllers.base.INTERVENTION_REASONS`: 1.0 where the filter replaced the step's action
        (for that reason), 0.0 where not, NaN for a policy that reports no filter
    :return: ``interventions`` (steps replaced), ``intervention_rate`` (their share of the steps, 0-1) and
        ``interventions_<reason>`` (steps where that check failed; a step can fail several)
    """
    if "intervened" not in series:
        return {}
    flags = _as_float_array(series["intervened"], "intervened")
    known = np.isfinite(flags)
    if not known.any():
        return {}
    metrics: dict[str, float | int] = {
        "interventions": int(np.count_nonzero(flags[known] > 0.5)),
        "intervention_rate": float(np.mean(flags[known] > 0.5)),
    }
    for reason in INTERVENTION_REASONS:
        values = _as_float_array(series.get(f"intervened_{reason}", np.full(flags.shape, np.nan)), reason)
        metrics[f"interventions_{reason}"] = int(np.count_nonzero(values[np.isfinite(values)] > 0.5))
    return metrics


def episode_metrics(
    series: Mapping[str, np.ndarray], xi_max: Sequence[float] = DEFAULT_STATE_MAX, period_s: float = DEFAULT_TS_S
) -> dict[str, float | int | bool]:
    """All metrics of one episode from its per-step series.

    :param series: arrays with one row per control step (length T):
        ``act_time_s``, ``planner_time_s``, ``tracker_time_s`` (s; NaN where unknown),
        ``xi`` (T, 4), ``steering_angle`` (rad), ``steering_rate`` (rad/s) (applied),
        ``angle_limited``, ``rate_limited`` (per control period: the command asked for
        more than the limit, see :func:`limit_flags`), ``action_clipped``, ``crashed``,
        ``offroad``, ``lane_change_completed`` (bool), ``min_distance_m`` (m), ``reward``;
        optional: ``goal_reached`` (bool, a recorded scene's goal region: then ``success`` is it,
        not the lane change, with no collision and no off-road), ``steering_rate_cmd`` (rad/s,
        commanded), ``servo_rate_saturated`` (bool),
        ``lateral_acceleration_mps2`` (the plant's ``a_y = dvy/dt + vx r`` at the end of each
        step, m/s^2), ``time_end_s`` (env time at the end of each step, s) with
        ``warning_onset_s`` (s, NaN while no warning is on, see :func:`time_to_complete`)
    :param xi_max: state-constraint bounds for :func:`state_violations`
    :param period_s: the control period (s), the sampling period of the series and the
        deadline of :func:`deadline_misses`
    :return: a flat dict of numbers (times in ms), JSON-serializable: ``rate_limit_steps``
        and ``angle_limit_steps`` count the steps whose command asked for more than the
        limit; ``servo_rate_saturation_steps`` the steps where the angle servo ran at its
        rate limit at some plant sub-step (its internal saturation, not a violation);
        ``max_steering_rate_cmd_radps`` the largest commanded rate magnitude; vibration,
        on the commanded series (the applied ones where no command is stored):
        ``steering_angle_cmd_tv_rad`` (:func:`total_variation` of the angle),
        ``steering_rate_cmd_rms_above_2hz_radps`` (:func:`rms_above` of the rate) and
        ``steering_rate_cmd_reversals_db{band}`` (:func:`sign_reversals` of the rate at each dead band of
        :data:`REVERSAL_DEAD_BANDS_RADPS`); with the optional ``input_request`` and ``input_limit`` (the control
        law's request before any clip and its bound, per step), ``input_request_over_limit_steps``
        (:func:`over_limit_steps`); with ``planner_reanchored`` (the planner replanned from the measured state, not
        from its previous plan: ``reinit_threshold_m`` / ``reinit_heading_rad`` exceeded), ``planner_reanchors``;
        ``input_vibration_radps`` is the total variation of the applied rate;
        ``deadline_misses`` counts the steps whose ``act_time_s`` exceeded ``period_s``;
        steering effort ``rms_steering_angle_rad`` and ``rms_steering_rate_radps`` are the
        RMS of the applied angle and rate; with the optional series, comfort
        ``max_lateral_acceleration_mps2`` (largest ``|a_y|``) and ``max_lateral_jerk_mps3``
        (largest ``|`` :func:`lateral_jerk` ``|``, a finite difference over the control period),
        and ``time_to_complete_s`` (:func:`time_to_complete`, NaN if not completed); with the optional
        ``intervened`` series of a safety-filtered policy, :func:`intervention_metrics`
    """
    steps = len(np.asarray(series["steering_angle"]))
    metrics: dict[str, float | int | bool] = {"steps": steps}
    for prefix, key in (("step", "act_time_s"), ("planner", "planner_time_s"), ("tracker", "tracker_time_s")):
        for stat, value in timing_stats(series[key]).items():
            metrics[f"{prefix}_time_{stat}"] = value
    metrics.update(error_state_stats(series["xi"]))
    metrics["max_steering_angle_rad"] = max_abs(series["steering_angle"])
    metrics["max_steering_rate_radps"] = max_abs(series["steering_rate"])
    metrics["input_vibration_radps"] = input_vibration(series["steering_rate"])
    metrics["angle_limit_steps"] = count_steps(series["angle_limited"])
    metrics["rate_limit_steps"] = count_steps(series["rate_limited"])
    if "servo_rate_saturated" in series:
        metrics["servo_rate_saturation_steps"] = count_steps(series["servo_rate_saturated"])
    if "steering_rate_cmd" in series:
        metrics["max_steering_rate_cmd_radps"] = max_abs(series["steering_rate_cmd"])
    angle_cmd = series["steering_angle_cmd"] if "steering_angle_cmd" in series else series["steering_angle"]
    rate_cmd = series["steering_rate_cmd"] if "steering_rate_cmd" in series else series["steering_rate"]
    metrics["steering_angle_cmd_tv_rad"] = total_variation(angle_cmd)
    metrics["steering_rate_cmd_rms_above_2hz_radps"] = rms_above(rate_cmd, period_s)
    for band in REVERSAL_DEAD_BANDS_RADPS:
        metrics[reversals_metric(band)] = sign_reversals(rate_cmd, band)
    if "planner_reanchored" in series:
        metrics["planner_reanchors"] = count_steps(series["planner_reanchored"])
    if "input_request" in series and "input_limit" in series:
        over = over_limit_steps(series["input_request"], series["input_limit"])
        if not math.isnan(over):  # a policy that reports no request has no such metric
            metrics["input_request_over_limit_steps"] = over
    metrics["action_clipped_steps"] = count_steps(series["action_clipped"])
    metrics["state_violation_steps"] = state_violations(series["xi"], xi_max)
    metrics["collision"] = bool(np.any(np.asarray(series["crashed"], dtype=bool)))
    metrics["offroad"] = bool(np.any(np.asarray(series["offroad"], dtype=bool)))
    distances = np.asarray(series["min_distance_m"], dtype=float)
    finite = distances[np.isfinite(distances)]
    metrics["min_distance_m"] = float(np.min(finite)) if finite.size else float("nan")
    completed = np.asarray(series["lane_change_completed"], dtype=bool)
    metrics["lane_change_completed"] = bool(np.any(completed))
    metrics["return"] = float(np.nansum(np.asarray(series["reward"], dtype=float)))
    metrics["deadline_misses"] = deadline_misses(series["act_time_s"], period_s)
    metrics["rms_steering_angle_rad"] = rms(series["steering_angle"])
    metrics["rms_steering_rate_radps"] = rms(series["steering_rate"])
    if "lateral_acceleration_mps2" in series:
        a_y = series["lateral_acceleration_mps2"]
        metrics["max_lateral_acceleration_mps2"] = max_abs(a_y)
        metrics["max_lateral_jerk_mps3"] = max_abs(lateral_jerk(a_y, period_s))
    if "time_end_s" in series and "warning_onset_s" in series:
        metrics["time_to_complete_s"] = time_to_complete(
            series["time_end_s"], series["warning_onset_s"], series["lane_change_completed"]
        )
    metrics.update(intervention_metrics(series))
    done = metrics["lane_change_completed"]
    if "goal_reached" in series:  # a recorded scene: its goal region instead of the lane change
        done = metrics["goal_reached"] = bool(np.any(np.asarray(series["goal_reached"], dtype=bool)))
    metrics["success"] = bool(done and not metrics["collision"] and not metrics["offroad"])
    return metrics

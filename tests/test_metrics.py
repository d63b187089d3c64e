"""Benchmark metrics on hand-made trajectories with known values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from benchmarks.metrics import (
    count_steps,
    deadline_misses,
    episode_metrics,
    error_state_stats,
    input_vibration,
    lateral_jerk,
    limit_flags,
    max_abs,
    rms,
    state_violations,
    time_to_complete,
    timing_stats,
)


def test_rms_and_max_of_a_square_wave_and_a_sine():
    assert rms([1.0, -1.0, 1.0, -1.0]) == pytest.approx(1.0)
    assert rms([3.0, 4.0]) == pytest.approx(math.sqrt(12.5))
    t = np.linspace(0.0, 1.0, 10_001)
    sine = 2.0 * np.sin(2 * np.pi * 5 * t)
    assert rms(sine) == pytest.approx(2.0 / math.sqrt(2.0), rel=1e-3)
    assert max_abs([0.5, -3.0, 2.0]) == 3.0


def test_nan_entries_are_ignored_and_all_nan_gives_nan():
    assert rms([np.nan, 3.0, 4.0]) == pytest.approx(math.sqrt(12.5))
    assert math.isnan(rms([np.nan, np.nan]))
    assert math.isnan(max_abs([]))


def test_timing_stats_in_milliseconds():
    times = np.full(100, 0.001)
    times[-1] = 0.050
    stats = timing_stats(times)
    assert stats["mean_ms"] == pytest.approx((99 * 1.0 + 50.0) / 100)
    assert stats["max_ms"] == pytest.approx(50.0)
    assert 1.0 <= stats["p99_ms"] <= 50.0
    assert math.isnan(timing_stats([np.nan])["mean_ms"])


def test_error_state_stats_per_column():
    xi = np.zeros((4, 6))
    xi[:, 0] = [1.0, -1.0, 1.0, -1.0]  # e_y: RMS 1, max 1
    xi[:, 2] = [0.0, 0.0, 0.0, -0.2]  # e_psi: RMS 0.1, max 0.2
    xi[:, 5] = 99.0  # extra augmented-state columns are ignored
    stats = error_state_stats(xi)
    assert stats["rms_e_y"] == pytest.approx(1.0)
    assert stats["max_e_y"] == pytest.approx(1.0)
    assert stats["rms_e_psi"] == pytest.approx(0.1)
    assert stats["max_e_psi"] == pytest.approx(0.2)
    assert stats["rms_de_y"] == 0.0 and stats["max_de_psi"] == 0.0
    with pytest.raises(ValueError, match="xi"):
        error_state_stats(np.zeros((5, 3)))


def test_input_vibration_sums_absolute_rate_changes():
    assert input_vibration([0.0, 0.5, -0.5, -0.5, 0.0]) == pytest.approx(0.5 + 1.0 + 0.0 + 0.5)
    assert input_vibration([0.3]) == 0.0
    assert input_vibration(np.full(50, 0.2)) == 0.0


def test_counts_of_limited_steps_and_state_violations():
    assert count_steps([True, False, True, True]) == 3
    xi = np.array(
        [
            [0.5, 0.0, 0.0, 0.0],  # inside
            [1.5, 0.0, 0.0, 0.0],  # e_y out
            [0.0, 0.0, 0.2, 0.0],  # e_psi out
            [1.5, 3.0, 0.2, 0.0],  # several out, counted once
            [np.nan, 0.0, 0.0, 0.0],  # unknown: not a violation
        ]
    )
    assert state_violations(xi, (1.0, 2.0, 0.15, 0.5)) == 3
    assert state_violations(xi, (1.0, np.inf, np.inf, np.inf)) == 2  # inf = unconstrained
    with pytest.raises(ValueError, match="xi_max"):
        state_violations(xi, (1.0, -2.0))


def _episode(steps: int = 40) -> dict[str, np.ndarray]:
    rate = np.zeros(steps)
    rate[10:20] = 0.6
    rate[20:30] = -0.6
    angle = np.cumsum(rate) * 0.05
    rate_cmd = rate.copy()
    rate_cmd[10:15] = 0.9  # asked for more than 0.6 rad/s over 5 periods; the servo gave 0.6
    angle_cmd = np.concatenate([[0.0], angle[:-1]]) + rate_cmd * 0.05
    rate_limited, angle_limited = limit_flags(rate_cmd, angle_cmd, np.zeros(steps, bool), "steering_angle", 0.6, 0.3)
    xi = np.zeros((steps, 4))
    xi[:, 0] = 0.2
    return {
        "act_time_s": np.full(steps, 0.002),
        "planner_time_s": np.full(steps, 0.0015),
        "tracker_time_s": np.full(steps, 0.0005),
        "xi": xi,
        "steering_angle": angle,
        "steering_rate": rate,
        "steering_rate_cmd": rate_cmd,
        "steering_angle_cmd": angle_cmd,
        "angle_limited": angle_limited,
        "rate_limited": rate_limited,
        "servo_rate_saturated": rate != 0.0,
        "action_clipped": np.zeros(steps, bool),
        "crashed": np.zeros(steps, bool),
        "offroad": np.zeros(steps, bool),
        "lane_change_completed": np.arange(steps) >= 35,
        "min_distance_m": np.linspace(30.0, 5.0, steps),
        "reward": np.full(steps, 0.5),
    }


def test_episode_metrics_of_a_clean_lane_change():
    metrics = episode_metrics(_episode())
    assert metrics["steps"] == 40
    assert metrics["step_time_mean_ms"] == pytest.approx(2.0)
    assert metrics["tracker_time_max_ms"] == pytest.approx(0.5)
    assert metrics["planner_time_mean_ms"] == pytest.approx(1.5)
    assert metrics["rms_e_y"] == pytest.approx(0.2)
    assert metrics["max_steering_rate_radps"] == pytest.approx(0.6)
    assert metrics["max_steering_angle_rad"] == pytest.approx(0.3)
    assert metrics["input_vibration_radps"] == pytest.approx(0.6 + 1.2 + 0.6)
    assert metrics["rate_limit_steps"] == 5  # per control period, not the servo's saturation
    assert metrics["servo_rate_saturation_steps"] == 20
    assert metrics["max_steering_rate_cmd_radps"] == pytest.approx(0.9)
    assert metrics["angle_limit_steps"] == 0
    assert metrics["state_violation_steps"] == 0
    assert metrics["min_distance_m"] == pytest.approx(5.0)
    assert metrics["return"] == pytest.approx(20.0)
    assert metrics["lane_change_completed"] and metrics["success"]
    assert not metrics["collision"] and not metrics["offroad"]


def test_a_collision_is_not_a_success_even_after_the_lane_change():
    episode = _episode()
    episode["crashed"][-1] = True
    metrics = episode_metrics(episode)
    assert metrics["collision"] and metrics["lane_change_completed"] and not metrics["success"]


def test_state_violations_use_the_given_bounds():
    episode = _episode()
    assert episode_metrics(episode, xi_max=(0.1, 1.0, 1.0, 1.0))["state_violation_steps"] == 40


def test_limit_flags_are_per_control_period():
    Ts, rate_max, angle_max = 0.05, 0.6, 0.3
    delta = np.array([0.0, 0.1, 0.29, 0.25, 0.3])  # angle at the start of each period
    # angle commands: +5 mrad (0.1 rad/s), +0.05 rad (1 rad/s), to 0.31 rad (0.4 rad/s), -1 rad/s, hold
    angle_cmd = delta + np.array([0.005, 0.05, 0.02, -0.05, 0.0])
    rate_cmd = (angle_cmd - delta) / Ts
    clipped = np.array([False, False, False, False, True])
    rate_limited, angle_limited = limit_flags(rate_cmd, angle_cmd, clipped, "steering_angle", rate_max, angle_max)
    assert rate_limited.tolist() == [False, True, False, True, False]
    assert angle_limited.tolist() == [False, False, True, False, True]  # 0.31 rad; an action beyond [-1, 1]
    # rate mode: the action clip is what asks for more rate; the angle is delta + rate * Ts
    rate_cmd = np.array([0.3, 0.6, 0.6, -0.6])
    delta = np.array([0.0, 0.0, 0.28, 0.3])
    clipped = np.array([False, True, False, False])
    rate_limited, angle_limited = limit_flags(rate_cmd, delta + rate_cmd * Ts, clipped, "steering_rate", rate_max, angle_max)
    assert rate_limited.tolist() == [False, True, False, False]
    assert angle_limited.tolist() == [False, False, True, False]


def test_total_variation_of_the_commanded_angle():
    from benchmarks.metrics import total_variation

    assert total_variation([0.0, 1.0, 0.5, 0.5]) == pytest.approx(1.5)
    assert total_variation([0.2]) == 0.0


def test_rms_above_2hz_keeps_only_the_fast_part():
    from benchmarks.metrics import rms_above

    t = np.arange(200) * 0.05  # 10 s at 20 Hz: whole periods of both tones
    slow, fast = 0.3 * np.sin(2 * np.pi * 0.5 * t), 0.02 * np.sin(2 * np.pi * 5.0 * t)
    assert rms_above(slow, 0.05) == pytest.approx(0.0, abs=1e-12)
    assert rms_above(fast, 0.05) == pytest.approx(0.02 / np.sqrt(2), rel=1e-9)
    assert rms_above(slow + fast, 0.05) == pytest.approx(0.02 / np.sqrt(2), rel=1e-9)
    # a 1.5 Hz tone lies below the cutoff, the same tone counts with a 1 Hz cutoff
    mid = 0.1 * np.sin(2 * np.pi * 1.5 * t)
    assert rms_above(mid, 0.05) == pytest.approx(0.0, abs=1e-12)
    assert rms_above(mid, 0.05, cutoff_hz=1.0) == pytest.approx(0.1 / np.sqrt(2), rel=1e-9)


def test_sign_reversals_ignore_the_deadband():
    from benchmarks.metrics import sign_reversals

    assert sign_reversals([0.1, -0.1, 0.0005, -0.2, 0.3]) == 2
    assert sign_reversals([0.0, 0.0, 0.0]) == 0
    assert sign_reversals([0.1, 0.2, 0.3]) == 0


def test_deadline_misses_count_the_steps_slower_than_the_control_period():
    assert deadline_misses([0.01, 0.06, 0.051], 0.05) == 2
    assert deadline_misses([0.05, math.nan, 0.049], 0.05) == 0  # strictly slower; NaN is no miss
    with pytest.raises(ValueError, match="period_s"):
        deadline_misses([0.01], 0.0)


def test_time_to_complete_from_the_warning_onset_to_the_first_completed_step():
    t = np.arange(1, 81) * 0.05  # end of each step, 0.05 .. 4.0 s
    onset = np.where(t >= 1.0, 1.0, np.nan)  # the warning came on at t = 1 s
    completed = t >= 3.5 - 1e-9
    assert time_to_complete(t, onset, completed) == pytest.approx(2.5)
    # an onset between two steps is known exactly from the time since the warning
    assert time_to_complete(t, np.where(t >= 1.03, 1.03, np.nan), completed) == pytest.approx(2.47)
    assert math.isnan(time_to_complete(t, onset, np.zeros_like(completed)))  # never completed
    with pytest.raises(ValueError, match="one shape"):
        time_to_complete(t, onset[:-1], completed)


def test_lateral_acceleration_of_a_steady_turn_and_the_jerk_of_a_step():
    vx, radius, Ts = 15.0, 50.0, 0.05
    r = vx / radius  # steady turn: dvy/dt = 0, so a_y = vx * r = vx^2 / R = 4.5 m/s^2
    a_y = np.concatenate([np.zeros(10), np.full(30, vx * r)])  # a step from straight driving
    jerk = lateral_jerk(a_y, Ts)
    assert jerk.shape == (39,)
    assert max_abs(a_y) == pytest.approx(vx**2 / radius)
    assert max_abs(jerk) == pytest.approx(4.5 / Ts)  # 90 m/s^3: the whole step in one control period
    assert np.count_nonzero(jerk) == 1
    ramp = np.linspace(0.0, 2.0, 21)  # 2 m/s^2 over 20 periods = 1 s: 2 m/s^3 throughout
    np.testing.assert_allclose(lateral_jerk(ramp, Ts), 2.0)
    assert lateral_jerk([1.0], Ts).size == 0


def test_episode_metrics_comfort_effort_deadlines_and_time_to_complete():
    episode = _episode()  # 40 steps of 0.05 s; completed from step 35 on
    steps = 40
    episode["act_time_s"] = np.where(np.arange(steps) % 10 == 0, 0.08, 0.002)  # 4 steps over the 50 ms period
    episode["time_end_s"] = np.arange(1, steps + 1) * 0.05
    episode["warning_onset_s"] = np.where(episode["time_end_s"] >= 0.5, 0.5, np.nan)
    episode["lateral_acceleration_mps2"] = np.concatenate([np.zeros(20), np.full(20, -3.0)])
    metrics = episode_metrics(episode, period_s=0.05)
    assert metrics["deadline_misses"] == 4
    assert metrics["time_to_complete_s"] == pytest.approx(36 * 0.05 - 0.5)
    assert metrics["max_lateral_acceleration_mps2"] == pytest.approx(3.0)
    assert metrics["max_lateral_jerk_mps3"] == pytest.approx(60.0)
    assert metrics["rms_steering_rate_radps"] == pytest.approx(0.6 * math.sqrt(20 / 40))
    assert metrics["rms_steering_angle_rad"] == pytest.approx(rms(episode["steering_angle"]))
    assert 0.0 < metrics["rms_steering_angle_rad"] < 0.3
    # without the optional series the comfort and completion-time metrics are absent, not invented
    bare = episode_metrics(_episode())
    assert "max_lateral_acceleration_mps2" not in bare and "time_to_complete_s" not in bare
    assert bare["deadline_misses"] == 0

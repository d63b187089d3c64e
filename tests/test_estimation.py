"""The policies' Kalman estimator (controllers.estimation): Riccati steady state, delays, improvement over raw data."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import scipy.linalg

import controllers
import rmpc_env  # noqa: F401  (registers the env)
from controllers.estimation import KalmanTuning, LateralKalmanEstimator, check_estimator
from controllers.estimation.kalman import KalmanFilter, lateral_model, measurement_model, steady_state_covariance
from rmpc_env.settings import ControlSettings
from rmpc_env.spec import ENV_ID, Ego


def _converged_prior(A, B, C, Q, R, steps: int = 2000) -> np.ndarray:
    kf = KalmanFilter(A, B, C, Q, R)
    kf.initialize(np.zeros(A.shape[0]), 10.0 * np.eye(A.shape[0]))
    for _ in range(steps):
        kf.update(np.zeros(C.shape[0]))
        kf.predict(np.zeros(B.shape[1]))
    return kf.P


def test_scalar_filter_converges_to_the_closed_form_riccati_solution():
    a, q, r = 0.9, 0.04, 0.25
    # P = a^2 P r / (P + r) + q  <=>  P^2 + (r (1 - a^2) - q) P - q r = 0
    b = r * (1 - a * a) - q
    closed_form = 0.5 * (-b + np.sqrt(b * b + 4 * q * r))
    P = _converged_prior(np.array([[a]]), np.zeros((1, 1)), np.eye(1), np.array([[q]]), np.array([[r]]))
    assert P[0, 0] == pytest.approx(closed_form, rel=1e-10)
    assert steady_state_covariance(np.array([[a]]), np.eye(1), np.array([[q]]), np.array([[r]]))[0, 0] == pytest.approx(
        closed_form, rel=1e-10
    )


@pytest.mark.parametrize("input_kind", ["steering_increment", "steering_angle"])
def test_lateral_filter_converges_to_the_dare_solution(input_kind):
    settings = ControlSettings(
        action_type="steering_rate" if input_kind == "steering_increment" else "steering_angle",
        sensor_position_std_m=0.02,
        sensor_heading_std_rad=0.003,
        sensor_yaw_rate_std_radps=0.005,
        sensor_lateral_speed_std_mps=0.05,
        sensor_steering_angle_std_rad=0.002,
    )
    A, B, Q = lateral_model(settings, input_kind)
    C, R = measurement_model(settings)
    P = _converged_prior(A, B, C, Q, R)
    dare = scipy.linalg.solve_discrete_are(A.T, C.T, Q, R)
    np.testing.assert_allclose(P, dare, rtol=1e-6, atol=1e-14)
    np.testing.assert_allclose(steady_state_covariance(A, C, Q, R), dare, rtol=1e-12, atol=1e-16)
    assert np.allclose(np.diag(R), [0.02**2, 0.05**2, 0.003**2, 0.005**2, 0.002**2])


def _episode_errors(config: dict, seed: int = 11, steps: int = 60) -> tuple[np.ndarray, np.ndarray]:
    """|estimate - truth| and |measurement - truth| of (y, psi, r) over a short episode with fixed steering."""
    env = gym.make(ENV_ID, config={"scenario": "normal", **config}, disable_env_checker=True)
    obs, info = env.reset(seed=seed)
    estimator = LateralKalmanEstimator(info["control"], "steering_increment")
    estimator.reset(obs)
    rate_max = info["control"].steering_rate_max_radps
    columns = [Ego.Y, Ego.PSI, Ego.R]
    estimate_errors, measured_errors = [], []
    for k in range(steps):
        estimate = estimator.estimate(obs)
        true = env.unwrapped.physical_observation()["ego"].astype(float)
        if k >= 5:
            estimate_errors.append(np.abs(estimate["ego"][columns] - true[columns]))
            measured_errors.append(np.abs(np.asarray(obs["ego"], float)[columns] - true[columns]))
        action = np.array([0.1 * np.sin(0.3 * k)], dtype=np.float32)  # a gentle weave, within the linear tyre
        estimator.command(float(action[0]) * rate_max)
        obs, _, terminated, truncated, _ = env.step(action)
        assert not (terminated or truncated)
    env.close()
    return np.sqrt(np.mean(np.square(estimate_errors), axis=0)), np.sqrt(np.mean(np.square(measured_errors), axis=0))


def test_estimator_beats_the_raw_measurement_under_noise():
    estimate, measured = _episode_errors({"sensor_noise": "2x_typical"})
    assert np.all(estimate < 0.8 * measured), (estimate, measured)


def test_estimator_compensates_the_sensor_and_actuator_delays():
    estimate, measured = _episode_errors({"sensor_noise": "typical", "sensor_delay_s": 0.1, "actuator_delay_s": 0.05})
    # the raw measurement is 2 periods old; the estimate predicts the state at which the command acts (1 more),
    # so it is compared with the truth of the present step only in the states the actuator cannot change in 1 period
    assert estimate[0] < 0.8 * measured[0], (estimate, measured)


def test_exact_sensors_make_the_estimate_the_measurement():
    estimate, measured = _episode_errors({})
    assert np.all(measured == 0.0)
    assert np.all(estimate < 1e-3)  # within 1 mm, 1 mrad, 1 mrad/s: the model mismatch the filter does not see


def test_estimator_options_are_checked():
    with pytest.raises(ValueError, match="estimator must be one of"):
        controllers.make("offline", estimator="particle")
    with pytest.raises(ValueError, match="unknown key"):
        controllers.make("lqr", estimator="kalman", estimator_options={"gain": 1.0})
    with pytest.raises(ValueError, match="takes no estimator_options"):
        check_estimator("none", {"lateral_acceleration_mps2": 1.0})
    with pytest.raises(ValueError, match="lateral_acceleration_mps2"):
        KalmanTuning(lateral_acceleration_mps2=0.0)


def test_policy_acts_on_the_estimate_and_reports_both_errors():
    env = gym.make(
        ENV_ID, config={"scenario": "normal", "sensor_noise": "typical", "sensor_delay_s": 0.05}, disable_env_checker=True
    )
    obs, info = env.reset(seed=3)
    policy = controllers.make("lqr", estimator="kalman")
    policy.reset(obs, info)
    for _ in range(5):
        acted_on = obs
        obs, *_ = env.step(policy.act(obs))
    env.close()
    obs = acted_on
    diagnostics = policy.diagnostics
    assert diagnostics["xi_measured"].shape == (4,)
    assert not np.array_equal(diagnostics["xi_measured"], diagnostics["xi"][:4])
    assert diagnostics["ego_estimate"][Ego.X] == pytest.approx(float(obs["ego"][Ego.X]) + 0.05 * 15.0, abs=1e-4)


def test_object_tracks_filter_noise_and_follow_reordered_rows():
    from controllers.estimation.objects import ObjectTracker
    from rmpc_env.spec import OBJECT_FEATURES, Kind, Obj

    settings = ControlSettings(sensor_object_position_std_m=0.3, sensor_object_speed_std_mps=0.2)
    tracker = ObjectTracker(settings)
    rng = np.random.default_rng(0)
    Ts = settings.control_period_s
    raw_errors, filtered_errors = [], []
    for k in range(200):
        t = k * Ts
        truth = {"a": (20.0 + 10.0 * t, 4.0, 10.0, 0.0), "b": (40.0 + 2.0 * t, 0.0, 2.0, 0.0)}
        order = ["a", "b"] if k % 20 < 10 else ["b", "a"]  # the rows swap now and then
        rows = np.zeros((3, len(OBJECT_FEATURES)))
        for i, name in enumerate(order):
            x, y, vx, vy = truth[name]
            rows[i, [Obj.PRESENT, Obj.KIND]] = 1.0, float(Kind.VEHICLE)
            rows[i, [Obj.DX, Obj.DY, Obj.VX, Obj.VY]] = np.array([x, y, vx, vy]) + rng.normal(0.0, [0.3, 0.3, 0.2, 0.2])
        filtered = tracker.update(rows, np.zeros(2))
        assert np.array_equal(filtered[2], rows[2])  # a padding row stays as it is
        if k >= 20:
            for i, name in enumerate(order):
                x, y, _, _ = truth[name]
                raw_errors.append(np.hypot(rows[i, Obj.DX] - x, rows[i, Obj.DY] - y))
                filtered_errors.append(np.hypot(filtered[i, Obj.DX] - x, filtered[i, Obj.DY] - y))
    assert len(tracker.tracks) == 2
    assert np.sqrt(np.mean(np.square(filtered_errors))) < 0.6 * np.sqrt(np.mean(np.square(raw_errors)))


def test_harness_measures_the_true_error_when_the_policy_does_not_see_it():
    from benchmarks.harness import EpisodeTask, run_episode

    config = {"duration": 3.0, "randomize_scenario": False}
    plain = run_episode(EpisodeTask("lqr", "normal", 1.0, 5, env_config=config, keep_series=False))
    assert plain["status"] == "ok" and "e_y_policy_error_rms_m" not in plain["metrics"]
    for env_config, options in (
        ({"actuator_delay_s": 0.05}, {"estimator": "kalman"}),  # exact sensors: the estimate is a prediction
        ({"sensor_noise": "typical"}, {}),
    ):
        task = EpisodeTask(
            "lqr", "normal", 1.0, 5, env_config={**config, **env_config}, keep_series=False, controller_options=options
        )
        record = run_episode(task)
        assert record["status"] == "ok", record["error"]
        assert record["xi_source"].startswith("true state") and record["metrics"]["e_y_policy_error_rms_m"] > 0.0


def test_the_kalman_estimator_refuses_a_curved_road():
    """Its model is the straight road's: a curved road's observation is refused at the reset, naming it."""
    env = gym.make(ENV_ID, config={"scenario": "normal", "road_curvature": 0.002}, disable_env_checker=True)
    obs, info = env.reset(seed=0)
    env.close()
    with pytest.raises(ValueError, match="estimator='kalman' does not support a curved road"):
        controllers.make("offline", estimator="kalman").reset(obs, info)


def test_the_kalman_estimator_refuses_an_ego_whose_speed_varies():
    """Its model is at the settings' constant speed: an observed vx away from it (an IDM ego) is refused, naming both."""
    env = gym.make(ENV_ID, config={"scenario": "normal"}, disable_env_checker=True)
    obs, info = env.reset(seed=0)
    policy = controllers.make("offline", estimator="kalman")
    policy.reset(obs, info)
    obs, *_ = env.step(policy.act(obs))
    obs, *_ = env.step(policy.act(obs))  # at the settings' speed: accepted
    slower = {**obs, "ego": obs["ego"].copy()}
    slower["ego"][Ego.VX] = 14.0
    with pytest.raises(ValueError, match=r"constant speed 15 m/s, but it drives at 14 m/s .*ego_speed_control='constant'"):
        policy.act(slower)
    env.close()

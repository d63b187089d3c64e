"""The nonlinear single-track plant: tyre, actuator limits, integration, steady state."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rmpc_env.limits import SteeringLimits
from rmpc_env.model import VehicleParams
from rmpc_env.plant import SingleTrackPlant, fiala_tyre_force, servo_angle
from rmpc_env.spec import GRAVITY_MPS2

PARAMS = VehicleParams()


def test_fiala_slope_peak_and_symmetry():
    C, mu_fz = 80_000.0, 4_000.0
    eps = 1e-7
    assert (fiala_tyre_force(eps, C, mu_fz) - fiala_tyre_force(-eps, C, mu_fz)) / (2 * eps) == pytest.approx(C, rel=1e-6)
    alpha_slide = math.atan(3 * mu_fz / C)
    assert fiala_tyre_force(alpha_slide, C, mu_fz) == pytest.approx(mu_fz, rel=1e-9)
    assert fiala_tyre_force(alpha_slide * (1 - 1e-9), C, mu_fz) == pytest.approx(mu_fz, rel=1e-6)  # continuous
    assert fiala_tyre_force(0.5, C, mu_fz) == mu_fz
    alphas = np.linspace(-0.3, 0.3, 601)
    forces = np.array([fiala_tyre_force(a, C, mu_fz) for a in alphas])
    assert np.all(np.diff(forces) >= -1e-9)  # monotone
    assert np.all(np.abs(forces) <= mu_fz + 1e-9)
    np.testing.assert_allclose(forces, -forces[::-1], atol=1e-9)  # odd


def test_rate_command_is_rate_clipped_and_reported():
    plant = SingleTrackPlant(PARAMS, limits=SteeringLimits(0.3, 0.6))
    plant.reset()
    out = plant.step(5.0, 0.05, mode="steering_rate")
    assert out["servo_rate_saturated"] and not out["servo_angle_saturated"]
    assert out["steering_rate_applied"] == pytest.approx(0.6)
    assert plant.state[5] == pytest.approx(0.03)
    out = plant.step(0.3, 0.05)
    assert not out["servo_rate_saturated"] and out["steering_rate_applied"] == pytest.approx(0.3)


def test_angle_limit_holds_and_is_reported():
    plant = SingleTrackPlant(PARAMS, road_mu=0.5, limits=SteeringLimits(0.1, 0.6))
    plant.reset()
    angles, flags = [], []
    for _ in range(20):  # 0.6 rad/s for 1 s would reach 0.6 rad; the limit is 0.1 rad
        out = plant.step(0.6, 0.05)
        angles.append(plant.state[5])
        flags.append(out["servo_angle_saturated"])
    assert max(angles) == pytest.approx(0.1) and max(angles) <= 0.1
    assert not flags[0] and flags[-1]
    out = plant.step(-0.6, 0.05)  # moving away from the limit is free
    assert not out["servo_angle_saturated"] and plant.state[5] == pytest.approx(0.07)


def test_angle_mode_servo_is_rate_limited_then_first_order():
    tau, rate_max = 0.03, 0.6
    plant = SingleTrackPlant(PARAMS, limits=SteeringLimits(0.3, rate_max), servo_time_constant_s=tau)
    plant.reset()
    out = plant.step(0.1, 0.05, mode="steering_angle")  # 0.1 rad > tau * rate_max: at the rate limit
    assert out["servo_rate_saturated"] and plant.state[5] == pytest.approx(0.03)
    assert out["steering_rate_applied"] == pytest.approx(rate_max)
    for _ in range(20):
        plant.step(0.1, 0.05, mode="steering_angle")
    assert plant.state[5] == pytest.approx(0.1, abs=1e-9) and plant.state[5] <= 0.1  # no overshoot
    out = plant.step(0.1, 0.05, mode="steering_angle")
    assert not out["servo_rate_saturated"] and out["steering_rate_applied"] == pytest.approx(0.0, abs=1e-8)
    out = plant.step(1.0, 2.0, mode="steering_angle")  # beyond the angle limit: the target is clipped
    assert out["servo_angle_saturated"] and plant.state[5] == pytest.approx(0.3) and plant.state[5] <= 0.3


@pytest.mark.parametrize("tau", [0.02, 0.03, 0.05])
def test_servo_small_step_response_has_the_documented_time_constant(tau):
    """A step below ``tau * rate_max`` is a first-order lag: 63.2 % at ``tau``, 95 % at ``3 tau``."""
    rate_max, step = 0.6, 0.005
    assert step < tau * rate_max
    plant = SingleTrackPlant(PARAMS, limits=SteeringLimits(0.3, rate_max), integration_hz=1000, servo_time_constant_s=tau)
    plant.reset()
    dt = 0.001
    angles, rates = [], []
    for _ in range(round(3 * tau / dt)):
        out = plant.step(step, dt, mode="steering_angle")
        assert not out["servo_rate_saturated"]
        angles.append(plant.state[5])
        rates.append(out["steering_rate_applied"])
    t = dt * np.arange(1, len(angles) + 1)
    np.testing.assert_allclose(angles, step * (1 - np.exp(-t / tau)), rtol=1e-9, atol=1e-15)
    assert angles[round(tau / dt) - 1] / step == pytest.approx(1 - math.exp(-1), rel=1e-6)
    assert max(rates) <= rate_max and rates[0] == pytest.approx(step / tau, rel=0.05)


def test_servo_large_step_never_exceeds_the_rate_limit_and_reaches_the_target():
    tau, rate_max, target = 0.03, 0.6, 0.2
    plant = SingleTrackPlant(PARAMS, limits=SteeringLimits(0.3, rate_max), servo_time_constant_s=tau)
    plant.reset()
    rates, saturated, angles = [], [], []
    for _ in range(200):
        out = plant.step(target, 0.005, mode="steering_angle")
        rates.append(out["steering_rate_applied"])
        saturated.append(out["servo_rate_saturated"])
        angles.append(plant.state[5])
    assert max(rates) <= rate_max * (1 + 1e-12)
    assert max(angles) <= target
    # linear at rate_max until the error is tau * rate_max, then exponential
    t_sat = (target - tau * rate_max) / rate_max
    k_sat = int(t_sat / 0.005)
    assert all(saturated[:k_sat]) and not any(saturated[k_sat + 1 :])
    assert angles[k_sat - 1] == pytest.approx(rate_max * 0.005 * k_sat)
    assert angles[-1] == pytest.approx(target, abs=1e-9)


def test_servo_angle_closed_form():
    # continuous at the end of the rate-limited phase, symmetric, and tau = 0 is a rate limiter
    tau, rate_max = 0.04, 0.5
    t_sat = (0.1 - tau * rate_max) / rate_max
    assert servo_angle(0.0, 0.1, tau, rate_max, t_sat) == pytest.approx(0.1 - tau * rate_max)
    assert servo_angle(0.0, 0.1, tau, rate_max, t_sat + tau) == pytest.approx(0.1 - tau * rate_max * math.exp(-1))
    assert servo_angle(0.0, -0.1, tau, rate_max, 0.1) == pytest.approx(-servo_angle(0.0, 0.1, tau, rate_max, 0.1))
    assert servo_angle(0.0, 0.1, 0.0, rate_max, 0.1) == pytest.approx(0.05)
    assert servo_angle(0.0, 0.1, 0.0, rate_max, 0.3) == 0.1


def test_servo_time_constant_is_validated():
    with pytest.raises(ValueError, match="servo_time_constant_s"):
        SingleTrackPlant(PARAMS, servo_time_constant_s=-0.01)
    with pytest.raises(ValueError, match="servo_time_constant_s"):
        SingleTrackPlant(PARAMS, servo_time_constant_s=float("nan"))


def test_small_steer_steady_state_matches_linear_bicycle():
    """Constant small steering: yaw rate = vx delta / (L + K_us vx^2) (linear theory)."""
    vx, delta = 15.0, 0.01
    plant = SingleTrackPlant(PARAMS, speed_mps=vx, road_mu=1.0)
    plant.reset(np.array([0.0, 0.0, 0.0, 0.0, 0.0, delta]))
    for _ in range(100):
        plant.step(0.0, 0.05)
    L = PARAMS.lf + PARAMS.lr
    m = PARAMS.m
    K_us = m / L * (PARAMS.lr / (2 * PARAMS.Cf) - PARAMS.lf / (2 * PARAMS.Cr))
    r_expected = vx * delta / (L + K_us * vx**2)
    assert plant.state[4] == pytest.approx(r_expected, rel=0.01)


@pytest.mark.parametrize("road_mu", [1.0, 0.5, 0.3])
def test_lateral_acceleration_is_bounded_by_road_adhesion(road_mu):
    plant = SingleTrackPlant(PARAMS, speed_mps=15.0, road_mu=road_mu, limits=SteeringLimits(0.3, 0.6))
    plant.reset(np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.3]))  # full lock
    peak = 0.0
    for _ in range(60):
        plant.step(0.0, 0.05)
        peak = max(peak, abs(plant.lateral_acceleration()))
    assert peak <= road_mu * GRAVITY_MPS2 * 1.001
    assert peak >= 0.8 * road_mu * GRAVITY_MPS2  # the tyres really saturate


def test_rk4_converges():
    def run(hz):
        plant = SingleTrackPlant(PARAMS, road_mu=0.5, integration_hz=hz)
        plant.set_stiffness(70_000.0, 90_000.0)
        plant.reset()
        for k in range(40):
            plant.step(0.4 * math.sin(0.5 * k), 0.05)
        return plant.state

    coarse, fine = run(200.0), run(2000.0)
    np.testing.assert_allclose(coarse, fine, rtol=0, atol=1e-6)


def test_straight_driving_stays_straight_and_state_round_trips():
    plant = SingleTrackPlant(PARAMS, speed_mps=12.0)
    plant.reset(np.array([1.0, 4.0, 0.0, 0.0, 0.0, 0.0]))
    plant.step(0.0, 1.0)
    np.testing.assert_allclose(plant.state, [13.0, 4.0, 0.0, 0.0, 0.0, 0.0], atol=1e-12)
    state = plant.state
    state[0] = 99.0  # a copy
    assert plant.state[0] == pytest.approx(13.0)


def test_bad_input_raises_value_error():
    with pytest.raises(ValueError, match="road_mu"):
        SingleTrackPlant(PARAMS, road_mu=0.0)
    with pytest.raises(ValueError, match="road_mu"):
        SingleTrackPlant(PARAMS, road_mu=1.3)
    with pytest.raises(ValueError, match="integration_hz"):
        SingleTrackPlant(PARAMS, integration_hz=50.0)
    with pytest.raises(ValueError, match="speed_mps"):
        SingleTrackPlant(PARAMS, speed_mps=0.0)
    with pytest.raises(ValueError, match="tyre"):
        SingleTrackPlant(PARAMS, tyre="pacejka-96")
    plant = SingleTrackPlant(PARAMS)
    with pytest.raises(ValueError, match="finite"):
        plant.step(float("nan"), 0.05)
    with pytest.raises(ValueError, match="mode"):
        plant.step(0.0, 0.05, mode="torque")
    with pytest.raises(ValueError, match="duration_s"):
        plant.step(0.0, 0.0)
    with pytest.raises(ValueError, match="state"):
        plant.reset(np.zeros(4))
    with pytest.raises(ValueError, match="stiffness"):
        plant.set_stiffness(-1.0, 80_000.0)

"""rmpc_env.stiffness.StiffnessSchedule: the plant's true cornering stiffness over an episode."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rmpc_env.model import VehicleParams
from rmpc_env.stiffness import StiffnessSchedule

C = VehicleParams().Cf


def test_fixed_mode_uses_the_factors_and_draws_nothing():
    rng = np.random.default_rng(0)
    state = rng.bit_generator.state
    schedule = StiffnessSchedule.sample("fixed", 1.3, rng, factors=(1 / 1.3, 1.2))
    assert rng.bit_generator.state == state
    assert schedule.at(0.0) == pytest.approx((C / 1.3, 1.2 * C), rel=1e-12)
    assert schedule.at(7.0) == schedule.at(0.0) and not schedule.time_varying


def test_episode_mode_is_log_uniform_in_the_box():
    rng, reference = np.random.default_rng(5), np.random.default_rng(5)
    schedule = StiffnessSchedule.sample("episode", 1.5, rng)
    u = reference.uniform(-1.0, 1.0, size=2)  # exactly these two draws
    assert schedule.at(0.0) == (C * math.exp(float(u[0]) * math.log(1.5)), C * math.exp(float(u[1]) * math.log(1.5)))
    assert rng.bit_generator.state == reference.bit_generator.state
    assert schedule.at(3.0) == schedule.at(0.0)
    draws = np.array([StiffnessSchedule.sample("episode", 1.5, rng).at(0.0) for _ in range(400)])
    assert np.all((draws >= C / 1.5 * (1 - 1e-12)) & (draws <= C * 1.5 * (1 + 1e-12)))
    assert draws.min() < C / 1.4 and draws.max() > C * 1.4


def test_time_varying_mode_is_a_sine_in_the_exponent():
    rng, reference = np.random.default_rng(2), np.random.default_rng(2)
    schedule = StiffnessSchedule.sample("time_varying", 1.2, rng, variation_hz=(0.1, 0.2))
    f = reference.uniform(0.1, 0.2, size=2)
    phi = reference.uniform(0.0, 2 * math.pi, size=2)
    assert schedule.time_varying and schedule.frequencies_hz == (f[0], f[1]) and schedule.phases_rad == (phi[0], phi[1])
    t = 1.7
    assert schedule.at(t) == (
        C * math.exp(math.log(1.2) * math.sin(2 * math.pi * f[0] * t + phi[0])),
        C * math.exp(math.log(1.2) * math.sin(2 * math.pi * f[1] * t + phi[1])),
    )
    values = np.array([schedule.at(t) for t in np.linspace(0.0, 20.0, 401)])
    assert np.all((values >= C / 1.2 * (1 - 1e-12)) & (values <= C * 1.2 * (1 + 1e-12)))
    assert values[:, 0].max() / values[:, 0].min() > 1.2


def test_unknown_mode_raises():
    with pytest.raises(ValueError, match="stiffness mode"):
        StiffnessSchedule.sample("sometimes", 1.2, np.random.default_rng(0))

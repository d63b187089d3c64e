"""The tyre-slip instrument: the plant's slip ratio is 1 exactly where its Fiala force
saturates, and ``benchmarks.studies.tyre_slip`` counts sliding steps of a real episode."""

from __future__ import annotations

import math

import numpy as np
import pytest

from benchmarks.harness import EpisodeTask
from benchmarks.studies.tyre_slip import sliding_steps
from rmpc_env.model import VehicleParams
from rmpc_env.plant import SingleTrackPlant, fiala_tyre_force


@pytest.mark.parametrize("road_mu", [1.0, 0.3])
def test_slip_ratio_is_one_where_the_fiala_force_saturates(road_mu):
    """A front slip angle at ratio 0.98 still gains force with more slip; at 1.02 the force is mu Fz."""
    plant = SingleTrackPlant(VehicleParams(), speed_mps=15.0, road_mu=road_mu)
    plant.reset(np.zeros(6))
    assert plant.slip_ratios() == (0.0, 0.0)
    mu_fz = road_mu * plant.Fz_front
    sliding_alpha = math.atan(3.0 * mu_fz / plant.Cf)
    for fraction, saturated in ((0.98, False), (1.02, True)):
        alpha = math.atan(fraction * math.tan(sliding_alpha))
        plant.reset(np.array([0.0, 0.0, 0.0, 0.0, 0.0, alpha]))  # vy = r = 0: the front slip is delta
        front, rear = plant.slip_ratios()
        assert front == pytest.approx(fraction, rel=1e-9) and rear == 0.0
        force = fiala_tyre_force(alpha, plant.Cf, mu_fz)
        assert (force == pytest.approx(mu_fz, rel=1e-12)) is saturated


def test_sliding_steps_counts_a_real_episode():
    """An lqr episode of normal driving at mu 1 never slides; its step count is the env's."""
    task = EpisodeTask("lqr", "normal", 1.0, 0, env_config={"duration": 3.0}, keep_series=False)
    row = sliding_steps(task)
    assert row["steps"] == 60 and row["sliding_steps"] == 0 and 0.0 < row["peak_ratio"] < 1.0
    assert not row["crashed"] and not row["offroad"]


@pytest.mark.parametrize(
    ("options", "keeps_grip"),
    [
        ({}, True),
        ({"table_design": "curve"}, True),
        ({"table_design": "curve", "state_weights": (1.0, 0.1, 1.0, 0.1, 0.0, 0.0)}, False),
    ],
    ids=["default", "curve-table", "curve-table-flat-0.1"],
)
def test_the_yaw_rate_error_weight_keeps_offline_in_grip_at_30_mps(options, keeps_grip):
    """``unexpected``, mu 0.5, seed 1 at 30 m/s (README, "Speed range"): with the default yaw-rate-error
    weight (6 at 30 m/s) ``offline`` completes without a sliding step, on the default (visited-state) and
    on the curve table; the previous design (curve table, flat weight 0.1) drives the tyres beyond the
    sliding slip and does not complete."""
    env_config = {"randomize_scenario": True, "speed": 30.0}
    task = EpisodeTask("offline", "unexpected", 0.5, 1, env_config=env_config, keep_series=False, controller_options=options)
    row = sliding_steps(task)
    if keeps_grip:
        assert row["sliding_steps"] == 0 and row["peak_ratio"] < 1.0
        assert row["completed"] and not row["crashed"] and not row["offroad"]
    else:
        assert row["sliding_steps"] > 10 and row["peak_ratio"] > 1.0
        assert row["crashed"] or row["offroad"]

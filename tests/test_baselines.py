"""The earlier ``offline`` designs of benchmarks.baselines build the tables they name."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

import rmpc_env  # noqa: F401  (registers the env)
from benchmarks.baselines import curve_table_policy, paper_table_policy


def _tracker_after_reset(policy):
    env = gym.make("RmpcLaneChange-v0", config={"scenario": "normal"})
    obs, info = env.reset(seed=0)
    policy.reset(obs, info)
    env.close()
    return policy.tracker


def test_paper_table_is_the_single_speed_e_y_table_of_the_filing_time():
    tracker = _tracker_after_reset(paper_table_policy())
    design = tracker.design
    assert (design.table_design, design.table_cornering, design.yaw_ref_decay) == ("curve", 0.0, 0.95)
    assert design.speed_cell_mps is None and design.speed_mps == 15.0
    assert design.weights(True)[0][3, 3] == 0.1
    states = tracker.table.states
    assert np.all(states[:, 1:] == 0.0) and np.isclose(states[0, 0], 0.6)  # along e_y only (the paper's)


def test_curve_table_is_the_speed_cell_curve_ladder_with_the_flat_weight():
    tracker = _tracker_after_reset(curve_table_policy())
    design = tracker.design
    assert (design.table_design, design.table_cornering) == ("curve", 2.0)  # the ladder's first c certifies at 15 m/s
    assert design.speed_cell_mps == (15.0, 16.25)
    assert design.weights(True)[0][3, 3] == 0.1
    assert tracker.table.states[0, 5] > 0  # a curve: psi_dot_ref of the lateral error's sign

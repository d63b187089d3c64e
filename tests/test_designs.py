"""The paper and project designs of the RMPC trackers, the law's input request, and the held-out seeds."""

from __future__ import annotations

import math

import numpy as np
import pytest

import controllers
from benchmarks.cli import PRESETS, with_designs
from benchmarks.metrics import REVERSAL_DEAD_BANDS_RADPS, episode_metrics, over_limit_steps, reversals_metric
from controllers.base import DESIGNED_TRACKERS, design_label, split_design
from controllers.rmpc.designs import (
    DESIGN_DIFFERENCES,
    PAPER_STATE_WEIGHTS,
    PAPER_YAW_REF_DECAY,
    design_options,
)
from controllers.rmpc.trackers import TrackerDesign, make_tracker
from rmpc_env import seeds


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    return str(tmp_path_factory.mktemp("rmpc-cache"))


@pytest.fixture(scope="module")
def paper_offline(cache_dir):
    return make_tracker("offline", cache_dir=cache_dir, **design_options("offline", "paper"))


def test_labels_name_the_design():
    assert split_design("offline@paper") == ("offline", "paper")
    assert split_design("offline") == ("offline", "project")
    assert split_design("lqr") == ("lqr", None)
    assert design_label("online", "paper") == "online@paper"
    assert design_label("online", "project") == "online"
    for bad in ("lqr@paper", "offline@draft"):
        with pytest.raises(ValueError, match="NAME@DESIGN"):
            split_design(bad)


def test_the_paper_design_is_one_table_along_e_y_at_the_scenario_speed_without_interpolation(paper_offline):
    design = paper_offline.design
    assert design.speed_cell_mps is None and design.speed_mps == 15.0
    assert design.interpolate is False
    assert design.yaw_ref_decay == PAPER_YAW_REF_DECAY and 0.99 < PAPER_YAW_REF_DECAY < 1.0
    Qw, _ = design.weights(True)
    assert np.all(np.linalg.eigvalsh(Qw) > 0), "the paper requires Q_bar > 0"
    np.testing.assert_array_equal(np.diag(Qw), PAPER_STATE_WEIGHTS)
    states = design.table_states(True)
    assert np.all(states[:, 1:] == 0.0) and np.all(states[:, 0] > 0), "Step 2's states along e_y"
    table = paper_offline.table
    assert not np.any(table.interpolation_pairs) if hasattr(table, "interpolation_pairs") else True


def test_the_paper_table_switches_gains_and_the_project_table_interpolates(paper_offline, cache_dir):
    """Between two ellipsoids the paper design applies the gain of the smallest one holding the state (alpha 1)."""
    states = paper_offline.design.table_states(True)
    x = 0.5 * (states[10] + states[11])
    paper_offline.control(x)
    assert paper_offline.diagnostics["alpha"] == 1.0
    project = make_tracker("offline", cache_dir=cache_dir)
    alphas = []
    for s in np.linspace(0.05, 0.55, 40):
        project.control(project.design.table_states(True)[0] * s / 0.6)
        alphas.append(project.diagnostics["alpha"])
    assert min(alphas) < 1.0


def test_every_difference_is_an_option_the_paper_design_sets():
    fields = set(TrackerDesign.__dataclass_fields__)
    for difference in DESIGN_DIFFERENCES:
        assert difference.option in fields
        for name in difference.trackers:
            assert difference.option in design_options(name, "paper"), (difference.option, name)
    set_options = {key for name in DESIGNED_TRACKERS for key in design_options(name, "paper")}
    listed = {d.option for d in DESIGN_DIFFERENCES} | {"table_cornering"}  # table_cornering=0 comes with table_design
    assert set_options == listed


def test_make_builds_either_design_and_refuses_what_has_none():
    paper = controllers.make("online", design="paper")
    assert paper.label == "online@paper" and paper.design == "paper"
    assert paper.tracker.design.yaw_ref_decay == PAPER_YAW_REF_DECAY
    assert controllers.make("online@paper").tracker.design == paper.tracker.design
    assert controllers.make("online").design == "project"
    assert controllers.make("lqr").design is None
    with pytest.raises(ValueError, match="two different designs"):
        controllers.make("online@paper", design="project")
    with pytest.raises(ValueError, match="has one design"):
        controllers.make("lqr", design="paper")
    with pytest.raises(ValueError, match="design must be one of"):
        controllers.make("offline", design="draft")


def test_design_flag_expands_the_rmpc_names():
    assert with_designs(["offline", "lqr", "online@paper"], "both") == ["offline", "offline@paper", "lqr", "online@paper"]
    assert with_designs(["offline-no-am", "rl-ppo"], "paper") == ["offline-no-am@paper", "rl-ppo"]
    assert with_designs(["offset-offline"], "project") == ["offset-offline"]


@pytest.mark.parametrize("name", ["offline", "online", "lqr"])
def test_the_input_request_is_the_law_before_its_clip(name, cache_dir, paper_offline):
    tracker = paper_offline if name == "offline" else make_tracker(name, cache_dir=cache_dir)
    small = np.array([0.01, 0, 0, 0, 0, 0.0])
    u = tracker.control(small)
    d = tracker.diagnostics
    assert not d["saturated"] and d["input_request"] == u
    large = np.array([0.9, 0.0, 0.15, 0.0, 0.0, 0.0])
    u = tracker.control(large)
    d = tracker.diagnostics
    assert d["input_limit"] == pytest.approx(tracker.u_max)
    assert abs(d["input_request"]) > d["input_limit"], "the state is far enough to ask for more than the rate limit"
    assert d["saturated"] and abs(u) == pytest.approx(d["input_limit"])
    assert math.copysign(1.0, u) == math.copysign(1.0, d["input_request"])


def test_over_limit_steps_and_reversals_at_each_dead_band():
    assert over_limit_steps([0.0, 0.031, -0.05, 0.03], [0.03, 0.03, 0.03, 0.03]) == 2
    assert math.isnan(over_limit_steps([np.nan, np.nan], [0.03, 0.03]))
    rate = np.array([0.1, -0.1, 0.0005, -0.0005, 0.005, -0.2, 0.3])
    n = rate.size
    series = {
        "act_time_s": np.full(n, 1e-3),
        "planner_time_s": np.full(n, 1e-3),
        "tracker_time_s": np.full(n, 1e-4),
        "xi": np.zeros((n, 4)),
        "steering_angle": np.zeros(n),
        "steering_rate": rate,
        "steering_rate_cmd": rate,
        "angle_limited": np.zeros(n, bool),
        "rate_limited": np.zeros(n, bool),
        "action_clipped": np.zeros(n, bool),
        "crashed": np.zeros(n, bool),
        "offroad": np.zeros(n, bool),
        "lane_change_completed": np.zeros(n, bool),
        "min_distance_m": np.full(n, 5.0),
        "reward": np.zeros(n),
        "input_request": np.array([0.0, 0.0, 0.04, 0.0, 0.0, -0.031, 0.0]),
        "input_limit": np.full(n, 0.03),
    }
    metrics = episode_metrics(series)
    # signs with no dead band: + - + - + - + (6); 1e-3: + - + - + (0.1,-0.1,0.005,-0.2,0.3: 4); 1e-2: + - - + (2)
    expected = {0.0: 6, 1e-3: 4, 1e-2: 2}
    for band in REVERSAL_DEAD_BANDS_RADPS:
        assert metrics[reversals_metric(band)] == expected[band]
    assert metrics["input_request_over_limit_steps"] == 2


def test_reported_seeds_are_held_out():
    for reported in (seeds.CLAIMS_SEEDS, seeds.STRESS_SEEDS, seeds.DEFAULT_SEEDS, seeds.RL_SEEDS, seeds.SENSORS_SEEDS):
        assert seeds.held_out(reported)
        assert not seeds.DESIGN_SEEDS.intersection(reported)
    assert not seeds.held_out((0,)) and not seeds.held_out((120,))
    assert PRESETS["stress"].seeds == seeds.STRESS_SEEDS and PRESETS["claims"].seeds == seeds.CLAIMS_SEEDS
    assert len(seeds.CLAIMS_SEEDS) >= 20 and PRESETS["claims"].design == "both"


@pytest.mark.parametrize("run", ["claims", "stress", "rl"])
def test_the_committed_claims_and_stress_runs_are_held_out(run):
    """The committed runs that report verdicts use no design seed, and claims.json records both lists."""
    import json
    from pathlib import Path

    folder = Path(__file__).resolve().parents[1] / "results" / run
    info = json.loads((folder / "run.json").read_text())
    assert seeds.held_out(info["seeds"]), sorted(seeds.DESIGN_SEEDS.intersection(info["seeds"]))
    if run == "claims":
        assert len(info["seeds"]) >= 20 and info["design"] == "both"
        claims = json.loads((folder / "claims.json").read_text())
        assert set(claims["seeds"]["run"]) == set(info["seeds"])
        assert set(claims["seeds"]["design"]) == set(seeds.DESIGN_SEEDS)
        assert not set(claims["seeds"]["run"]) & set(claims["seeds"]["design"])

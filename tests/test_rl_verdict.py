"""The RL verdict study: per-cell shares with exact intervals, paired lane-change ratios, intervals of the means."""

from __future__ import annotations

import json

import numpy as np
import pytest

from benchmarks.records import ResultsStore
from benchmarks.report import RESULTS_FILE
from benchmarks.studies import rl_verdict


def _record(controller: str, scenario: str, mu: float, seed: int, **metrics: float) -> dict:
    base = {
        "success": True,
        "steps": 300,
        "min_distance_m": 1.0,
        "time_to_complete_s": 3.0,
        "max_lateral_acceleration_mps2": 2.0,
    }
    return {
        "controller": controller,
        "scenario": scenario,
        "mu": mu,
        "seed": seed,
        "status": "ok",
        "env_config": {},
        "metrics": {**base, **metrics},
    }


def _records() -> list[dict]:
    records = []
    for seed in range(20):
        for scenario in ("normal", "unexpected"):
            records.append(_record("offline", scenario, 1.0, seed, time_to_complete_s=2.0 + 0.01 * seed))
            records.append(_record("rl-a", scenario, 1.0, seed, time_to_complete_s=2.0 * (2.0 + 0.01 * seed)))
            # rl-b: one failure and two close passes in unexpected; its lane change is 1.1x offline's
            fail = scenario == "unexpected" and seed == 0
            close = scenario == "unexpected" and seed in (1, 2)
            records.append(
                _record(
                    "rl-b",
                    scenario,
                    1.0,
                    seed,
                    success=not fail,
                    min_distance_m=0.1 if close else 1.0,
                    time_to_complete_s=1.1 * (2.0 + 0.01 * seed),
                )
            )
    return records


def test_cells_count_successes_and_clearances_and_pass_only_at_95_percent():
    report = rl_verdict.cell_verdicts(_records(), ["rl-a", "rl-b"])
    a, b = report["policies"]["rl-a"], report["policies"]["rl-b"]
    assert (a["passed"], a["cells_total"]) == (2, 2)
    unexpected = next(c for c in b["cells"] if c["scenario"] == "unexpected")
    assert (unexpected["success"]["k"], unexpected["clearance"]["k"], unexpected["success"]["n"]) == (19, 18, 20)
    assert not unexpected["passed"] and b["passed"] == 1  # 18/20 = 90% clearance < 95%; 19/20 = 95% success passes
    assert unexpected["success"]["low"] < 0.95 < unexpected["success"]["high"] <= 1.0
    mean = next(c for c in report["cells"] if c["scenario"] == "unexpected")
    assert mean["clearance"]["mean"] == pytest.approx(0.95) and mean["clearance"]["std"] == pytest.approx(0.05)


def test_lane_change_ratios_are_paired_geometric_means_with_intervals():
    rows = rl_verdict.lane_change_ratios(_records(), ["rl-a", "rl-b"], ["offline"])
    a = next(r for r in rows if r["policy"] == "rl-a" and r["scenario"] == "normal")
    b = next(r for r in rows if r["policy"] == "rl-b" and r["scenario"] == "normal")
    assert a["ratio"] == pytest.approx(2.0) and a["low"] == pytest.approx(2.0) and not a["met"] and a["n_pairs"] == 20
    assert b["ratio"] == pytest.approx(1.1) and b["met"] and b["p"] < 1e-3
    failed = next(r for r in rows if r["policy"] == "rl-b" and r["scenario"] == "unexpected")
    assert (failed["n_pairs"], failed["n_excluded"]) == (19, 1)  # the failed episode's lane change is not compared


def test_the_lane_change_goal_needs_the_interval_below_it():
    """Ratios 1.0 and 1.5 on alternate seeds: geometric mean ~1.22 <= 1.3, but the interval reaches above 1.3."""
    records = []
    for seed in range(12):
        records.append(_record("offline", "normal", 1.0, seed, time_to_complete_s=2.0))
        records.append(_record("rl", "normal", 1.0, seed, time_to_complete_s=2.0 * (1.0 if seed % 2 else 1.5)))
    (row,) = [r for r in rl_verdict.lane_change_ratios(records, ["rl"], ["offline"]) if r["scenario"] == "normal"]
    assert row["ratio"] == pytest.approx(1.5**0.5) and row["ratio"] <= 1.3 < row["high"] and not row["met"]


def test_the_seed_bootstrap_resamples_whole_seeds():
    """Two seeds of three values each, all equal within a seed: the interval spans the two seeds' means, and
    it does not depend on the order of the values."""
    values = np.array([1.0, 1.0, 1.0, 3.0, 3.0, 3.0])
    seeds = np.array([5, 5, 5, 9, 9, 9])
    low, high = rl_verdict.seed_bootstrap_mean_ci(values, seeds)
    assert (low, high) == (1.0, 3.0)
    order = np.array([3, 0, 5, 1, 4, 2])
    assert rl_verdict.seed_bootstrap_mean_ci(values[order], seeds[order]) == (low, high)
    with pytest.raises(ValueError, match="one shape"):
        rl_verdict.seed_bootstrap_mean_ci(values, seeds[:3])


def test_the_study_writes_its_page_and_refuses_unknown_labels(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    store = ResultsStore(run / RESULTS_FILE)
    for record in _records():
        store.append(record)
    out = tmp_path / "verdict"
    argv = [str(run), "--seeds", "rl-a", "rl-b", "--references", "offline", "--out", str(out)]
    assert rl_verdict.main(argv) == 0
    page = (out / "verdict.md").read_text()
    assert "2.00 [2.00, 2.00] (n=20+0, p=" in page and "| cells passed | | 2/2 | 1/2 |" in page
    assert page.startswith("# RL policies on seeds that include design seeds (no verdict)")  # seeds 0-19 chose things
    assert json.loads((out / "verdict.json").read_text())["cells"]["policies"]["rl-b"]["passed"] == 1
    with pytest.raises(SystemExit) as exit_info:
        rl_verdict.main([str(run), "--seeds", "rl-c", "--references", "offline", "--out", str(out)])
    assert exit_info.value.code == 2 and "no records of ['rl-c']" in capsys.readouterr().err

"""``rmpc-bench compare``: one controller between two runs, metric by metric (benchmarks.regression)."""

from __future__ import annotations

import copy
import json
import math
import re
from pathlib import Path

import pytest

from benchmarks.cli import main
from benchmarks.records import EpisodeRecord
from benchmarks.regression import (
    FAILED_EPISODES,
    HIGHER_IS_BETTER,
    WALL_CLOCK_METRICS,
    MetricChange,
    changes_markdown,
    compare_runs,
    compared_metrics,
)
from benchmarks.report import RESULTS_FILE, load_results, pooled_statistic
from rmpc_env.spec import SCENARIOS

COMMITTED = Path(__file__).resolve().parents[1] / "results" / "default"


@pytest.fixture(scope="module")
def offline_records() -> list[EpisodeRecord]:
    """The committed default run's ``offline`` and ``online`` episodes (series dropped)."""
    records, _ = load_results(COMMITTED)
    kept = [copy.deepcopy(r) for r in records if r["controller"] in ("offline", "online")]
    for r in kept:
        r["series"] = None
    return kept


def _changed(records: list[EpisodeRecord], scenario: str, mu: float, seed: int, **metrics: float) -> list[EpisodeRecord]:
    out = copy.deepcopy(records)
    for r in out:
        if (r["controller"], r["scenario"], float(r["mu"]), int(r["seed"])) == ("offline", scenario, mu, seed):
            r["metrics"].update(metrics)
    return out


def _worse(changes) -> set[tuple[str, float | None, str, str]]:
    return {(c.scenario, c.mu, c.metric, c.stat) for c in changes if c.verdict == "worse"}


def _offline(records: list[EpisodeRecord]) -> list[EpisodeRecord]:
    return [r for r in records if r["controller"] == "offline"]


def test_a_run_against_itself_is_the_same_on_every_metric_in_the_report_order(offline_records):
    changes = compare_runs(offline_records, offline_records, "offline")
    pooled, per_mu = compared_metrics()
    scenarios = [s for s in SCENARIOS if any(r["scenario"] == s for r in _offline(offline_records))]
    mus = sorted({float(r["mu"]) for r in _offline(offline_records)}, reverse=True)
    assert len(changes) == len(scenarios) * (1 + len(pooled) + len(mus) * (1 + len(per_mu)))  # every metric has values
    assert {c.verdict for c in changes} == {"same"}
    scopes = list(dict.fromkeys((c.scenario, c.mu) for c in changes))
    assert scopes == [(s, m) for s in scenarios for m in (None, *mus)]
    assert not {c.metric for c in changes} & (WALL_CLOCK_METRICS | {"steps"})
    assert "0 worse" in changes_markdown(changes)


def test_one_episode_tracking_worse_is_flagged_in_its_scenario_and_mu_only(offline_records):
    base = next(
        r for r in offline_records if (r["controller"], r["scenario"], float(r["mu"])) == ("offline", "aggressive", 0.5)
    )
    worse = _changed(offline_records, "aggressive", 0.5, int(base["seed"]), rms_e_y=base["metrics"]["rms_e_y"] + 0.01)
    flagged = _worse(compare_runs(offline_records, worse, "offline"))
    assert flagged == {("aggressive", None, "rms_e_y", "mean"), ("aggressive", 0.5, "rms_e_y", "mean")}


def test_pooled_max_e_y_is_the_largest_episode_and_per_mu_the_mean(offline_records):
    group = [r for r in offline_records if r["controller"] == "offline" and r["scenario"] == "normal"]
    largest = max(r["metrics"]["max_e_y"] for r in group)
    small = min(group, key=lambda r: r["metrics"]["max_e_y"])
    raised = 0.5 * (small["metrics"]["max_e_y"] + largest)  # above its own, below the pooled max
    worse = _changed(offline_records, "normal", float(small["mu"]), int(small["seed"]), max_e_y=raised)
    flagged = _worse(compare_runs(offline_records, worse, "offline"))
    assert ("normal", float(small["mu"]), "max_e_y", "mean") in flagged
    assert ("normal", None, "max_e_y", "max") not in flagged
    assert math.isclose(pooled_statistic(group, "max_e_y", "max"), largest)


def test_higher_is_better_metrics_are_worse_when_they_drop(offline_records):
    assert {"success", "min_distance_m", "return"} <= HIGHER_IS_BETTER
    r = next(r for r in _offline(offline_records) if r["scenario"] == "unexpected" and r["metrics"]["min_distance_m"] >= 0.3)
    closer = _changed(offline_records, "unexpected", float(r["mu"]), int(r["seed"]), min_distance_m=0.1)
    flagged = _worse(compare_runs(offline_records, closer, "offline"))
    assert ("unexpected", None, "min_distance_m", "min") in flagged
    assert ("unexpected", None, "min_distance_m", "share_clear") in flagged  # 0.1 m is below the 0.3 m threshold
    assert ("unexpected", float(r["mu"]), "min_distance_m", "share_clear") in flagged  # the per-mu clearance table
    farther = compare_runs(closer, offline_records, "offline")
    assert not _worse(farther)
    assert any(c.verdict == "better" and c.metric == "min_distance_m" for c in farther)


def test_the_smallest_clearance_per_mu_is_compared_not_only_its_mean(offline_records):
    group = sorted(
        (r for r in _offline(offline_records) if (r["scenario"], float(r["mu"])) == ("unexpected", 0.5)),
        key=lambda r: r["metrics"]["min_distance_m"],
    )
    low, high = group[0], group[-1]
    moved = _changed(
        offline_records, "unexpected", 0.5, int(low["seed"]), min_distance_m=low["metrics"]["min_distance_m"] - 0.01
    )
    moved = _changed(moved, "unexpected", 0.5, int(high["seed"]), min_distance_m=high["metrics"]["min_distance_m"] + 0.01)
    changes = compare_runs(offline_records, moved, "offline", rtol=1e-9)  # the mean moves by round-off only
    assert ("unexpected", 0.5, "min_distance_m", "min") in _worse(changes)
    assert ("unexpected", 0.5, "min_distance_m", "mean") not in _worse(changes)


def test_a_failed_episode_is_worse_in_its_scopes(offline_records):
    r = next(r for r in _offline(offline_records) if r["scenario"] == "aggressive")
    failed = copy.deepcopy(offline_records)
    for f in failed:
        if f["controller"] == "offline" and (f["scenario"], f["mu"], f["seed"]) == (r["scenario"], r["mu"], r["seed"]):
            f.update(status="failed", error="RuntimeError: boom", metrics=None)
    flagged = _worse(compare_runs(offline_records, failed, "offline"))
    mu = float(r["mu"])
    for scope in (None, mu):
        assert ("aggressive", scope, FAILED_EPISODES, "sum") in flagged
        assert ("aggressive", scope, "success", "mean") in flagged  # counted as unsuccessful, as the report does
    assert not {f for f in flagged if f[0] != "aggressive"}


def test_a_metric_with_values_in_one_run_only_is_listed_not_judged(offline_records):
    stripped = copy.deepcopy(offline_records)
    for r in stripped:
        if r["controller"] == "offline" and r["scenario"] == "normal":
            del r["metrics"]["rms_e_y"]
    changes = compare_runs(offline_records, stripped, "offline")
    na = {(c.scenario, c.mu) for c in changes if c.verdict == "n/a"}
    assert na == {("normal", m) for m in (None, 1.0, 0.5, 0.3)}
    assert all(c.metric == "rms_e_y" for c in changes if c.verdict == "n/a")
    assert "4 with a value in one run only" in changes_markdown(changes)  # the pooled scope and each mu


def test_relative_change_is_signed_and_relative():
    def change(b: float, c: float) -> float:
        return MetricChange("normal", None, "rms_e_y", "RMS", "mean", b, c, "same").relative_change

    assert change(2.0, 3.0) == 0.5 and change(-2.0, -3.0) == -0.5
    assert change(0.0, 0.0) == 0.0 and change(0.0, 1.0) == math.inf
    assert math.isnan(change(1.0, math.nan))


def test_wall_clock_metrics_are_not_compared_and_rtol_absorbs_small_moves(offline_records):
    r = next(r for r in offline_records if r["controller"] == "offline")
    key = (r["scenario"], float(r["mu"]), int(r["seed"]))
    slower = _changed(offline_records, *key, **{m: 1e3 for m in WALL_CLOCK_METRICS})
    assert not _worse(compare_runs(offline_records, slower, "offline"))
    assert not {c.metric for c in compare_runs(offline_records, slower, "offline")} & WALL_CLOCK_METRICS
    nudged = _changed(offline_records, *key, rms_e_y=r["metrics"]["rms_e_y"] * 1.001)
    assert _worse(compare_runs(offline_records, nudged, "offline"))
    assert not _worse(compare_runs(offline_records, nudged, "offline", rtol=0.01))
    pushed = _changed(offline_records, *key, rms_e_y=r["metrics"]["rms_e_y"] * 1.5)  # +50% of one of 15: > 1% of the mean
    assert ("rms_e_y", "mean") in {
        (m, s) for _sc, _mu, m, s in _worse(compare_runs(offline_records, pushed, "offline", rtol=0.01))
    }


def test_two_controllers_of_one_run_compare_by_label(offline_records):
    changes = compare_runs(offline_records, offline_records, "offline", "online")
    assert any(c.verdict == "worse" for c in changes) and any(c.verdict == "better" for c in changes)


def test_mismatched_runs_are_refused_naming_the_difference(offline_records):
    dropped = _offline(offline_records)[0]
    fewer = [r for r in offline_records if r is not dropped]
    key = (dropped["scenario"], float(dropped["mu"]), int(dropped["seed"]))
    with pytest.raises(ValueError, match=re.escape(f"only in the baseline [{key}], only in the candidate []")):
        compare_runs(offline_records, fewer, "offline")
    other_env = copy.deepcopy(offline_records)
    for r in other_env:
        r["env_config"] = {**r["env_config"], "kappa": 1.8}
    with pytest.raises(ValueError, match="env_config"):
        compare_runs(offline_records, other_env, "offline")
    with pytest.raises(ValueError, match="no episode of controller 'lqr'; it has: offline, online"):
        compare_runs(offline_records, offline_records, "lqr")
    with pytest.raises(ValueError, match="rtol"):
        compare_runs(offline_records, offline_records, "offline", rtol=-0.1)


def _write_run(directory: Path, records: list[EpisodeRecord]) -> Path:
    directory.mkdir(parents=True)
    with open(directory / RESULTS_FILE, "w", encoding="utf-8") as f:
        for r in records:
            f.write(json.dumps(r) + "\n")
    return directory


def test_compare_command_prints_writes_and_fails_on_worse(offline_records, tmp_path: Path, capsys):
    r = next(r for r in offline_records if r["controller"] == "offline" and r["scenario"] == "normal")
    base = _write_run(tmp_path / "base", offline_records)
    cand = _write_run(tmp_path / "cand", _changed(offline_records, "normal", float(r["mu"]), int(r["seed"]), rms_e_y=1.0))
    out = tmp_path / "cmp.md"
    argv = ["compare", str(base), str(cand), "--controller", "offline", "--only-worse", "--out", str(out)]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "2 worse" in printed and "| normal, every mu | RMS e_y [m] | mean |" in printed  # pooled and its mu
    assert out.read_text(encoding="utf-8") == printed
    assert main([*argv, "--fail-on-worse"]) == 1
    assert main(["compare", str(base), str(base), "--controller", "offline", "--fail-on-worse"]) == 0
    capsys.readouterr()
    assert main(["compare", str(base), str(tmp_path / "missing"), "--controller", "offline"]) == 2
    assert "no episodes.jsonl" in capsys.readouterr().err


def test_pooled_statistic_refuses_an_unknown_statistic(offline_records):
    with pytest.raises(ValueError, match="unknown statistic 'median'"):
        pooled_statistic(offline_records, "rms_e_y", "median")

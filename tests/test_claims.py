"""benchmarks.claims: paired verdicts follow their rule, with intervals, per design."""

from __future__ import annotations

import json
import math
import shutil
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from benchmarks.claims import (
    BOOTSTRAP_RESAMPLES,
    BOOTSTRAP_SEED,
    CLAIMS_FILE,
    MIN_PAIRS,
    bootstrap_mean_ci,
    claims_markdown,
    claims_report,
    claims_side_by_side,
    clopper_pearson,
    paired_values,
    robust_vs_nominal_markdown,
    signed_rank_p,
    split_label,
    write_claims,
)

REPO = Path(__file__).resolve().parents[1]
RMPC = ("offline", "offset-offline", "offline-no-am", "online")
SCENARIOS = ("normal", "aggressive", "unexpected")
MUS = (1.0, 0.5)
SEEDS = tuple(range(10))

BASE: dict[str, float] = {
    "tracker_time_mean_ms": 0.03,
    "rms_e_y": 0.02,
    "max_e_y": 0.05,
    "min_distance_m": 2.0,
    "rate_limit_steps": 0.0,
    "input_request_over_limit_steps": 0.0,
    "steering_angle_cmd_tv_rad": 0.5,
    "steering_rate_cmd_rms_above_2hz_radps": 0.01,
    "steering_rate_cmd_reversals_db0": 20.0,
    "steering_rate_cmd_reversals_db0.001": 8.0,
    "steering_rate_cmd_reversals_db0.01": 4.0,
}


def _record(controller: str, scenario: str, mu: float, seed: int, metrics: dict[str, Any] | None, **extra: Any):
    return {
        "controller": controller,
        "scenario": scenario,
        "mu": mu,
        "seed": seed,
        "status": "ok" if metrics is not None else "failed",
        "metrics": metrics,
        **extra,
    }


def _noise(*key: Any) -> float:
    """A deterministic N(0, 1) draw per key."""
    return float(np.random.default_rng(zlib.crc32(json.dumps(key).encode())).standard_normal())


def _records(
    offsets: dict[str, dict[str, float]] | None = None,
    controllers: tuple[str, ...] = RMPC,
    noise: float = 0.0,
    scenarios: tuple[str, ...] = SCENARIOS,
    **extra: Any,
) -> list[dict[str, Any]]:
    """One record per controller, scenario, mu and seed: BASE, a per-episode common value, the
    controller's offsets (``metric -> added value``) and optional independent noise (relative)."""
    out = []
    for controller in controllers:
        for scenario in scenarios:
            for mu in MUS:
                for seed in SEEDS:
                    metrics: dict[str, Any] = {"collision": False, "offroad": False}
                    for key, value in BASE.items():
                        common = value * (1.0 + 0.3 * math.sin(seed + 3 * mu))
                        own = noise * value * _noise(controller, scenario, mu, seed, key)
                        metrics[key] = common + own + (offsets or {}).get(controller, {}).get(key, 0.0)
                    out.append(_record(controller, scenario, mu, seed, metrics, **extra))
    return out


def _claim(report: dict[str, Any], ident: str, design: str = "project") -> dict[str, Any]:
    (claim,) = [c for c in report["designs"][design]["claims"] if c["id"] == ident]
    return claim


# ---------------------------------------------------------------- labels


def test_split_label_names_the_design():
    assert split_label("offline@paper") == ("offline", "paper")
    assert split_label("online") == ("online", "project")
    assert split_label("offline@project") == ("offline", "project")
    assert split_label("lqr") == ("lqr", None)
    assert split_label("nominal-mpc") == ("nominal-mpc", None)
    assert split_label("my@agent") == ("my@agent", None)
    with pytest.raises(ValueError, match="offline@best"):
        split_label("offline@best")
    with pytest.raises(ValueError, match="non-empty"):
        split_label("")


def test_each_design_gets_its_own_table_and_a_single_design_only_its_own():
    project = _records()
    paper = [{**r, "controller": f"{r['controller']}@paper", "design": "paper"} for r in _records()]
    lqr = _records(controllers=("lqr",), design=None)
    both = claims_report(project + paper + lqr)
    assert list(both["designs"]) == ["paper", "project"]
    assert both["designs"]["paper"]["labels"]["offline"] == "offline@paper"
    assert both["designs"]["project"]["labels"]["offline"] == "offline"
    assert both["designs"]["paper"]["labels"]["lqr"] == "lqr"
    pairs = _claim(both, "normal-baselines-track-better", "paper")["pairs"]
    assert {p["a"] for p in pairs} == {"offset-offline@paper", "offline-no-am@paper"}
    assert list(claims_report(paper)["designs"]) == ["paper"]
    # a paper-only run may label the paper design by bare names: the record's design decides
    bare_paper = [{**r, "design": "paper"} for r in _records()]
    assert list(claims_report(bare_paper)["designs"]) == ["paper"]
    markdown = claims_markdown(both)
    assert "### Design `paper`" in markdown and "### Design `project`" in markdown
    assert markdown.index("### Design `paper`") < markdown.index("### Design `project`")
    with pytest.raises(ValueError, match="says design 'project'"):
        claims_report([{**paper[0], "design": "project"}])


def test_side_by_side_table_has_a_column_per_design_with_each_verdict():
    project = _records(offsets={"offset-offline": {"rms_e_y": -0.01}, "offline-no-am": {"rms_e_y": -0.01}})
    paper = [{**r, "controller": f"{r['controller']}@paper", "design": "paper"} for r in _records()]
    report = claims_report(project + paper)
    table = claims_side_by_side(report).splitlines()
    assert table[0].count("design |") == 2 and table[0].index("`paper`") < table[0].index("`project`")
    (row,) = [line for line in table if line.startswith("| normal driving: offset-offline")]
    paper_cell, project_cell = row.split(" | ")[2:4]
    assert paper_cell.startswith("**no detectable difference**") or paper_cell.startswith("**n/a**")
    assert project_cell.startswith("**reproduced**") and "offset-offline - offline" in project_cell
    assert claims_side_by_side({"designs": {}}).startswith("No RMPC controller")


# ---------------------------------------------------------------- paired verdicts


def test_a_known_effect_is_reproduced_in_every_pair():
    better = {b: {"rms_e_y": -0.01} for b in ("offset-offline", "offline-no-am")}
    claim = _claim(claims_report(_records(better, noise=0.05)), "normal-baselines-track-better")
    assert claim["verdict"] == "reproduced"
    assert len(claim["pairs"]) == 4 and all(p["verdict"] == "reproduced" for p in claim["pairs"])
    for pair in claim["pairs"]:
        assert pair["n_pairs"] == len(MUS) * len(SEEDS) and pair["n_unpaired"] == 0
        assert pair["effect"] == pytest.approx(-0.01, abs=0.003)
        assert pair["ci_low"] < pair["effect"] < pair["ci_high"] < 0
        assert pair["p_value"] < 0.01
        assert pair["seeds"] == list(SEEDS)
        assert pair["better"] == pair["a"]


def test_zero_effect_with_noise_is_no_detectable_difference():
    records = _records(noise=0.1)
    claim = _claim(claims_report(records), "normal-baselines-track-better")
    assert claim["verdict"] == "no detectable difference"
    for pair in claim["pairs"]:
        assert pair["ci_low"] < 0 < pair["ci_high"] and pair["p_value"] > 0.05 and pair["better"] is None


def test_a_reversed_effect_is_contradicted_and_one_bad_pair_spoils_the_claim():
    worse = {b: {"rms_e_y": 0.01} for b in ("offset-offline", "offline-no-am")}
    claim = _claim(claims_report(_records(worse, noise=0.05)), "normal-baselines-track-better")
    assert claim["verdict"] == "contradicted"
    assert all(p["verdict"] == "contradicted" and p["ci_low"] > 0 for p in claim["pairs"])
    # only offset-offline tracks better: two of four pairs reproduced, two show no difference
    mixed = _claim(claims_report(_records({"offset-offline": {"rms_e_y": -0.01}})), "normal-baselines-track-better")
    assert sorted(p["verdict"] for p in mixed["pairs"]) == ["no detectable difference"] * 2 + ["reproduced"] * 2
    assert mixed["verdict"] == "no detectable difference"


def test_a_missing_controller_or_metric_is_na():
    report = claims_report(_records(controllers=("offline", "offset-offline", "offline-no-am")))
    claim = _claim(report, "normal-baselines-track-better")
    online_pairs = [p for p in claim["pairs"] if p["b"] == "online"]
    assert [p["verdict"] for p in online_pairs] == ["n/a", "n/a"]
    assert "no episodes of online" in online_pairs[0]["note"]
    assert claim["verdict"] == "n/a"
    assert _claim(report, "table1-online-cost")["verdict"] == "n/a"
    assert _claim(report, "no-collisions")["verdict"] == "n/a"
    assert _claim(report, "table1-offline-same-cost")["verdict"] == "reproduced"
    no_request = _records()
    for r in no_request:
        del r["metrics"]["input_request_over_limit_steps"]
    claim = _claim(claims_report(no_request), "hard-input-violations")
    assert claim["verdict"] == "n/a" and "no input_request_over_limit_steps" in claim["pairs"][0]["note"]


def test_pairing_excludes_and_counts_the_unpaired_and_failed_episodes():
    records = _records(controllers=("offline", "online"), scenarios=("normal",))
    a = [r for r in records if r["controller"] == "offline"]
    b = [r for r in records if r["controller"] == "online"]
    lonely = _record("offline", "normal", 1.0, 99, {**a[0]["metrics"], "rms_e_y": 100.0})
    failed = _record("online", "normal", 1.0, 3, None)  # replaces online's seed-3 record (last wins)
    other_scenario = _record("online", "aggressive", 1.0, 0, dict(a[0]["metrics"]))
    keys, x, y, unpaired = paired_values([*a, lonely], [*b, failed, other_scenario], "rms_e_y", ("normal",))
    assert len(keys) == len(MUS) * len(SEEDS) - 1 and (1.0, 3) not in {(k[1], k[2]) for k in keys}
    assert unpaired == 3  # the lonely seed, and both sides of the failed seed-3 episode
    assert np.all(x < 1.0) and np.all(np.isfinite(y))  # the lonely episode's 100 m never entered
    expected = [(r["scenario"], float(r["mu"]), int(r["seed"])) for r in a if not (r["mu"] == 1.0 and r["seed"] == 3)]
    assert keys == sorted(expected)


def test_too_few_pairs_and_all_zero_differences():
    few = [r for r in _records({"offline": {"rms_e_y": -0.01}}) if r["seed"] < 3 and r["mu"] == 1.0]
    pair = _claim(claims_report(few), "normal-similar-tracking")["pairs"][0]
    assert pair["n_pairs"] == 3 < MIN_PAIRS and pair["verdict"] == "n/a" and "fewer than" in pair["note"]
    assert signed_rank_p(np.zeros(12)) == 1.0
    claim = _claim(claims_report(_records()), "hard-input-violations")  # every request count is 0
    assert all(p["effect"] == 0.0 and p["p_value"] == 1.0 for p in claim["pairs"])
    assert claim["verdict"] == "no detectable difference"


def test_the_bootstrap_is_deterministic_and_uses_its_stated_seed():
    d = np.random.default_rng(1).standard_normal(30)
    assert bootstrap_mean_ci(d) == bootstrap_mean_ci(d)
    assert bootstrap_mean_ci(d) != bootstrap_mean_ci(d, seed=BOOTSTRAP_SEED + 1)
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    means = d[rng.integers(0, d.size, size=(BOOTSTRAP_RESAMPLES, d.size))].mean(axis=1)
    assert bootstrap_mean_ci(d) == tuple(np.quantile(means, [0.025, 0.975]))
    low, high = bootstrap_mean_ci(d)
    se = d.std(ddof=1) / math.sqrt(d.size)
    assert low == pytest.approx(d.mean() - 1.96 * se, abs=0.4 * se)
    assert high == pytest.approx(d.mean() + 1.96 * se, abs=0.4 * se)
    records = _records(noise=0.1)
    assert claims_report(records) == claims_report(records)


# ---------------------------------------------------------------- ratio and count rules


def _timed(online_factor: float, spread: float = 0.0) -> list[dict[str, Any]]:
    records = _records()
    for r in records:
        if r["controller"] == "online":
            jitter = spread * math.sin(7.0 * r["seed"] + 5.0 * r["mu"] + len(r["scenario"]))
            r["metrics"]["tracker_time_mean_ms"] *= online_factor * math.exp(jitter)
    return records


def test_the_online_cost_ratio_rule():
    claim = _claim(claims_report(_timed(300.0)), "table1-online-cost")
    assert claim["verdict"] == "reproduced"
    for pair in claim["pairs"]:
        assert pair["effect"] == pytest.approx(300.0) and pair["ci_low"] >= 100.0
        paper_ms = {"offline": 1.16, "offset-offline": 1.37, "offline-no-am": 1.14}[pair["b"]]
        assert pair["paper"] == pytest.approx(1840.0 / paper_ms)
    assert claim["table_i"]["online"]["paper_ms"] == 1840.0
    assert claim["table_i"]["offline"]["ours_ms"] == pytest.approx(
        np.mean([r["metrics"]["tracker_time_mean_ms"] for r in _timed(300.0) if r["controller"] == "offline"])
    )
    assert _claim(claims_report(_timed(30.0)), "table1-online-cost")["verdict"] == "contradicted"
    straddling = _claim(claims_report(_timed(100.0, spread=1.0)), "table1-online-cost")
    assert straddling["verdict"] == "inconclusive"
    assert all(p["ci_low"] < 100.0 < p["ci_high"] for p in straddling["pairs"])


def test_the_same_cost_band_and_the_similar_tracking_band():
    assert _claim(claims_report(_records({})), "table1-offline-same-cost")["verdict"] == "reproduced"
    records = _records()
    for r in records:
        if r["controller"] == "offset-offline":
            r["metrics"]["tracker_time_mean_ms"] *= 3.0
    claim = _claim(claims_report(records), "table1-offline-same-cost")
    assert claim["verdict"] == "contradicted"
    assert [p["verdict"] for p in claim["pairs"]] == ["contradicted", "reproduced", "contradicted"]
    records = _records()
    for r in records:  # ratios 0.5 and 2 in turn: geometric mean 1 (the arithmetic mean would be 1.25)
        if r["controller"] == "offset-offline":
            r["metrics"]["tracker_time_mean_ms"] *= 2.0 if r["seed"] % 2 else 0.5
    pair = _claim(claims_report(records), "table1-offline-same-cost")["pairs"][0]
    assert pair["effect"] == pytest.approx(1.0) and pair["ci_low"] < 1.0 < pair["ci_high"]
    records = _records()
    for r in records:
        if r["controller"] == "offline":
            r["metrics"]["rms_e_y"] *= 1.5
    pair = _claim(claims_report(records), "normal-similar-tracking")["pairs"][0]
    assert pair["verdict"] == "contradicted" and pair["effect"] == pytest.approx(1.5)


def test_clopper_pearson_against_hand_values():
    assert clopper_pearson(0, 20) == pytest.approx((0.0, 1.0 - 0.025 ** (1.0 / 20.0)))
    # beta quantiles: Beta(3, 8) at 0.025 and Beta(4, 7) at 0.975
    assert clopper_pearson(3, 10) == pytest.approx((0.0667395111777, 0.6524528500600), rel=1e-9)
    with pytest.raises(ValueError, match="k=3, n=2"):
        clopper_pearson(3, 2)


def test_no_collision_claim_counts_every_failure_with_its_bound():
    records = _records()
    assert _claim(claims_report(records), "no-collisions")["verdict"] == "reproduced"
    hits = [r for r in records if r["controller"] == "online" and r["scenario"] == "unexpected"]
    hits[0]["metrics"]["collision"] = True
    hits[1]["metrics"]["offroad"] = True
    hits[2].update(status="failed", metrics=None)
    claim = _claim(claims_report(records), "no-collisions")
    assert claim["verdict"] == "contradicted"
    online = claim["counts"]["online"]
    n = len(SCENARIOS) * len(MUS) * len(SEEDS)
    assert (online["episodes"], online["collision"], online["offroad"], online["failed_runs"]) == (n, 1, 1, 1)
    assert online["episodes_with_any"] == 3 and online["rate_ci_high"] == pytest.approx(clopper_pearson(3, n)[1])
    assert claim["counts"]["offline"]["rate_ci_high"] == pytest.approx(1.0 - 0.025 ** (1.0 / n))


def test_input_requests_judge_proposed_below_baselines_beside_the_env_flag():
    over = {b: {"input_request_over_limit_steps": 4.0, "rate_limit_steps": 1.0} for b in ("offset-offline", "offline-no-am")}
    claim = _claim(claims_report(_records(over)), "hard-input-violations")
    assert claim["verdict"] == "reproduced" and claim["scenarios"] == ["aggressive", "unexpected"]
    assert {(p["a"], p["b"]) for p in claim["pairs"]} == {
        (p, b) for p in ("offline", "online") for b in ("offset-offline", "offline-no-am")
    }
    counts = claim["counts"]["offset-offline"]
    assert counts["input_request_over_limit_steps"]["episodes_over_zero"] == 2 * len(MUS) * len(SEEDS)
    assert counts["rate_limit_steps"]["total_steps"] == pytest.approx(2 * len(MUS) * len(SEEDS))
    assert claim["counts"]["offline"]["input_request_over_limit_steps"]["total_steps"] == 0.0
    assert "holds" in claim["note"] and "does not" not in claim["note"]


def test_vibration_is_judged_at_each_dead_band():
    calmer = {p: {"steering_rate_cmd_reversals_db0.01": -2.0} for p in ("offline", "online")}
    report = claims_report(_records(calmer))
    verdicts = {c["metric"]: c["verdict"] for c in report["designs"]["project"]["claims"] if c["id"].startswith("hard-vib")}
    assert verdicts == {
        "steering_angle_cmd_tv_rad": "no detectable difference",
        "steering_rate_cmd_rms_above_2hz_radps": "no detectable difference",
        "steering_rate_cmd_reversals_db0": "no detectable difference",
        "steering_rate_cmd_reversals_db0.001": "no detectable difference",
        "steering_rate_cmd_reversals_db0.01": "reproduced",
    }


def test_robust_table_against_nominal_mpc_says_which_is_better():
    offsets = {"nominal-mpc": {"rms_e_y": 0.01, "max_e_y": 0.02, "min_distance_m": 0.5}}
    records = _records(offsets, controllers=("offline", "nominal-mpc"), noise=0.05)
    for r in [r for r in records if r["controller"] == "nominal-mpc"][:8]:
        r["metrics"]["collision"] = True
    robust = claims_report(records)["designs"]["project"]["robust_vs_nominal"]
    rows = {row["metric"]: row for row in robust["rows"]}
    assert rows["rms_e_y"]["better"] == "offline" and rows["max_e_y"]["better"] == "offline"
    assert rows["min_distance_m"]["better"] == "nominal-mpc" and not rows["min_distance_m"]["lower_is_better"]
    assert rows["input_request_over_limit_steps"]["better"] is None
    assert rows["failed"]["effect"] == pytest.approx(-8 / (len(SCENARIOS) * len(MUS) * len(SEEDS)))
    assert robust["counts"]["nominal-mpc"]["collision"] == 8
    paper = [{**r, "controller": "offline@paper"} for r in records if r["controller"] == "offline"]
    nominal = [r for r in records if r["controller"] == "nominal-mpc"]
    robust = claims_report(paper + nominal)["designs"]["paper"]["robust_vs_nominal"]
    assert robust["rows"][0]["a"] == "offline@paper" and robust["rows"][0]["b"] == "nominal-mpc"
    assert "| rms_e_y (lower is better) | offline@paper - nominal-mpc |" in claims_markdown(claims_report(paper + nominal))
    both = robust_vs_nominal_markdown(records + paper)
    assert both.index("### Design `paper`") < both.index("### Design `project`")
    assert "| offline - nominal-mpc |" in both and "| offline@paper - nominal-mpc |" in both
    assert robust_vs_nominal_markdown(nominal).startswith("No `offline` records")


# ---------------------------------------------------------------- output


PAIR_KEYS = {"a", "b", "statistic", "effect", "ci_low", "ci_high", "p_value", "n_pairs", "n_unpaired"}
PAIR_KEYS |= {"seeds", "verdict", "better", "note"}
CLAIM_KEYS = {"id", "claim", "metric", "rule", "scenarios", "kind", "pairs", "counts", "note", "verdict"}


def _strict(text: str) -> Any:
    def refuse(name: str) -> Any:
        raise ValueError(f"non-standard JSON constant {name}")

    return json.loads(text, parse_constant=refuse)


def test_write_claims_json_schema(tmp_path: Path):
    records = _records(controllers=(*RMPC, "lqr"))
    written = write_claims(tmp_path, records, held_out=[10, 11, 12], design_seeds=[0, 1, 12])
    payload = _strict((tmp_path / CLAIMS_FILE).read_text(encoding="utf-8"))
    assert payload == json.loads(json.dumps(written))
    assert set(payload) == {"schema", "method", "seeds", "designs"}
    assert payload["seeds"] == {"run": [10, 11, 12], "design": [0, 1, 12], "design_source": "given", "overlap": [12]}
    assert payload["method"]["bootstrap"]["resamples"] >= 10_000 and payload["method"]["test"]["zero_method"]
    block = payload["designs"]["project"]
    assert set(block) == {"labels", "claims", "robust_vs_nominal"}
    for claim in block["claims"]:
        assert CLAIM_KEYS <= set(claim), claim["id"]
        assert claim["verdict"] in {"reproduced", "contradicted", "no detectable difference", "inconclusive", "n/a"}
        for pair in claim["pairs"]:
            assert PAIR_KEYS <= set(pair)
    assert [c["kind"] for c in block["claims"]].count("counts") == 1
    ids = [c["id"] for c in block["claims"]]
    assert len(ids) == len(set(ids)) == 11
    # without explicit lists: the records' seeds, and the design module if it exists
    default = write_claims(tmp_path, records)
    assert default["seeds"]["run"] == list(SEEDS)
    source = default["seeds"]["design_source"]
    assert source == "rmpc_env.seeds.DESIGN_SEEDS" or source.startswith("unavailable:")
    assert (default["seeds"]["design"] is None) == source.startswith("unavailable:")


def test_records_without_the_new_metrics_report_them_as_na():
    """Records written before the input requests, the dead-banded reversals and nominal-mpc judge those claims n/a."""
    path = REPO / "results" / "default" / "episodes.jsonl"
    records = [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]
    new = {"input_request_over_limit_steps", *(f"steering_rate_cmd_reversals_db{b}" for b in ("0", "0.001", "0.01"))}
    old = [
        {**r, "metrics": {k: v for k, v in r["metrics"].items() if k not in new}}
        for r in records
        if r["controller"] != "nominal-mpc" and r["metrics"] is not None
    ]
    report = claims_report(old)
    assert list(report["designs"]) == ["project"]
    verdicts = {c["id"]: c["verdict"] for c in report["designs"]["project"]["claims"]}
    assert verdicts["hard-input-violations"] == "n/a"
    for band in ("0", "0.001", "0.01"):
        assert verdicts[f"hard-vibration-steering_rate_cmd_reversals_db{band}"] == "n/a"
    assert verdicts["table1-online-cost"] != "n/a" and verdicts["normal-similar-tracking"] != "n/a"
    assert all(r["verdict"] == "n/a" for r in report["designs"]["project"]["robust_vs_nominal"]["rows"])
    assert "### Design `project`" in claims_markdown(report)
    full = {c["id"]: c["verdict"] for c in claims_report(records)["designs"]["project"]["claims"]}
    assert full["hard-input-violations"] != "n/a", "the committed default run records the input requests"


def test_the_report_command_writes_claims_json_and_the_tables(tmp_path: Path):
    from benchmarks.cli import main

    shutil.copy(REPO / "results" / "default" / "episodes.jsonl", tmp_path / "episodes.jsonl")
    assert main(["report", str(tmp_path), "--no-figures"]) == 0
    payload = _strict((tmp_path / CLAIMS_FILE).read_text(encoding="utf-8"))
    assert list(payload["designs"]) == ["project"]
    summary = (tmp_path / "summary.md").read_text(encoding="utf-8")
    assert "### Design `project`" in summary and "| online / offline |" in summary

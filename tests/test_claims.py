"""benchmarks.claims: each verdict follows its rule and flips when the figures do."""

from __future__ import annotations

from typing import Any

from benchmarks.claims import paper_claims

BASE = {
    "tracker_time_mean_ms": 0.03,
    "rms_e_y": 0.02,
    "rate_limit_steps": 0.0,
    "steering_angle_cmd_tv_rad": 0.5,
    "steering_rate_cmd_rms_above_2hz_radps": 0.01,
    "steering_rate_cmd_reversals_db0.001": 4.0,
    "collision": False,
    "offroad": False,
}


def _records(overrides: dict[tuple[str, str], dict[str, Any]]) -> list[dict[str, Any]]:
    records = []
    for controller in ("offline", "offset-offline", "offline-no-am", "online"):
        for scenario in ("normal", "aggressive", "unexpected"):
            metrics = {**BASE, **overrides.get((controller, scenario), {}), **overrides.get((controller, "*"), {})}
            records.append({"controller": controller, "scenario": scenario, "mu": 1.0, "seed": 0, "metrics": metrics})
    return records


def _verdicts(records):
    return [c.verdict for c in paper_claims(records)]


def test_paper_like_figures_reproduce_every_claim():
    paper_like = {
        ("online", "*"): {"tracker_time_mean_ms": 20.0, "rms_e_y": 0.019},
        ("offset-offline", "normal"): {"rms_e_y": 0.01},
        ("offline-no-am", "normal"): {"rms_e_y": 0.012},
    }
    for name in ("offset-offline", "offline-no-am"):
        for scenario in ("aggressive", "unexpected"):
            paper_like[(name, scenario)] = {
                "rate_limit_steps": 3.0,
                "steering_angle_cmd_tv_rad": 0.9,
                "steering_rate_cmd_rms_above_2hz_radps": 0.05,
                "steering_rate_cmd_reversals_db0.001": 9.0,
            }
    assert _verdicts(_records(paper_like)) == ["reproduced"] * 8


def test_each_rule_fails_on_the_opposite_figures():
    claims = paper_claims(_records({("offline-no-am", "normal"): {"rms_e_y": 0.05}}))
    # equal tracker times: online is not 100x offline
    assert claims[0].verdict == "not reproduced"
    # offline-no-am tracks worse in normal: the baselines do not both track better
    assert claims[2].verdict == "not reproduced"
    # no baseline exceeds the rate limit
    assert claims[3].verdict == "not reproduced"
    # equal vibration: not smaller for offline/online
    assert [c.verdict for c in claims[4:7]] == ["not reproduced"] * 3
    assert claims[7].verdict == "reproduced" and "0 of 12 episodes" in claims[7].figures


def test_a_crash_or_a_missing_controller_is_reported():
    crash = _records({("offline", "unexpected"): {"collision": True}})
    assert paper_claims(crash)[-1].verdict == "not reproduced"
    only_offline = [r for r in _records({}) if r["controller"] == "offline"]
    verdicts = _verdicts(only_offline)
    assert verdicts[:7] == ["n/a"] * 7

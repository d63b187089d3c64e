"""The RL failure study: a failed episode driven again from its record and classified by how it ended."""

from __future__ import annotations

import pytest

pytest.importorskip("stable_baselines3")

from benchmarks.harness import EpisodeTask, run_episode
from benchmarks.studies import rl_failures
from controllers.rl import DEFAULT_MODEL_PATH, RLPolicy

# the shipped policy steered by a straight course into the obstacle: the warning never comes
_NO_WARNING = {"duration": 8.0, "scenario_params": {"warning_time_s": 30.0}}


def _record(**env_config) -> dict:
    task = EpisodeTask("rl-ppo", "normal", 1.0, 0, env_config={**_NO_WARNING, **env_config}, keep_series=False)
    record = run_episode(task)
    assert record["status"] == "ok", record.get("error")
    return record


def test_a_failed_episode_is_driven_again_and_classified_by_its_end():
    record = _record()
    assert not record["metrics"]["success"] and record["metrics"]["collision"]  # it holds its lane into the obstacle
    found = rl_failures.classify(record, RLPolicy(DEFAULT_MODEL_PATH))
    assert found.end == "collision" and found.steps == record["metrics"]["steps"]
    assert found.nearest_road_user == "obstacle"  # the broken-down car in its lane
    assert found.peak_heading_rad < 0.1 and found.target_edge_distance_m > 3.0  # it never left its lane
    text = rl_failures.markdown([found], {"rl-ppo": DEFAULT_MODEL_PATH})
    assert "| rl-ppo | normal | 1 | 0 | collision |" in text and "| rl-ppo | 1 | collision 1 |" in text


@pytest.mark.parametrize(("metric", "change"), [("steps", lambda v: v + 1), ("collision", lambda v: not v)])
def test_a_re_driven_episode_that_ends_otherwise_than_its_record_is_refused(metric, change):
    record = _record()
    record["metrics"][metric] = change(record["metrics"][metric])
    with pytest.raises(ValueError, match=r"ran .* steps .*, its record .*: is .* the model of that run"):
        rl_failures.classify(record, RLPolicy(DEFAULT_MODEL_PATH))


def test_a_label_without_records_in_the_run_is_refused():
    with pytest.raises(ValueError, match="has no records of ppo-seed3"):
        rl_failures.failures([_record()], {"rl-ppo": DEFAULT_MODEL_PATH, "ppo-seed3": DEFAULT_MODEL_PATH})


def test_friction_shares_are_each_controllers_largest_over_its_episodes():
    def record(controller, scenario, mu, a_y, status="ok"):
        return {
            "controller": controller,
            "scenario": scenario,
            "mu": mu,
            "status": status,
            "metrics": {"max_lateral_acceleration_mps2": a_y},
        }

    records = [
        record("offline", "normal", 1.0, 4.905),
        record("offline", "normal", 0.5, 3.924),  # 0.8 of 0.5 g: the largest share, not the largest a_y
        record("offline", "unexpected", 0.3, 2.943),
        record("rl", "normal", 1.0, 9.81, status="failed"),  # a failed record has no metric to count
    ]
    shares = rl_failures.friction_shares(records)
    assert shares == pytest.approx({("offline", "normal"): 0.8, ("offline", "unexpected"): 1.0})
    table = rl_failures.shares_markdown(shares)
    assert "| controller | normal | unexpected |" in table and "| offline | 0.80 | 1.00 |" in table


def test_the_friction_share_is_the_lateral_acceleration_over_mu_g_either_sign():
    from rmpc_env.plant import friction_share
    from rmpc_env.spec import GRAVITY_MPS2

    assert friction_share(-0.3 * GRAVITY_MPS2, 0.3) == pytest.approx(1.0)
    assert friction_share(1.5, 0.5) == pytest.approx(1.5 / (0.5 * GRAVITY_MPS2))

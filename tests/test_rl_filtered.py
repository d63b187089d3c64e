"""The safety-filtered RL policy ``rl-ppo-filtered``: the checks, the switch to the offline RMPC, its diagnostics."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import controllers
import rmpc_env  # noqa: F401  (registers RmpcLaneChange-v0)
from benchmarks.harness import EpisodeTask, run_episode
from benchmarks.metrics import intervention_metrics, pooled_intervention_rate
from controllers.base import INTERVENTION_REASONS, POLICY_ACTION_TYPES, POLICY_NAMES
from controllers.rl.filtered import FilteredRLPolicy, SafetyCheck, box_distance
from rmpc_env.spec import EGO_LENGTH_M, EGO_WIDTH_M, ENV_ID, OBJECT_FEATURES, Ego, Obj


@pytest.fixture(scope="module")
def policy() -> FilteredRLPolicy:
    built = controllers.make("rl-ppo-filtered")
    assert isinstance(built, FilteredRLPolicy)
    return built


def _reset(policy: FilteredRLPolicy, seed: int = 21, **config):
    env = gym.make(ENV_ID, config={"scenario": "normal", "road_mu": 1.0, **config})
    obs, info = env.reset(seed=seed)
    policy.reset(obs, info)
    return env, obs


def _fixed_rl_action(monkeypatch, policy: FilteredRLPolicy, value: float) -> None:
    monkeypatch.setattr(policy.rl, "act", lambda obs: np.array([value], dtype=np.float32))


def _vertex_value(policy: FilteredRLPolicy, xi: np.ndarray, action: float) -> float:
    """The one-step ellipsoid value recomputed from the offline tracker's own vertices and table."""
    tracker = policy.offline.tracker
    du = float(np.float32(action)) * policy.offline.limits.rate_max_radps * policy.offline.Ts  # the action is float32
    P0 = tracker.table.P[0]
    return max(float(x @ P0 @ x) for x in (A @ xi + B[:, 0] * du for A, B in tracker.design.vertices(True)))


def test_registered_with_the_builtins():
    assert "rl-ppo-filtered" in POLICY_NAMES
    assert POLICY_ACTION_TYPES["rl-ppo-filtered"] == "steering_rate"
    with pytest.raises(ValueError, match="design"):
        controllers.make("rl-ppo-filtered", design="paper")
    for bad in (
        {"horizon_steps": 0},
        {"clearance_margin_m": -0.1},
        {"road_margin_m": float("nan")},
        {"ellipsoid_level": 0.0},
        {"ellipsoid_level": 1.5},
        {"ellipsoid_level": float("nan")},
        {"ellipsoid_level": True},
    ):
        with pytest.raises(ValueError, match=next(iter(bad))):
            controllers.make("rl-ppo-filtered", **bad)


def test_keeps_the_rl_action_well_inside_the_ellipsoid_and_away_from_edges_and_objects(policy, monkeypatch):
    env, obs = _reset(policy)
    _fixed_rl_action(monkeypatch, policy, 0.1)
    action = policy.act(obs)
    diag = policy.diagnostics
    env.close()
    assert not diag["intervened"] and diag["intervention_reasons"] == ()
    assert action[0] == np.float32(0.1)
    assert diag["filter_ellipsoid_value"] < 0.5  # on the plan at the start: well inside
    assert diag["filter_road_margin_m"] > 0.5 and diag["filter_clearance_m"] > 1.0  # a neighbour one lane over
    assert diag["filter_ellipsoid_value"] == pytest.approx(_vertex_value(policy, np.asarray(diag["xi"]), 0.1), rel=1e-9)
    assert np.asarray(diag["xi"]).shape == (6,) and diag["trajectory"] is not None  # the offline plan's error state


def test_switches_to_the_offline_command_when_the_rl_action_leaves_the_ellipsoid(policy, monkeypatch):
    """An RL policy that always steers left at the full rate: the filter lets it drive until its next step
    would leave the level set of the outermost ellipsoid, then applies the offline RMPC's command; the car
    stays on the road."""
    env, obs = _reset(policy)
    _fixed_rl_action(monkeypatch, policy, 1.0)
    kept = replaced = 0
    for _ in range(60):
        action = policy.act(obs)
        diag = policy.diagnostics
        xi = np.asarray(diag["xi"])
        value = _vertex_value(policy, xi, 1.0)
        assert diag["filter_ellipsoid_value"] == pytest.approx(value, rel=1e-9)
        if diag["intervened"]:
            replaced += 1
            assert "ellipsoid" in diag["intervention_reasons"] and value > policy.ellipsoid_level
            np.testing.assert_array_equal(action, diag["offline_action"])
        else:
            kept += 1
            assert value <= policy.ellipsoid_level and action[0] == np.float32(1.0)
        obs, _, terminated, truncated, info = env.step(action)
        assert not (info["crashed"] or info["offroad"])
        if terminated or truncated:
            break
    env.close()
    assert kept > 0 and replaced > 0


def test_a_lower_ellipsoid_level_takes_over_earlier_on_the_same_steps(monkeypatch):
    """The same steady RL steering (a fifth of the rate limit) under two levels: the lower level's first
    intervention comes earlier, and each level intervenes exactly where the predicted value exceeds it."""
    first: dict[float, int] = {}
    for level in (1.0, 0.3):
        filtered = controllers.make("rl-ppo-filtered", ellipsoid_level=level)
        assert isinstance(filtered, FilteredRLPolicy) and filtered.ellipsoid_level == level
        env, obs = _reset(filtered)
        _fixed_rl_action(monkeypatch, filtered, 0.2)
        for step in range(40):
            action = filtered.act(obs)
            diag = filtered.diagnostics
            assert ("ellipsoid" in diag["intervention_reasons"]) == (diag["filter_ellipsoid_value"] > level)
            if "ellipsoid" in diag["intervention_reasons"] and level not in first:
                first[level] = step
            obs, *_ = env.step(action)
        env.close()
    assert first[0.3] < first[1.0]


def test_switches_to_the_offline_command_when_the_rl_action_leaves_the_road(monkeypatch):
    """The ego in the top lane of a narrow road: steering on towards its edge for the horizon crosses it,
    steering away does not."""
    policy = controllers.make("rl-ppo-filtered", horizon_steps=20)
    env, obs = _reset(policy, lanes_count=3, lane_width=3.0, ego_lane=2, target_lane=1)
    y_max = float(obs["road"][-1])
    assert y_max - float(obs["ego"][Ego.Y]) < 0.5 * EGO_WIDTH_M + 0.6
    _fixed_rl_action(monkeypatch, policy, 1.0)  # + = towards +y
    action = policy.act(obs)
    diag = policy.diagnostics
    assert "road" in diag["intervention_reasons"] and diag["filter_road_margin_m"] < 0.0
    np.testing.assert_array_equal(action, diag["offline_action"])
    _reset(policy, lanes_count=3, lane_width=3.0, ego_lane=2, target_lane=1)
    _fixed_rl_action(monkeypatch, policy, -0.3)
    policy.act(obs)
    assert "road" not in policy.diagnostics["intervention_reasons"]
    env.close()


def _check(horizon_steps: int = 1, clearance_margin_m: float = 0.3) -> SafetyCheck:
    policy_design = controllers.make("offline").tracker  # type: ignore[attr-defined]
    return SafetyCheck(policy_design.design.vertices(True), policy_design.table.P[0], 0.05, horizon_steps, clearance_margin_m)


def test_clearance_check_sees_a_road_user_in_the_path_and_ignores_padding_rows():
    check = _check(horizon_steps=10)
    ego = np.zeros(7)
    ego[Ego.VX] = 15.0
    rows = np.zeros((2, len(OBJECT_FEATURES)))
    rows[0, [Obj.PRESENT, Obj.DX, Obj.DY, Obj.LENGTH, Obj.WIDTH]] = [1.0, 10.0, 0.0, 4.0, 2.0]  # stopped, ahead
    # 0.5 s at 15 m/s closes 7.5 m of the 10 - (4.7 + 4) / 2 = 5.65 m gap: contact
    assert check.clearance(ego, rows, 0.0) == 0.0
    rows[0, Obj.DY] = 0.5 * (EGO_WIDTH_M + 2.0) + 1.0  # one lane over, 1 m of lateral gap
    assert check.clearance(ego, rows, 0.0) == pytest.approx(1.0, abs=1e-6)
    rows[0, Obj.PRESENT] = 0.0
    assert check.clearance(ego, rows, 0.0) == np.inf


def test_road_margin_is_the_body_distance_to_the_nearest_edge():
    check = _check()
    ego = np.zeros(7)
    ego[Ego.VX], ego[Ego.Y] = 15.0, 4.0
    margin = check.road_margin(ego, (-2.0, 6.0), 0.0)
    assert margin == pytest.approx(6.0 - 4.0 - 0.5 * EGO_WIDTH_M, abs=1e-9)  # at rest laterally: the nearer edge
    ego[Ego.PSI] = 0.1  # heading left at 15 m/s: 0.075 m closer to y_max in one step, and a wider footprint
    tilted = check.road_margin(ego, (-2.0, 6.0), 0.0)
    half_y = 0.5 * (EGO_LENGTH_M * np.sin(0.1) + EGO_WIDTH_M * np.cos(0.1))
    assert tilted < 6.0 - 4.0 - half_y


def test_box_distance():
    assert box_distance(np.array(3.0), np.array(4.0), np.array(0.0), np.array(0.0)) == pytest.approx(5.0)
    assert box_distance(np.array(1.0), np.array(1.0), np.array(2.0), np.array(0.5)) == pytest.approx(0.5)
    assert box_distance(np.array(1.0), np.array(1.0), np.array(2.0), np.array(2.0)) == 0.0


def test_intervention_metrics_count_the_steps_and_reasons():
    flags = np.array([0.0, 1.0, 1.0, 0.0])
    series = {"intervened": flags, **{f"intervened_{r}": np.zeros(4) for r in INTERVENTION_REASONS}}
    series["intervened_ellipsoid"] = np.array([0.0, 1.0, 1.0, 0.0])
    series["intervened_road"] = np.array([0.0, 0.0, 1.0, 0.0])
    metrics = intervention_metrics(series)
    assert metrics == {
        "interventions": 2,
        "intervention_rate": 0.5,
        "interventions_ellipsoid": 2,
        "interventions_road": 1,
        "interventions_clearance": 0,
    }
    assert intervention_metrics({"intervened": np.full(4, np.nan)}) == {} == intervention_metrics({})
    # pooled over episodes: steps replaced over all steps, not the mean of the episodes' rates
    episodes = [{"steps": 4, "interventions": 2}, {"steps": 16, "interventions": 1}]
    assert pooled_intervention_rate(episodes) == pytest.approx(3 / 20)
    assert np.isnan(pooled_intervention_rate([]))


def test_a_short_benchmark_episode_records_the_interventions():
    record = run_episode(EpisodeTask("rl-ppo-filtered", "unexpected", 0.3, 22, env_config={"duration": 4.0}))
    assert record["status"] == "ok", record["error"]
    metrics = record["metrics"]
    assert record["xi_source"] == "policy"
    assert 0 <= metrics["interventions"] <= metrics["steps"]
    assert metrics["intervention_rate"] == pytest.approx(metrics["interventions"] / metrics["steps"])
    per_reason = [metrics[f"interventions_{reason}"] for reason in INTERVENTION_REASONS]
    assert max(per_reason) <= metrics["interventions"] <= sum(per_reason)
    assert not metrics["collision"] and not metrics["offroad"]


def test_bound_to_a_vector_env_it_runs_under_evaluate_policy_with_one_copy_per_sub_env():
    """stable-baselines3's ``evaluate_policy`` never calls ``reset``: the bound policy resets a copy per sub-env
    itself, and each copy acts as a policy reset on its own env does."""
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.vec_env import DummyVecEnv

    from benchmarks.harness import make_env

    tasks = [EpisodeTask("rl-ppo-filtered", "unexpected", 0.5, seed, env_config={"duration": 1.0}) for seed in (23, 24)]
    vec = DummyVecEnv([lambda t=t: make_env(t) for t in tasks])
    vec.seed(23)
    bound = controllers.make("rl-ppo-filtered", env=vec)
    returns, lengths = evaluate_policy(bound, vec, n_eval_episodes=2, return_episode_rewards=True, warn=False)
    vec.close()
    records = [run_episode(task) for task in tasks]  # the same seeds, reset/act by the harness
    assert sorted(lengths) == sorted(r["metrics"]["steps"] for r in records)
    assert sorted(returns) == pytest.approx(sorted(r["metrics"]["return"] for r in records), rel=1e-5)
    assert len(bound.diagnostics["batch"]) == 2 and all("intervened" in d for d in bound.diagnostics["batch"])
    with pytest.raises(ValueError, match="bound"):
        controllers.make("rl-ppo-filtered").predict({key: np.stack([v, v]) for key, v in _reset_obs().items()})


def _reset_obs() -> dict:
    env = gym.make(ENV_ID, config={"scenario": "normal", "road_mu": 1.0})
    obs, _ = env.reset(seed=25)
    env.close()
    return obs


@pytest.mark.parametrize("bound", [False, True])
def test_a_sensor_delay_does_not_restart_the_policy_on_the_delayed_start_scene(bound):
    """Under a sensor delay the first observations repeat the start scene exactly (``is_first_step``); ``predict``
    must not take them for a new episode and reset the planner, tracker and checks."""
    from controllers.binding import is_first_step

    env = gym.make(ENV_ID, config={"scenario": "normal", "road_mu": 1.0, "sensor_delay_s": 0.1, "duration": 1.0})
    obs, info = env.reset(seed=26)
    policy = controllers.make("rl-ppo-filtered", env=env) if bound else controllers.make("rl-ppo-filtered")
    if not bound:
        policy.reset(obs, info)
    seen_start = []
    for step in range(4):
        action, _ = policy.predict(obs)
        assert policy._steps == step + 1  # acted on, never reset
        obs, *_ = env.step(action)
        seen_start.append(is_first_step(obs))
    env.close()
    assert seen_start[1]  # at step 2 the delayed observation is the exact start scene: what the guard is for


def test_a_bound_rl_policy_checks_the_settings_once_per_episode_under_a_sensor_delay(monkeypatch):
    """The plain ``rl-ppo`` shares the episode-start rule: its settings check runs at the episode's start only,
    not again on the delayed start scene of step 2."""
    env = gym.make(ENV_ID, config={"scenario": "normal", "road_mu": 1.0, "sensor_delay_s": 0.1, "duration": 1.0})
    obs, _ = env.reset(seed=26)
    policy = controllers.make("rl-ppo", env=env)
    resets = []
    original = type(policy).reset
    monkeypatch.setattr(policy, "reset", lambda o, i=None: (resets.append(1), original(policy, o, i)))
    for _ in range(4):
        action, _ = policy.predict(obs)
        obs, *_ = env.step(action)
    env.close()
    assert len(resets) == 1


def test_the_inner_offline_policy_refuses_an_estimator():
    """An estimator inside the filter would be fed the offline command on the steps the RL action is applied."""
    with pytest.raises(ValueError, match=r"offline_options\['estimator'\]='kalman' is not supported by 'rl-ppo-filtered'"):
        FilteredRLPolicy(offline_options={"estimator": "kalman"})


def test_a_curved_road_is_refused_at_the_reset(policy):
    """The checks predict on a straight reference: a curved road's observation is refused, naming it."""
    env = gym.make(ENV_ID, config={"scenario": "normal", "road_curvature": 0.002})
    obs, info = env.reset(seed=0)
    env.close()
    with pytest.raises(ValueError, match="'rl-ppo-filtered' does not support a curved road"):
        policy.clone().reset(obs, info)


def test_the_filter_level_study_refuses_held_out_seeds_and_levels_out_of_range(capsys):
    """The study that chose the level runs on design seeds only, and only on levels the filter accepts."""
    from benchmarks.studies import filter_level

    for argv, message in ((["--seeds", "3000"], "must be design seeds"), (["--levels", "1.5"], "--levels must be in (0, 1]")):
        with pytest.raises(SystemExit):
            filter_level.main(argv)
        assert message in capsys.readouterr().err

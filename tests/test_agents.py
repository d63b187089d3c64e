"""Benchmark any agent: SB3 model files, module:callable policies, rl-baselines3-zoo.

Real tiny models (a few hundred steps of PPO and SAC on the real env), saved like users save
them, then benchmarked through ``rmpc-bench run`` next to a built-in controller.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import controllers
import rmpc_env  # noqa: F401  (registers RmpcLaneChange-v0)
from benchmarks.cli import main
from benchmarks.records import ResultsStore
from benchmarks.report import RESULTS_FILE, RUN_FILE
from controllers import load_policy
from controllers.agents import parse_agent
from controllers.rl.loading import export_normalizer
from rmpc_env.spec import ENV_ID, Ego

sb3 = pytest.importorskip("stable_baselines3", reason="benchmarking SB3 agents needs the 'rl' extra")
vec_env = pytest.importorskip("stable_baselines3.common.vec_env")
PPO, SAC = sb3.PPO, sb3.SAC
DummyVecEnv, VecNormalize = vec_env.DummyVecEnv, vec_env.VecNormalize

ROOT = Path(__file__).resolve().parent.parent
QUICK = ["--quick", "--duration", "2", "--scenarios", "normal", "--workers", "1", "--no-progress"]


@pytest.fixture(scope="module")
def models(tmp_path_factory) -> dict[str, Path]:
    """Tiny SB3 models: PPO on the flattened obs with VecNormalize, SAC on the Dict obs, a discrete PPO."""
    folder = tmp_path_factory.mktemp("models")
    venv = VecNormalize(DummyVecEnv([lambda: gym.wrappers.FlattenObservation(gym.make(ENV_ID))]), norm_reward=False)
    ppo = PPO("MlpPolicy", venv, n_steps=100, batch_size=50, n_epochs=1, seed=0, device="cpu")
    ppo.learn(200)
    ppo.save(folder / "tiny_ppo.zip")
    venv.save(str(folder / "vecnormalize.pkl"))
    export_normalizer(venv, folder / "vecnormalize_export.json")
    sac = SAC("MultiInputPolicy", gym.make(ENV_ID), learning_starts=40, buffer_size=1000, batch_size=32, seed=0, device="cpu")
    sac.learn(60)
    sac.save(folder / "tiny_sac.zip")
    PPO("MlpPolicy", gym.make("CartPole-v1"), n_steps=64, batch_size=64, device="cpu").save(folder / "discrete.zip")
    normalized = gym.wrappers.FlattenObservation(gym.make(ENV_ID, config={"observation_mode": "normalized"}))
    PPO("MlpPolicy", normalized, n_steps=64, batch_size=64, seed=0, device="cpu").save(folder / "normalized_ppo.zip")
    (folder / "text.zip").write_text("not a zip", encoding="utf-8")
    with zipfile.ZipFile(folder / "other.zip", "w") as archive:
        archive.writestr("readme.txt", "a zip, not a model")
    (folder / "agents_module.py").write_text(
        textwrap.dedent(
            """
            import numpy as np

            class Straight:
                action_type = "steering_rate"
                diagnostics = {}

                def reset(self, obs, info=None):
                    pass

                def act(self, obs):
                    return np.zeros(1, dtype=np.float32)

                def predict(self, observation, state=None, episode_start=None, deterministic=True):
                    return self.act(observation), state

            def make_straight():
                return Straight()

            class NormalizedStraight(Straight):
                observation_mode = "normalized"

                def reset(self, obs, info=None):
                    if info["control"]["observation_mode"] != "normalized":
                        raise ValueError("NormalizedStraight reads the normalized observation")

            def make_normalized_straight():
                return NormalizedStraight()

            class Picky(Straight):
                def reset(self, obs, info=None):
                    raise ValueError("Picky drives no env")

            def make_picky():
                return Picky()

            def make_nothing():
                return {"act": 0}
            """
        ),
        encoding="utf-8",
    )
    return {p.stem: p for p in folder.iterdir()}


@pytest.fixture
def agents_module(models, monkeypatch):
    monkeypatch.syspath_prepend(str(models["agents_module"].parent))


def test_sb3_policy_acts_like_the_model_on_normalized_obs(models):
    """The flattened PPO sees gymnasium's flattening of the obs, normalized by the user's VecNormalize file."""
    policy = load_policy(str(models["tiny_ppo"]), vecnormalize=models["vecnormalize_export"])
    assert (policy.algorithm, policy.observation) == ("PPO", "flattened")
    env = gym.make(ENV_ID)
    obs, info = env.reset(seed=3)
    policy.check_spaces(env.observation_space, env.action_space)
    policy.reset(obs, info)
    stats = VecNormalize.load(
        str(models["vecnormalize"]), DummyVecEnv([lambda: gym.wrappers.FlattenObservation(gym.make(ENV_ID))])
    )
    model = PPO.load(models["tiny_ppo"], device="cpu")
    for _ in range(5):
        flat = gym.spaces.flatten(env.observation_space, obs)
        expected, _ = model.predict(stats.normalize_obs(flat), deterministic=True)
        np.testing.assert_allclose(policy.act(obs), np.clip(expected, -1, 1), rtol=1e-6)
        obs, *_ = env.step(policy.act(obs))
    raw = load_policy(str(models["tiny_ppo"]))  # without the statistics the model sees other inputs
    flat = gym.spaces.flatten(env.observation_space, obs)
    np.testing.assert_allclose(raw.act(obs), np.clip(model.predict(flat, deterministic=True)[0], -1, 1), rtol=1e-6)
    sac = load_policy(str(models["tiny_sac"]))
    assert (sac.algorithm, sac.observation) == ("SAC", "dict")


def test_sb3_policy_refuses_settings_it_was_not_trained_for(models):
    policy = load_policy(str(models["tiny_sac"]))
    env = gym.make(ENV_ID, config={"observation_objects": 4})
    with pytest.raises(ValueError, match="was trained on the observation space"):
        policy.check_spaces(env.observation_space, env.action_space)
    env = gym.make(ENV_ID, config={"action_type": "steering_angle"})
    obs, info = env.reset(seed=0)
    with pytest.raises(ValueError, match="action_type='steering_angle' is not supported"):
        policy.reset(obs, info)
    with pytest.raises(ValueError, match=r"controllers.load_policy\(path"):  # the project's own format points here
        controllers.make("rl-ppo", path=models["tiny_sac"])
    with pytest.raises(ValueError, match="statistics are of the observation space"):
        load_policy(str(models["tiny_sac"]), vecnormalize=models["vecnormalize_export"])


def test_benchmark_sb3_models_and_a_callable_next_to_a_builtin(models, agents_module, tmp_path):
    out = tmp_path / "bench"
    argv = [
        "run",
        "--controllers",
        "lqr",
        f"tiny-sac={models['tiny_sac']}",
        str(models["tiny_ppo"]),
        "agents_module:make_straight",
        "--vecnormalize",
        f"tiny_ppo={models['vecnormalize_export']}",
        *QUICK,
        "--out",
        str(out),
    ]
    assert main(argv) == 0
    records = ResultsStore(out / RESULTS_FILE).load()
    labels = {"lqr", "tiny-sac", "tiny_ppo", "make_straight"}
    assert {r["controller"] for r in records} == labels
    assert all(r["status"] == "ok" for r in records), [r["error"] for r in records if r["status"] != "ok"]
    run = json.loads((out / RUN_FILE).read_text())
    assert set(run["agents"]) == labels - {"lqr"}
    assert run["agents"]["tiny_ppo"]["algorithm"] == "PPO" and run["agents"]["tiny_ppo"]["observation"] == "flattened"
    assert run["agents"]["tiny_ppo"]["vecnormalize_sha256"] and len(run["agents"]["tiny-sac"]["sha256"]) == 64
    assert run["agents"]["make_straight"]["kind"] == "callable"
    summary = (out / "summary.md").read_text()
    for label in labels:
        assert label in summary
    straight = next(r for r in records if r["controller"] == "make_straight")
    assert straight["xi_source"].startswith("passive APF planner")


def test_an_agent_trained_on_the_normalized_observation_runs_next_to_the_rmpcs(models, agents_module, tmp_path):
    """No --env: the SB3 model and the declaring callable get the normalized observation, lqr the physical one."""
    out = tmp_path / "bench"
    argv = ["run", "--controllers", "lqr", str(models["normalized_ppo"]), "agents_module:make_normalized_straight"]
    assert main([*argv, *QUICK, "--seeds", "0", "--out", str(out)]) == 0
    records = {r["controller"]: r for r in ResultsStore(out / RESULTS_FILE).load()}
    assert {label: r["status"] for label, r in records.items()} == dict.fromkeys(
        ("lqr", "normalized_ppo", "make_normalized_straight"), "ok"
    ), [r["error"] for r in records.values()]
    modes = {label: r["observation_mode"] for label, r in records.items()}
    assert modes == {"lqr": "physical", "normalized_ppo": "normalized", "make_normalized_straight": "normalized"}
    assert len({json.dumps(r["env_config"]) for r in records.values()}) == 1  # one run's config: comparable records
    for record in records.values():  # the records are of the physical scene whatever the agent observed
        assert record["snapshot"]["obs"]["ego"][Ego.VX] == pytest.approx(15.0)  # m/s
    agent = json.loads((out / RUN_FILE).read_text())["agents"]["normalized_ppo"]
    assert (agent["observation_mode"], agent["observation"]) == ("normalized", "flattened")


def test_an_sb3_model_acts_on_the_observation_it_was_trained_on(models):
    """The normalized-trained model's actions are the model's on FlattenObservation of the normalized env."""
    from controllers.agents import load_agent, with_observation_mode

    spec = with_observation_mode(parse_agent(str(models["normalized_ppo"])))
    assert spec.observation_mode == "normalized"
    env = gym.make(ENV_ID, config={"observation_mode": "normalized", "duration": 1.0})
    policy = load_agent(spec, env)
    flat = gym.wrappers.FlattenObservation(gym.make(ENV_ID, config={"observation_mode": "normalized", "duration": 1.0}))
    model = PPO.load(models["normalized_ppo"], device="cpu")
    obs, info = env.reset(seed=4)
    flat_obs, _ = flat.reset(seed=4)
    policy.check_spaces(env.observation_space, env.action_space)
    policy.reset(obs, info)
    for _ in range(5):
        action = policy.act(obs)
        np.testing.assert_allclose(action, np.clip(model.predict(flat_obs, deterministic=True)[0], -1, 1), rtol=1e-6)
        obs, *_ = env.step(action)
        flat_obs, *_ = flat.step(action)
    physical = gym.make(ENV_ID)
    with pytest.raises(ValueError) as refused:
        policy.check_spaces(physical.observation_space, physical.action_space)
    message = str(refused.value)
    assert "ego: bounds differ in 7 of 7 entries, first ego[0]: [-1, 1] (trained) vs [-100000, 100000] (this env)" in message
    assert "Box(" not in message  # what differs, not two space reprs


@pytest.mark.parametrize(
    ("controllers", "extra", "message"),
    [
        (["{text}"], [], "is not a zip file"),
        (["{other}"], [], "is a zip file but not a stable-baselines3 model"),
        (["{discrete}"], [], "action space Discrete(2) is not the env's continuous normalized action"),
        (["agents_module:make_nothing"], [], "returned a dict, not a policy"),
        (["agents_module:missing"], [], "has no attribute 'missing'"),
        (["a={tiny_sac}", "a=lqr"], [], "label 'a' is used by"),
        (["online={tiny_sac}"], [], "label 'online' of agent"),
        (["bad*label={tiny_sac}"], [], "label 'bad*label' of agent"),
        (["nothing-here"], [], "agent 'nothing-here' is not a built-in controller name"),
        (["{tiny_sac}"], ["--vecnormalize", "other=x.pkl"], "no stable-baselines3 agent has the label 'other'"),
        (["{tiny_sac}"], ["--env", "observation_objects=4"], "objects: shape (64,) (trained) vs (32,) (this env)"),
        (["agents_module:make_picky"], [], "--controllers make_picky cannot drive the run's env (action_type=steering_rate"),
        (
            ["{normalized_ppo}"],
            ["--env", "observation_mode=physical"],
            "--controllers normalized_ppo cannot drive the env of --env observation_mode=physical",
        ),
    ],
)
def test_bad_agents_exit_2_naming_the_problem(models, agents_module, tmp_path, capsys, controllers, extra, message):
    paths = {name: str(path) for name, path in models.items()}
    argv = ["run", "--controllers", *(c.format(**paths) for c in controllers), *extra, *QUICK, "--out", str(tmp_path)]
    assert main(argv) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / RESULTS_FILE).exists() or not ResultsStore(tmp_path / RESULTS_FILE).load()


def test_parse_agent_labels(models):
    assert parse_agent(str(models["tiny_sac"])).label == "tiny_sac"
    assert parse_agent("x=offline").source == "offline" and parse_agent("offline").label == "offline"
    assert parse_agent("agents_module:make_straight").label == "make_straight"
    with pytest.raises(ValueError, match="takes no VecNormalize"):
        parse_agent("lqr", vecnormalize="stats.pkl")


def test_run_help_shows_the_agent_syntax(capsys):
    assert main(["run", "--help"]) == 0
    text = capsys.readouterr().out
    assert "[LABEL=]AGENT" in text and "module:callable" in text and "--vecnormalize LABEL=PATH" in text


def test_zoo_trains_with_the_shipped_hyperparameters_then_benchmarks(tmp_path):
    """The README's two commands: rl_zoo3.train with the shipped ppo.yml, then rmpc-bench on its output."""
    pytest.importorskip("rl_zoo3")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    conf = subprocess.run(
        [sys.executable, "-m", "controllers.rl.zoo", "ppo"], cwd=ROOT, env=env, capture_output=True, text=True, check=True
    ).stdout.strip()
    assert Path(conf).is_file()
    command = [sys.executable, "-m", "rl_zoo3.train", "--algo", "ppo", "--env", ENV_ID, "--gym-packages", "rmpc_env"]
    command += ["--conf-file", conf, "-n", "2048", "-f", str(tmp_path / "zoo"), "--seed", "0", "--eval-freq", "-1"]
    done = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    run = tmp_path / "zoo" / "ppo" / f"{ENV_ID}_1"
    model, stats = run / f"{ENV_ID}.zip", run / ENV_ID / "vecnormalize.pkl"
    out = tmp_path / "bench"
    argv = ["run", "--controllers", f"zoo-ppo={model}", "--vecnormalize", f"zoo-ppo={stats}", *QUICK, "--out", str(out)]
    assert main(argv) == 2  # the zoo's statistics are a pickle: refused unless allowed
    assert main([*argv, "--allow-pickle"]) == 0
    records = ResultsStore(out / RESULTS_FILE).load()
    assert [r["controller"] for r in records] == ["zoo-ppo"] and records[0]["status"] == "ok", records[0]["error"]
    agent = json.loads((out / RUN_FILE).read_text())["agents"]["zoo-ppo"]
    assert (agent["algorithm"], agent["observation"]) == ("PPO", "dict")


def test_the_observation_mode_of_a_model_whose_file_hides_its_bounds_is_not_guessed(models, tmp_path):
    """numpy abbreviates long bounds in the readable form: the shapes alone do not tell the modes apart."""
    from controllers.rl.external import trained_observation_mode
    from controllers.rl.spaces import stored_summary

    source = models["normalized_ppo"]
    assert trained_observation_mode(source) == "normalized"
    hidden = tmp_path / "hidden_bounds.zip"
    with zipfile.ZipFile(source) as archive, zipfile.ZipFile(hidden, "w") as out:
        for name in archive.namelist():
            raw = archive.read(name)
            if name == "data":
                data = json.loads(raw)
                data["observation_space"]["low"] = data["observation_space"]["high"] = "[-1. -1. ... 1.]"
                raw = json.dumps(data).encode()
            out.writestr(name, raw)
    box = stored_summary(json.loads(zipfile.ZipFile(hidden).read("data"))["observation_space"])[""]
    assert (box.shape, box.dtype, box.low, box.high) == ((80,), "float32", None, None)
    with pytest.raises(ValueError, match="fits the env in observation_mode 'physical' and 'normalized'"):
        trained_observation_mode(hidden)


def test_a_model_trained_on_a_curved_road_fits_its_physical_observation(tmp_path):
    """On a curved road the env has no normalized observation: that mode does not fit, the physical one does."""
    from controllers.rl.external import trained_observation_mode

    curved = {"road_curvature": 0.002}
    path = tmp_path / "curved_ppo.zip"
    PPO("MultiInputPolicy", gym.make(ENV_ID, config=curved), n_steps=64, batch_size=64, seed=0, device="cpu").save(path)
    assert trained_observation_mode(path, curved) == "physical"
    with pytest.raises(ValueError, match=r"observation_mode='normalized': the env refuses it \(.*observation_mode='physical'"):
        trained_observation_mode(path, {**curved, "observation_objects": 3})


def test_a_model_of_rmpc_train_rl_benchmarks_by_its_path_as_rl_ppo_does(tmp_path):
    """The shipped model's file, given by path: loaded as rl-ppo is (its own statistics, the physical
    observation), so its records equal rl-ppo's; VecNormalize statistics for it are refused."""
    from controllers.rl.policy import DEFAULT_MODEL_PATH, RLPolicy

    spec = parse_agent(f"mine={DEFAULT_MODEL_PATH}")
    assert isinstance(load_policy(spec.source), RLPolicy)
    with pytest.raises(ValueError, match="carries its own normalization statistics"):
        load_policy(spec.source, vecnormalize=str(DEFAULT_MODEL_PATH))
    out = tmp_path / "bench"
    argv = ["run", "--controllers", "rl-ppo", f"mine={DEFAULT_MODEL_PATH}", *QUICK, "--seeds", "0", "--out", str(out)]
    assert main(argv) == 0
    records = {r["controller"]: r for r in ResultsStore(out / RESULTS_FILE).load()}
    assert {label: r["status"] for label, r in records.items()} == {"rl-ppo": "ok", "mine": "ok"}
    assert records["mine"]["observation_mode"] == "physical"
    run = json.loads((out / RUN_FILE).read_text())
    assert run["agents"]["mine"]["source_as_given"] is None  # given as an absolute path already
    relative = parse_agent("mine=controllers/policies/rl_ppo.zip")
    assert (relative.source, relative.source_as_given) == (str(DEFAULT_MODEL_PATH), "controllers/policies/rl_ppo.zip")
    for key in ("success", "steps", "return", "min_distance_m", "rms_e_y"):
        assert records["mine"]["metrics"][key] == records["rl-ppo"]["metrics"][key], key

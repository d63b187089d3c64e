"""Model files are data: an SB3 zip or a VecNormalize file runs no code unless unpickling is allowed.

The malicious files are real SB3 files whose pickled field holds a ``__reduce__`` payload that
writes a marker file and then returns the original object (so the file still works when the
payload runs): the marker tells whether anything was unpickled.
"""

from __future__ import annotations

import base64
import json
import pickle
import shutil
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import A2C, PPO, SAC
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

import controllers
import rmpc_env  # noqa: F401  (registers RmpcLaneChange-v0)
from benchmarks.cli import main
from controllers import load_policy
from controllers.rl.loading import (
    NORMALIZER_FORMAT,
    PickleRefused,
    UnsafeLoadWarning,
    export_normalizer,
    load_normalizer,
    serialized_fields,
)
from controllers.rl.policy import DEFAULT_MODEL_PATH
from rmpc_env.spec import ENV_ID


class _Payload:
    """Pickles as ``eval`` of code that writes ``marker`` and returns ``pickle.loads(inner)``."""

    def __init__(self, marker: Path, inner: bytes) -> None:
        self.marker, self.inner = marker, inner

    def __reduce__(self):
        code = f"(open({str(self.marker)!r}, 'w').write('ran'), __import__('pickle').loads({self.inner!r}))[1]"
        return (eval, (code,))


def _tampered_zip(source: Path, target: Path, field: str, marker: Path) -> Path:
    """``source`` with the pickled ``field`` of its ``data`` member wrapped in the payload."""
    with zipfile.ZipFile(source) as archive:
        members = {name: archive.read(name) for name in archive.namelist()}
    data = json.loads(members["data"])
    inner = base64.b64decode(data[field][":serialized:"])
    data[field][":serialized:"] = base64.b64encode(pickle.dumps(_Payload(marker, inner))).decode()
    members["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(target, "w") as archive:
        for name, raw in members.items():
            archive.writestr(name, raw)
    return target


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("files")
    venv = VecNormalize(DummyVecEnv([lambda: gym.wrappers.FlattenObservation(gym.make(ENV_ID))]), norm_reward=False)
    venv.reset()
    for _ in range(20):  # statistics that are not the initial ones
        venv.step(np.array([[0.3]], dtype=np.float32))
    PPO("MlpPolicy", venv, n_steps=64, batch_size=64, seed=0, device="cpu").save(folder / "flat_ppo.zip")
    venv.save(str(folder / "stats.pkl"))
    SAC("MultiInputPolicy", gym.make(ENV_ID), buffer_size=10, seed=0, device="cpu").save(folder / "dict_sac.zip")
    A2C("MultiInputPolicy", gym.make(ENV_ID), seed=0, device="cpu").save(folder / "dict_a2c.zip")
    return {p.stem: p for p in folder.iterdir()}


def test_an_observation_space_payload_runs_only_with_allow_pickle(files, tmp_path):
    marker = tmp_path / "ran"
    evil = _tampered_zip(files["flat_ppo"], tmp_path / "evil.zip", "observation_space", marker)
    policy = load_policy(str(evil))  # the spaces come from the env: nothing unpickled
    assert not marker.exists()
    env = gym.make(ENV_ID)
    obs, info = env.reset(seed=0)
    policy.check_spaces(env.observation_space, env.action_space)
    policy.reset(obs, info)
    action = policy.act(obs)
    with pytest.warns(UnsafeLoadWarning, match="can run any code"):
        trusted = load_policy(str(evil), allow_pickle=True)
    assert marker.read_text() == "ran"
    np.testing.assert_array_equal(trusted.act(obs), action)  # the same weights either way


@pytest.mark.parametrize("field", ["policy_class", "lr_schedule", "clip_range", "rollout_buffer_class"])
def test_no_serialized_field_runs_by_default(files, tmp_path, field):
    marker = tmp_path / "ran"
    evil = _tampered_zip(files["flat_ppo"], tmp_path / "evil.zip", field, marker)
    try:
        load_policy(str(evil))
    except PickleRefused as error:  # a policy class that is not SB3's own is refused, never run
        assert "allow_pickle=True" in str(error)
    assert not marker.exists()


def test_every_algorithm_loads_without_unpickling(files):
    env = gym.make(ENV_ID)
    obs, _ = env.reset(seed=1)
    for name in ("dict_sac", "dict_a2c", "flat_ppo"):
        data = json.loads(zipfile.ZipFile(files[name]).read("data"))
        assert "observation_space" in serialized_fields(data)
        policy = load_policy(str(files[name]))
        with pytest.warns(UnsafeLoadWarning):
            trusted = load_policy(str(files[name]), allow_pickle=True)
        assert policy.model.policy_kwargs == trusted.model.policy_kwargs  # A2C's optimizer class decoded as data
        np.testing.assert_array_equal(policy.act(obs), trusted.act(obs))


def test_the_shipped_policy_loads_without_unpickling(tmp_path):
    marker = tmp_path / "ran"
    evil = _tampered_zip(DEFAULT_MODEL_PATH, tmp_path / "rl_ppo.zip", "observation_space", marker)
    shutil.copy(DEFAULT_MODEL_PATH.with_suffix(".json"), tmp_path / "rl_ppo.json")
    env = gym.make(ENV_ID)
    obs, info = env.reset(seed=0)
    shipped = controllers.make("rl-ppo")
    shipped.reset(obs, info)
    policy = controllers.make("rl-ppo", path=evil)
    assert not marker.exists()
    policy.reset(obs, info)
    np.testing.assert_array_equal(policy.act(obs), shipped.act(obs))
    with pytest.warns(UnsafeLoadWarning):
        controllers.make("rl-ppo", path=evil, allow_pickle=True)
    assert marker.exists()


def _evil_pickle(source: Path, target: Path, marker: Path) -> Path:
    target.write_bytes(pickle.dumps(_Payload(marker, source.read_bytes())))
    return target


def test_a_vecnormalize_pickle_is_refused_by_default_and_says_how_to_convert(files, tmp_path):
    marker = tmp_path / "ran"
    evil = _evil_pickle(files["stats"], tmp_path / "evil.pkl", marker)
    with pytest.raises(PickleRefused, match=r"rmpc-bench export-vecnormalize .* --allow-pickle"):
        load_policy(str(files["flat_ppo"]), vecnormalize=evil)
    with pytest.raises(PickleRefused):
        load_normalizer(evil)
    assert not marker.exists()
    with pytest.warns(UnsafeLoadWarning):
        normalizer = load_normalizer(evil, allow_pickle=True)
    assert marker.exists()
    stats = VecNormalize.load(str(files["stats"]), DummyVecEnv([lambda: gym.wrappers.FlattenObservation(gym.make(ENV_ID))]))
    obs = np.random.default_rng(0).normal(size=stats.observation_space.shape).astype(np.float32) * 10
    np.testing.assert_array_equal(normalizer.normalize_obs(obs), stats.normalize_obs(obs))


def test_the_json_export_normalizes_like_vecnormalize(files, tmp_path):
    stats = VecNormalize.load(str(files["stats"]), DummyVecEnv([lambda: gym.wrappers.FlattenObservation(gym.make(ENV_ID))]))
    path = export_normalizer(stats, tmp_path / "stats.json")
    data = json.loads(path.read_text())
    assert data["format"] == NORMALIZER_FORMAT and len(data["obs_rms"]["mean"]) == stats.observation_space.shape[0]
    obs = np.random.default_rng(1).normal(size=stats.observation_space.shape).astype(np.float32) * 10
    np.testing.assert_array_equal(load_normalizer(path).normalize_obs(obs), stats.normalize_obs(obs))
    data["obs_rms"]["var"][0] = -1.0
    (tmp_path / "bad.json").write_text(json.dumps(data))
    with pytest.raises(ValueError, match="'var' must be >= 0"):
        load_normalizer(tmp_path / "bad.json")


def test_export_vecnormalize_needs_allow_pickle(files, tmp_path, capsys):
    marker = tmp_path / "ran"
    evil = _evil_pickle(files["stats"], tmp_path / "evil.pkl", marker)
    out = tmp_path / "stats.json"
    assert main(["export-vecnormalize", str(evil), str(out)]) == 2
    assert "--allow-pickle" in capsys.readouterr().err and not marker.exists() and not out.exists()
    with pytest.warns(UnsafeLoadWarning):
        assert main(["export-vecnormalize", str(files["stats"]), str(out), "--allow-pickle"]) == 0
    assert load_normalizer(out).shapes() == (gym.spaces.flatten_space(gym.make(ENV_ID).observation_space).shape[0],)


def test_rmpc_bench_run_unpickles_nothing_without_allow_pickle(files, tmp_path, capsys):
    marker = tmp_path / "ran"
    evil = _tampered_zip(files["flat_ppo"], tmp_path / "evil.zip", "observation_space", marker)
    quick = ["--quick", "--duration", "0.5", "--scenarios", "normal", "--workers", "1", "--no-progress"]
    assert main(["run", "--controllers", str(evil), *quick, "--out", str(tmp_path / "run")]) == 0
    assert not marker.exists()
    pkl = _evil_pickle(files["stats"], tmp_path / "evil.pkl", marker)
    argv = ["run", "--controllers", str(evil), "--vecnormalize", f"evil={pkl}", *quick, "--out", str(tmp_path / "run2")]
    assert main(argv) == 2
    assert "export-vecnormalize" in capsys.readouterr().err and not marker.exists()

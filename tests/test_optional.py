"""Optional dependencies: without an extra, every path that needs it names the extra to install.

A missing module is simulated with ``sys.modules[name] = None``, which makes ``import name``
raise ``ModuleNotFoundError`` exactly as on an install without it.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

import benchmarks.executors
import controllers
from benchmarks.cli import _available_controllers, main
from controllers.rl.cli import main as train_main
from controllers.rl.train import train
from rmpc_env._optional import EXTRAS, MissingExtraError, check_installed, install_command, missing, require

ROOT = Path(__file__).resolve().parent.parent

needs_rl = pytest.mark.skipif(
    any(missing(name, "rl", "this test") for name in ("torch", "stable_baselines3")),
    reason="the other half of the 'rl' extra must be installed for the missing half to be the one named",
)


def _absent(monkeypatch, name: str) -> None:
    monkeypatch.setitem(sys.modules, name, None)


def test_rl_ppo_without_stable_baselines3_names_the_rl_extra(monkeypatch):
    _absent(monkeypatch, "stable_baselines3")
    with pytest.raises(ModuleNotFoundError, match=r"rmpc-env\[rl\]") as caught:
        controllers.make("rl-ppo")
    assert isinstance(caught.value, MissingExtraError)
    assert caught.value.extra == "rl" and caught.value.name == "stable_baselines3"
    assert "stable-baselines3" in str(caught.value) and "torch==2.13.0" in str(caught.value)


@needs_rl
def test_rl_ppo_without_torch_names_torch_and_the_rl_extra():
    """stable-baselines3 importing a missing torch is the ``rl`` extra missing too, named by torch (a fresh process:
    a half-imported stable-baselines3 must not stay in this one's ``sys.modules``)."""
    code = "import sys; sys.modules['torch'] = None\nimport controllers\ncontrollers.make('rl-ppo')"
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert result.returncode == 1
    last = result.stderr.strip().splitlines()[-1]
    assert last.startswith("rmpc_env._optional.MissingExtraError: the PPO policy")
    assert "needs torch" in last and "pip install 'rmpc-env[rl]'" in last


@needs_rl
def test_training_without_stable_baselines3_fails_before_writing_anything(monkeypatch, tmp_path: Path, capsys):
    _absent(monkeypatch, "stable_baselines3")
    with pytest.raises(MissingExtraError, match=r"training the RL baseline needs stable-baselines3.*rmpc-env\[rl\]"):
        train(output_dir=tmp_path / "model", total_timesteps=64)
    assert train_main(["--output-dir", str(tmp_path / "model"), "--total-timesteps", "64"]) == 2
    assert "error: training the RL baseline needs stable-baselines3" in capsys.readouterr().err
    assert not (tmp_path / "model").exists()


@needs_rl
def test_tensorboard_logging_without_tensorboard_names_the_rl_extra(monkeypatch, tmp_path: Path):
    _absent(monkeypatch, "tensorboard")
    with pytest.raises(MissingExtraError, match=r"TensorBoard logging .* needs tensorboard.*rmpc-env\[rl\]"):
        train(output_dir=tmp_path / "model", total_timesteps=64, tensorboard=True)
    assert not (tmp_path / "model").exists()


def test_ray_executor_without_ray_names_the_ray_extra(monkeypatch):
    _absent(monkeypatch, "ray")
    for build in (lambda: benchmarks.executors.ray_executor(workers=1), lambda: benchmarks.executors.make_executor("ray")):
        with pytest.raises(ModuleNotFoundError, match=r"ray executor .*needs ray.*pip install 'rmpc-env\[ray\]'"):
            build()


def test_bench_executor_ray_without_ray_exits_2_before_any_episode(monkeypatch, tmp_path: Path, capsys):
    _absent(monkeypatch, "ray")

    def forbidden(task):
        raise AssertionError(f"an episode ran: {task}")

    monkeypatch.setattr(benchmarks.executors, "run_episode", forbidden)
    assert main(["run", "--controllers", "lqr", "--out", str(tmp_path), "--executor", "ray", "--no-progress"]) == 2
    assert "error: the ray executor (rmpc-bench run --executor ray) needs ray" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_bench_with_an_sb3_zip_without_stable_baselines3_exits_2_naming_the_rl_extra(monkeypatch, tmp_path: Path, capsys):
    import json
    import zipfile

    from benchmarks.cli import main

    model = tmp_path / "sac.zip"  # the members SB3 writes; the algorithm is read from them before SB3 is imported
    with zipfile.ZipFile(model, "w") as archive:
        archive.writestr("data", json.dumps({"policy_class": {"__module__": "stable_baselines3.sac.policies"}}))
        archive.writestr("policy.pth", b"")
    _absent(monkeypatch, "stable_baselines3")
    status = main(["run", "--controllers", f"mine={model}", "--quick", "--out", str(tmp_path / "out"), "--no-progress"])
    assert status == 2
    error = capsys.readouterr().err
    assert "--controllers mine=" in error and "needs stable-baselines3" in error and "rmpc-env[rl]" in error
    assert not (tmp_path / "out" / "episodes.jsonl").exists()


def test_bench_skips_rl_ppo_without_stable_baselines3_with_a_note_naming_the_extra(monkeypatch):
    _absent(monkeypatch, "stable_baselines3")
    kept, notes = _available_controllers(["lqr", "rl-ppo"])
    assert kept == ["lqr"]
    assert len(notes) == 1 and "rl-ppo skipped" in notes[0] and "rmpc-env[rl]" in notes[0]


def test_an_installed_module_failing_on_its_own_import_is_not_reported_as_a_missing_extra(monkeypatch, tmp_path: Path):
    package = tmp_path / "tensorboard"
    package.mkdir()
    (package / "__init__.py").write_text("import rmpc_no_such_dependency\n")
    monkeypatch.delitem(sys.modules, "tensorboard", raising=False)
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(ModuleNotFoundError) as caught:
        require("tensorboard", "rl", "TensorBoard logging")
    assert not isinstance(caught.value, MissingExtraError)
    assert caught.value.name == "rmpc_no_such_dependency"


def test_require_imports_dotted_modules_and_refuses_unknown_extras(monkeypatch):
    assert require("pytest", "dev", "the tests") is pytest
    with pytest.raises(ValueError, match=r"unknown extra 'gpu'; valid: rl, ray, media, zoo, docs, dev"):
        require("torch", "gpu", "x")
    with pytest.raises(ValueError, match=r"module 'ray' is not provided by the extra 'rl'"):
        require("ray", "rl", "x")
    with pytest.raises(ValueError, match="unknown extra"):
        install_command("gpu")
    for name in ("stable_baselines3", "stable_baselines3.common.monitor"):  # absent even if imported before
        _absent(monkeypatch, name)
    with pytest.raises(MissingExtraError, match="the monitor needs stable-baselines3"):
        require("stable_baselines3.common.monitor", "rl", "the monitor")


def test_missing_and_check_installed_do_not_import(monkeypatch):
    assert missing("pytest", "dev", "the tests") is None
    check_installed("pytest", "dev", "the tests")
    _absent(monkeypatch, "imageio")
    message = missing("imageio", "media", "--record")
    assert message == "--record needs imageio, which is not installed: pip install 'rmpc-env[media]'"
    _absent(monkeypatch, "PIL")
    with pytest.raises(MissingExtraError, match=r"writing frames needs pillow.*rmpc-env\[media\]"):
        check_installed("PIL.Image", "media", "writing frames")


def test_the_extras_are_the_pyproject_ones():
    import tomllib

    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    assert set(EXTRAS) == set(extras)

"""The report over RL training seeds (benchmarks/studies/rl_training.py): mean +- std, curves, refusals."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from benchmarks.studies import rl_training


def _write_run(root: Path, algorithm: str, seed: int, success: dict[tuple[str, float], float], curve: list[float]) -> Path:
    """A run directory as rmpc-train-rl writes it: metadata with the final evaluation, evaluations.npz."""
    path = root / f"{algorithm}-{seed}"
    (path / "eval").mkdir(parents=True)
    rows = [
        {
            "scenario": scenario,
            "road_mu": mu,
            "episodes": 50,
            "success_rate": rate,
            "collision_rate": 1.0 - rate,
            "offroad_rate": 0.0,
            "clearance_ok_rate": rate / 2,
            "min_clearance_m": rate,
        }
        for (scenario, mu), rate in success.items()
    ]
    metadata = {
        "algorithm": algorithm,
        "seed": seed,
        "command": f"rmpc-train-rl --seed {seed}",
        "total_timesteps": 1000,
        "training_time_s": 10.0 + seed,
        "steps_per_s": 100.0,
        "evaluation": rows,
    }
    (path / f"rl_{algorithm}.json").write_text(json.dumps(metadata))
    episodes = 4
    passed = [round(c * episodes) for c in curve]
    successes = np.array([[1.0] * k + [0.0] * (episodes - k) for k in passed])
    np.savez(
        path / "eval" / "evaluations.npz",
        timesteps=np.arange(1, len(curve) + 1) * 500,
        results=np.tile(np.arange(len(curve), dtype=float)[:, None], (1, episodes)),
        ep_lengths=np.full((len(curve), episodes), 300),
        successes=successes,
    )
    return path


def test_the_report_gives_mean_and_std_over_seeds_per_algorithm_and_cell(tmp_path: Path):
    cells = [("normal", 1.0), ("aggressive", 0.3)]
    runs = [
        _write_run(tmp_path, "ppo", 0, {cells[0]: 1.0, cells[1]: 0.9}, [0.25, 0.5, 1.0]),
        _write_run(tmp_path, "ppo", 1, {cells[0]: 0.8, cells[1]: 0.7}, [0.0, 0.5, 0.75]),
        _write_run(tmp_path, "sac", 0, {cells[0]: 0.5, cells[1]: 0.5}, [0.0, 0.25]),
    ]
    out = tmp_path / "report"
    assert rl_training.main([str(p) for p in runs] + ["--out", str(out)]) == 0
    report = json.loads((out / "training.json").read_text())
    assert set(report) == {"ppo", "sac"}
    ppo = report["ppo"]
    # overall success per seed: mean over its cells; then mean and population std over seeds
    assert [r["success_rate"] for r in ppo["runs"]] == pytest.approx([0.95, 0.75])
    assert [r["clearance_ok_rate"] for r in ppo["runs"]] == pytest.approx([0.475, 0.375])  # what ranks tied seeds
    assert ppo["success_rate"]["mean"] == pytest.approx(0.85) and ppo["success_rate"]["std"] == pytest.approx(0.1)
    aggressive = next(c for c in ppo["cells"] if c["scenario"] == "aggressive")
    assert aggressive["success_rate"]["mean"] == pytest.approx(0.8)
    assert aggressive["success_rate"]["std"] == pytest.approx(0.1)
    assert aggressive["clearance_ok_rate"]["values"] == pytest.approx([0.45, 0.35])
    assert report["sac"]["success_rate"]["std"] == 0.0 and len(report["sac"]["runs"]) == 1
    assert [r["min_clearance_m"] for r in ppo["runs"]] == pytest.approx([0.9, 0.7])  # the smallest over the cells
    assert ppo["median_seed"] == 1  # the lower middle of two
    text = (out / "training.md").read_text()
    assert "| 0 | 1000 | 10 | 100 | 95.0% | 47.5% | 0.90 | 50 |" in text
    assert "Median seed: 1 " in text
    assert "PPO: 2 seeds, success 85.0% +- 10.0%" in text and "| aggressive | 0.3 | 80.0% +- 10.0%" in text
    png = (out / "learning_curves.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


def test_the_median_seed_ranks_by_success_then_clearance_share_then_smallest_clearance():
    def run(seed: int, success: float, share: float, smallest: float) -> dict:
        return {"seed": seed, "success_rate": success, "clearance_ok_rate": share, "min_clearance_m": smallest}

    # success decides first, whatever the clearances
    assert rl_training.median_run([run(0, 1.0, 0.5, 0.1), run(1, 0.9, 1.0, 2.0), run(2, 0.95, 0.9, 1.0)])["seed"] == 2
    # tied on success: the clearance share decides
    assert rl_training.median_run([run(0, 1.0, 1.0, 0.1), run(1, 1.0, 0.98, 2.0), run(2, 1.0, 0.99, 1.0)])["seed"] == 2
    # tied on both: the smallest clearance decides
    assert rl_training.median_run([run(0, 1.0, 1.0, 0.68), run(1, 1.0, 1.0, 0.46), run(2, 1.0, 1.0, 0.58)])["seed"] == 2


def test_the_shipped_policy_is_the_median_seed_of_the_committed_training_report():
    root = Path(__file__).resolve().parents[1]
    median = json.loads((root / "results" / "rl" / "training" / "training.json").read_text())["ppo"]["median_seed"]
    shipped = root / "controllers" / "policies"
    assert json.loads((shipped / "rl_ppo.json").read_text())["seed"] == median
    seed_run = root / "results" / "rl" / "seeds" / f"ppo-s{median}"
    assert (shipped / "rl_ppo.zip").read_bytes() == (seed_run / "rl_ppo.zip").read_bytes()


def test_curves_are_the_success_share_of_each_evaluation(tmp_path: Path):
    run = rl_training.load_run(_write_run(tmp_path, "ppo", 3, {("normal", 1.0): 1.0}, [0.25, 0.75]))
    np.testing.assert_allclose(run.success, [0.25, 0.75])
    np.testing.assert_allclose(run.timesteps, [500, 1000])
    assert run.label == "ppo seed 3"


def test_a_run_without_evaluations_or_final_evaluation_is_refused(tmp_path: Path, capsys):
    bare = tmp_path / "bare"
    bare.mkdir()
    assert _exit_code([str(bare), "--out", str(tmp_path / "o")]) == 2
    assert "no rl_*.json" in capsys.readouterr().err
    path = _write_run(tmp_path, "ppo", 0, {("normal", 1.0): 1.0}, [1.0])
    (path / "eval" / "evaluations.npz").unlink()
    assert _exit_code([str(path), "--out", str(tmp_path / "o")]) == 2
    assert "train with --eval-freq > 0" in capsys.readouterr().err
    metadata = json.loads((path / "rl_ppo.json").read_text())
    (path / "rl_ppo.json").write_text(json.dumps({**metadata, "evaluation": []}))
    with pytest.raises(ValueError, match="no final evaluation"):
        rl_training.load_run(path)


def test_the_normalizer_file_beside_the_metadata_is_not_taken_for_a_second_run(tmp_path: Path):
    path = _write_run(tmp_path, "ppo", 4, {("normal", 1.0): 1.0}, [1.0])
    (path / "rl_ppo.zip").write_bytes(b"")  # the model, and the normalizer rmpc-train-rl writes beside it
    (path / "rl_ppo_vecnormalize.json").write_text("{}")
    assert rl_training.load_run(path).metadata["seed"] == 4


def _exit_code(argv: list[str]) -> int:
    try:
        return rl_training.main(argv)
    except SystemExit as stop:
        return int(stop.code or 0)

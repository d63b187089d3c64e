"""The mutation-testing script (benchmarks/studies/mutation.py): its operators, its sample and, as
a slow check, a run of two mutants on a copy of the tree."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from benchmarks.studies import mutation

SOURCE = '''"""Module docstring 1 + 2."""

__all__ = ["f"]


def f(x: float, y: float = 2.0) -> bool:
    """Docstring with 3 < 4."""
    if x < y and not x == 0:
        raise ValueError(f"bad {x + 1}")
    z = -x * (y + 3)
    z += 1
    return z >= 0.5
'''


def _sites() -> list[mutation.Mutant]:
    return mutation.enumerate_sites("pkg/mod.py", SOURCE)


def test_every_operator_has_sites_and_docstrings_raises_and_annotations_have_none():
    sites = _sites()
    assert {m.operator for m in sites} == set(mutation.OPERATORS)
    lines = {m.line for m in sites}
    assert 1 not in lines and 3 not in lines and 7 not in lines  # docstrings, __all__
    assert 9 not in lines  # the raise and its message
    assert all(m.line >= 6 for m in sites)
    changes = {(m.before, m.after) for m in sites}
    assert ("x < y", "x <= y") in changes
    assert ("x == 0", "x != 0") in changes
    assert ("not x == 0", "x == 0") in changes
    assert ("x < y and not x == 0", "x < y or not x == 0") in changes
    assert ("-x", "x") in changes
    assert ("y + 3", "y - 3") in changes
    assert ("2.0", "4.0") in changes and ("2.0", "1.0") in changes and ("2.0", "3.0") in changes  # a default
    assert ("0.5", "1.0") in changes and ("0", "1") in changes
    assert ("z >= 0.5", "not z >= 0.5") in changes  # a boolean return, negated
    assert ("z += 1", "z -= 1") in changes


def test_apply_mutant_changes_one_site_and_keeps_precedence():
    namespace: dict = {}
    exec(compile(SOURCE, "m", "exec"), namespace)
    assert namespace["f"](3.0, 2.0) is False  # -3 * 5 + 1 = -14
    by_change = {(m.before, m.after): m for m in _sites()}
    mutated = mutation.apply_mutant(SOURCE, by_change[("y + 3", "y - 3")])
    assert "z = -x * ((y - 3))" in mutated  # the replacement is parenthesized
    namespace = {}
    exec(compile(mutated, "m", "exec"), namespace)
    assert namespace["f"](3.0, 2.0) is True  # -3 * (2 - 3) + 1 = 4 (the original: -14)
    mutated = mutation.apply_mutant(SOURCE, by_change[("-x", "x")])
    namespace = {}
    exec(compile(mutated, "m", "exec"), namespace)
    assert namespace["f"](3.0, 2.0) is True  # 3 * 5 + 1 = 16
    # every mutant of the sample compiles and differs from the source at its line only
    for m in _sites():
        lines = mutation.apply_mutant(SOURCE, m).splitlines()
        original = SOURCE.splitlines()
        assert len(lines) == len(original)
        assert [i + 1 for i, (a, b) in enumerate(zip(lines, original, strict=True)) if a != b] == [m.line]


def test_the_sample_is_seeded_and_covers_every_target_module():
    a = mutation.sample_mutants(mutation.REPO, 60, seed=3)
    b = mutation.sample_mutants(mutation.REPO, 60, seed=3)
    c = mutation.sample_mutants(mutation.REPO, 60, seed=4)
    assert [m.id for m in a] == [m.id for m in b] != [m.id for m in c]
    assert len(a) == 60 and len({m.id for m in a}) == 60
    assert {m.module for m in a} == set(mutation.TARGETS)
    for module, tests in mutation.TARGETS.items():
        assert (mutation.REPO / module).is_file()
        files = [t.split()[0] for t in tests]
        assert all((mutation.REPO / f).is_file() for f in files)
        assert mutation.FROZEN_TRAJECTORY_TEST not in files


def test_env_and_traffic_are_mutated_only_in_their_rules():
    env = mutation.enumerate_sites("rmpc_env/env.py", (mutation.REPO / "rmpc_env/env.py").read_text())
    source = (mutation.REPO / "rmpc_env/env.py").read_text().splitlines()
    start = next(i for i, line in enumerate(source) if "def _update_completion" in line) + 1
    assert any(m.line > start and m.line < start + 8 for m in env)
    render = next(i for i, line in enumerate(source) if "def _create_vehicles" in line) + 1
    assert not any(render < m.line < render + 20 for m in env)


def test_score_counts_equivalent_mutants_out_and_rerun_kills_in():
    ms = [mutation.Mutant(f"m{i}", "a.py", 1, 0, 1, 1, "constant", "x2", "1", "2") for i in range(4)]
    ms[0].status, ms[1].status, ms[2].status, ms[3].status = "killed", "timeout", "survived", "survived"
    ms[3].rerun_status = "killed"
    verdicts = {"m2": {"verdict": "equivalent", "note": "n"}}
    before = mutation.score(ms, verdicts, after=False)
    assert before["killed"] == 2 and before["equivalent"] == 1 and before["survived"] == 1
    assert before["score"] == pytest.approx(2 / 3)
    after = mutation.score(ms, verdicts, after=True)
    assert after["killed"] == 3 and after["survived"] == 0 and after["score"] == 1.0


@pytest.mark.slow
def test_a_run_of_two_mutants_on_a_copy_of_the_tree(tmp_path):
    before = {p: p.read_bytes() for p in (mutation.REPO / "benchmarks").glob("*.py")}
    assert mutation.main(["--modules", "benchmarks/metrics.py", "--count", "2", "--seed", "5", "--out", str(tmp_path)]) == 0
    data = json.loads((tmp_path / "mutants.json").read_text())
    assert len(data["mutants"]) == 2
    assert all(m["status"] in ("killed", "timeout", "survived") for m in data["mutants"])
    assert all(m["killed_by"] for m in data["mutants"] if m["status"] == "killed")
    summary = (tmp_path / "summary.md").read_text()
    assert "## Score" in summary and "--count 2 --seed 5" in summary
    assert {p: p.read_bytes() for p in (mutation.REPO / "benchmarks").glob("*.py")} == before  # the tree is untouched
    assert Path(mutation.REPO / "benchmarks" / "metrics.py").is_file()

"""The generated documentation (``rmpc-bench docs``): committed pages current, README region, stale-file diff."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from benchmarks.cli import main as cli_main
from benchmarks.docs import (
    BEGIN_MARKER,
    END_MARKER,
    GENERATED_PAGES,
    Generated,
    fill_template,
    generate,
    replace_region,
    run_command,
    stale_files,
    write,
)
from benchmarks.studies.output import render_output, start_output
from rmpc_env.config import CONFIG_DOCS, default_config

ROOT = Path(__file__).resolve().parents[1]
BEGIN = BEGIN_MARKER.format(name="headline")
END = END_MARKER.format(name="headline")


@pytest.fixture(scope="module")
def pages() -> Generated:
    """Everything the generator computes from the repository, README left out."""
    return generate(ROOT, readme=False)


def _scratch_root(tmp_path: Path, readme: str) -> Path:
    """A repository root in ``tmp_path``: the real inputs linked, ``docs/`` empty but for the templates."""
    for name in ("results", "benchmarks"):
        (tmp_path / name).symlink_to(ROOT / name, target_is_directory=True)
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "templates").symlink_to(ROOT / "docs" / "templates", target_is_directory=True)
    (tmp_path / "README.md").write_text(readme, encoding="utf-8")
    return tmp_path


README_WITH_MARKERS = f"# rmpc-env\n\nintro\n\n{BEGIN}\nold table\n{END}\n\nafter\n"


def test_committed_pages_are_current(pages: Generated) -> None:
    stale, diff = stale_files(ROOT, pages)
    assert not stale, f"stale generated files (run `python -m benchmarks docs`): {stale}\n{diff[:4000]}"
    assert set(GENERATED_PAGES) <= set(pages.texts)


def test_readme_headline_region_is_current() -> None:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert BEGIN in readme and END in readme, f"README.md lacks the {BEGIN!r} / {END!r} markers of the headline table"
    for marker in (BEGIN_MARKER, END_MARKER):
        assert marker.format(name="claims") in readme, "README.md lacks the markers of the claims' verdicts"
    generated = generate(ROOT)
    assert generated.texts["README.md"] == readme, "README.md's headline table is stale: run `python -m benchmarks docs`"


def test_every_figure_is_copied_and_embedded(pages: Generated) -> None:
    results = pages.texts["docs/results.md"]
    for destination, source in pages.copies.items():
        assert destination.startswith("docs/assets/results/")
        assert source.is_file() and source.suffix == ".png"
    for png in (ROOT / "results" / "default").glob("*.png"):
        assert f"](assets/results/default/{png.name})" in results
    assert "](assets/results/rl/training/learning_curves.png)" in results


def test_results_page_names_every_run_and_its_command(pages: Generated) -> None:
    results = pages.texts["docs/results.md"]
    for run_file in (ROOT / "results").rglob("run.json"):
        name = run_file.parent.relative_to(ROOT / "results").as_posix()
        assert f"--out results/{name}" in results, name
    assert "--env kappa=1.8 --env stiffness_mode=time_varying" in results


def test_env_page_tables_follow_the_code(pages: Generated) -> None:
    env = pages.texts["docs/env.md"]
    assert set(CONFIG_DOCS) == set(default_config())
    for key in default_config():
        assert f"| `{key}` |" in env, key
    # the allowed range is what validate_config enforces (read from its error message)
    assert "| `road_mu` | `1` | [0.05, 1.2] |" in env
    assert "| `lanes_count` | `3` | an integer in [2, 8] |" in env
    assert "| `offscreen_rendering` | `None` | None or True or False |" in env
    assert "| `Ego.DELTA` = 5 | `delta` | rad | -0.3 | 0.3 |" in env
    assert "largest \\|y - y_target\\|" in env  # a pipe inside a cell is escaped


def test_claims_page_says_which_run(pages: Generated) -> None:
    claims = pages.texts["docs/claims.md"]
    run = "claims" if (ROOT / "results" / "claims" / "run.json").exists() else "default"
    assert f"`results/{run}`" in claims
    assert "| paper's claim |" in claims


def test_generation_is_deterministic(pages: Generated) -> None:
    again = generate(ROOT, readme=False)
    assert again.texts == pages.texts
    assert again.copies == pages.copies


def test_replace_region_keeps_everything_outside_the_markers() -> None:
    out = replace_region(README_WITH_MARKERS, "headline", "| a |\n| --- |\n| 1 |")
    assert out == f"# rmpc-env\n\nintro\n\n{BEGIN}\n\n| a |\n| --- |\n| 1 |\n\n{END}\n\nafter\n"
    assert replace_region(out, "headline", "| a |\n| --- |\n| 1 |") == out


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("# no markers\n", "found 0 and 0"),
        (f"{BEGIN}\n{END}\n{BEGIN}\n{END}\n", "found 2 and 2"),
        (f"{END}\n{BEGIN}\n", "comes before"),
    ],
)
def test_replace_region_refuses_bad_markers(text: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        replace_region(text, "headline", "x")


def test_readme_region_in_a_copy(tmp_path: Path) -> None:
    root = _scratch_root(tmp_path, README_WITH_MARKERS)
    readme = generate(root).texts["README.md"]
    head, _, rest = readme.partition(BEGIN)
    table, _, tail = rest.partition(END)
    assert head == "# rmpc-env\n\nintro\n\n" and tail == "\n\nafter\n"
    assert "old table" not in table
    assert "| controller | normal | aggressive | unexpected | tracker avg [ms] |" in table
    assert "| `offline` | 100% / " in table


def test_generator_fails_clearly_without_the_markers(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    root = _scratch_root(tmp_path, "# a README without the markers\n")
    assert cli_main(["docs", "--root", str(root)]) == 2
    assert BEGIN in capsys.readouterr().err


def test_check_names_the_stale_files_with_a_diff(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    root = _scratch_root(tmp_path, README_WITH_MARKERS)
    assert cli_main(["docs", "--check", "--root", str(root)]) == 1  # nothing written yet
    capsys.readouterr()
    assert cli_main(["docs", "--root", str(root)]) == 0
    assert cli_main(["docs", "--check", "--root", str(root)]) == 0
    capsys.readouterr()

    page = root / "docs" / "performance.md"
    page.write_text(page.read_text(encoding="utf-8").replace("# Performance", "# Performance, edited"), encoding="utf-8")
    figure = next((root / "docs" / "assets" / "results" / "default").glob("*.png"))
    figure.write_bytes(b"not the committed figure")
    extra = root / "docs" / "assets" / "results" / "default" / "old.png"
    extra.write_bytes(b"left over")
    assert cli_main(["docs", "--check", "--root", str(root)]) == 1
    out = capsys.readouterr().out
    assert "--- committed/docs/performance.md" in out and "+++ generated/docs/performance.md" in out
    assert "-# Performance, edited" in out and "+# Performance" in out
    for path in ("docs/performance.md", f"docs/assets/results/default/{figure.name}", "docs/assets/results/default/old.png"):
        assert f"  {path}" in out
    assert "docs/results.md" not in out.split("are stale")[-1]

    assert cli_main(["docs", "--root", str(root)]) == 0
    assert not extra.exists()
    assert cli_main(["docs", "--check", "--root", str(root)]) == 0


def test_stale_files_of_a_generated_set(tmp_path: Path) -> None:
    source = tmp_path / "figure.png"
    source.write_bytes(b"png")
    generated = Generated(texts={"docs/a.md": "a\n"}, copies={"docs/assets/results/r/figure.png": source})
    assert stale_files(tmp_path, generated)[0] == ["docs/a.md", "docs/assets/results/r/figure.png"]
    write(tmp_path, generated)
    assert stale_files(tmp_path, generated) == ([], "")
    (tmp_path / "docs" / "a.md").write_text("b\n", encoding="utf-8")
    stale, diff = stale_files(tmp_path, generated)
    assert stale == ["docs/a.md"]
    assert "-b\n+a\n" in diff


def test_fill_template_refuses_missing_and_unused_values() -> None:
    assert fill_template("x {{ a }} {{b}}", {"a": "1", "b": "2"}) == "x 1 2"
    with pytest.raises(ValueError, match=r"no value for placeholder\(s\) \['b'\]"):
        fill_template("{{ a }} {{ b }}", {"a": "1"}, "t.md")
    with pytest.raises(ValueError, match=r"\['c'\] but the template has no such placeholder"):
        fill_template("{{ a }}", {"a": "1", "c": "3"}, "t.md")


def test_run_command_gives_every_flag() -> None:
    run = {
        "controllers": ["offline", "mine"],
        "agents": {"mine": {"source": "pkg.mod:make", "vecnormalize": "stats.pkl"}},
        "scenarios": ["normal"],
        "mu": [0.5, 0.3],
        "seeds": [0, 1],
        "env_config": {"randomize_scenario": False, "duration": 8.0, "kappa": 1.8, "stiffness_mode": "time_varying"},
        "series": "none",
        "workers": 2,
    }
    assert run_command(run, "results/x") == (
        "rmpc-bench run --controllers offline mine=pkg.mod:make --vecnormalize mine=stats.pkl --scenarios normal "
        "--mu 0.5 0.3 --seeds 0 1 --fixed-scenarios --duration 8.0 --env kappa=1.8 --env stiffness_mode=time_varying "
        "--series none --workers 2 --out results/x"
    )
    assert run_command({**run, "command": "rmpc-bench run --quick"}, "results/x") == "rmpc-bench run --quick"


def test_study_output_keeps_what_was_printed(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "studies" / "demo.md"
    output = start_output(path, "demo", ["--n", "3", "--out", str(path)], markdown=True)
    print("| a | b |\n| --- | --- |\n| 1 | 2 |\nratio 2.0x")
    output.finish({"ratio": 2.0})
    assert "ratio 2.0x" in capsys.readouterr().out  # still printed
    assert sys.stdout is not output  # stdout restored
    data = json.loads(path.with_suffix(".json").read_text(encoding="utf-8"))
    assert data["command"] == f"python -m benchmarks.studies.demo --n 3 --out {path}"
    assert data["result"] == {"ratio": 2.0} and data["machine"]["cpu_count"] >= 1
    page = path.read_text(encoding="utf-8")
    assert "| a | b |\n| --- | --- |\n| 1 | 2 |\n\n```text\nratio 2.0x\n```" in page
    with pytest.raises(ValueError, match=r"ending in \.md"):
        start_output(tmp_path / "demo.txt", "demo", [])


def test_the_road_users_table_is_a_study_output_on_the_performance_page(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, pages: Generated
) -> None:
    from benchmarks.studies import env_speed

    monkeypatch.setattr(env_speed, "PEDESTRIAN_COUNTS", (0, 100))
    monkeypatch.setattr(env_speed, "LONG_EPISODE_S", 120.0)  # two one-minute blocks instead of ten
    path = tmp_path / "env_speed_road_users.md"
    result = env_speed.main(["--road-users", "--steps", "5", "--repeats", "1", "--out", str(path)])
    data = json.loads(path.with_suffix(".json").read_text(encoding="utf-8"))
    assert data["command"].startswith("python -m benchmarks.studies.env_speed --road-users")
    assert data["result"] == result and set(result) >= {"pedestrians_0", "pedestrians_100", "long_last_cpu"}
    assert "100 pedestrians:" in data["output"] and data["machine"]["load_average_end"] is not None
    page = pages.texts["docs/performance.md"]
    committed = json.loads((ROOT / "results/studies/env_speed_road_users.json").read_text(encoding="utf-8"))
    assert "### Road users" in page and committed["output"].strip().splitlines()[-1] in page


def test_render_output_plain_text_is_one_block() -> None:
    assert render_output("a | b\nc\n", markdown=False) == "```text\na | b\nc\n```"


def test_other_outputs_and_a_claims_run_are_picked_up(tmp_path: Path) -> None:
    results = tmp_path / "results"
    results.mkdir()
    for entry in (ROOT / "results").iterdir():
        if entry.name not in ("claims", "mutation"):
            (results / entry.name).symlink_to(entry, target_is_directory=entry.is_dir())
    (results / "claims").symlink_to(ROOT / "results" / "stress", target_is_directory=True)
    (results / "mutation").mkdir()
    (results / "mutation" / "summary.md").write_text("# Mutation testing\n\n42 mutants, 40 killed.\n", encoding="utf-8")
    (tmp_path / "benchmarks").symlink_to(ROOT / "benchmarks", target_is_directory=True)
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "templates").symlink_to(ROOT / "docs" / "templates", target_is_directory=True)
    generated = generate(tmp_path, readme=False)
    page = generated.texts["docs/results.md"]
    assert "## `results/mutation/`\n\n### Mutation testing\n\n42 mutants, 40 killed." in page
    assert "--out results/claims" in page
    claims = generated.texts["docs/claims.md"]
    assert "computed on\n`results/claims`:" in claims and "not committed yet" not in claims


def test_a_runs_verdict_comes_before_what_led_to_it_on_the_results_page():
    """The RL run's verdict, then its failures and training report, then the recipe trials (SUBFOLDER_PAGE_ORDER)."""
    text = (ROOT / "docs" / "results.md").read_text(encoding="utf-8")
    order = ["From `results/rl/verdict/verdict.md`", "From `results/rl/verdict/failures.md`", "From `results/rl/training/"]
    positions = [text.index(marker) for marker in [*order, "From `results/rl/recipe-trials/"]]
    assert positions == sorted(positions)

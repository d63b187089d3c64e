"""The README: its Python examples run as written, its command lines parse, its links resolve,
and it stays a short front page (no diary, the headline table left to the generator)."""

from __future__ import annotations

import contextlib
import io
import re
import shlex
from pathlib import Path

import pytest

from benchmarks.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
MAX_LINES = 250
HEADLINE_BEGIN = "<!-- BEGIN GENERATED: headline -->"
HEADLINE_END = "<!-- END GENERATED: headline -->"


def _text() -> str:
    return README.read_text(encoding="utf-8")


def code_blocks(text: str, language: str) -> list[str]:
    """The fenced code blocks of ``text`` written in ``language`` (```` ```python ````), in order."""
    return re.findall(rf"^```{language}\n(.*?)^```$", text, flags=re.MULTILINE | re.DOTALL)


def command_lines(block: str) -> list[str]:
    """The shell commands of a bash block: continuation lines joined, comments dropped, split on ``&&``."""
    joined = re.sub(r"\s*\\\n\s*", " ", block)
    commands: list[str] = []
    for line in joined.splitlines():
        line = line.split(" #", 1)[0].strip()
        if line and not line.startswith("#"):
            commands.extend(part.strip() for part in line.split("&&"))
    return commands


def test_code_block_extraction_finds_fenced_blocks_only():
    text = "x\n```python\nprint(1)\n```\n```bash\nls\n```\n```python\na = 2\n```\n"
    assert code_blocks(text, "python") == ["print(1)\n", "a = 2\n"]
    assert command_lines("a --b \\\n  c  # note\n# only a comment\nd && e\n") == ["a --b c", "d", "e"]


def test_readme_is_a_short_front_page():
    lines = _text().splitlines()
    assert len(lines) <= MAX_LINES, f"README.md has {len(lines)} lines, at most {MAX_LINES} allowed"


@pytest.mark.parametrize(
    "page", ["README", "index", "getting-started", "controllers", "benchmark", "rl", "deviations", "development"]
)
def test_readme_and_guide_keep_no_diary(page):
    text = _text() if page == "README" else (ROOT / "docs" / f"{page}.md").read_text(encoding="utf-8")
    patterns = {
        "issue number": r"\bissues? #?\d+",
        "date": r"\b20\d\d-\d\d-\d\d\b",
        "commit hash": r"\b(?:commit|at|of) [0-9a-f]{7,40}\b",
        "earlier version": r"\b(?:earlier|previous|old) (?:version|run|design|recipe)s?\b",
    }
    found = {name: re.findall(pattern, text, flags=re.IGNORECASE) for name, pattern in patterns.items()}
    assert not any(found.values()), f"{page} carries history: {found}"


def test_readme_leaves_the_headline_table_to_the_generator():
    text = _text()
    assert text.count(HEADLINE_BEGIN) == 1 and text.count(HEADLINE_END) == 1
    assert text.index(HEADLINE_BEGIN) < text.index(HEADLINE_END)


def test_readme_links_resolve():
    links = re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", _text())
    local = [link for link in links if "://" not in link]
    assert local, "the README links into the docs"
    missing = [link for link in local if not (ROOT / link).exists()]
    assert not missing, f"README.md links to missing files: {missing}"


def test_readme_benchmark_commands_parse():
    """Every ``rmpc-bench`` command line of the README is accepted by the CLI's parser."""
    commands = [
        command
        for block in code_blocks(_text(), "bash")
        for command in command_lines(block)
        if command.startswith("rmpc-bench ")
    ]
    assert commands, "the README shows the benchmark command"
    parser = build_parser()
    for command in commands:
        try:
            args = parser.parse_args(shlex.split(command)[1:])
        except SystemExit as error:  # argparse exits 2 on a bad command line
            raise AssertionError(f"README command does not parse: {command}") from error
        assert args.command == shlex.split(command)[1]


def test_readme_python_examples_run_as_written(tmp_path, monkeypatch):
    """Each ``python`` block of the README runs in a fresh namespace; the quick start prints the
    episode's smallest clearance, which equals the benchmark metric's definition (the minimum of
    the per-step ``info["min_distance_m"]``)."""
    blocks = code_blocks(_text(), "python")
    assert blocks, "the README has a Python example"
    monkeypatch.chdir(tmp_path)
    for number, block in enumerate(blocks):
        out = io.StringIO()
        namespace: dict = {"__name__": "__readme__"}
        with contextlib.redirect_stdout(out):
            exec(compile(block, f"README.md python block {number}", "exec"), namespace)
        if "smallest clearance" in block:
            printed = re.search(r"smallest clearance: (\d+\.\d+) m", out.getvalue())
            assert printed, f"the quick start printed {out.getvalue()!r}"
            assert namespace["info"]["is_success"] in (True, False)
            assert float(printed.group(1)) == pytest.approx(namespace["clearance"], abs=0.005)
            assert namespace["clearance"] <= namespace["info"]["min_distance_m"]
            assert 0.0 < namespace["clearance"] < 50.0


HAND_WRITTEN_PAGES = ("index", "getting-started", "controllers", "benchmark", "rl", "deviations", "development")
"""The docs pages written by hand (the others are generated from the code and the records)."""


def _dotted_names(text: str) -> set[str]:
    """Backticked dotted names of the project's packages, e.g. ```controllers.rmpc.OfflineTable.build```."""
    names = set(re.findall(r"`((?:rmpc_env|controllers|benchmarks)(?:\.[A-Za-z_]\w*)+)`", text))
    names |= set(re.findall(r"python -m ((?:rmpc_env|controllers|benchmarks)(?:\.\w+)+)", text))
    return {name for name in names if not name.endswith(".NAME")}  # ``benchmarks.studies.NAME``: a placeholder


def _resolves(name: str) -> bool:
    """Whether ``name`` is an importable module or an attribute reached from one."""
    import importlib

    parts = name.split(".")
    for split in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:split]))
        except ModuleNotFoundError as error:
            if error.name and not error.name.startswith(parts[0]):
                pytest.skip(f"{name} needs {error.name}, which is not installed")
            continue
        for attribute in parts[split:]:
            if not hasattr(obj, attribute):
                return False
            obj = getattr(obj, attribute)
        return True
    return False


@pytest.mark.parametrize("page", ("README", *HAND_WRITTEN_PAGES))
def test_docs_name_code_that_exists(page):
    """Every module, function or constant a page names in backticks (and every ``python -m`` module)
    exists, so the pages cannot drift from the code unnoticed."""
    path = README if page == "README" else ROOT / "docs" / f"{page}.md"
    names = _dotted_names(path.read_text(encoding="utf-8"))
    missing = sorted(name for name in names if not _resolves(name))
    assert not missing, f"{path.relative_to(ROOT)} names what the code does not have: {missing}"

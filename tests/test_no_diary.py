"""The code keeps no diary: no issue numbers, dates, commit hashes, measured timings or "earlier
versions" in the comments and docstrings of ``rmpc_env``, ``controllers`` and ``benchmarks``.

History belongs in CHANGELOG.md and the commit messages; a figure that matters is named by the
script that measures it (``python -m benchmarks.studies.NAME``), not copied into the code. A
timing stated as a target or a bound (``<= 5 ms``, ``the 500 steps/s target``) is a requirement,
not a measurement, and is allowed.
"""

from __future__ import annotations

import ast
import io
import re
import tokenize
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("rmpc_env", "controllers", "benchmarks")
SKIPPED_FILES: set[Path] = set()
"""Files outside the check (none)."""

PATTERNS: dict[str, re.Pattern[str]] = {
    "issue number": re.compile(r"\bissues? #?\d+|(?<![\w&])#\d{1,4}\b", re.IGNORECASE),
    "date": re.compile(r"\b20\d\d-[01]\d-[0-3]\d\b"),
    "commit hash": re.compile(r"\b(?=[0-9a-f]*\d)(?=[0-9a-f]*[a-f])[0-9a-f]{7,40}\b"),
    "measured timing": re.compile(r"(?<![\w.])~?\d+(?:\.\d+)?(?:-\d+(?:\.\d+)?)? ?(?:ms|us|µs|steps/s)\b"),
    "history": re.compile(
        r"\b(?:earlier|previous|old) (?:versions?|runs?|commits?|sessions?|timing|recipes?)\b"
        r"|\b(?:this|that) version\b",
        re.IGNORECASE,
    ),
}
"""What a diary looks like in a comment or docstring."""

REQUIREMENT = re.compile(r"(?:<=|>=|<|>|within|under|target[s:]*)\s*$", re.IGNORECASE)
"""A timing preceded by one of these is a requirement (a bound or a target), not a measurement."""

ALLOWED: set[tuple[str, str]] = set()
"""``(path, matched text)`` pairs that are legitimate though they match (none so far)."""


def comments_and_docstrings(source: str) -> Iterator[tuple[int, str]]:
    """``(line, text)`` of every comment and every string statement (docstrings, attribute docstrings)."""
    for token in tokenize.generate_tokens(io.StringIO(source).readline):
        if token.type == tokenize.COMMENT:
            yield token.start[0], token.string
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant) and isinstance(node.value.value, str):
            for offset, line in enumerate(node.value.value.splitlines()):
                yield node.lineno + offset, line


def diary_entries(source: str) -> list[tuple[int, str, str]]:
    """``(line, kind, match)`` of every diary entry in ``source``'s comments and docstrings."""
    found = []
    for line_number, text in comments_and_docstrings(source):
        for kind, pattern in PATTERNS.items():
            for match in pattern.finditer(text):
                if kind == "measured timing" and (
                    REQUIREMENT.search(text[: match.start()]) or re.search(r"\btarget", text[match.end() :])
                ):
                    continue
                found.append((line_number, kind, match.group(0)))
    return found


def test_the_scanner_finds_each_kind_in_comments_and_docstrings_only():
    source = '''
"""Module docstring (issue 13), 2026-12-20."""
X = 1  # at commit 072dc9f
"""Attribute docstring: 19.5 us per call, measured in the previous version."""
def f():
    """Online median <= 5 ms (a target) and the 500 steps/s target."""
    return "issue 7 in a string value is code, not a docstring"
'''
    kinds = sorted({kind for _line, kind, _match in diary_entries(source)})
    assert kinds == ["commit hash", "date", "history", "issue number", "measured timing"]
    matches = [match for _line, _kind, match in diary_entries(source)]
    assert "5 ms" not in matches and "500 steps/s" not in matches and "issue 7" not in matches
    assert diary_entries('"""A 1e-6 tolerance, 6 states, Ts = 0.05 s, eps = 1e-9."""\n') == []


def _package_files() -> list[Path]:
    files = [path for package in PACKAGES for path in sorted((ROOT / package).rglob("*.py"))]
    return [path for path in files if path.relative_to(ROOT) not in SKIPPED_FILES]


def test_the_packages_are_found():
    files = _package_files()
    assert len(files) > 50, f"only {len(files)} Python files under {PACKAGES}"


@pytest.mark.parametrize("package", PACKAGES)
def test_no_diary_in_comments_and_docstrings(package):
    entries = []
    for path in _package_files():
        relative = path.relative_to(ROOT)
        if relative.parts[0] != package:
            continue
        for line, kind, match in diary_entries(path.read_text(encoding="utf-8")):
            if (relative.as_posix(), match) not in ALLOWED:
                entries.append(f"{relative}:{line}: {kind}: {match!r}")
    assert not entries, "comments and docstrings carry history (move it to CHANGELOG.md):\n" + "\n".join(entries)

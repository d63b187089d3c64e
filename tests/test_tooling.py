"""The development tooling agrees with itself: the pre-commit hooks run the ruff of the dev extra."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _dev_extra() -> list[str]:
    text = (ROOT / "pyproject.toml").read_text(encoding="utf-8")
    match = re.search(r"^dev = \[(.*)\]$", text, re.MULTILINE)
    assert match, "pyproject.toml has no one-line dev extra"
    return re.findall(r'"([^"]+)"', match.group(1))


def test_pre_commit_pins_the_ruff_of_the_dev_extra_in_every_hook():
    (ruff,) = [r for r in _dev_extra() if re.match(r"ruff\b", r)]
    assert re.fullmatch(r"ruff==[0-9.]+", ruff), f"the dev extra must pin ruff exactly, got {ruff!r}"
    config = (ROOT / ".pre-commit-config.yaml").read_text(encoding="utf-8")
    hooks = re.findall(r"- id: (\S+)", config)
    pins = re.findall(r'additional_dependencies: \["(ruff[^"]*)"\]', config)
    assert hooks == ["ruff-check", "ruff-format"]
    assert pins == [ruff, ruff]
    assert "entry: ruff check" in config and "entry: ruff format --check" in config


def test_the_dev_extra_installs_pre_commit():
    assert any(re.match(r"pre-commit\b", r) for r in _dev_extra())

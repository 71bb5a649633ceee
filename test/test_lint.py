"""The code is clean under ruff with the project's rule set (ruff.toml: pyflakes F, pycodestyle E at
130 columns) over v2g_ros/, test/, bench/ and launch/."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def ruff_command() -> list[str]:
    """The venv's ruff (requirements.txt pins it), else one on PATH; fails, never skips, without it."""
    beside_python = Path(sys.executable).with_name("ruff")
    found = str(beside_python) if beside_python.is_file() else shutil.which("ruff")
    if found is None:
        pytest.fail("ruff is not installed: scripts/bootstrap installs requirements.txt (ruff pinned there)")
    return [found]


def test_ruff_finds_nothing():
    result = subprocess.run([*ruff_command(), "check", "--no-cache", "v2g_ros", "test", "bench", "launch"], cwd=REPO,
                            capture_output=True, text=True)
    assert result.returncode == 0, f"ruff check v2g_ros test bench launch:\n{result.stdout}{result.stderr}"


def test_ruff_reports_a_planted_problem(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("import os\n")
    result = subprocess.run([*ruff_command(), "check", "--no-cache", "--config", str(REPO / "ruff.toml"), str(bad)],
                            capture_output=True, text=True)
    assert result.returncode == 1 and "F401" in result.stdout

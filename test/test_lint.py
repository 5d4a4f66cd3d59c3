"""Lint: ruff with the configuration in pyproject.toml ([tool.ruff]) over the whole repository."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
RUFF = Path(sys.executable).parent / "ruff"


def test_ruff_clean():
    proc = subprocess.run([str(RUFF), "check", "--no-cache", "--output-format", "concise", str(REPO)],
                          cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"ruff check found problems (fix them or justify an ignore in pyproject.toml):\n{proc.stdout}{proc.stderr}"


def test_ruff_config_is_the_repository_one():
    """The lint test must not pass because ruff found no configuration and checked nothing."""
    proc = subprocess.run([str(RUFF), "check", "--show-settings", str(REPO / "scene_decider" / "scene.py")],
                          cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert str(REPO / "pyproject.toml") in proc.stdout
    assert "line_length = 160" in proc.stdout.replace("linter.line_length", "line_length")

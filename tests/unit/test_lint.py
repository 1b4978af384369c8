"""The code stays lint-clean (ruff) and type-clean (mypy --strict, configured in pyproject.toml)."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def _run_tool(module: str, *args: str) -> None:
    if importlib.util.find_spec(module) is None:
        pytest.skip(f"{module} is not installed (pip install -e '.[test]')")
    result = subprocess.run([sys.executable, "-m", module, *args], cwd=REPO,
                            capture_output=True, text=True, check=False)
    assert result.returncode == 0, (
        f"{module} {' '.join(args)} exited {result.returncode}:\n{result.stdout}{result.stderr}")


def test_ruff_is_clean() -> None:
    _run_tool("ruff", "check", "cfswarm", "tests", "tools")


def test_mypy_is_clean() -> None:
    # Files, strictness and overrides come from [tool.mypy]; the cache keeps reruns quick.
    _run_tool("mypy")

"""The code base passes ruff (lint and format), as CI requires."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]


def ruff(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ruff", *args], cwd=ROOT, capture_output=True, text=True)


@pytest.mark.skipif(shutil.which("ruff") is None and ruff("--version").returncode != 0, reason="ruff not installed")
def test_ruff_check_and_format():
    check = ruff("check", ".")
    assert check.returncode == 0, check.stdout
    fmt = ruff("format", "--check", ".")
    assert fmt.returncode == 0, fmt.stdout

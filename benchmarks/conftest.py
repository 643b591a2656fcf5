"""Benchmarks run from the repository root (they read examples/)."""

import os
from pathlib import Path

import pytest


@pytest.fixture(autouse=True)
def _repository_root():
    old = Path.cwd()
    os.chdir(Path(__file__).parents[1])
    yield
    os.chdir(old)

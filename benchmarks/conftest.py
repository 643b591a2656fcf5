"""Benchmarks run from the repository root (they read examples/)."""

import os
from pathlib import Path

import pytest

from cnpc._jax import use_float64

use_float64()  # the benchmarks call cnpc's internals directly (`cnpc._jax`)


@pytest.fixture(autouse=True)
def _repository_root():
    old = Path.cwd()
    os.chdir(Path(__file__).parents[1])
    yield
    os.chdir(old)

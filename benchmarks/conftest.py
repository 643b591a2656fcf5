"""Benchmarks run from the repository root (they read examples/)."""

import os
from pathlib import Path

import pytest

from cnpc._jax import use_float64

use_float64()  # the benchmarks call cnpc's internals directly (`cnpc._jax`)


def pytest_xdist_auto_num_workers(config: pytest.Config) -> int:
    """``-n auto`` starts no workers here (the option is the test suite's): a benchmark times one process alone."""
    return 0


@pytest.fixture(autouse=True)
def _repository_root():
    old = Path.cwd()
    os.chdir(Path(__file__).parents[1])
    yield
    os.chdir(old)

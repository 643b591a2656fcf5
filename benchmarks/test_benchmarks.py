"""Speed of the plant, of a whole run and of the CLI (pytest-benchmark; not timed tests).

Run with::

    python -m pytest benchmarks --benchmark-enable --benchmark-columns=median,iqr,rounds

Targets (issue 2): one plant sample ≤ 50 µs and one 100-sample lemniscate run
with ``kanayama`` ≤ 0.2 s, both after warm-up; the one-time jit compilation of
the plant is measured apart (``test_plant_compile``), and so is ``cnpc run``
end to end as a user waits for it.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import cnpc
from cnpc.robot import Disturbance, Plant, RobotParams, make_step


@pytest.fixture(scope="module")
def plant():
    p = Plant(RobotParams(), Disturbance(), 0.5)
    p.step(p.initial_state([0, 0, 0]), np.array([0.01, 0.02]), 0.0)  # warm-up: compile
    return p


def test_plant_sample(benchmark, plant):
    state = plant.initial_state([0.0, 0.0, 0.0])
    tau = np.array([0.01, 0.02])
    benchmark(plant.step, state, tau, 1.0)


def test_plant_compile(benchmark):
    def compile_fresh():
        make_step.cache_clear()
        Plant(RobotParams(), Disturbance(), 0.5).step(np.zeros(5), np.array([0.01, 0.02]), 0.0)

    benchmark.pedantic(compile_fresh, rounds=5, iterations=1)


def test_lemniscate_run(benchmark):
    scenario = cnpc.load_scenario("examples/lemniscate.toml")
    cnpc.run(scenario)  # warm-up
    result = benchmark(cnpc.run, scenario)
    assert result.metrics["samples"] == 100


def test_cli_run_end_to_end(benchmark, tmp_path):
    def cli():
        subprocess.run(
            [sys.executable, "-m", "cnpc", "run", "--out", str(tmp_path / "out")], check=True, capture_output=True
        )

    benchmark.pedantic(cli, rounds=3, iterations=1)

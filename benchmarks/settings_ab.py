"""Two settings of one scenario's closed loop timed in one process, taking turns: medians and their ratio.

Usage::

    python benchmarks/settings_ab.py CASE "KEY=VALUE ..." "KEY=VALUE ..." [--rounds N]
    python benchmarks/settings_ab.py lemniscate "controller.damping=1e-2 controller.iterations=8" ""

Each quoted argument is one setting's overrides of ``examples/CASE.toml`` (empty: the defaults).  Both
loops are built and compiled first; then they run in turn ``--rounds`` times (25), so a noisy hour of a
shared machine weighs on both alike, and each median is printed as milliseconds a sample with the ratio
of the second to the first.  The compiled loop runs in chunks of 25 samples, so the wall time is divided
by the samples run (100 for the lemniscate, 150 for the circle, 75 for the square), not the reference's.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import cnpc
from cnpc._jax import use_float64
from cnpc.metrics import compute_metrics
from cnpc.pipeline import build_plant, build_scenario_controller
from cnpc.simulate import CHUNK, simulate

use_float64()  # the script calls cnpc's internals directly (`cnpc._jax`)


def prepared(case: str, overrides: list[str]) -> tuple:
    """The plant, controller, reference and initial pose of ``case`` under ``overrides``, compiled by a first run."""
    scenario = cnpc.load_scenario(f"examples/{case}.toml", overrides)
    run = (build_plant(scenario), build_scenario_controller(scenario), scenario.reference(), scenario.initial_pose)
    simulate(*run)
    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("case")
    parser.add_argument("settings", nargs=2, help="each one quoted list of KEY=VALUE overrides")
    parser.add_argument("--rounds", type=int, default=25)
    args = parser.parse_args()
    runs = [prepared(args.case, setting.split()) for setting in args.settings]
    walls: list[list[float]] = [[], []]
    for _ in range(args.rounds):
        for run, wall in zip(runs, walls, strict=True):
            start = time.perf_counter()
            simulate(*run)
            wall.append(time.perf_counter() - start)
    run_samples = -(-runs[0][2].samples // CHUNK) * CHUNK
    for setting, wall, run in zip(args.settings, walls, runs, strict=True):
        mse = compute_metrics(simulate(*run))["mse"]
        print(f"{setting or 'defaults'}: median {1e3 * np.median(wall) / run_samples:.3f} ms a sample "
              f"({run_samples} run), position MSE x + y {mse['x'] + mse['y']:.4g}")  # fmt: skip
    print(f"ratio second / first: {np.median(walls[1]) / np.median(walls[0]):.3f}")


if __name__ == "__main__":
    main()

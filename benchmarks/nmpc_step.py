"""One NMPC step at N = 5 and N = 10 beside Kanayama's, measured in the same run of this script.

Each controller tracks the three thesis cases (disturbance on); every step of
every run is timed by the closed loop (`Record.step_seconds`), after one
warm-up run of each.  The build of the IPOPT problem is timed apart.  Prints
the median and p95 of a step and the ratio to Kanayama's median.

    .venv/bin/python benchmarks/nmpc_step.py
"""

from __future__ import annotations

import time

import numpy as np

import cnpc
from cnpc._jax import use_float64
from cnpc.control.registry import build_controller

use_float64()  # the script calls cnpc's internals directly (`cnpc._jax`)

CASES = ("lemniscate", "circle", "square")
SETUPS = {
    "kanayama": {"kind": "kanayama"},
    "nmpc N=5": {"kind": "nmpc", "horizon": 5},
    "nmpc N=10": {"kind": "nmpc", "horizon": 10},
}


def main() -> None:
    steps: dict[str, list[float]] = {name: [] for name in SETUPS}
    builds: dict[str, list[float]] = {name: [] for name in SETUPS}
    for name, controller in SETUPS.items():
        for case in CASES:
            scenario = cnpc.load_scenario({"trajectory": {"kind": case}, "controller": controller})
            start = time.perf_counter()
            build_controller(scenario.controller, scenario.robot, scenario.simulation.sample_time)
            builds[name].append(time.perf_counter() - start)
            cnpc.run(scenario)  # warm-up
            steps[name].extend(cnpc.run(scenario).step_seconds.tolist())
    base = np.median(steps["kanayama"])
    print("| controller | build (ms, median of 3) | step median (ms) | step p95 (ms) | median / Kanayama's |")
    print("|---|---|---|---|---|")
    for name in SETUPS:
        s = np.asarray(steps[name])
        print(
            f"| {name} | {np.median(builds[name]) * 1e3:.1f} | {np.median(s) * 1e3:.3f} | "
            f"{np.percentile(s, 95) * 1e3:.3f} | {np.median(s) / base:.0f} |"
        )


if __name__ == "__main__":
    main()

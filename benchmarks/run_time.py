"""Wall time of one scenario's closed loop, median of ten after a warm-up (caches warm, compilation apart).

Usage::

    python benchmarks/run_time.py CASE KIND [KEY=VALUE ...]
    PYTHONPATH=/path/to/other/checkout/src python benchmarks/run_time.py lemniscate neural

It uses only what every version of cnpc since issue 8 has (``simulate`` with its default loop), so the
second form times an older checkout beside this one, for a ratio measured in one sitting.
"""

from __future__ import annotations

import sys
import time

import numpy as np

import cnpc
from cnpc._jax import use_float64
from cnpc.control.registry import build_controller, needs_identifier
from cnpc.identify import load_or_train
from cnpc.metrics import compute_metrics
from cnpc.pipeline import build_plant, identifier_plant
from cnpc.simulate import simulate

use_float64()  # the script calls cnpc's internals directly (`cnpc._jax`)


def main(case: str, kind: str, *overrides: str) -> None:
    scenario = cnpc.load_scenario(f"examples/{case}.toml", [f"controller.kind={kind}", *overrides])
    sim = scenario.simulation
    ident = None
    if needs_identifier(scenario.controller):
        ident = load_or_train(identifier_plant(scenario), scenario.identifier, sim.seed)
    ctrl = build_controller(scenario.controller, scenario.robot, sim.sample_time, sim.disturbance, ident)
    ref, plant = scenario.reference(), build_plant(scenario)
    simulate(plant, ctrl, ref, scenario.initial_pose)  # warm-up: compile
    walls = []
    for _ in range(10):
        start = time.perf_counter()
        result = simulate(plant, ctrl, ref, scenario.initial_pose)
        walls.append(time.perf_counter() - start)
    mse = compute_metrics(result)["mse"]
    print(
        f"{' '.join([case, kind, *overrides])}: median {1e3 * np.median(walls):.1f} ms, min {1e3 * min(walls):.1f} ms "
        f"a {ref.samples}-sample run; position MSE x + y {mse['x'] + mse['y']:.4g}"
    )


if __name__ == "__main__":
    main(*sys.argv[1:])

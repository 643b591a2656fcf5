"""Runs a second of ``cnpc batch`` (vmapped) against one run after another, in one process, caches warm.

Usage::

    python benchmarks/batch_runs.py CASE KIND RUNS [KEY=VALUE ...]

Both sides run the same RUNS draws (the plant's mass within ±20 % of the model's, the start in a box of
±5 cm, ±5 cm, ±0.1 rad) after a warm-up that compiles them; each is timed three times and the median
given.  The one-after-another side is `simulate`'s compiled loop per run, what each worker of
``cnpc compare`` / ``sweep`` does (the pool spreads those over the cores; here both sides use one
process).  Printed: runs a second each way and their ratio, and the largest difference of the two
sides' position MSE over the runs.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from cnpc._jax import use_float64
from cnpc.batch import Vary, draws, run_batch
from cnpc.metrics import compute_metrics
from cnpc.pipeline import build_plant, build_scenario_controller, plan_scenario
from cnpc.scenario import load_scenario
from cnpc.simulate import simulate

use_float64()  # the script calls cnpc's internals directly (`cnpc._jax`)

VARY = ["robot.mass=mismatch:0.2", "simulation.initial_pose=box:0.05,0.05,0.1"]


def one_by_one(source: str, overrides: list[str], varies: list[Vary], runs: int) -> list[float]:
    base = load_scenario(source, overrides)
    controller, reference = build_scenario_controller(base), plan_scenario(base).reference
    out = []
    for drawn in draws(base, varies, runs, 0):
        pose = drawn["simulation.initial_pose"]
        plant = build_plant(load_scenario(source, [*overrides, f"robot.mass={drawn['robot.mass']!r}"]))
        m = compute_metrics(simulate(plant, controller, reference, np.array(pose)))["mse"]
        out.append(m["x"] + m["y"])
    return out


def batched(source: str, overrides: list[str], varies: list[Vary], runs: int) -> list[float]:
    _, outcomes = run_batch(source, varies, runs, overrides=overrides)
    return [o.metrics["mse"]["x"] + o.metrics["mse"]["y"] for o in outcomes]


def main(case: str, kind: str, runs: str, *overrides: str) -> None:
    source, sets, n = f"examples/{case}.toml", [f"controller.kind={kind}", *overrides], int(runs)
    varies = [Vary.parse(v) for v in VARY]
    walls: dict[str, list[float]] = {"batch": [], "one by one": []}
    results = {}
    for name, fn in (("batch", batched), ("one by one", one_by_one)):
        fn(source, sets, varies, n)  # warm-up: compile
        for _ in range(3):
            start = time.perf_counter()
            results[name] = fn(source, sets, varies, n)
            walls[name].append(time.perf_counter() - start)
    rate = {name: n / float(np.median(w)) for name, w in walls.items()}
    gap = float(np.max(np.abs(np.subtract(results["batch"], results["one by one"]))))
    print(
        f"{case} {kind} {' '.join(overrides)}, {n} runs: batch {rate['batch']:.2f} runs/s, one by one "
        f"{rate['one by one']:.2f} runs/s, ratio {rate['batch'] / rate['one by one']:.2f}; "
        f"largest MSE difference {gap:.2e}"
    )


if __name__ == "__main__":
    main(*sys.argv[1:])

"""Runs a second of ``cnpc batch`` (vmapped) against one run after another, in one process, caches warm.

Usage::

    python benchmarks/batch_runs.py CASE KIND RUNS [SEQUENTIAL] [KEY=VALUE ...]

The draws are issue 19's study: the plant's mass within ±30 % of the model's, the start in a box of
±10 cm, ±10 cm, ±0.3 rad around the scenario's.  The batch side runs all RUNS draws; the one-after-another
side runs the first SEQUENTIAL of them (default 8), as `simulate`'s compiled loop per run, what each
worker of ``cnpc compare`` / ``sweep`` does (the pool spreads those over the cores; here both sides use
one process).  Each side is warmed up first (the one-after-another side compiles a loop per drawn mass:
the plant's numbers are constants of its program), then timed three times and the median given.
Printed: runs a second each way, their ratio, the time RUNS runs take each way, and the largest
difference of the two sides' position MSE over the runs both ran.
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

VARY = ["simulation.initial_pose=box:0.1,0.1,0.3", "robot.mass=mismatch:0.3"]


def one_by_one(source: str, overrides: list[str], varies: list[Vary], runs: int, of: int) -> list[float]:
    """The first ``runs`` of the ``of`` runs the batch side draws, one after another."""
    base = load_scenario(source, overrides)
    controller, reference = build_scenario_controller(base), plan_scenario(base).reference
    out = []
    for drawn in draws(base, varies, of, 0)[:runs]:
        pose = drawn["simulation.initial_pose"]
        plant = build_plant(load_scenario(source, [*overrides, f"robot.mass={drawn['robot.mass']!r}"]))
        m = compute_metrics(simulate(plant, controller, reference, np.array(pose)))["mse"]
        out.append(m["x"] + m["y"])
    return out


def batched(source: str, overrides: list[str], varies: list[Vary], runs: int) -> list[float]:
    _, outcomes = run_batch(source, varies, runs, overrides=overrides)
    return [o.metrics["mse"]["x"] + o.metrics["mse"]["y"] for o in outcomes]


def main(case: str, kind: str, runs: str, *rest: str) -> None:
    sequential = int(rest[0]) if rest and "=" not in rest[0] else 8
    overrides = [r for r in rest if "=" in r]
    source, sets, n = f"examples/{case}.toml", [f"controller.kind={kind}", *overrides], int(runs)
    varies = [Vary.parse(v) for v in VARY]
    counts = {"batch": n, "one by one": min(n, sequential)}
    walls: dict[str, list[float]] = {"batch": [], "one by one": []}
    results = {}
    sides = {
        "batch": lambda: batched(source, sets, varies, n),
        "one by one": lambda: one_by_one(source, sets, varies, counts["one by one"], n),
    }
    for name, side in sides.items():
        side()  # warm-up: compile
        for _ in range(3):
            start = time.perf_counter()
            results[name] = side()
            walls[name].append(time.perf_counter() - start)
    rate = {name: counts[name] / float(np.median(w)) for name, w in walls.items()}
    both = counts["one by one"]
    gap = float(np.max(np.abs(np.subtract(results["batch"][:both], results["one by one"]))))
    print(
        f"{case} {kind} {' '.join(overrides)}: batch of {n} runs {n / rate['batch']:.1f} s ({rate['batch']:.1f} "
        f"runs/s); one by one {rate['one by one']:.2f} runs/s over {both} runs ({n / rate['one by one']:.0f} s "
        f"for {n}); ratio {rate['batch'] / rate['one by one']:.1f}; largest MSE difference {gap:.2e}"
    )


if __name__ == "__main__":
    main(*sys.argv[1:])

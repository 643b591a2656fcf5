"""The neural methodology against Kanayama over the same drawn runs (issue 19's study), and each one's wall time.

Usage::

    python benchmarks/batch_study.py [RUNS] [SCENARIO]

Both controllers run the same RUNS draws (``--seed 0``): the start in a box of ±0.1 m, ±0.1 m,
±0.3 rad round the scenario's, and the plant's mass within ±30 % of the controllers' model, as
``cnpc batch SCENARIO --runs RUNS --vary simulation.initial_pose=box:0.1,0.1,0.3 --vary
robot.mass=mismatch:0.3`` draws them.  Each batch runs once to compile and once timed.  Printed, as a
Markdown table: for each controller the runs a second, the fraction of runs whose position MSE x + y is
below the other's (run by run), the divergence rate (position error above 0.1 m after 10 s), and the
median and p95 position MSE.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from cnpc._jax import use_float64
from cnpc.batch import Vary, run_batch

use_float64()  # the script calls cnpc's internals directly (`cnpc._jax`)

VARY = ["simulation.initial_pose=box:0.1,0.1,0.3", "robot.mass=mismatch:0.3"]


def main(runs: str = "1000", scenario: str = "examples/lemniscate.toml") -> None:
    n, varies = int(runs), [Vary.parse(v) for v in VARY]
    mse, diverged, rate = {}, {}, {}
    for kind in ("neural", "kanayama"):
        sets = [f"controller.kind={kind}"]
        run_batch(scenario, varies, min(n, 64), overrides=sets)  # compile
        start = time.perf_counter()
        _, outcomes = run_batch(scenario, varies, n, overrides=sets)
        rate[kind] = n / (time.perf_counter() - start)
        mse[kind] = np.array([o.metrics["mse"]["x"] + o.metrics["mse"]["y"] if o.metrics else np.inf for o in outcomes])
        diverged[kind] = np.mean([o.status != "ok" for o in outcomes])
    print(f"{scenario}, {n} runs, draws: {', '.join(VARY)}\n")
    print("| controller | runs/s | wins | diverged | median MSE x+y | p95 MSE x+y |\n|---|---|---|---|---|---|")
    for kind, other in (("neural", "kanayama"), ("kanayama", "neural")):
        wins = np.mean(mse[kind] < mse[other])
        finite = mse[kind][np.isfinite(mse[kind])]
        print(f"| {kind} | {rate[kind]:.1f} | {wins:.3f} | {diverged[kind]:.3f} | {np.median(finite):.3e} | "
              f"{np.percentile(finite, 95):.3e} |")  # fmt: skip


if __name__ == "__main__":
    main(*sys.argv[1:])

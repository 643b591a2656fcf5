"""The feedforward network's off-line training on each thesis reference, as a user waits for it (issue 18, item 2).

Each round is a new process, as a ``cnpc run`` of a reference whose network is
not cached yet: it imports cnpc, switches the compilation cache on, builds the
default controller on the cached identifier and times the training of the
network (5.6–5.28, both LM stages), then times it once more in the same
process (the training's own arithmetic, nothing left to load).  The first
round of each reference fills the caches of compiled programs and is left out.
Medians over the rounds, seconds.  ``--src`` runs another checkout's sources
(its ``src`` folder) in the same run, for a ratio against an older path::

    python benchmarks/feedforward_training.py [--rounds 5] [--src OTHER/src]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

ONE = """
import json, sys, time
import cnpc
cnpc.use_compilation_cache()
from cnpc._jax import use_float64
use_float64()
from cnpc.pipeline import build_scenario_controller
scenario = cnpc.load_scenario(sys.argv[1], sys.argv[2:])
key, train = build_scenario_controller(scenario).feedforward_job(scenario.reference())
times = []
for _ in range(2):
    start = time.perf_counter()
    train()
    times.append(time.perf_counter() - start)
print(json.dumps(times))
"""


def rounds(case: str, n: int, src: str | None, limited: bool) -> list[list[float]]:
    """``n + 1`` new processes' (first, again) training times on ``case``; the first process's left out."""
    env = dict(os.environ, PYTHONPATH=src) if src else None
    overrides = ["robot.limit_wheel_speed=true"] if limited else []
    out = []
    for _ in range(n + 1):
        done = subprocess.run([sys.executable, "-W", "ignore", "-c", ONE, f"examples/{case}.toml", *overrides],
                              capture_output=True, text=True, check=True, env=env)  # fmt: skip
        out.append(json.loads(done.stdout.strip().splitlines()[-1]))
    return out[1:]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--src", action="append", default=[], help="another checkout's src folder (repeatable)")
    parser.add_argument("--limited", action="store_true", help="under robot.limit_wheel_speed = true")
    args = parser.parse_args()
    print("| sources | reference | new process, s | same process again, s |")
    print("|---|---|---|---|")
    for src in [None, *args.src]:
        for case in ("lemniscate", "circle", "square"):
            times = rounds(case, args.rounds, src, args.limited)
            first = statistics.median(t[0] for t in times)
            again = statistics.median(t[1] for t in times)
            print(f"| {src or 'this checkout'} | {case} | {first:.2f} | {again:.2f} |", flush=True)


if __name__ == "__main__":
    main()

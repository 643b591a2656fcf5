"""Wall time of ``cnpc run`` as a user waits for it, every cache warm: medians of interleaved rounds.

Usage::

    python benchmarks/cli_run.py [--rounds N] [SRC ...] [-- RUN ARGUMENTS ...]
    python benchmarks/cli_run.py /tmp/old/src src         # an older checkout's package beside this one
    python benchmarks/cli_run.py --new-length /tmp/old/src src   # each round a run length not run before
    python benchmarks/cli_run.py --refused /tmp/old/src src -- --set robot.mass=-1   # a refusal's wait

Each SRC is a folder holding the ``cnpc`` package (a checkout's ``src``); the command runs as
``python -m cnpc run --out TMP ARGUMENTS`` with that folder first on ``PYTHONPATH`` (default: the
installed cnpc alone).  One warm-up run per SRC fills the identifier, feedforward and program caches;
then the trees take turns, ``--rounds`` times, so a noisy hour of a shared machine weighs on each alike,
and the median of each tree and its ratio to the first are printed.  The runs keep Python's bytecode
cache as a user's machine does (``PYTHONDONTWRITEBYTECODE`` is dropped from their environment: with it,
every run compiles cnpc's sources again, 0.4 s here).  With ``--new-length`` round r runs
``simulation.samples = 101 + r`` (the warm-up, the scenario's own length), so each round's reference is new
to every cache keyed by it: what a run on a path of a few samples more costs (its feedforward network is
trained in every round, in every tree).  With ``--refused`` the arguments must be refused (status 2): how
long a user waits for the one line that names the problem.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def timed(src: str | None, arguments: list[str], out: Path, status: int = 0) -> float:
    """One ``cnpc run`` from ``src`` (None: the installed package), its wall time in seconds; it must exit
    with ``status``."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    if src is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(Path(src).resolve()), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "cnpc", "run", "--out", str(out), *arguments], env=env,
                          capture_output=True, text=True)  # fmt: skip
    wall = time.perf_counter() - start
    if done.returncode != status:
        raise SystemExit(f"cnpc run {' '.join(arguments)}: status {done.returncode}, not {status}: {done.stderr}")
    return wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=6)
    parser.add_argument("--new-length", action="store_true", help="each round a run length not run before")
    parser.add_argument("--refused", action="store_true", help="the arguments are refused: time the refusal")
    parser.add_argument("trees", nargs="*", metavar="SRC")
    argv = sys.argv[1:]
    split = argv.index("--") if "--" in argv else len(argv)
    args = parser.parse_args(argv[:split])
    arguments = argv[split + 1 :]
    trees = args.trees or [None]
    walls: dict[str | None, list[float]] = {tree: [] for tree in trees}
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out"
        status = 2 if args.refused else 0
        for tree in trees:  # warm-up: caches, and this tree's exported loop
            timed(tree, arguments, out, status)
        for r in range(args.rounds):
            length = ["--set", f"simulation.samples={101 + r}"] if args.new_length else []
            for tree in trees:
                walls[tree].append(timed(tree, [*arguments, *length], out, status))
    first = float(np.median(walls[trees[0]]))
    for tree, values in walls.items():
        median = float(np.median(values))
        rounds = " ".join(f"{v:.2f}" for v in values)
        print(f"{tree or 'installed cnpc'}: median {median:.2f} s ({median / first:.2f}x), rounds {rounds}")


if __name__ == "__main__":
    main()

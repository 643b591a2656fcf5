"""What a new configuration waits for before its first sample: tracing, lowering and XLA's compile of its loop.

Each case runs in a fresh process with the persistent caches of compiled
programs off (``CNPC_JAX_CACHE=0``; the trained identifier and feedforward
networks still come from the cache folder, so run each case once first),
and reads JAX's own monitoring events: the seconds spent tracing, lowering
to StableHLO and in XLA's backend compile, and the run's wall time.  Given
several source trees, the trees take turns, so the ratio is measured in one
sitting::

    python benchmarks/compile_time.py [--rounds 2] [--cases default limited-square] [OLD/src src]

Cases: ``default`` (the default scenario, 20 samples), ``limited-square``
(``neural`` on the exact model under the servos' limit, 20 samples).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from collections import Counter, defaultdict

CASES = {
    "default": {"simulation": {"samples": 20}},
    "limited-square": {
        "robot": {"limit_wheel_speed": True},
        "trajectory": {"kind": "square"},
        "controller": {"kind": "neural", "predictor": "model"},
        "simulation": {"samples": 20},
    },
}
EVENTS = {
    "trace": "/jax/core/compile/jaxpr_trace_duration",
    "lower": "/jax/core/compile/jaxpr_to_mlir_module_duration",
    "compile": "/jax/core/compile/backend_compile_duration",
}


def measure(case: str) -> dict[str, float]:
    """One run of ``case`` in this process: the seconds of each event and the wall time."""
    import jax  # here, so the listener is registered before cnpc compiles anything

    totals: Counter = Counter()
    jax.monitoring.register_event_duration_secs_listener(lambda event, secs, **_: totals.update({event: secs}))
    import cnpc

    start = time.perf_counter()
    cnpc.run(CASES[case])
    wall = time.perf_counter() - start
    return {"wall": wall, **{name: totals[event] for name, event in EVENTS.items()}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("trees", nargs="*", default=[""], help="source folders to put first on PYTHONPATH")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(measure(args.child)))
        return
    results: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for _ in range(args.rounds):
        for case in args.cases:
            for tree in args.trees:
                env = {**os.environ, "CNPC_JAX_CACHE": "0"}
                if tree:
                    env["PYTHONPATH"] = os.pathsep.join(p for p in (tree, env.get("PYTHONPATH", "")) if p)
                out = subprocess.run(
                    [sys.executable, __file__, "--child", case], env=env, capture_output=True, text=True, check=True
                )
                results[(case, tree)].append(json.loads(out.stdout.strip().splitlines()[-1]))
    print("| case | tree | wall s | trace s | lower s | compile s |")
    print("|---|---|---|---|---|---|")
    for (case, tree), runs in results.items():
        cells = [f"{statistics.median(r[k] for r in runs):.1f}" for k in ("wall", "trace", "lower", "compile")]
        print(f"| {case} | {tree or 'installed'} | " + " | ".join(cells) + " |")
    print(f"medians of {args.rounds} rounds")


if __name__ == "__main__":
    main()

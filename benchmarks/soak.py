"""A soak of the learning controllers: each predictive methodology adapting on-line over a long periodic run.

Each of ``neural``, ``pid`` and ``inverse-dynamics`` (N = 5, on-line learning of the identifier and the
feedforward network on, the disturbance on) tracks the lemniscate repeated (period 100 samples) for
``--samples`` samples (10,000 by default: 100 laps, 83 min of robot time).  Checked, and printed as a table:

- every recorded value is finite;
- memory is flat: the resident size at the end within 10 % of that after the first 1,000 samples;
- the step time is flat: the fastest chunk of the compiled loop (`cnpc.simulate.CHUNK` samples) among
  the last 1,000 samples within 1.5 × the fastest among the first 1,000 (after the first 10, which
  compile).  The fastest, not the median: another process on the host only ever adds time to a chunk,
  so a busy spell moved the median of a 200-sample window by more than the bound (0.21 → 0.31 ms in one
  CI run), while a cost the loop itself gains (a growing state, a leak, a recompile every chunk) slows
  every chunk, the fastest with it.  The table gives both.  A timing is the host's as much as the loop's,
  so the test (`tests/test_soak.py`) leaves this bound to the script and checks its cause instead:
- nothing recompiles: no program is lowered after the loop's first chunk (JAX's monitoring events).  The
  loop's program is compiled before its clock starts, so a lowering inside the loop is a retrace every
  chunk, the cost the step-time bound watches for;
- the identifier does not drift: the median on-line one-step error (``identifier_error``) over the last
  1,000 samples within 2 × that over the first 1,000 (after the first 10);
- the tracking stays bounded: the largest position error over the last 1,000 samples below 0.1 m.

Run::

    python benchmarks/soak.py                  # 10,000 samples a methodology, a few minutes each
    python benchmarks/soak.py --samples 2000   # the short version (tests/test_soak.py runs 600)

Exits 1 if a bound fails.
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path

import numpy as np
from jax import monitoring

import cnpc
from cnpc._jax import use_float64

use_float64()  # the script calls cnpc's internals directly (`cnpc._jax`)

KINDS = ("neural", "pid", "inverse-dynamics")
LEMNISCATE = Path(__file__).parents[1] / "examples" / "lemniscate.toml"
WINDOW = 1000
BOUNDS = ("finite", "memory", "step", "recompiles", "identifier", "tracking")
LOWERED = "/jax/core/compile/jaxpr_to_mlir_module_duration"


def rss_mb() -> float:
    """The process's resident size now, MB (Linux's /proc; the peak from getrusage elsewhere)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * resource.getpagesize() / 2**20
    except OSError:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def soak(kind: str, samples: int, window: int = WINDOW) -> dict[str, float | bool]:
    """One methodology's soak: its figures and whether each bound holds (see the module docstring)."""
    overrides = [f"controller.kind={kind}", f"simulation.samples={samples}"]
    scenario = cnpc.load_scenario(LEMNISCATE, overrides)
    marks: dict[str, float] = {}
    lowered: list[str] = []

    def progress(done: int) -> None:
        # The compiled loop reports after each chunk, so the first report at or past the window marks it.
        marks.setdefault("lowered_first", len(lowered))
        if done >= window and "rss_first" not in marks:
            marks["rss_first"] = rss_mb()

    def listen(event: str, duration: float, **kwargs) -> None:
        if event == LOWERED:
            lowered.append(kwargs.get("fun_name", "?"))

    monitoring.register_event_duration_secs_listener(listen)
    try:
        start = time.perf_counter()
        run = cnpc.run(scenario, progress=progress)
        wall = time.perf_counter() - start
    finally:
        monitoring.unregister_event_duration_listener(listen)
    rss_end = rss_mb()
    steps = np.asarray(run.step_seconds)
    seen = np.asarray(run.info.identifier_error)
    error = np.hypot(*(run.reference.pose[:, :2] - run.pose[:, :2]).T)
    finite = all(np.all(np.isfinite(np.asarray(v, dtype=float))) for v in run.info.figures().values())
    finite = finite and np.all(np.isfinite(run.pose)) and np.all(np.isfinite(run.torques))
    first, last = slice(10, window), slice(samples - window, samples)
    figures = {
        "wall_s": wall,
        "rss_first_mb": marks["rss_first"],
        "rss_end_mb": rss_end,
        "step_first_ms": 1e3 * float(np.median(steps[first])),
        "step_last_ms": 1e3 * float(np.median(steps[last])),
        "fastest_first_ms": 1e3 * float(np.min(steps[first])),
        "fastest_last_ms": 1e3 * float(np.min(steps[last])),
        "seen_first_mm": 1e3 * float(np.median(seen[first])),
        "seen_last_mm": 1e3 * float(np.median(seen[last])),
        "late_error_m": float(np.max(error[last])),
        "lowered_in_loop": len(lowered) - int(marks["lowered_first"]),
    }
    checks = {
        "finite": bool(finite),
        "memory": rss_end <= 1.1 * marks["rss_first"],
        "step": figures["fastest_last_ms"] <= 1.5 * figures["fastest_first_ms"],
        "recompiles": figures["lowered_in_loop"] == 0,
        "identifier": figures["seen_last_mm"] <= 2.0 * figures["seen_first_mm"],
        "tracking": figures["late_error_m"] < 0.1,
    }
    return {**figures, **checks}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=10_000)
    parser.add_argument("--kinds", nargs="+", default=list(KINDS), choices=KINDS)
    args = parser.parse_args(argv)
    window = min(WINDOW, args.samples // 3)
    columns = ("wall_s", "rss_first_mb", "rss_end_mb", "step_first_ms", "step_last_ms", "fastest_first_ms",
               "fastest_last_ms", "seen_first_mm", "seen_last_mm", "late_error_m", "lowered_in_loop")  # fmt: skip
    print("| kind | " + " | ".join(columns) + " | bounds |")
    print("|---" * (len(columns) + 2) + "|")
    ok = True
    for kind in args.kinds:
        r = soak(kind, args.samples, window)
        failed = [name for name in BOUNDS if not r[name]]
        ok = ok and not failed
        cells = " | ".join(f"{r[c]:.3g}" for c in columns)
        print(f"| {kind} | {cells} | {'hold' if not failed else 'FAIL: ' + ', '.join(failed)} |", flush=True)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

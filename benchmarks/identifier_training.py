"""The default identifier's training beside Appendix D's per-pattern rule and full-batch LM, with its quality gates.

For each seed, trains the default robot's identifier (the default
``[identifier]``, 6000 samples) by each method in the same process, taking
turns: ``batched`` (the default: ``training = "patterns"``, 16 windows an
update in the parallel stage, every other window an epoch), ``every-window``
(``parallel_stride = 1``, the default before D18c), ``appendix-d``
(``parallel_batch = 1``, one update a pattern in both stages, every window) and ``lm``
(``training = "lm"``); and prints
one row per training:
wall time (compilation included, as a user waits for it), gate retrains,
test one-step MSE (4.10) and the 5-step position error's median and p95 per
speed band, with the gates of issue 8 (≤ 0.3 m/s 1.5 / 3.5 cm, fastest band
4 / 10 cm, one-step 4e-5).  Then the medians per method and their ratio.
Run::

    python benchmarks/identifier_training.py [--seeds 0 1 2 3 4] [--methods batched every-window appendix-d lm]

The first training of each method compiles its stages: with more than one
seed the medians leave the first seed out (compilation apart), so give one
more (``--seeds 9 0 1 2 3 4``, say).
"""

from __future__ import annotations

import argparse
import statistics
import time

from cnpc._jax import use_float64
from cnpc.identify import train
from cnpc.pipeline import identifier_plant
from cnpc.scenario import load_scenario

use_float64()  # the script calls cnpc's internals directly (`cnpc._jax`)

GATES = {"0-0.3": (0.015, 0.035), "1-2": (0.04, 0.10)}
METHODS = {
    "batched": [],
    "every-window": ["identifier.parallel_stride=1"],
    "appendix-d": ["identifier.training=patterns", "identifier.parallel_batch=1", "identifier.parallel_stride=1"],
    "lm": ["identifier.training=lm"],
}
ONE_STEP_GATE = 4e-5


def one(seed: int, method: str) -> dict:
    """Train once; the row's figures and whether every gate holds."""
    scenario = load_scenario(None, METHODS[method])
    start = time.perf_counter()
    ident, report, _ = train(identifier_plant(scenario), scenario.identifier, seed)
    wall = time.perf_counter() - start
    bands = report.test["speed_bands_m_per_s"]
    ok = report.test["mse_one_step"] <= ONE_STEP_GATE and all(
        bands[b]["median"] <= med and bands[b]["p95"] <= p95 for b, (med, p95) in GATES.items()
    )
    return {"seed": seed, "method": method, "wall": wall, "attempts": len(ident.meta["attempts"]),
            "one_step": report.test["mse_one_step"], "bands": bands, "ok": ok}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    args = parser.parse_args()
    print("| seed | training | wall s | trainings | test one-step MSE | ≤ 0.3 m/s median / p95 cm "
          "| 0.3–1 m/s cm | 1–2 m/s cm | gates |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|")
    rows = []
    for seed in args.seeds:
        for method in args.methods:
            row = one(seed, method)
            rows.append(row)
            cells = [f"{100 * row['bands'][b]['median']:.2f} / {100 * row['bands'][b]['p95']:.2f}"
                     for b in ("0-0.3", "0.3-1", "1-2")]  # fmt: skip
            print(f"| {seed} | {method} | {row['wall']:.1f} | {row['attempts']} | {row['one_step']:.2e} | "
                  f"{' | '.join(cells)} | {'hold' if row['ok'] else 'FAIL'} |", flush=True)  # fmt: skip
    warm = [r for r in rows if r["seed"] != args.seeds[0]] or rows  # the first seed's trainings compile
    medians = {m: statistics.median(r["wall"] for r in warm if r["method"] == m) for m in args.methods}
    for method, median in medians.items():
        print(f"median wall time, {method}: {median:.1f} s (seeds {sorted({r['seed'] for r in warm})})")
    for method in medians:
        if method != args.methods[0]:
            print(f"ratio {args.methods[0]} / {method}: {medians[args.methods[0]] / medians[method]:.3f}")


if __name__ == "__main__":
    main()

"""Grid search of the Kanayama gains over the thesis's three case studies.

Scores each (k_x, k_y, k_θ) by the sum over cases and components of
log(MSE / reference MSE), the references being the tuned Kanayama figures of
DESIGN.md, and prints the best few.  The defaults of `cnpc.control.KanayamaSettings`
come from this run::

    python benchmarks/tune_kanayama.py
"""

from __future__ import annotations

import itertools
import math

from cnpc import load_scenario, run
from cnpc._jax import use_float64

use_float64()  # the script calls cnpc's internals directly (`cnpc._jax`)

CASES = {
    "lemniscate": (2.2e-4, 6.0e-4, 4.7e-3),
    "circle": (1.1e-4, 1.1e-3, 6.8e-4),
    "square": (5.8e-4, 1.1e-3, 1.2e-1),
}
GRID = {"kx": (0.6, 1.0, 1.5, 2.0, 3.0), "ky": (5.0, 10.0, 25.0, 50.0, 100.0), "ktheta": (2.0, 4.0, 8.0, 16.0, 32.0)}


def main() -> None:
    scenarios = {case: load_scenario({"trajectory": {"kind": case}}) for case in CASES}
    rows = []
    for kx, ky, kt in itertools.product(*GRID.values()):
        score, figures = 0.0, []
        for case, anchor in CASES.items():
            base = scenarios[case]
            gains = base.controller.model_copy(update={"kx": kx, "ky": ky, "ktheta": kt})
            m = run(base.model_copy(update={"controller": gains})).metrics["mse"]
            values = (m["x"], m["y"], m["theta"])
            if not all(math.isfinite(v) for v in values):
                score = math.inf
                break
            score += sum(math.log(v / a) for v, a in zip(values, anchor, strict=True))
            figures.append(" ".join(f"{v:.1e}" for v in values))
        rows.append((score, kx, ky, kt, figures))
    rows.sort(key=lambda r: r[0])
    print("score   kx    ky     ktheta  | lemniscate (x y θ) | circle | square")
    for score, kx, ky, kt, figures in rows[:8]:
        print(f"{score:6.2f}  {kx:4.1f}  {ky:5.1f}  {kt:5.1f}  | " + " | ".join(figures))


if __name__ == "__main__":
    main()

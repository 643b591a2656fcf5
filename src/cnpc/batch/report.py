"""A batch's results: one row a run (`flat`), ``summary.md`` (`summary`) and the folder (`save_batch`)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from cnpc.batch.draws import Vary
from cnpc.batch.runner import DIVERGED, Outcome
from cnpc.scenario import Scenario


def flat(outcome: Outcome) -> dict[str, Any]:
    """One row of ``runs.parquet``: run, status, error, the drawn values (a pose as three columns) and
    every metric, ``metrics.`` and its nested keys joined by dots (`cnpc.columns.flatten`)."""
    from cnpc.columns import flatten

    row: dict[str, Any] = {"run": outcome.run, "status": outcome.status, "error": outcome.error}
    for key, value in outcome.drawn.items():
        if isinstance(value, tuple):
            row.update({f"{key}.{axis}": v for axis, v in zip(("x", "y", "theta"), value, strict=True)})
        else:
            row[key] = value
    row.update(flatten(outcome.metrics or {}, "metrics."))
    return row


STATUSES = ("ok", "diverged", "failed", "refused")
FIGURES = {
    "MSE x + y (m²)": ("metrics.mse.x", "metrics.mse.y", True),
    "position error after 10 s, max (m)": ("metrics.max_abs_error.position_steady", None, True),
    "peak wheel speed (m/s)": ("metrics.peak.wheel_speed", None, False),
    "RMS v − v_r after 10 s (m/s)": ("metrics.speed_error_rms.linear", None, True),
}
"""The distributions ``plots/distributions.png`` shows: name → (column, column added to it, log scale)."""


def _figure(rows: list[dict[str, Any]], first: str, second: str | None) -> np.ndarray:
    def value(row: dict[str, Any]) -> float:
        a, b = row.get(first), row.get(second) if second else 0.0
        return math.nan if a is None or b is None else a + b

    return np.array([value(r) for r in rows if r["status"] in ("ok", "diverged")], dtype=float)


def summary(name: str, kind: str, rows: list[dict[str, Any]], varies: list[Vary], seed: int) -> str:
    """``summary.md``: the draws, the runs by status, and median, p5 and p95 of every numeric figure."""
    from cnpc.experiments import fmt, markdown

    n = len(rows)
    counts = {s: sum(r["status"] == s for r in rows) for s in STATUSES}
    lines = [f"# cnpc batch: {name} ({kind}), {n} runs, seed {seed}", ""]
    lines += [f"- `{v.key}` = `{v.kind}:{','.join(str(x) for x in v.values)}`" for v in varies] or ["- nothing drawn"]
    lines += ["", "| status | runs | fraction |", "|---|---|---|"]
    lines += [f"| {s} | {c} | {c / n:.3f} |" for s, c in counts.items()]
    lines += ["", f"diverged: the largest position error after t = 10 s above {DIVERGED} m.", ""]
    ran = [r for r in rows if r["status"] in ("ok", "diverged")]
    cells = []
    for key in dict.fromkeys(k for r in ran for k in r):
        values = [r.get(key) for r in ran]
        numbers = [float(v) for v in values if isinstance(v, (int, float)) and not isinstance(v, bool)]
        if key == "run" or not numbers or len(numbers) < len([v for v in values if v is not None]):
            continue  # the run's number, text, lists
        if min(numbers) == max(numbers) and len(numbers) > 1:
            continue  # the same in every run (the sample time, K)
        p5, p50, p95 = np.percentile(numbers, [5, 50, 95])
        figures = [fmt(float(q), 3) for q in (p50, p5, p95)]
        cells.append([key.removeprefix("metrics."), *figures, str(len(numbers))])
    table = markdown(["figure", "median", "p5", "p95", "runs"], cells, f"the {len(ran)} runs that ran")
    return "\n".join(lines) + "\n" + table.replace("# the", "## the", 1)


def save_batch(directory: str | Path, base: Scenario, outcomes: list[Outcome], varies: list[Vary], seed: int) -> Path:
    """Write a batch's folder, all or nothing: ``runs.parquet`` and ``runs.json`` (one row a run, `flat`),
    ``summary.md``, ``scenario.toml`` (the scenario without draws) and ``plots/``: the distributions of
    `FIGURES` and the paths of the median and the worst run (by MSE x + y)."""
    from cnpc.columns import write_parquet
    from cnpc.folders import write_atomically
    from cnpc.output import strict_json
    from cnpc.plots import plot_batch_paths, plot_distributions
    from cnpc.scenario import dump_scenario

    rows = [flat(o) for o in outcomes]
    text = summary(base.name, base.controller.kind, rows, varies, seed)
    ran = [o for o in outcomes if o.metrics is not None]
    order = sorted(ran, key=lambda o: o.metrics["mse"]["x"] + o.metrics["mse"]["y"])
    chosen = {f"median (run {o.run})": o.pose for o in order[len(order) // 2 : len(order) // 2 + 1]}
    chosen.update({f"worst (run {o.run})": o.pose for o in order[-1:] if len(order) > 1})
    record = {"runs": len(outcomes), "seed": seed, "vary": [f"{v.key}={v.kind}:{v.values}" for v in varies]}

    def fill(tmp: Path) -> None:
        write_parquet(rows, tmp / "runs.parquet")
        (tmp / "runs.json").write_text(strict_json(rows))
        (tmp / "summary.md").write_text(text)
        (tmp / "scenario.toml").write_text(dump_scenario(base))
        (tmp / "batch.json").write_text(strict_json(record))
        plots = tmp / "plots"
        plots.mkdir()
        figures = {name: (_figure(rows, a, b), log) for name, (a, b, log) in FIGURES.items()}
        plot_distributions(figures, f"{base.name}: {len(outcomes)} runs", plots / "distributions.png")
        plot_batch_paths(base.reference().pose, chosen, base.obstacle_shapes(), f"{base.name}: runs",
                         plots / "paths.png")  # fmt: skip

    return write_atomically(directory, fill, "batch", {"name": base.name, "scenario_sha256": None})

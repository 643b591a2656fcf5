"""`cnpc reproduce`: the thesis's tables and figures of chapters 5 and 6, twice, beside the thesis's numbers.

Every table is run in two set-ups:

``faithful``
    The thesis as written (docs/thesis.md, *The faithful set-up*): (5.37)
    with the case's Q and R = 1, one fixed gradient step a sample, the
    one-step Jacobians, the feedforward network adapted from the error
    between the measured and the identified pose, the PID's own wheel mixing
    and per-step gains, the placement at ξ = 0.2, ω_n = 5 rad/s, σ = 10 with
    per-step corrections; for
    chapter 6 the thesis's
    growth (0.06, 0.07 m) with no margin, rounding or lead.
``defaults``
    The working defaults, what ``cnpc run`` uses.

The tables (``--only`` picks some):

``5.1-5.3``
    MSE of x, y, θ for the three methodologies at N = 1 and 5 on the
    lemniscate, circle and square, disturbance on (Tables 5.1–5.3; the
    thesis gives N = 5).
``6.1-6.3``
    The spline's and the swarm's detour round the thesis's obstacle on each
    case: D, speed, T and the MSE over the detour's window, tracked by the
    neural methodology at N = 5 (Tables 6.1–6.3).
``fig5.8``
    The neural methodology at N = 1 on the lemniscate over a range of Q / R
    (Fig. 5.8; the thesis finds Q = 0.01, R = 1 best).
``fig5.11``
    The neural methodology on the lemniscate for N = 1 … 10, with the step
    time (Fig. 5.11; the thesis finds N = 5 best).

The runs go through `cnpc.experiments.run_jobs` (the process pool of
``compare``); a run that fails is a row saying so.  The module imports
`cnpc.experiments` (and so JAX) only when it runs, so that the command line
can name the tables without it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

Job = dict[str, Any]

TABLES = ("5.1-5.3", "6.1-6.3", "fig5.8", "fig5.11")
SETUPS = ("faithful", "defaults")
METHODOLOGIES = ("neural", "pid", "inverse-dynamics")

FAITHFUL_COMMON = {"cost": "thesis", "optimiser": "thesis", "gradient": "thesis", "feedforward": {"online": "thesis"}}
FAITHFUL = {
    "neural": FAITHFUL_COMMON,
    "pid": {**FAITHFUL_COMMON, "mixing": "thesis", "tuning": "per-step"},
    "inverse-dynamics": {**FAITHFUL_COMMON, "gains": "placement", "tuning": "per-step"},
}
"""The controller keys of the faithful set-up, by methodology (docs/thesis.md, *The faithful set-up*)."""

FAITHFUL_PLANNER = {"growth": [0.06, 0.07], "margin": 0.0, "rounding": 0.0, "lead": 0}
OBSTACLES = {"lemniscate": (1.2965, 0.998), "circle": (0.0, 1.0), "square": (0.5, 0.0)}
"""The obstacle's centre on each case (§6.3; every obstacle 0.18 m × 0.16 m)."""

THESIS_DETOURS = {
    ("lemniscate", "spline"): (0.3007, 0.08591, 3.5, 1.77e-4, 5.1e-5, 1.39e-3),
    ("lemniscate", "pso"): (0.2930, 0.08378, 3.5, 9.2e-5, 6.85e-8, 1.21e-4),
    ("circle", "spline"): (0.5250, 0.150, 3.5, 7.7e-3, 8.3e-3, 6.94e-2),
    ("circle", "pso"): (0.4983, 0.1423, 3.5, 8.7e-4, 2.4e-4, 2.33e-3),
    ("square", "spline"): (0.536, 0.153, 3.5, 9.7e-3, 8.9e-3, 7.89e-2),
    ("square", "pso"): (0.5144, 0.1469, 3.5, 4.6e-4, 1.7e-4, 2.56e-3),
}
"""Tables 6.1–6.3: distance D (m), speed (m/s), time T (s), MSE x, y, θ over the detour's window."""

Q_R = ((0.001, 1.0), (0.005, 1.0), (0.01, 1.0), (0.05, 1.0), (0.1, 1.0), (0.05, 10.0))
"""The (Q, R) of the Fig. 5.8 sweep in the thesis's units; the working defaults' are these × 100 (Q = 1 ↔ 0.01)."""


def _controller(kind: str, setup: str, **extra: Any) -> dict[str, Any]:
    return {"kind": kind, **(FAITHFUL[kind] if setup == "faithful" else {}), **extra}


def _job(table: str, setup: str, case: str, controller: dict[str, Any], **scenario: Any) -> Job:
    body = {"name": case, "trajectory": {"kind": case}, "controller": controller, **scenario}
    method = scenario.get("planner", {}).get("method")
    return {"scenario": body, "table": table, "setup": setup, "case": case, "controller": controller, "method": method}


def jobs(only: tuple[str, ...] = TABLES) -> list[Job]:
    """The runs of the tables named in ``only`` (each one of `TABLES`), both set-ups."""
    from cnpc.experiments import CASES

    out: list[Job] = []
    for setup in SETUPS:
        if "5.1-5.3" in only:
            for case in CASES:
                for kind in METHODOLOGIES:
                    for n in (1, 5):
                        out.append(_job("5.1-5.3", setup, case, _controller(kind, setup, horizon=n)))
        if "6.1-6.3" in only:
            planner = FAITHFUL_PLANNER if setup == "faithful" else {}
            for case in CASES:
                for method in ("spline", "pso"):
                    obstacle = [{"center": list(OBSTACLES[case]), "size": [0.18, 0.16]}]
                    settings = {"obstacles": obstacle, "planner": {**planner, "method": method}}
                    out.append(_job("6.1-6.3", setup, case, _controller("neural", setup), **settings))
        if "fig5.8" in only:
            for q, r in Q_R:
                scale = 1.0 if setup == "faithful" else 100.0
                controller = _controller("neural", setup, horizon=1, q=q * scale, r=r)
                point = {"Q / R": f"{q * scale:g} / {r:g}", "set-up": setup}  # the sweep table's columns
                out.append({**_job("fig5.8", setup, "lemniscate", controller), "point": point})
        if "fig5.11" in only:
            for n in range(1, 11):
                job = _job("fig5.11", setup, "lemniscate", _controller("neural", setup, horizon=n))
                out.append({**job, "point": {"N": str(n), "set-up": setup}})
    return out


def _ratio(ours: float | None, thesis: float) -> str:
    return "–" if ours is None or not math.isfinite(ours) else f"{ours / thesis:.2g}"


def _mse(m: dict[str, Any]) -> tuple[float | None, float | None, float | None]:
    return m["mse"]["x"], m["mse"]["y"], m["mse"]["theta"]


def _failed(row: dict[str, Any], width: int) -> list[str]:
    return [f"failed: {row['error']}"] + [""] * (width - 1)


def _table_5(rows: list[dict]) -> tuple[list[str], list[list[str]]]:
    from cnpc.experiments import THESIS_TABLES, fmt

    header = ["case", "methodology", "N", "set-up", "MSE x", "MSE y", "MSE θ", "thesis x / y / θ (N = 5)",
              "ours / thesis x / y / θ", "max pos. error t ≥ 10 s (m)", "peak wheel (m/s)"]  # fmt: skip
    cells = []
    for row in rows:
        job = row["job"]
        kind, n = job["controller"]["kind"], job["controller"]["horizon"]
        head = [job["case"], kind, str(n), job["setup"]]
        if "error" in row:
            cells.append(head + _failed(row, len(header) - 4))
            continue
        m = row["metrics"]
        ours = _mse(m)
        thesis = THESIS_TABLES[(job["case"], kind)] if n == 5 else None
        steady = m["max_abs_error"].get("position_steady")
        cells.append(
            head
            + [fmt(v) for v in ours]
            + [
                " / ".join(f"{v:.2e}" for v in thesis) if thesis else "",
                " / ".join(_ratio(o, t) for o, t in zip(ours, thesis, strict=True)) if thesis else "",
                "–" if steady is None else f"{steady:.3f}",
                f"{m['peak']['wheel_speed']:.3f}",
            ]
        )
    return header, cells


def _table_6(rows: list[dict]) -> tuple[list[str], list[list[str]]]:
    from cnpc.experiments import fmt

    header = ["case", "method", "set-up", "D (m)", "speed (m/s)", "T (s)", "window MSE x / y / θ",
              "thesis D / speed / T", "thesis MSE x / y / θ", "D ours / thesis", "collisions"]  # fmt: skip
    cells = []
    for row in rows:
        job = row["job"]
        head = [job["case"], job["method"], job["setup"]]
        thesis = THESIS_DETOURS[(job["case"], job["method"])]
        if "error" in row:
            cells.append(head + _failed(row, len(header) - 3))
            continue
        m = row["metrics"]
        detours = m.get("replans") or []
        if not detours:
            cells.append(head + ["no detour"] + [""] * (len(header) - 4))
            continue
        d = detours[0]
        window = d["window_mse"]
        cells.append(
            head
            + [
                f"{d['distance']:.4f}",
                f"{d['speed']:.4f}",
                f"{d['samples'] * m['sample_time']:.1f}" if "sample_time" in m else str(d["samples"]),
                " / ".join(fmt(window[k]) for k in ("x", "y", "theta")),
                f"{thesis[0]} / {thesis[1]} / {thesis[2]}",
                " / ".join(f"{v:.2e}" for v in thesis[3:]),
                _ratio(d["distance"], thesis[0]),
                str(m["obstacles"]["collisions"]),
            ]
        )
    return header, cells


NOTES = {
    "5.1-5.3": "Tables 5.1-5.3: MSE over k >= 1, disturbance on, the thesis's initial poses; the thesis gives N = 5.",
    "6.1-6.3": "Tables 6.1-6.3: the first detour on each case, tracked by the neural methodology (N = 5); "
    "T = phi x Ts, phi the detour's sample intervals (docs/thesis.md S5); the window MSE is over its samples.",
    "fig5.8": "Fig. 5.8: neural, N = 1, lemniscate; Q / R in the thesis's units (the working defaults' scaled "
    "cost is run at 100 x Q, its Q = 1 being the thesis's 0.01). The thesis finds Q = 0.01, R = 1 best.",
    "fig5.11": "Fig. 5.11: neural on the lemniscate, N = 1 ... 10. The thesis finds N = 5 best "
    "(N = 6 and 7 as good, and slower).",
}
TITLES = {"5.1-5.3": "Tables 5.1-5.3", "6.1-6.3": "Tables 6.1-6.3", "fig5.8": "Fig. 5.8", "fig5.11": "Fig. 5.11"}


def report(rows: list[dict]) -> str:
    """``reproduce.md``: every table run, with the thesis's values beside ours."""
    from cnpc.experiments import markdown, sweep_cells

    parts = ["# cnpc reproduce\n", "Set-ups: `faithful` is the thesis as written (docs/thesis.md, *The faithful "
             "set-up*); `defaults` the working defaults.\n"]  # fmt: skip
    for table in TABLES:
        mine = [row for row in rows if row["job"]["table"] == table]
        if not mine:
            continue
        if table == "5.1-5.3":
            header, cells = _table_5(mine)
        elif table == "6.1-6.3":
            header, cells = _table_6(mine)
        else:
            header, cells = sweep_cells(mine, ["Q / R" if table == "fig5.8" else "N", "set-up"])
        parts.append(markdown(header, cells, TITLES[table]).replace("# ", "## ", 1) + "\n" + NOTES[table] + "\n")
    return "\n".join(parts)


def figures(rows: list[dict]) -> dict[str, Callable[[Path], None]]:
    """The PNG figures of the sweeps (``fig5.8.png``, ``fig5.11.png``): MSE and step time, a line a set-up."""
    from cnpc.plots import plot_sweep

    out: dict[str, Callable[[Path], None]] = {}
    for table, label in (("fig5.8", "Q in the thesis's units (R = 1)"), ("fig5.11", "N")):
        series: dict[str, tuple[list, list, list]] = {}
        for row in rows:
            c = row["job"]["controller"]
            if row["job"]["table"] != table or "error" in row or c.get("r", 1.0) != 1.0:
                continue
            x = c["horizon"] if table == "fig5.11" else c["q"] / (1.0 if row["job"]["setup"] == "faithful" else 100.0)
            xs, mse, ms = series.setdefault(row["job"]["setup"], ([], [], []))
            xs.append(x)
            mse.append(row["metrics"]["mse"]["x"] + row["metrics"]["mse"]["y"])
            ms.append(row["metrics"]["compute"]["step_ms_median"])
        if series:
            out[table] = lambda path, s=series, lab=label: plot_sweep(lab, s, path)
    return out


def save(directory: str | Path, rows: list[dict], text: str) -> Path:
    """Write ``DIR/reproduce.json``, ``reproduce.md`` and the figures, all or nothing (`experiments.save`)."""
    from cnpc.experiments import save as save_experiment

    return save_experiment(directory, "reproduce", rows, text, figures(rows))

"""Many runs at once: `compare` (scenarios × controllers, Tables 5.1–5.3) and `sweep` (a grid over any keys).

A job is a scenario (plain data) and its ``--set`` overrides; jobs run in a
process pool (one worker a core), each in its own process, and a job that
fails is reported as a row with its one-line error, never stopping the
others.  Before the pool starts, every identifier the jobs need is trained
(or found) once in the parent, so workers only read the cache.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

from cnpc._jax import float64
from cnpc.control.registry import KINDS, needs_identifier
from cnpc.errors import CnpcError, ScenarioError, one_line
from cnpc.identify import load_or_train

THESIS_TABLES = {
    ("lemniscate", "neural"): (1.8e-4, 8.1e-4, 5.23e-3),
    ("lemniscate", "pid"): (1.7e-4, 6.8e-4, 2.32e-3),
    ("lemniscate", "inverse-dynamics"): (1.5e-4, 6.1e-4, 1.25e-3),
    ("circle", "neural"): (8.89e-4, 2.11e-4, 2.48e-3),
    ("circle", "pid"): (2.84e-4, 2.01e-4, 1.30e-3),
    ("circle", "inverse-dynamics"): (6.53e-4, 2.09e-4, 1.69e-3),
    ("square", "neural"): (4.33e-4, 2.15e-4, 9.61e-3),
    ("square", "pid"): (8.71e-4, 2.55e-4, 9.14e-3),
    ("square", "inverse-dynamics"): (2.40e-4, 2.09e-4, 7.45e-3),
}
"""MSE x, y, θ at N = 5 with the disturbance (Tables 5.1–5.3)."""

CASES = ("lemniscate", "circle", "square")
Job = dict[str, Any]


def thesis_jobs() -> list[Job]:
    """The built-in set: the three cases × every registered controller, N = 1 and 5 where it has a horizon."""
    jobs = []
    for case in CASES:
        for kind, registered in KINDS.items():
            horizons = (1, 5) if "horizon" in registered.settings.model_fields else (None,)
            for n in horizons:
                controller = {"kind": kind} if n is None else {"kind": kind, "horizon": n}
                jobs.append({"scenario": {"name": case, "trajectory": {"kind": case}, "controller": controller}})
    return jobs


def spec_jobs(path: str | Path) -> list[Job]:
    """The jobs of a compare file: ``scenarios`` (paths, relative to the file), ``controllers`` (tables), ``set``.

    Raises
    ------
    ScenarioError
        One line naming the file and the problem.
    """
    from cnpc.scenario import read_toml

    p = Path(path)
    spec = read_toml(p)  # the scenario files' reader: size bound, byte-order mark, one-line errors
    unknown = set(spec) - {"scenarios", "controllers", "set"}
    if unknown:
        raise ScenarioError(f"{p}: unknown key {sorted(unknown)[0]!r} (expected scenarios, controllers, set)")
    scenarios, controllers, overrides = spec.get("scenarios"), spec.get("controllers", []), spec.get("set", [])
    if not isinstance(scenarios, list) or not scenarios or not all(isinstance(s, str) for s in scenarios):
        raise ScenarioError(f"{p}: scenarios must be a non-empty list of scenario file paths")
    if not isinstance(controllers, list) or not all(isinstance(c, dict) for c in controllers):
        raise ScenarioError(f"{p}: controllers must be an array of tables ([[controllers]])")
    if not isinstance(overrides, list) or not all(isinstance(o, str) for o in overrides):
        raise ScenarioError(f"{p}: set must be a list of KEY=VALUE strings")
    if len(scenarios) * max(len(controllers), 1) > 10_000:
        raise ScenarioError(f"{p}: more than 10000 runs")
    jobs = []
    for name in scenarios:
        source = (p.parent / name).resolve()
        for controller in controllers or [None]:
            extra = [] if controller is None else [f"controller={_inline_value(controller)}"]
            jobs.append({"scenario": str(source), "set": [*overrides, *extra]})
    return jobs


def sweep_jobs(scenario: str | Path | None, grid: dict[str, list[str]], overrides: list[str]) -> list[Job]:
    """The cartesian product of ``grid`` (key → values, as ``--set`` writes them) on one scenario."""
    keys = list(grid)
    jobs = []
    for values in itertools.product(*(grid[k] for k in keys)):
        point = dict(zip(keys, values, strict=True))
        jobs.append(
            {
                "scenario": str(scenario) if scenario else None,
                "set": [*overrides, *(f"{k}={v}" for k, v in point.items())],
                "point": point,
            }
        )
    return jobs


def _inline_value(value: Any) -> str:
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {_inline_value(v)}" for k, v in value.items()) + "}"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list):
        return "[" + ", ".join(_inline_value(v) for v in value) + "]"
    return repr(value)


@float64
def run_job(job: Job) -> dict[str, Any]:
    """One job, in whatever process: its row (scenario name, controller settings, metrics) or its error."""
    from cnpc.pipeline import run
    from cnpc.scenario import load_scenario

    row: dict[str, Any] = {"job": {k: v for k, v in job.items() if k != "scenario" or isinstance(v, str)}}
    try:
        scenario = load_scenario(job["scenario"], job.get("set", []))
        row.update(scenario=scenario.name, controller=scenario.controller.model_dump(mode="json"))
        row["settings"] = scenario.resolved()
        row["metrics"] = run(scenario).metrics
    except CnpcError as exc:
        row["error"] = str(exc)
    except Exception as exc:  # a failed run is a row of the table, never the end of the others
        row["error"] = one_line(exc)
    return row


def prepare(jobs: list[Job]) -> None:
    """Train (or find) every identifier the jobs need, once, before the pool reads the cache."""
    from cnpc.pipeline import identifier_plant
    from cnpc.scenario import load_scenario

    seen = set()
    for job in jobs:
        try:
            scenario = load_scenario(job["scenario"], job.get("set", []))
        except CnpcError:
            continue  # reported by the job itself
        if not needs_identifier(scenario.controller):
            continue
        plant = identifier_plant(scenario)
        key = (plant.robot, plant.disturbance, plant.sample_time, scenario.identifier, scenario.simulation.seed)
        if key not in seen:
            seen.add(key)
            load_or_train(plant, scenario.identifier, scenario.simulation.seed)


def columns(row: dict[str, Any]) -> dict[str, Any]:
    """One run's row of ``{kind}.parquet``: the scenario's name, the error (None when it ran), the sweep's
    grid point (``point.KEY``), the ``--set`` overrides, every key of the resolved scenario
    (``scenario.robot.mass``) and every metric (``metrics.mse.x``), as `cnpc.columns.flatten` joins them."""
    from cnpc.columns import flatten

    job = row.get("job", {})
    out = {"scenario": row.get("scenario"), "error": row.get("error"), "set": job.get("set", [])}
    out.update(flatten(job.get("point", {}), "point."))
    out.update(flatten(row.get("settings", {}), "scenario."))
    out.update(flatten(row.get("metrics", {}), "metrics."))
    return out


def save(
    directory: str | Path, kind: str, rows: list[dict], text: str, figures: dict[str, Callable[[Path], None]]
) -> Path:
    """Write ``DIR/{kind}.json`` (one object a run), ``DIR/{kind}.parquet`` (one row a run, `columns`),
    ``DIR/{kind}.md`` and ``DIR/{name}.png`` for each of ``figures`` (name → a function drawing to a
    path), all or nothing."""
    from cnpc.columns import write_parquet
    from cnpc.folders import write_atomically
    from cnpc.output import strict_json

    data = strict_json(rows)

    def fill(tmp: Path) -> None:
        (tmp / f"{kind}.json").write_text(data)
        write_parquet([columns(row) for row in rows], tmp / f"{kind}.parquet")
        (tmp / f"{kind}.md").write_text(text)
        for name, draw in figures.items():
            draw(tmp / f"{name}.png")

    return write_atomically(directory, fill, kind, {"name": kind, "scenario_sha256": None})


def run_jobs(
    jobs: list[Job], workers: int | None = None, done: Callable[[int], None] | None = None, ray: str | None = None
) -> list[dict]:
    """Every job in a process pool of ``workers`` (default: one a core), or as Ray tasks when ``ray`` is
    given (``""``: a local Ray with this machine's cores, else a cluster's address); `cnpc.cluster.run_tasks`.
    Rows in the jobs' order."""
    from cnpc.cluster import run_tasks

    rows: list[dict | None] = [None] * len(jobs)
    for count, (i, row) in enumerate(run_tasks([(run_job, (job,)) for job in jobs], workers, ray), start=1):
        rows[i] = row
        if done is not None:
            done(count)
    return [row for row in rows if row is not None]


def fmt(value: Any, digits: int = 2) -> str:
    """A table cell: ``digits`` of scientific notation, ``–`` for None or a non-finite float."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    return f"{value:.{digits}e}" if isinstance(value, float) else str(value)


def _label(controller: dict[str, Any]) -> str:
    """``kind N=n (key=value, ...)``: the settings that differ from the kind's defaults."""
    kind, n = controller["kind"], controller.get("horizon")
    registered = KINDS.get(kind)
    defaults = registered.settings().model_dump(mode="json") if registered is not None else {}
    extras = []
    for key, value in controller.items():
        default = defaults.get(key)
        if key in ("kind", "horizon") or value == default:
            continue
        if isinstance(value, dict) and isinstance(default, dict):
            extras += [f"{key}.{k}={v}" for k, v in value.items() if v != default.get(k)]
        else:
            extras.append(f"{key}={value}")
    return kind + (f" N={n}" if n is not None else "") + (f" ({', '.join(extras)})" if extras else "")


COLUMNS = [
    "scenario",
    "controller",
    "MSE x",
    "MSE y",
    "MSE θ",
    "thesis x / y / θ",
    "mse_all x+y",
    "mse_steady x+y",
    "max pos. error t ≥ 10 s (m)",
    "peak v (m/s)",
    "RMS v−v_r / ω−ω_r",
    "ringing Δ²v / Δ²ω / rev.",
    "peak wheel (m/s)",
    "step ms",
]


def table_rows(rows: list[dict]) -> list[list[str]]:
    """The compare table's cells, one list a run (failed runs keep their error)."""
    out = []
    for row in rows:
        name = row.get("scenario", str(row["job"].get("scenario")))
        label = _label(row["controller"]) if "controller" in row else "?"
        if "error" in row:
            out.append([name, label, f"failed: {row['error']}"] + [""] * (len(COLUMNS) - 3))
            continue
        m = row["metrics"]
        thesis = THESIS_TABLES.get((name, row["controller"]["kind"]))
        horizon_ok = row["controller"].get("horizon") == 5
        ser = m["speed_error_rms"]
        out.append(
            [
                name,
                label,
                fmt(m["mse"]["x"]),
                fmt(m["mse"]["y"]),
                fmt(m["mse"]["theta"]),
                " / ".join(f"{v:.2e}" for v in thesis) if thesis and horizon_ok else "",
                fmt(_sum(m["mse_all"])),
                fmt(_sum(m["mse_steady"])),
                _metres(m["max_abs_error"].get("position_steady")),
                f"{m['peak']['linear_speed']:.2f}",
                f"{fmt(ser['linear'], 3)} / {fmt(ser['angular'], 3)}" if ser["linear"] is not None else "–",
                _ringing(m.get("ringing")),
                f"{m['peak']['wheel_speed']:.3f}",
                f"{m['compute']['step_ms_median']:.2f}",
            ]
        )
    return out


def _ringing(ring: dict[str, Any] | None) -> str:
    if not ring or ring.get("linear") is None:
        return "–"
    return f"{fmt(ring['linear'], 3)} / {fmt(ring['angular'], 3)} / {ring['reversals']}"


def _metres(value: float | None) -> str:
    return "–" if value is None else f"{value:.3f}"


def _sum(d: dict[str, Any]) -> float | None:
    return None if d["x"] is None else d["x"] + d["y"]


def markdown(header: list[str], cells: list[list[str]], title: str) -> str:
    """A Markdown table."""
    lines = [f"# {title}", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(c.replace("|", "\\|") for c in row) + " |" for row in cells]
    return "\n".join(lines) + "\n"


def sweep_cells(rows: list[dict], keys: list[str]) -> tuple[list[str], list[list[str]]]:
    """The sweep table: the grid point, MSE x, y, θ, RMS v − v_r and the step time."""
    header = [*keys, "MSE x", "MSE y", "MSE θ", "RMS v−v_r", "step ms"]
    cells = []
    for row in rows:
        point = [row["job"]["point"][k] for k in keys]
        if "error" in row:
            cells.append([*point, f"failed: {row['error']}", "", "", "", ""])
            continue
        m = row["metrics"]
        ser = m["speed_error_rms"]["linear"]
        cells.append(
            [
                *point,
                fmt(m["mse"]["x"]),
                fmt(m["mse"]["y"]),
                fmt(m["mse"]["theta"]),
                fmt(ser, 3),
                f"{m['compute']['step_ms_median']:.2f}",
            ]
        )
    return header, cells


def sweep_figure(rows: list[dict], keys: list[str]) -> Callable[[Path], None]:
    """The sweep's plot: MSE x + y and step time against the first key, a line per value of the others."""

    def number(text: str) -> float | str:
        try:
            return float(text)
        except ValueError:
            return text

    series: dict[str, tuple[list, list, list]] = {}
    for row in rows:
        if "error" in row:
            continue
        point = row["job"]["point"]
        label = ", ".join(f"{k}={point[k]}" for k in keys[1:]) or "runs"
        x, mse, ms = series.setdefault(label, ([], [], []))
        x.append(number(point[keys[0]]))
        mse.append(row["metrics"]["mse"]["x"] + row["metrics"]["mse"]["y"])
        ms.append(row["metrics"]["compute"]["step_ms_median"])

    def draw(path: Path) -> None:
        from cnpc.plots import plot_sweep

        plot_sweep(keys[0], series, path)

    return draw

"""Results folders: their format, written (through `cnpc.folders`) and read back.

A run's folder holds ``metrics.json``, ``trajectory.csv`` (the columns of
`CSV_COLUMNS`), ``scenario.toml`` (the fully resolved scenario, to repeat the
run exactly) and ``plots/*.png``; an identifier's folder holds
``identifier.npz``, ``identify.json``, ``scenario.toml`` and ``plots/``; both
carry the manifest of `cnpc.folders`.  This module is the one place that
names these files.  JSON is written strictly: a NaN or an infinity is refused
with the key that holds it, and nothing is written.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import tomli_w
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from cnpc.errors import OutputError
from cnpc.folders import MAX_READ_BYTES, identity, write_atomically
from cnpc.metrics import compute_metrics
from cnpc.settings import first_problem, non_finite_key

if TYPE_CHECKING:
    from cnpc.cognition.planner import PlanResult
    from cnpc.geometry import Obstacle
    from cnpc.identify import Identifier, Patterns, TrainingReport
    from cnpc.record import Record

METRICS = "metrics.json"
TRAJECTORY = "trajectory.csv"
SCENARIO = "scenario.toml"
PLOTS = "plots"
IDENTIFIER = "identifier.npz"
IDENTIFY = "identify.json"
PLAN = "plan.json"

CSV_COLUMNS = (
    "t,x_r,y_r,theta_r,v_r,w_r,x,y,theta,torque_right,torque_left,"
    "wheel_speed_right,wheel_speed_left,linear_speed,angular_speed"
).split(",")


# ---------------------------------------------------------------- the format of a run folder


def trajectory_table(result: Record) -> np.ndarray:
    """The record as one (K, 15) array in the order of `CSV_COLUMNS`."""
    ref = result.reference
    return np.column_stack(
        [ref.t, ref.pose, ref.v, ref.w, result.pose, result.torques, result.wheel_speeds, result.speeds]
    )


def trajectory_csv(result: Record) -> str:
    """``trajectory.csv``: a header row of `CSV_COLUMNS`, then one row per sample (10 significant digits)."""
    rows = "\n".join(",".join(f"{v:.10g}" for v in row) for row in trajectory_table(result))
    return ",".join(CSV_COLUMNS) + "\n" + rows + "\n"


def read_trajectory(run_dir: str | Path) -> np.ndarray:
    """The (K, 15) table of a run folder's ``trajectory.csv``, or `OutputError` naming what is wrong."""
    csv = Path(run_dir) / TRAJECTORY
    text = _read_text(csv)
    lines = text.splitlines()
    if not lines or lines[0].split(",") != CSV_COLUMNS:
        raise OutputError(f"{csv}: not a cnpc trajectory (unexpected columns)")
    try:
        rows = [[float(v) for v in line.split(",")] for line in lines[1:] if line.strip()]
    except ValueError:
        raise OutputError(f"{csv}: not a cnpc trajectory (a value is not a number)") from None
    if not rows or any(len(row) != len(CSV_COLUMNS) for row in rows):
        raise OutputError(f"{csv}: not a cnpc trajectory (a row has the wrong number of values)")
    table = np.array(rows)
    if not np.all(np.isfinite(table)):
        raise OutputError(f"{csv}: not a cnpc trajectory (a value is not finite)")
    return table


def wheel_speed_columns(table: np.ndarray) -> np.ndarray:
    """The wheel speeds ``[v_R, v_L]`` (K, 2), m/s, of a `read_trajectory` table."""
    return table[:, [CSV_COLUMNS.index("wheel_speed_right"), CSV_COLUMNS.index("wheel_speed_left")]]


def strict_json(data: Any) -> str:
    """``data`` as strict JSON text (no NaN or infinity), or `OutputError` naming the first bad key."""
    bad = non_finite_key(data)
    if bad is not None:
        raise OutputError(f"the results are not finite ({bad or 'value'} = {_at(data, bad)}); nothing was written")
    return json.dumps(data, indent=2, allow_nan=False) + "\n"


def _at(data: Any, path: str) -> Any:
    for key in path.split(".") if path else []:
        data = data[int(key)] if isinstance(data, (list, tuple)) else data[key]
    return data


# ---------------------------------------------------------------- writing and reading


def save_run(result: Record, directory: str | Path, metrics: dict[str, Any] | None = None) -> Path:
    """Write a run's metrics, trajectory, resolved scenario and plots to ``directory``.

    Parameters
    ----------
    result : Record
    directory : path
        The results folder to create, or to replace if cnpc wrote it (see the
        module docstring).
    metrics : dict, optional
        The record's `cnpc.metrics.compute_metrics`, when already computed.

    Returns
    -------
    pathlib.Path
        The folder written.
    """
    from cnpc.plots import plot_run  # matplotlib only when a figure is drawn

    texts = {METRICS: strict_json(metrics if metrics is not None else compute_metrics(result)),
             TRAJECTORY: trajectory_csv(result)}  # fmt: skip
    return _write_folder(
        directory, "run", result.scenario, result.reference.name, texts, lambda tmp: plot_run(result, tmp / PLOTS)
    )


def _write_folder(
    directory: str | Path,
    kind: str,
    scenario: dict[str, Any] | None,
    default_name: str,
    texts: dict[str, str],
    others: Callable[[Path], None],
) -> Path:
    """One results folder (`cnpc.folders.write_atomically`): ``texts`` by file name, the resolved scenario
    as ``scenario.toml`` when there is one, an empty ``plots/``, then what ``others(folder)`` writes
    (the figures, the weights).

    Every text is serialised before the call, so a result that cannot be
    written (a non-finite figure) is refused before anything is.
    """
    scenario_text = tomli_w.dumps(scenario) if scenario is not None else None

    def fill(tmp: Path) -> None:
        for name, text in texts.items():
            (tmp / name).write_text(text)
        if scenario_text is not None:
            (tmp / SCENARIO).write_text(scenario_text)
        (tmp / PLOTS).mkdir()
        others(tmp)

    name = str(scenario.get("name", default_name)) if scenario else default_name
    return write_atomically(directory, fill, kind, identity(name, scenario_text))


def _read_text(path: Path) -> str:
    if not path.is_file():
        raise OutputError(f"{path.parent}: not a cnpc results folder (no {path.name})")
    try:
        too_large = path.stat().st_size > MAX_READ_BYTES
        text = None if too_large else path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise OutputError(f"{path}: cannot be read ({type(exc).__name__})") from None
    if text is None:
        raise OutputError(f"{path}: too large to be a file cnpc wrote")
    return text


class _Lenient(BaseModel):
    model_config = ConfigDict(extra="allow")


class _Row(_Lenient):
    x: float | None
    y: float | None
    theta: float | None
    position: float | None = None


class _Peak(_Lenient):
    torque_right: float
    torque_left: float
    linear_speed: float
    angular_speed: float


class _Obstacles(_Lenient):
    collisions: int
    min_clearance: float | None


class _Compute(_Lenient):
    step_ms_median: float
    step_ms_p95: float


class _Corner(_Lenient):
    t: float
    position_error_max: float
    theta_error_max: float


class _MetricsFile(_Lenient):
    """The parts of ``metrics.json`` that `cnpc show` and `cnpc export` read."""

    mse: _Row
    mse_all: _Row
    mse_steady: _Row
    max_abs_error: _Row
    peak: _Peak
    path_length: float
    control_energy: float
    torque_smoothness: float
    saturated_fraction: float
    obstacles: _Obstacles
    samples: int = Field(ge=1)  # `cnpc export` counts trajectory.csv's rows against it
    compute: _Compute
    corners: list[_Corner] = []


def load_metrics(directory: str | Path) -> dict[str, Any]:
    """The metrics of a results folder, or `OutputError` naming what is wrong."""
    folder = Path(directory)
    if not folder.is_dir():
        raise OutputError(f"{directory}: no such results folder")
    path = folder / METRICS
    try:
        data = json.loads(_read_text(path))
    except (ValueError, RecursionError) as exc:
        raise OutputError(f"{path}: cannot be read ({type(exc).__name__})") from None
    if not isinstance(data, dict):
        raise OutputError(f"{path}: not a cnpc metrics file")
    try:
        _MetricsFile.model_validate(data)
    except ValidationError as exc:
        raise OutputError(f"{path}: not a cnpc metrics file ({first_problem(exc)})") from None
    except RecursionError:
        raise OutputError(f"{path}: not a cnpc metrics file (it nests too deeply)") from None
    return data


def save_identification(
    ident: Identifier,
    report: TrainingReport,
    data: dict[str, Patterns],
    directory: str | Path,
    scenario: dict[str, Any] | None = None,
) -> Path:
    """Write ``identifier.npz``, ``identify.json``, the resolved scenario and the plots of a training."""
    from cnpc.identify import predictions
    from cnpc.plots import plot_identifier, plot_learning_curves, save

    window = int(report.test["window"])

    def others(tmp: Path) -> None:
        ident.save(tmp / IDENTIFIER)
        plots = tmp / PLOTS
        save(plot_learning_curves(report).figure, plots / "learning_curves.png")
        for name, patterns in data.items():
            one_step, windows, _ = predictions(ident.form, ident.sample_time, ident.model, patterns, window)
            shown = slice(0, min(200, patterns.q.shape[0]))
            fig = plot_identifier(
                patterns.q_next[shown], one_step[shown], windows[: shown.stop - window + 1],
                ident.sample_time, f"identifier ({ident.form} form) against the plant: {name} set",
            )  # fmt: skip
            save(fig, plots / f"identifier_{name}.png")

    summary = {IDENTIFY: strict_json(report.summary())}
    return _write_folder(directory, "identify", scenario, "identifier", summary, others)


def plan_summary(plan: PlanResult) -> dict[str, Any]:
    """``plan.json``: the method, the detours (as in ``metrics.json``'s ``replans``) and the re-planned reference."""
    ref = plan.reference
    return {
        "method": plan.method,
        "samples": {"original": plan.original.samples, "planned": ref.samples},
        "detours": [d.to_dict() for d in plan.detours],
        "grown_obstacles": [g.vertices.tolist() for g in plan.grown],
        "reference": {"t": ref.t.tolist(), "pose": ref.pose.tolist(), "v": ref.v.tolist(), "w": ref.w.tolist()},
        "timing": {"planning_ms": [d.planning_ms for d in plan.detours]},
    }


def save_plan(
    plan: PlanResult, obstacles: tuple[Obstacle, ...], directory: str | Path, scenario: dict[str, Any] | None = None
) -> Path:
    """Write ``plan.json``, the resolved scenario and ``plots/plan.png`` of a plan (``cnpc plan``)."""
    from cnpc.plots import plot_plan, save

    def others(tmp: Path) -> None:
        save(plot_plan(plan, obstacles).figure, tmp / PLOTS / "plan.png")

    return _write_folder(directory, "plan", scenario, "plan", {PLAN: strict_json(plan_summary(plan))}, others)

"""The ``cnpc`` command: a thin shell over the public API.

``cnpc run [SCENARIO.toml] [--set key.path=value ...] [--out DIR]`` runs one
scenario and writes a results folder; ``cnpc show DIR`` prints its metrics.
Problems a user can fix are printed as one line, ``error: ...``, with exit
status 2 and no traceback.
"""

from __future__ import annotations

import argparse
import signal
import sys
import warnings
from pathlib import Path
from types import FrameType
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from cnpc.errors import CnpcError

EXIT_USAGE = 2
EXIT_INTERRUPTED = 128 + signal.SIGINT  # 130
EXIT_TERMINATED = 128 + signal.SIGTERM  # 143


class Terminated(BaseException):
    """SIGTERM, raised in the main thread so that every temporary folder is cleaned up on the way out."""


def _on_sigterm(signum: int, frame: FrameType | None) -> None:
    raise Terminated


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="cnpc", description="Cognitive neural predictive control of a differential-drive robot."
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    run = sub.add_parser("run", help="run a scenario and write metrics, trajectory and plots")
    run.add_argument("scenario", nargs="?", help="scenario TOML file (default: the thesis lemniscate case)")
    run.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY.PATH=VALUE",
        help="override a scenario key, e.g. --set robot.mass=0.7 (repeatable)",
    )
    run.add_argument("--out", metavar="DIR", help="results folder (default: results/<scenario name>)")
    ident = sub.add_parser("identify", help="train the posture identifier (chapter 4) on a scenario's robot")
    ident.add_argument("scenario", nargs="?", help="scenario TOML file (default: the thesis lemniscate case)")
    ident.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY.PATH=VALUE", help="override a key"
    )
    ident.add_argument("--out", metavar="DIR", help="results folder (default: results/<scenario name>-identifier)")
    show = sub.add_parser("show", help="print the metrics of a results folder")
    show.add_argument("directory", metavar="DIR")
    export = sub.add_parser("export", help="export a run's wheel commands to a real robot")
    targets = export.add_subparsers(dest="target", required=True, metavar="TARGET")
    boebot = targets.add_parser("boebot", help="a PBASIC 2.5 program for the Boe-Bot's BASIC Stamp 2 (chapter 7)")
    boebot.add_argument("run_dir", metavar="RUN_DIR", help="a results folder written by 'cnpc run'")
    boebot.add_argument("--out", metavar="FILE.bs2", help="program file (default: RUN_DIR/boebot.bs2)")
    boebot.add_argument(
        "--reverse",
        action="store_true",
        help="Parallax's servo wiring (forward: 650 on P12, 850 on P13) instead of the thesis's signs (7.5, 7.6)",
    )
    return parser


def _fmt(value: Any) -> str:
    if value is None:
        return "–"
    if isinstance(value, float):
        return f"{value:.3e}" if value != 0 and (abs(value) < 1e-2 or abs(value) >= 1e4) else f"{value:.4g}"
    return str(value)


def metrics_table(metrics: dict[str, Any], title: str = "metrics") -> Table:
    """The metrics of a run as a rich table: errors by component, then peaks and totals."""
    table = Table(title=title, title_justify="left")
    table.add_column("metric")
    for column in ("x", "y", "θ", "position"):
        table.add_column(column, justify="right")
    for key in ("mse", "mse_all", "mse_steady", "max_abs_error"):
        row = metrics[key]
        table.add_row(key, _fmt(row["x"]), _fmt(row["y"]), _fmt(row["theta"]), _fmt(row.get("position")))
    table.add_section()
    peak = metrics["peak"]
    units = {"torque_right": "N m", "torque_left": "N m", "linear_speed": "m/s", "angular_speed": "rad/s"}
    for name, unit in units.items():
        table.add_row(f"peak {name} ({unit})", _fmt(peak[name]), "", "", "")
    for name in ("path_length", "control_energy", "torque_smoothness", "saturated_fraction"):
        table.add_row(name, _fmt(metrics[name]), "", "", "")
    obstacles = metrics["obstacles"]
    table.add_row(
        "collisions / min clearance (m)", _fmt(obstacles["collisions"]), _fmt(obstacles["min_clearance"]), "", ""
    )
    compute = metrics["compute"]
    table.add_row(
        "controller step ms (median, p95)", _fmt(compute["step_ms_median"]), _fmt(compute["step_ms_p95"]), "", ""
    )
    return table


def corners_table(metrics: dict[str, Any]) -> Table | None:
    """The largest errors in the 2 s after each corner of the reference, or None without corners."""
    if not metrics.get("corners"):
        return None
    table = Table(title="corners (largest error in the 2 s after each)", title_justify="left")
    for column in ("t (s)", "position (m)", "θ (rad)"):
        table.add_column(column, justify="right")
    for corner in metrics["corners"]:
        table.add_row(f"{corner['t']:g}", _fmt(corner["position_error_max"]), _fmt(corner["theta_error_max"]))
    return table


def _print_metrics(console: Console, metrics: dict[str, Any], title: str) -> None:
    console.print(metrics_table(metrics, title))
    corners = corners_table(metrics)
    if corners is not None:
        console.print(corners)


def _progress(console: Console) -> Progress:
    """The progress bar of the long commands (transient: it leaves the table behind)."""
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    return Progress(*columns, console=console, transient=True)


def _run(args: argparse.Namespace, console: Console) -> None:
    from cnpc.folders import check_target
    from cnpc.pipeline import run
    from cnpc.scenario import load_scenario

    scenario = load_scenario(args.scenario, args.overrides)
    out = Path(args.out) if args.out else Path("results") / scenario.name
    check_target(out)  # before the run, not after it
    samples = scenario.reference().samples
    with _progress(console) as progress:
        task = progress.add_task(f"{scenario.name}: simulating", total=samples)
        result = run(scenario, progress=lambda done: progress.update(task, completed=done))
        progress.update(task, description=f"{scenario.name}: writing results")
        result.save(out)
    _print_metrics(console, result.metrics, f"{scenario.name} ({scenario.controller.kind})")
    console.print(f"results in {out}/")


def identify_table(summary: dict[str, Any]) -> Table:
    """Training and validation figures of ``identify.json`` beside the thesis's."""
    table = Table(title="posture identifier (MSE 4.10, m² + rad²)", title_justify="left")
    for column in ("figure", "training set", "test set", "thesis (training set)"):
        table.add_column(column, justify="right" if column != "figure" else "left")
    thesis = summary["thesis"]
    sp, par = summary["series_parallel"], summary["parallel"]
    train, test = summary["train"], summary["test"]
    table.add_row("series-parallel epochs", str(sp["epochs"]), "", str(thesis["series_parallel_epochs"]))
    table.add_row("parallel epochs", str(par["epochs"]), "", str(thesis["parallel_epochs"]))
    table.add_row(
        "one-step MSE", _fmt(train["mse_one_step"]), _fmt(test["mse_one_step"]), _fmt(thesis["series_parallel"])
    )
    window = test["window"]
    table.add_row(f"{window}-step parallel MSE", _fmt(train["mse_parallel"]), _fmt(test["mse_parallel"]), "")
    table.add_row(
        "whole free-run MSE", _fmt(train["mse_free_run"]), _fmt(test["mse_free_run"]), _fmt(thesis["parallel"])
    )
    key = next(k for k in test if k.endswith("_step_error_m"))
    for stat in ("median", "p95"):
        table.add_row(f"{window}-step position error {stat} (m)", _fmt(train[key][stat]), _fmt(test[key][stat]), "")
    table.add_row("wall time (s)", _fmt(summary["timing"]["wall_s"]), "", "")
    return table


def _identify(args: argparse.Namespace, console: Console) -> None:
    from cnpc.folders import check_target
    from cnpc.output import save_identification
    from cnpc.pipeline import identify
    from cnpc.scenario import load_scenario

    scenario = load_scenario(args.scenario, args.overrides)
    out = Path(args.out) if args.out else Path("results") / f"{scenario.name}-identifier"
    check_target(out)
    settings = scenario.identifier
    with _progress(console) as progress:
        tasks = {
            "series-parallel": progress.add_task("series-parallel", total=settings.series_epochs),
            "parallel": progress.add_task("parallel", total=settings.parallel_epochs),
        }

        def report(stage: str, epoch: int, epochs: int, mse: float) -> None:
            progress.update(tasks[stage], completed=epoch, description=f"{stage}: MSE {mse:.2e}")

        ident, summary, data = identify(scenario, progress=report)
        save_identification(ident, summary, data, out, scenario.resolved())
    console.print(identify_table(summary.summary()))
    console.print(f"identifier in {out}/identifier.npz")


def _show(args: argparse.Namespace, console: Console) -> None:
    from cnpc.output import load_metrics

    _print_metrics(console, load_metrics(args.directory), str(args.directory))


def _export(args: argparse.Namespace, console: Console) -> None:
    from cnpc.hardware.boebot import EEPROM_BYTES, max_samples
    from cnpc.pipeline import export_boebot

    done = export_boebot(args.run_dir, args.out, reverse=args.reverse)
    table = done.table
    console.print(
        f"{done.program}: {table.samples} samples ({table.samples * 3} bytes of tables of {EEPROM_BYTES}; "
        f"at most {max_samples()} samples fit), {table.clamped_count} wheel commands clamped to the servo range"
    )
    console.print(f"table in {done.table_csv}, plot in {done.plot}")
    if table.clamped_count:
        console.print(
            "the run's wheels outran the servos (0.165 m/s): run it with "
            "--set robot.limit_wheel_speed=true for commands the robot can follow"
        )


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``cnpc`` console script; returns the exit status.

    A problem the user can fix is one line, ``error: ...``, and status 2; an
    interrupt removes what the command had half-written and returns 130
    (SIGINT) or 143 (SIGTERM).  Numerical warnings are never printed: every
    result that matters is checked for finiteness explicitly.
    """
    signal.signal(signal.SIGTERM, _on_sigterm)
    errors = Console(stderr=True)
    try:
        args = _parser().parse_args(argv)
        console = Console()
        commands = {"run": _run, "identify": _identify, "show": _show, "export": _export}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            commands[args.command](args, console)
    except CnpcError as exc:
        errors.print(f"error: {exc}", markup=False, highlight=False, soft_wrap=True)
        return EXIT_USAGE
    except KeyboardInterrupt:
        errors.print("interrupted", markup=False)
        return EXIT_INTERRUPTED
    except Terminated:
        errors.print("terminated", markup=False)
        return EXIT_TERMINATED
    return 0


if __name__ == "__main__":
    sys.exit(main())

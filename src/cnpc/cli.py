"""The ``cnpc`` command: a thin shell over the public API.

``cnpc run [SCENARIO.toml] [--set key.path=value ...] [--out DIR]`` runs one
scenario and writes a results folder; ``cnpc show DIR`` prints its metrics;
``cnpc identify`` trains the posture identifier; ``cnpc plan`` re-plans a
scenario's path round its obstacles without running it; ``cnpc export
boebot`` writes a run's wheel commands for the BASIC Stamp.
Problems a user can fix are printed as one line, ``error: ...``, with exit
status 2 and no traceback.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import warnings
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rich.console import Console

    from cnpc.scenario import Scenario

from cnpc.errors import CnpcError

EXIT_USAGE = 2
EXIT_INTERRUPTED = 128 + signal.SIGINT  # 130
EXIT_TERMINATED = 128 + signal.SIGTERM  # 143


class Terminated(BaseException):
    """SIGTERM, raised in the main thread so that every temporary folder is cleaned up on the way out."""


class Interrupts:
    """SIGINT and SIGTERM as exceptions, remembered so that none is lost.

    The handlers raise `KeyboardInterrupt` (SIGINT, even where the parent
    process left SIGINT ignored, as a shell does for background jobs) and
    `Terminated` (SIGTERM).  Python drops an exception raised while it runs a
    finaliser, so the signal is also remembered, and `check` (called after
    every sample or epoch and before anything is written) raises it again.
    """

    def __init__(self) -> None:
        self.received: int | None = None
        self._previous: dict[int, object] = {}
        self._unraisable = sys.unraisablehook

    def install(self) -> None:
        """Take over SIGINT and SIGTERM for the rest of the command."""
        for signum in (signal.SIGINT, signal.SIGTERM):
            self._previous[signum] = signal.signal(signum, self._handle)
        self._unraisable = sys.unraisablehook
        sys.unraisablehook = self._drop_own

    def restore(self) -> None:
        """Give SIGINT and SIGTERM back to the handlers they had before `install`."""
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        sys.unraisablehook = self._unraisable

    def _drop_own(self, unraisable: Any) -> None:
        """Our signal's exception dropped in a finaliser or a gc callback is remembered: print no traceback.

        JAX runs a gc callback often; a signal landing in it printed "Exception ignored in
        _xla_gc_callback" with a traceback before `check` raised it again.
        """
        if isinstance(unraisable.exc_value, (KeyboardInterrupt, Terminated)) and self.received is not None:
            return
        self._unraisable(unraisable)

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        self.received = signum
        self.check()

    def check(self) -> None:
        """Raise the exception of a signal received so far, if any."""
        if self.received == signal.SIGINT:
            raise KeyboardInterrupt
        if self.received == signal.SIGTERM:
            raise Terminated


def _scenario_command(sub: argparse._SubParsersAction, name: str, help_text: str, suffix: str) -> None:
    """A command that takes a scenario, ``--set`` overrides and ``--out`` (default ``results/<name><suffix>``)."""
    command = sub.add_parser(name, help=help_text)
    command.add_argument("scenario", nargs="?", help="scenario TOML file (default: the thesis lemniscate case)")
    command.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY.PATH=VALUE",
        help="override a scenario key, e.g. --set robot.mass=0.7 (repeatable)",
    )
    command.add_argument("--out", metavar="DIR", help=f"results folder (default: results/<scenario name>{suffix})")
    command.set_defaults(out_suffix=suffix)


def _scenario_and_target(args: argparse.Namespace) -> tuple[Scenario, Path]:
    """The command's scenario and its results folder, the folder checked before any work (never after it)."""
    from cnpc.folders import check_target
    from cnpc.scenario import load_scenario

    scenario = load_scenario(args.scenario, args.overrides)
    out = Path(args.out) if args.out else Path("results") / f"{scenario.name}{args.out_suffix}"
    check_target(out)
    return scenario, out


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="cnpc", description="Cognitive neural predictive control of a differential-drive robot."
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _scenario_command(sub, "run", "run a scenario and write metrics, trajectory and plots", "")
    _scenario_command(sub, "identify", "train the posture identifier (chapter 4) on a scenario's robot", "-identifier")
    _scenario_command(
        sub, "plan", "re-plan a scenario's path round its obstacles (chapter 6), without running", "-plan"
    )
    compare = sub.add_parser("compare", help="run scenarios x controllers and tabulate them beside the thesis")
    compare.add_argument(
        "spec", nargs="?", metavar="SPEC.toml", help="scenarios, controllers, set (default: the thesis set)"
    )
    compare.add_argument("--out", metavar="DIR", default="results/compare", help="results folder (results/compare)")
    compare.add_argument("--jobs", type=_positive, metavar="N", help="worker processes (default: one a core)")
    compare.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override in every run")
    sweep = sub.add_parser("sweep", help="run a grid over scenario keys and tabulate and plot it")
    sweep.add_argument("scenario", nargs="?", metavar="SCENARIO", help="scenario file (default: the lemniscate)")
    sweep.add_argument("--grid", action="append", required=True, metavar="KEY=V1,V2,...", help="a key and its values")
    sweep.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override in every run")
    sweep.add_argument("--out", metavar="DIR", default="results/sweep", help="results folder (results/sweep)")
    sweep.add_argument("--jobs", type=_positive, metavar="N", help="worker processes (default: one a core)")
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


def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text[:40]!r}") from None
    if not 1 <= value <= 256:
        raise argparse.ArgumentTypeError(f"must be 1 to 256, got {value}")
    return value


def _experiment(jobs: list, kind: str, args: argparse.Namespace, console: Console, interrupts: Interrupts) -> list:
    """Train what the jobs need, run them in a pool with a progress bar; the rows."""
    from cnpc.experiments import prepare, run_jobs
    from cnpc.folders import check_target
    from cnpc.tables import progress_bar

    out = Path(args.out)
    check_target(out)
    with progress_bar(console) as progress:
        task = progress.add_task(f"{kind}: identifiers", total=len(jobs))
        prepare(jobs)
        interrupts.check()
        progress.update(task, description=f"{kind}: {len(jobs)} runs")

        def done(count: int) -> None:
            progress.update(task, completed=count)
            interrupts.check()

        return run_jobs(jobs, args.jobs, done)


def _compare(args: argparse.Namespace, console: Console, interrupts: Interrupts) -> None:
    from cnpc.experiments import COLUMNS, markdown, save, spec_jobs, table_rows, thesis_jobs
    from cnpc.tables import simple_table

    jobs = spec_jobs(args.spec) if args.spec else thesis_jobs()
    for job in jobs:
        job["set"] = [*job.get("set", []), *args.set]
    rows = _experiment(jobs, "compare", args, console, interrupts)
    cells = table_rows(rows)
    save(args.out, "compare", rows, markdown(COLUMNS, cells, "cnpc compare (MSE over k >= 1)"), None)
    console.print(simple_table(COLUMNS, cells, "compare"))
    console.print(f"results in {args.out}/compare.json and compare.md")


def _sweep(args: argparse.Namespace, console: Console, interrupts: Interrupts) -> None:
    from cnpc.errors import ScenarioError
    from cnpc.experiments import markdown, save, sweep_cells, sweep_figure, sweep_jobs
    from cnpc.tables import simple_table

    grid: dict[str, list[str]] = {}
    for text in args.grid:
        key, sep, values = text.partition("=")
        if not sep or not key or not values:
            raise ScenarioError(f"--grid {text[:60]!r}: expected KEY=V1,V2,...")
        grid[key.strip()] = [v.strip() for v in values.split(",")]
    jobs = sweep_jobs(args.scenario, grid, args.set)
    if len(jobs) > 10_000:
        raise ScenarioError(f"--grid: {len(jobs)} runs, more than 10000")
    rows = _experiment(jobs, "sweep", args, console, interrupts)
    keys = list(grid)
    header, cells = sweep_cells(rows, keys)
    save(args.out, "sweep", rows, markdown(header, cells, "cnpc sweep"), sweep_figure(rows, keys))
    console.print(simple_table(header, cells, "sweep"))
    console.print(f"results in {args.out}/sweep.json, sweep.md and sweep.png")


def _run(args: argparse.Namespace, console: Console, interrupts: Interrupts) -> None:
    from cnpc.pipeline import run
    from cnpc.tables import print_metrics, progress_bar

    scenario, out = _scenario_and_target(args)
    samples = scenario.reference().samples
    with progress_bar(console) as progress:
        task = progress.add_task(f"{scenario.name}: simulating", total=samples)

        def report(done: int) -> None:
            progress.update(task, completed=done)
            interrupts.check()

        def training() -> None:
            progress.update(task, description=f"{scenario.name}: training the identifier (first run only, cached)")

        result = run(scenario, progress=report, on_training=training, training_progress=lambda *_: interrupts.check())
        progress.update(task, description=f"{scenario.name}: writing results")
        interrupts.check()
        result.save(out)
    print_metrics(console, result.metrics, f"{scenario.name} ({scenario.controller.kind})")
    console.print(f"results in {out}/")


def _identify(args: argparse.Namespace, console: Console, interrupts: Interrupts) -> None:
    from cnpc.output import save_identification
    from cnpc.pipeline import identify
    from cnpc.tables import identify_table, progress_bar

    scenario, out = _scenario_and_target(args)
    settings = scenario.identifier
    with progress_bar(console) as progress:
        tasks = {
            "series-parallel": progress.add_task("series-parallel", total=settings.series_epochs),
            "parallel": progress.add_task("parallel", total=settings.parallel_epochs),
        }

        def report(stage: str, epoch: int, epochs: int, mse: float) -> None:
            progress.update(tasks[stage], completed=epoch, description=f"{stage}: MSE {mse:.2e}")
            interrupts.check()

        ident, summary, data = identify(scenario, progress=report)
        interrupts.check()
        save_identification(ident, summary, data, out, scenario.resolved())
    console.print(identify_table(summary.summary()))
    console.print(f"identifier in {out}/identifier.npz")


def _plan(args: argparse.Namespace, console: Console, interrupts: Interrupts) -> None:
    from cnpc.output import save_plan
    from cnpc.pipeline import plan_scenario
    from cnpc.tables import detours_table

    scenario, out = _scenario_and_target(args)
    planned = plan_scenario(scenario)
    interrupts.check()
    save_plan(planned, scenario.obstacle_shapes(), out, scenario.resolved())
    rows = [d.to_dict() for d in planned.detours]
    console.print(detours_table(rows, f"plan ({planned.method}): {len(rows)} detour{'s' if len(rows) != 1 else ''}"))
    console.print(f"plan in {out}/plan.json, plot in {out}/plots/plan.png")


def _show(args: argparse.Namespace, console: Console, interrupts: Interrupts) -> None:
    from cnpc.output import load_metrics
    from cnpc.tables import print_metrics

    print_metrics(console, load_metrics(args.directory), str(args.directory))


def _export(args: argparse.Namespace, console: Console, interrupts: Interrupts) -> None:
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
    interrupts = Interrupts()
    interrupts.install()
    try:
        from rich.console import Console

        args = _parser().parse_args(argv)
        console = Console()
        commands = {
            "run": _run,
            "identify": _identify,
            "plan": _plan,
            "compare": _compare,
            "sweep": _sweep,
            "show": _show,
            "export": _export,
        }
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            commands[args.command](args, console, interrupts)
        interrupts.check()
    except CnpcError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Terminated:
        print("terminated", file=sys.stderr)
        return EXIT_TERMINATED
    finally:
        interrupts.restore()
    return 0


def entry() -> None:
    """The ``cnpc`` console script and ``python -m cnpc``: `main`, then exit with its status.

    After an interrupt the process leaves with ``os._exit`` once the streams are flushed: what the command
    had half-written is already removed, and the interpreter's own finalisation, run while XLA's threads may
    still be busy with work the interrupt cut short, crashed it (a segmentation fault, status 139, about one
    interrupt in five during a run's first seconds).
    """
    status = main()
    if status in (EXIT_INTERRUPTED, EXIT_TERMINATED):
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status)
    sys.exit(status)


if __name__ == "__main__":
    entry()

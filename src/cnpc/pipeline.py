"""Build one run from a scenario: reference → controller → closed loop → result; and the jobs beside it.

This is the one place that knows every room: it reads a `Scenario`, builds
the plant, the reference, the obstacles' shapes and the controller, runs the
closed loop (`cnpc.simulate`), and hands the record the resolved scenario as
plain data.  It also trains the identifier of a scenario's robot and exports a
results folder to the Boe-Bot.  The closed loop knows nothing of scenario
files, and the plant knows nothing of anyone.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property, partial
from pathlib import Path
from typing import Any

import numpy as np

from cnpc._jax import default_cache_dir, float64
from cnpc.cognition.planner import PlanResult, plan
from cnpc.control.base import Controller
from cnpc.control.feedforward import load_or_train_feedforward, trained
from cnpc.control.registry import build_controller, needs_identifier
from cnpc.errors import CnpcError
from cnpc.hardware.boebot import Export, ExportError, ServoTable, write_export
from cnpc.hardware.servo import ServoCurve
from cnpc.identify import Identifier, Patterns, TrainingReport, cache_path, load_or_train, train
from cnpc.metrics import compute_metrics
from cnpc.output import SCENARIO, load_metrics, read_trajectory, save_run, trajectory_csv, wheel_speed_columns
from cnpc.record import Record
from cnpc.robot import Plant
from cnpc.scenario import Scenario, load_scenario
from cnpc.simulate import simulate
from cnpc.trajectory import Reference


@dataclass(frozen=True)
class RunResult(Record):
    """A run's `cnpc.record.Record` with its figures of merit, table, figures and folder at hand.

    What `run` returns.  ``.metrics`` is `cnpc.metrics.compute_metrics` (computed once),
    ``.to_csv()`` `cnpc.output.trajectory_csv`, ``.plot()`` `cnpc.plots.plot_run` and ``.save()``
    `cnpc.output.save_run`.  ``RunResult.of(record)`` gives a record from `cnpc.simulate` the same.
    """

    @classmethod
    def of(cls, record: Record, **changes: Any) -> RunResult:
        """``record`` (a `Record`) as a `RunResult`, with ``changes`` to its fields."""
        return cls(**{**{f.name: getattr(record, f.name) for f in dataclasses.fields(Record)}, **changes})

    @cached_property
    def metrics(self) -> dict[str, Any]:
        """The thesis's figures of merit; see `cnpc.metrics.compute_metrics`."""
        return compute_metrics(self)

    def to_csv(self, path: str | Path | None = None) -> str:
        """The record as ``trajectory.csv`` text (`cnpc.output.trajectory_csv`); also written to ``path``."""
        text = trajectory_csv(self)
        if path is not None:
            Path(path).write_text(text)
        return text

    def plot(self, directory: str | Path | None = None) -> dict[str, Any]:
        """Draw the run's figures (see `cnpc.plots.plot_run`); save them as PNG in ``directory`` if given."""
        from cnpc.plots import plot_run  # matplotlib only when a figure is drawn

        return plot_run(self, directory)

    def save(self, directory: str | Path) -> Path:
        """Write metrics, trajectory, resolved scenario and plots to ``directory`` (see `cnpc.output.save_run`)."""
        return save_run(self, directory, self.metrics)


def build_plant(scenario: Scenario) -> Plant:
    """The simulated robot that ``scenario`` describes."""
    sim = scenario.simulation
    return Plant(scenario.robot, sim.disturbance, sim.sample_time, sim.integrator, sim.substeps)


def identifier_plant(scenario: Scenario) -> Plant:
    """The robot the posture identifier is trained on: the scenario's, without the servos' speed clip.

    Beyond the clip the clipped robot's poses do not depend on the torques, so an identifier trained on
    it has no gradient there and never predicts a speed past the limit, and a limit in the predictive
    problem would never act.  The unclipped robot's identifier is right on both sides of the limit, and
    the controllers keep the robot inside it, where the two robots agree (docs/thesis.md, D7).
    """
    plant = build_plant(scenario)
    robot = plant.robot.model_copy(update={"limit_wheel_speed": False})
    return dataclasses.replace(plant, robot=robot)


def _scenario(scenario: Scenario | str | Path | dict[str, Any] | None) -> Scenario:
    return scenario if isinstance(scenario, Scenario) else load_scenario(scenario)


def plan_scenario(scenario: Scenario | str | Path | dict[str, Any] | None = None) -> PlanResult:
    """The cognitive layer on ``scenario`` (chapter 6): its reference re-planned round its obstacles.

    The swarm's seed is ``planner.seed``, else ``simulation.seed``.

    Raises
    ------
    cnpc.cognition.PlanningError
        An obstacle covers the start or goal, or leaves no passage.
    """
    scenario = _scenario(scenario)
    settings = scenario.planner
    seed = settings.seed if settings.seed is not None else scenario.simulation.seed
    return plan(scenario.reference(), scenario.obstacle_shapes(), scenario.robot, settings, np.random.default_rng(seed))


@float64
def build_scenario_controller(
    scenario: Scenario,
    on_training: Callable[[], None] | None = None,
    training_progress: Callable[[str, int, int, float], None] | None = None,
    cache_dir: Path | None = None,
    reference: Reference | None = None,
) -> Controller:
    """The controller of ``scenario``, on its robot's identifier (from the cache, trained on a miss) if it needs one.

    ``on_training``, ``training_progress`` and ``cache_dir`` as in `run`.  Given the ``reference`` it will
    track, the controller is also prepared for it (`prepare_feedforward`), so its `reset` reads nothing.
    """
    identifier = None
    if needs_identifier(scenario.controller):
        seed, learner = scenario.simulation.seed, identifier_plant(scenario)
        if on_training is not None and not cache_path(learner, scenario.identifier, seed, cache_dir).exists():
            on_training()
        identifier = load_or_train(learner, scenario.identifier, seed, cache_dir, training_progress)
    sim = scenario.simulation
    controller = build_controller(scenario.controller, scenario.robot, sim.sample_time, sim.disturbance, identifier)
    if reference is not None:
        prepare_feedforward(controller, reference)
    return controller


@float64
def prepare_feedforward(controller: Controller, reference: Reference, folder: Path | None = None) -> None:
    """Give a predictive controller its feedforward network for ``reference`` from the cache on disk.

    The network (5.16-5.28) is trained off-line on the reference before the run; trained once, it is
    kept in ``folder`` (default ``feedforward/`` beside the identifiers) under the key of
    ``controller.feedforward_job``, so repeating a scenario skips its training.  A controller with no
    feedforward network is left as it is.
    """
    job = getattr(controller, "feedforward_job", None)
    if job is None:
        return
    key, train = job(reference)
    folder = folder if folder is not None else default_cache_dir() / "feedforward"
    controller.prepare(key, *load_or_train_feedforward(folder, key, partial(trained, key, train)))


@float64
def run(
    scenario: Scenario | str | Path | dict[str, Any] | None = None,
    *,
    progress: Callable[[int], None] | None = None,
    on_training: Callable[[], None] | None = None,
    training_progress: Callable[[str, int, int, float], None] | None = None,
    cache_dir: Path | None = None,
) -> RunResult:
    """Run one scenario and return its record.

    A predictive controller (chapter 5) on the identifier gets it from the
    cache (`cnpc.identify.load_or_train`), trained on the first run of these
    robot and identifier settings.

    Parameters
    ----------
    scenario : Scenario, path, dict or None
        A loaded scenario, or anything `cnpc.load_scenario` takes (None: the
        thesis's lemniscate case).
    progress : callable, optional
        Called with the number of samples done.
    on_training : callable, optional
        Called before the identifier is trained (a cache miss), so a user can be told.
    training_progress : callable, optional
        ``(stage, epoch, epochs, mse)`` during that training.
    cache_dir : Path, optional
        The identifier cache (default `cnpc.identify.default_cache_dir`).

    Returns
    -------
    RunResult
        With ``.metrics``, ``.to_csv()``, ``.plot()`` and ``.save()``.

    Examples
    --------
    >>> result = run({"trajectory": {"kind": "circle"}, "simulation": {"samples": 20}})
    >>> result.metrics["samples"]
    20
    """
    scenario = _scenario(scenario)
    planned = plan_scenario(scenario)  # before the loop, which only sees the (re-planned) reference
    controller = build_scenario_controller(scenario, on_training, training_progress, cache_dir, planned.reference)
    result = simulate(
        build_plant(scenario),
        controller,
        planned.reference,
        scenario.initial_pose,
        obstacles=scenario.obstacle_shapes(),
        scenario=scenario.resolved(),
        progress=progress,
    )
    return RunResult.of(result, plan=planned if planned.detours else None)


@float64
def identify(
    scenario: Scenario | str | Path | dict[str, Any] | None = None,
    *,
    progress: Callable[[str, int, int, float], None] | None = None,
) -> tuple[Identifier, TrainingReport, dict[str, Patterns]]:
    """Train the posture identifier (chapter 4) on the robot of ``scenario``.

    Uses the scenario's ``[robot]`` without the speed clip (`identifier_plant`: the identifier the
    controllers use), its plant settings (sample time, disturbance, integrator) and ``[identifier]``;
    the seed is ``identifier.seed`` or else ``simulation.seed``.  See `cnpc.identify.train`.
    """
    scenario = _scenario(scenario)
    return train(identifier_plant(scenario), scenario.identifier, scenario.simulation.seed, progress)


def export_boebot(
    run_dir: str | Path, out: str | Path | None = None, curve: ServoCurve | None = None, reverse: bool = False
) -> Export:
    """Export a results folder's wheel speeds as a BS2 program, a CSV table and a plot (chapter 7).

    The folder's ``scenario.toml`` gives Ts, the wheel radius and the name,
    and the number of rows ``trajectory.csv`` must have.

    Parameters
    ----------
    run_dir : path
        A folder written by ``cnpc run``.
    out : path, optional
        The program file (default ``RUN_DIR/boebot.bs2``); the table goes
        beside it as ``.csv`` and the plot as ``.png``.
    curve : ServoCurve, optional
        The servos' curve (default: the thesis's, 7.4).
    reverse : bool
        Parallax's wiring instead of the thesis's signs (see `cnpc.hardware.servo_table`).

    Returns
    -------
    Export

    Raises
    ------
    ExportError
        A bad folder, a trajectory that does not match its scenario, a program
        that would not fit in the EEPROM, or an output path that cannot be
        written or holds a file cnpc did not write.  Nothing is written then.
    """
    run = Path(run_dir)
    if not run.is_dir():
        raise ExportError(f"{run}: no such results folder")
    try:
        scenario = load_scenario(run / SCENARIO) if (run / SCENARIO).is_file() else None
        if scenario is None:
            raise ExportError(f"{run}: not a cnpc results folder (no {SCENARIO})")
        table = read_trajectory(run)
        # The run's own count: a re-planned reference (a detour) may be longer than the scenario's.
        samples = int(load_metrics(run)["samples"])
    except ExportError:
        raise
    except CnpcError as exc:
        raise ExportError(str(exc)) from None
    if table.shape[0] != samples:
        raise ExportError(
            f"{run}: trajectory.csv has {table.shape[0]} rows but the run has {samples} samples (metrics.json) "
            "(a damaged or edited folder: run the scenario again)"
        )
    speeds = wheel_speed_columns(table)
    target = Path(out) if out is not None else run / "boebot.bs2"
    title = f"{scenario.name}: PULSOUT duration arguments"

    def draw(servo: ServoTable, path: Path) -> None:
        from cnpc.plots import plot_servo_table, save  # matplotlib only when a figure is drawn

        save(plot_servo_table(servo, title=title).figure, path)

    return write_export(speeds, scenario.simulation.sample_time, scenario.robot.wheel_radius, scenario.name,
                        target, draw, curve, reverse)  # fmt: skip

"""Build one run from a scenario: reference → controller → closed loop → result.

This is the one place that knows every room; the closed loop
(`cnpc.simulate`) knows nothing of scenario files, and the plant knows
nothing of anyone.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from cnpc.control.base import build_controller
from cnpc.identify import Identifier, Patterns, TrainingReport, train
from cnpc.robot import Plant
from cnpc.scenario import Scenario, load_scenario
from cnpc.simulate import RunResult, simulate


def build_plant(scenario: Scenario) -> Plant:
    """The simulated robot that ``scenario`` describes."""
    sim = scenario.simulation
    return Plant(scenario.robot, sim.disturbance, sim.sample_time, sim.integrator, sim.substeps)


def run(
    scenario: Scenario | str | Path | dict[str, Any] | None = None,
    *,
    progress: Callable[[int], None] | None = None,
) -> RunResult:
    """Run one scenario and return its record.

    Parameters
    ----------
    scenario : Scenario, path, dict or None
        A loaded scenario, or anything `cnpc.load_scenario` takes (None: the
        thesis's lemniscate case).
    progress : callable, optional
        Called with the number of samples done.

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
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    reference = scenario.reference()
    plant = build_plant(scenario)
    controller = build_controller(scenario.controller, scenario.robot, scenario.simulation.sample_time)
    return simulate(
        plant,
        controller,
        reference,
        scenario.initial_pose,
        obstacles=scenario.obstacles,
        scenario=scenario,
        progress=progress,
    )


def identify(
    scenario: Scenario | str | Path | dict[str, Any] | None = None,
    *,
    progress: Callable[[str, int, int, float], None] | None = None,
) -> tuple[Identifier, TrainingReport, dict[str, Patterns]]:
    """Train the posture identifier (chapter 4) on the robot of ``scenario``.

    Uses the scenario's ``[robot]``, its plant settings (sample time,
    disturbance, integrator) and ``[identifier]``; the seed is
    ``identifier.seed`` or else ``simulation.seed``.  See `cnpc.identify.train`.
    """
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    return train(build_plant(scenario), scenario.identifier, scenario.simulation.seed, progress)

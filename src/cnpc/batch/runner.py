"""A batch's runs: grouped by the controller's side, each group's runs vmapped in chunks or pooled one by one.

Every unit of work is a plain-data task, so it runs the same in this process, a worker of the process
pool or a Ray task (`cnpc.cluster`): a chunk of one group's runs through the vmapped compiled loop
(`_chunk`), or one run of a controller without a compiled step (`_one`).  Each gives, per run, a
`Result`: the status, the error, the metrics and the path.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from functools import lru_cache
from operator import itemgetter
from pathlib import Path
from typing import Any

import numpy as np

from cnpc import programs
from cnpc._jax import float64, jax, jit, on_device
from cnpc.batch.draws import PLANT_KEYS, POSE_KEY, Vary, draws, setting
from cnpc.errors import CnpcError, ScenarioError, one_line
from cnpc.metrics import compute_metrics
from cnpc.record import Record
from cnpc.robot import PlantParams, parametric_step
from cnpc.scenario import Scenario, load_scenario, parse_override
from cnpc.simulate import CHUNK, check_torques, chunk_scan

LANES = 64
"""Runs a compiled batch program carries at once (memory: each lane holds its own K samples of output)."""
DIVERGED = 0.1
"""A run whose largest position error after t = 10 s exceeds this (m) has diverged (issue 16's rule)."""

Result = tuple[str, str | None, dict[str, Any] | None, np.ndarray | None]
"""One run's end: status, error, metrics, path ``(K, 2)``."""


@dataclass
class Outcome:
    """One run of a batch: its draws, its status, and (when it ran) its metrics and path."""

    run: int
    drawn: dict[str, Any]
    status: str = "refused"
    error: str | None = None
    metrics: dict[str, Any] | None = None
    pose: np.ndarray | None = field(default=None, repr=False)


@dataclass(frozen=True)
class Task:
    """A unit of work: ``function(*args)`` gives the `Result` of each of ``outcomes``' runs."""

    outcomes: tuple[Outcome, ...]
    function: Callable[..., list[Result]]
    args: tuple
    compiled: bool


@float64
def run_batch(
    source: str | Path | dict[str, Any] | None,
    varies: list[Vary],
    runs: int,
    *,
    seed: int = 0,
    overrides: list[str] = (),
    lanes: int = LANES,
    workers: int | None = None,
    ray: str | None = None,
    done: Callable[[int], None] | None = None,
) -> tuple[Scenario, list[Outcome]]:
    """Run ``runs`` draws of the scenario ``source`` (with ``overrides``) and return each run's `Outcome`.

    Parameters
    ----------
    source : path, dict or None
        What `cnpc.load_scenario` takes.
    varies : list of Vary
        The drawn keys.
    runs : int
        N.
    seed : int
        Seed of the draws (not of the runs: ``simulation.seed`` stays the scenario's unless drawn).
    overrides : list of str
        ``--set`` texts applied to every run.
    lanes : int
        Runs a compiled program carries at once.
    workers : int, optional
        Processes for the runs of a controller without a compiled step (default: one a core).
    ray : str, optional
        Run every task on Ray: ``""`` for a local Ray with this machine's cores, else a cluster's address.
    done : callable, optional
        Called with the number of runs finished.

    Returns
    -------
    (Scenario, list of Outcome)
        The scenario without draws, and the runs in order.
    """
    base = load_scenario(source, list(overrides))
    data = base.resolved()
    outcomes = [Outcome(i, d) for i, d in enumerate(draws(base, varies, runs, seed))]
    sides: dict[tuple[str, ...], Scenario | CnpcError] = {}
    groups: dict[tuple[str, ...], list[tuple[Outcome, dict[str, Any]]]] = {}
    for outcome in outcomes:
        own = tuple(setting(k, v) for k, v in outcome.drawn.items() if k not in (*PLANT_KEYS, POSE_KEY))
        if own not in sides:
            try:
                sides[own] = load_scenario(data, list(own))
            except CnpcError as exc:
                sides[own] = exc
        try:
            side = sides[own]
            if isinstance(side, CnpcError):
                raise side
            member = _member(side, outcome.drawn, data, own)
        except CnpcError as exc:
            outcome.error = str(exc)
            continue
        groups.setdefault(own, []).append((outcome, member))
    tasks = [t for own, members in groups.items() for t in _tasks(sides[own], members, lanes)]
    finished = runs - sum(len(t.outcomes) for t in tasks)  # refused, or failed with their group
    for task, results in _execute(tasks, workers, ray):
        for outcome, (status, error, metrics, path) in zip(task.outcomes, results, strict=False):
            outcome.status, outcome.error, outcome.metrics, outcome.pose = status, error, metrics, path
        finished += len(task.outcomes)
        if done is not None:
            done(finished)
    return base, outcomes


def _member(side: Scenario, drawn: dict[str, Any], data: dict[str, Any], own: tuple[str, ...]) -> dict[str, Any]:
    """One run's plant and start as plain data (``pose``, ``robot`` and ``disturbance`` updates of ``side``),
    each drawn value checked against its key's bounds.

    Raises
    ------
    ScenarioError
        A drawn value out of its bounds: the scenario's own one-line message for it.
    """
    from pydantic import ValidationError

    from cnpc.robot import Disturbance, RobotParams

    values = {k: parse_override(setting(k, v))[1] for k, v in drawn.items()}  # a choice's text as TOML reads it
    robot = {k.split(".")[-1]: v for k, v in values.items() if k.startswith("robot.")}
    disturbance = {k.split(".")[-1]: v for k, v in values.items() if k.startswith("simulation.disturbance.")}
    pose = values.get(POSE_KEY, side.initial_pose)
    try:  # the settings models alone: a whole scenario's validation a run would cost milliseconds
        RobotParams.model_validate({**side.robot.model_dump(), **robot})
        Disturbance.model_validate({**side.simulation.disturbance.model_dump(), **disturbance})
        type(side.simulation).model_validate({**side.simulation.model_dump(), "initial_pose": pose})
    except ValidationError as exc:
        load_scenario(data, [*own, *(setting(k, v) for k, v in drawn.items())])  # raises the scenario's message
        problem = exc.errors()[0]  # not reached: the scenario refuses what its parts refuse
        raise ScenarioError(f"{'.'.join(str(p) for p in problem['loc'])}: {problem['msg']}") from None
    return {"pose": [float(a) for a in pose], "robot": robot, "disturbance": disturbance}


def _tasks(side: Scenario, members: list[tuple[Outcome, dict[str, Any]]], lanes: int) -> list[Task]:
    """One group's tasks: chunks of ``lanes`` runs if its controller is compiled, else one task a run.

    The group's controller is built here first (training its identifier on a cache miss, once, before any
    worker reads the cache); if it cannot be, each run fails with that error and there is no task.
    """
    side_data = side.resolved()
    try:
        controller = _prepared(_key(side_data))[2]
    except CnpcError as exc:
        for outcome, _ in members:
            outcome.status, outcome.error = "failed", str(exc)
        return []
    if getattr(controller, "compiled", None) is None:
        return [Task((o,), _one, (side_data, member), False) for o, member in members]
    lanes = max(1, min(lanes, len(members)))
    tasks = []
    for start in range(0, len(members), lanes):
        chunk = members[start : start + lanes]
        padded = [m for _, m in chunk] + [chunk[-1][1]] * (lanes - len(chunk))  # one program's shape
        tasks.append(Task(tuple(o for o, _ in chunk), _chunk, (side_data, padded), True))
    return tasks


def _execute(tasks: list[Task], workers: int | None, ray: str | None) -> Iterator[tuple[Task, list[Result]]]:
    """Each task with its results, as they finish: every one on Ray, or the compiled chunks here (each is
    already a batch) and the single runs in a process pool (`cnpc.cluster.run_tasks`)."""
    from cnpc.cluster import run_tasks

    for task in (t for t in tasks if t.compiled and ray is None):
        yield task, task.function(*task.args)
    away = [t for t in tasks if not (t.compiled and ray is None)]
    for i, results in run_tasks([(t.function, t.args) for t in away], workers, ray):
        yield away[i], results


def _key(data: dict[str, Any]) -> str:
    return json.dumps(data, sort_keys=True)


@lru_cache(maxsize=4)
def _prepared(key: str) -> tuple[Scenario, Any, Any]:
    """A group's scenario, re-planned reference and controller, built once per process."""
    from cnpc.pipeline import build_scenario_controller, plan_scenario

    side = load_scenario(json.loads(key))
    planned = plan_scenario(side)
    return side, planned, build_scenario_controller(side, reference=planned.reference)


@lru_cache(maxsize=8)
def _restarts(restart: Callable) -> Callable:
    """``restart`` mapped over a batch of poses, jitted (once per controller kind)."""
    return jit(jax.vmap(restart, (None, 0)))


@lru_cache(maxsize=8)
def _vmapped(plant_step: Callable, step: Callable, sample_time: float, length: int) -> Callable:
    """`chunk_scan` mapped over a chunk's runs, jitted, built once per combination (as `simulate`'s one-run
    loop is): a new ``jax.jit`` each call would be traced and compiled again each call wherever
    `programs.compiled` keeps nothing (``CNPC_JAX_CACHE=0``)."""
    return jit(jax.vmap(chunk_scan(plant_step, step, sample_time, length), (None, 0, 0, 0, None)))


def _plant(side: Scenario, member: dict[str, Any]) -> tuple[Any, Any]:
    """A run's robot and disturbance: ``side``'s with the member's (already checked) draws."""
    robot = side.robot.model_copy(update=member["robot"])
    return robot, side.simulation.disturbance.model_copy(update=member["disturbance"])


@float64
def _chunk(side_data: dict[str, Any], members: list[dict[str, Any]]) -> list[Result]:
    """Runs of one group (its scenario ``side_data``; each run's start and plant, `_member`, the last
    repeated to fill the chunk) as one vmapped compiled loop: the `Result` of each."""
    side, planned, controller = _prepared(_key(side_data))
    sim, reference = side.simulation, planned.reference
    plants = [_plant(side, m) for m in members]
    starts_host = np.asarray([m["pose"] for m in members], dtype=np.float64)
    poses = on_device(starts_host)
    pure = controller.compiled(controller.reset(reference, np.asarray(members[0]["pose"])), vectorised=True)
    if pure.restart is not None:  # every run's carry from the first's, in one call
        carry = _restarts(pure.restart)(pure.carry, poses)
    else:
        starts = [controller.compiled(controller.reset(reference, np.asarray(m["pose"]))).carry for m in members]
        carry = jax.tree.map(lambda *leaves: on_device(np.stack([np.asarray(a) for a in leaves])), *starts)
    params = PlantParams(*(on_device(column) for column in zip(*(PlantParams.of(*p) for p in plants), strict=True)))
    state = on_device(np.concatenate([starts_host, np.zeros((len(members), 2))], axis=1))
    statics = (sim.sample_time, sim.integrator, sim.substeps, side.robot.limit_wheel_speed)
    program = programs.compiled(
        f"batch {CHUNK} | plant {statics} | {programs.describe(pure.step)}",
        lambda: _vmapped(parametric_step(*statics), pure.step, sim.sample_time, CHUNK),
        (pure.args, params, carry, state, on_device(0)),
    )
    K = reference.samples
    rows, seconds, loop = [], 0.0, (carry, state)
    for c in range(max(1, math.ceil(K / CHUNK))):
        clock = time.perf_counter()
        loop, out = program(pure.args, params, *loop, on_device(c * CHUNK))
        rows.append(jax.device_get(out))
        seconds += time.perf_counter() - clock
    states, taus, raw = jax.tree.map(lambda *a: np.concatenate(a, axis=1)[:, :K], *rows)
    step_seconds = np.full(K, seconds / (K * len(members)))
    results, obstacles, plan = [], side.obstacle_shapes(), planned if planned.detours else None
    for lane, (robot, _) in enumerate(plants):
        try:
            check_torques(taus[lane], sim.sample_time)
        except CnpcError as exc:
            results.append(("failed", str(exc), None, None))
            continue
        info = pure.rows(jax.tree.map(itemgetter(lane), raw))
        result = Record(
            reference=reference, pose=states[lane, :, :3], speeds=states[lane, :, 3:], torques=taus[lane],
            step_seconds=step_seconds, info=info, robot=robot, controller=controller.name,
            obstacles=obstacles, plan=plan,
        )  # fmt: skip
        results.append(_ended(result))
    return results


def _ended(result: Record) -> Result:
    """The `Result` of a run that completed: whether it diverged, its metrics and its path."""
    metrics = compute_metrics(result)
    late = metrics["max_abs_error"].get("position_steady")
    return "diverged" if late is not None and late > DIVERGED else "ok", None, metrics, np.array(result.pose[:, :2])


@float64
def _one(side_data: dict[str, Any], member: dict[str, Any]) -> list[Result]:
    """One run of a group whose controller has no compiled step: the group's controller on the drawn plant."""
    from cnpc.robot import Plant
    from cnpc.simulate import simulate

    try:
        side, planned, controller = _prepared(_key(side_data))
        sim = side.simulation
        plant = Plant(*_plant(side, member), sim.sample_time, sim.integrator, sim.substeps)
        result = simulate(plant, controller, planned.reference, np.asarray(member["pose"]),
                          obstacles=side.obstacle_shapes())  # fmt: skip
        return [_ended(result)]
    except CnpcError as exc:
        return [("failed", str(exc), None, None)]
    except Exception as exc:  # a failed run is a row, never the end of the batch
        return [("failed", one_line(exc), None, None)]

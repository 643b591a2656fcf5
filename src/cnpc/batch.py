"""Many runs of one scenario at once: ``cnpc batch``, a Monte Carlo study of the closed loop.

N runs of one scenario, each with its own draw of the keys that ``--vary KEY=SPEC`` names (`Vary`):

* **the plant**: ``robot.mass``, ``robot.inertia``, ``robot.wheel_base``, ``robot.wheel_radius``,
  ``robot.max_speed`` and ``simulation.disturbance.amplitude`` / ``.frequency`` (`PLANT_KEYS`) are drawn
  for the simulated robot only; the controller keeps the scenario's values as its model, so a draw is a
  mismatch of the plant against the model (the identifier too was trained on the scenario's robot);
* **the start**: ``simulation.initial_pose``;
* **any other key** (``controller.horizon``, ``simulation.seed``, a weight …) changes the whole scenario,
  controller included.

Runs that share the controller's side (the scenario with only the draws of other keys applied) form a
group: one controller, one identifier, one re-planned reference and one compiled program.  A group whose
controller has a compiled step (`cnpc.control.base.Compiled`: the three predictive methodologies and
Kanayama) runs through ``jax.vmap`` of the compiled loop's scan (`cnpc.simulate.chunk_scan`), `LANES`
runs at a time, with the plants' numbers (`cnpc.robot.PlantParams`) and the controllers' initial states
as the batched arguments; any other (the NMPC peer's CasADi step) runs its runs one by one in a process
pool.  Every run keeps its own controller state, so on-line learning learns per run.

A run whose draw is out of its key's bounds is a row ``refused`` with the one-line error; a run whose
torques are not finite is ``failed``; one whose position error after 10 s exceeds `DIVERGED` m is
``diverged``.  The batch goes on past each.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from operator import itemgetter
from pathlib import Path
from typing import Any

import numpy as np

from cnpc import programs
from cnpc._jax import jax, jnp
from cnpc.errors import CnpcError, ScenarioError
from cnpc.record import RunResult
from cnpc.robot import PlantParams, parametric_step
from cnpc.scenario import Scenario, load_scenario
from cnpc.simulate import CHUNK, check_torques, chunk_scan

PLANT_KEYS = (
    "robot.mass",
    "robot.inertia",
    "robot.wheel_base",
    "robot.wheel_radius",
    "robot.max_speed",
    "simulation.disturbance.amplitude",
    "simulation.disturbance.frequency",
)
"""The keys a batch draws for the simulated robot only (the controller keeps the scenario's value)."""
POSE_KEY = "simulation.initial_pose"
LANES = 64
"""Runs a compiled batch program carries at once (memory: each lane holds its own K samples of output)."""
DIVERGED = 0.1
"""A run whose largest position error after t = 10 s exceeds this (m) has diverged (issue 16's rule)."""
MAX_RUNS = 100_000
KINDS = ("uniform", "normal", "choice", "box", "mismatch")


@dataclass(frozen=True)
class Vary:
    """One ``--vary KEY=SPEC``: how ``key`` is drawn for each run.

    SPEC is one of

    * ``uniform:a,b``: uniformly in [a, b];
    * ``normal:mu,sigma``: from N(mu, sigma²);
    * ``choice:v1,v2,...``: one of the values (each as ``--set`` writes it), equally likely;
    * ``box:dx,dy,dθ`` (``simulation.initial_pose`` only): the scenario's pose plus a uniform draw in
      [−dx, dx] × [−dy, dy] × [−dθ, dθ] (m, m, rad);
    * ``normal:sx,sy,sθ`` (``simulation.initial_pose``): the scenario's pose plus N(0, diag(s²));
    * ``mismatch:f`` (a plant key, `PLANT_KEYS`): the scenario's value times 1 + u, u uniform in
      [−f, f], 0 ≤ f < 1.

    A drawn value goes through the scenario's bounds: a draw outside them makes a refused run.
    """

    key: str
    kind: str
    values: tuple

    @classmethod
    def parse(cls, text: str) -> Vary:
        """``KEY=SPEC`` as the CLI takes it.

        Raises
        ------
        ScenarioError
            One line naming the option and what is wrong with it.
        """
        key, sep, spec = text.partition("=")
        key, (kind, colon, rest) = key.strip(), spec.strip().partition(":")
        where = f"--vary {text[:60]!r}"
        if not sep or not key or not colon:
            raise ScenarioError(f"{where}: expected KEY=KIND:VALUES, e.g. robot.mass=mismatch:0.3")
        if kind not in KINDS:
            raise ScenarioError(f"{where}: unknown kind {kind[:20]!r} (expected one of {', '.join(KINDS)})")
        parts = [p.strip() for p in rest.split(",")]
        if kind == "choice":
            if not all(parts):
                raise ScenarioError(f"{where}: choice needs one or more values separated by commas")
            return cls(key, kind, tuple(parts))
        try:
            numbers = tuple(float(p) for p in parts)
        except ValueError:
            raise ScenarioError(f"{where}: {kind} takes numbers, got {rest[:40]!r}") from None
        if not all(math.isfinite(n) for n in numbers):
            raise ScenarioError(f"{where}: the numbers must be finite")
        pose, plant = key == POSE_KEY, key in PLANT_KEYS
        expected = {"uniform": 2, "normal": 3 if pose else 2, "box": 3, "mismatch": 1}[kind]
        if len(numbers) != expected:
            raise ScenarioError(f"{where}: {kind} takes {expected} number{'s' * (expected > 1)}, got {len(numbers)}")
        problem = (
            "box is for simulation.initial_pose" if kind == "box" and not pose
            else f"{POSE_KEY} takes box:dx,dy,dθ or normal:sx,sy,sθ" if pose and kind not in ("box", "normal")
            else f"mismatch is for a plant key ({', '.join(PLANT_KEYS)})" if kind == "mismatch" and not plant
            else "mismatch takes 0 <= f < 1" if kind == "mismatch" and not 0 <= numbers[0] < 1
            else "uniform takes a <= b" if kind == "uniform" and numbers[0] > numbers[1]
            else "the spreads must be >= 0" if (kind == "box" or (kind == "normal" and pose)) and min(numbers) < 0
            else "sigma must be >= 0" if kind == "normal" and not pose and numbers[1] < 0
            else None
        )  # fmt: skip
        if problem:
            raise ScenarioError(f"{where}: {problem}")
        return cls(key, kind, numbers)

    def draw(self, rng: np.random.Generator, runs: int, base: Any) -> list[Any]:
        """``runs`` values: floats, poses as 3-tuples, or ``--set`` texts for a choice; ``base`` is the scenario's."""
        v = self.values
        if self.kind == "choice":
            return [v[i] for i in rng.integers(0, len(v), size=runs)]
        if self.key == POSE_KEY:
            spread = np.asarray(v)
            unit = rng.uniform(-1, 1, (runs, 3)) if self.kind == "box" else rng.normal(0, 1, (runs, 3))
            noise = unit * spread
            return [tuple(float(a) for a in np.asarray(base) + row) for row in noise]
        if self.kind == "uniform":
            return [float(x) for x in rng.uniform(v[0], v[1], runs)]
        if self.kind == "normal":
            return [float(x) for x in rng.normal(v[0], v[1], runs)]
        return [float(base * (1 + u)) for u in rng.uniform(-v[0], v[0], runs)]  # mismatch


def _setting(key: str, value: Any) -> str:
    """The ``--set`` text of a drawn value."""
    if isinstance(value, str):
        return f"{key}={value}"
    if isinstance(value, tuple):
        return f"{key}=[{', '.join(repr(a) for a in value)}]"
    return f"{key}={value!r}"


def _at(data: dict[str, Any], key: str) -> Any:
    node: Any = data
    for part in key.split("."):
        node = node[part] if isinstance(node, dict) and part in node else None
    return node


@dataclass
class Outcome:
    """One run of a batch: its draws, its status, and (when it ran) its metrics and path."""

    run: int
    drawn: dict[str, Any]
    status: str = "refused"
    error: str | None = None
    metrics: dict[str, Any] | None = None
    pose: np.ndarray | None = field(default=None, repr=False)


def draws(base: Scenario, varies: list[Vary], runs: int, seed: int) -> list[dict[str, Any]]:
    """Each run's drawn values, key → value, reproducible from ``seed`` (one generator, the keys in order)."""
    if not 1 <= runs <= MAX_RUNS:
        raise ScenarioError(f"--runs must be 1 to {MAX_RUNS}, got {runs}")
    keys = [v.key for v in varies]
    if len(set(keys)) != len(keys):
        raise ScenarioError(f"--vary: {next(k for k in keys if keys.count(k) > 1)} is drawn twice")
    rng = np.random.default_rng(seed)
    resolved = base.resolved()
    columns = {vary.key: vary.draw(rng, runs, _at(resolved, vary.key)) for vary in varies}
    return [{key: column[i] for key, column in columns.items()} for i in range(runs)]


def run_batch(
    source: str | Path | dict[str, Any] | None,
    varies: list[Vary],
    runs: int,
    *,
    seed: int = 0,
    overrides: list[str] = (),
    lanes: int = LANES,
    workers: int | None = None,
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
    groups: dict[tuple[str, ...], list[tuple[Outcome, Scenario]]] = {}
    for outcome in outcomes:
        own = [_setting(k, v) for k, v in outcome.drawn.items() if k not in (*PLANT_KEYS, POSE_KEY)]
        try:
            full = load_scenario(data, [*own, *(_setting(k, v) for k, v in outcome.drawn.items())])
        except CnpcError as exc:
            outcome.error = str(exc)
            continue
        groups.setdefault(tuple(own), []).append((outcome, full))
    finished = runs - sum(len(g) for g in groups.values())
    for own, members in groups.items():
        side = load_scenario(data, list(own))
        for count in _run_group(side, members, max(1, lanes), workers):
            finished += count
            if done is not None:
                done(finished)
    return base, outcomes


def _run_group(side: Scenario, members: list[tuple[Outcome, Scenario]], lanes: int, workers: int | None):
    """Run one group's members (yielding how many finished as they finish), filling their outcomes."""
    from cnpc.pipeline import build_scenario_controller, plan_scenario

    try:
        planned = plan_scenario(side)
        controller = build_scenario_controller(side)
    except CnpcError as exc:
        for outcome, _ in members:
            outcome.status, outcome.error = "failed", str(exc)
        yield len(members)
        return
    if getattr(controller, "compiled", None) is None:
        yield from _pooled(side, members, workers)
        return
    lanes = min(lanes, len(members))
    for start in range(0, len(members), lanes):
        chunk = members[start : start + lanes]
        _vmapped(side, planned, controller, chunk + [chunk[-1]] * (lanes - len(chunk)), len(chunk))
        yield len(chunk)


def _vmapped(side: Scenario, planned: Any, controller: Any, members: list, real: int) -> None:
    """The first ``real`` of ``members`` (the rest repeat the last, to keep one program's shape) as one
    vmapped compiled loop."""
    sim, reference = side.simulation, planned.reference
    poses = [np.asarray(full.initial_pose, dtype=float) for _, full in members]
    offers = [controller.compiled(controller.reset(reference, pose.copy())) for pose in poses]
    pure = offers[0]
    stack = lambda *leaves: jnp.stack([jnp.asarray(a) for a in leaves])  # noqa: E731
    carry = jax.tree.map(stack, *(o.carry for o in offers))
    params = jax.tree.map(stack, *(PlantParams.of(full.robot, full.simulation.disturbance) for _, full in members))
    state = jnp.asarray(np.stack([np.concatenate([p, [0.0, 0.0]]) for p in poses]))
    plant_step = parametric_step(sim.sample_time, sim.integrator, sim.substeps, side.robot.limit_wheel_speed)
    statics = (sim.sample_time, sim.integrator, sim.substeps, side.robot.limit_wheel_speed)
    program = programs.compiled(
        f"batch {CHUNK} | plant {statics} | {programs.describe(pure.step)}",
        lambda: jax.jit(jax.vmap(chunk_scan(plant_step, pure.step, sim.sample_time, CHUNK), (None, 0, 0, 0, None))),
        (pure.args, params, carry, state, jnp.asarray(0)),
    )
    K = reference.samples
    rows, seconds = [], 0.0
    loop = (carry, state)
    for c in range(max(1, math.ceil(K / CHUNK))):
        clock = time.perf_counter()
        loop, out = program(pure.args, params, *loop, jnp.asarray(c * CHUNK))
        out = jax.device_get(out)
        seconds += time.perf_counter() - clock
        rows.append(out)
    states, taus, raw = jax.tree.map(lambda *a: np.concatenate(a, axis=1)[:, :K], *rows)
    step_seconds = np.full(K, seconds / (K * len(members)))
    plan = planned if planned.detours else None
    for lane, (outcome, full) in enumerate(members[:real]):
        try:
            check_torques(taus[lane], sim.sample_time)
        except CnpcError as exc:
            outcome.status, outcome.error = "failed", str(exc)
            continue
        info = {k: np.asarray(v, dtype=float) for k, v in pure.rows(jax.tree.map(itemgetter(lane), raw)).items()}
        result = RunResult(
            reference=reference, pose=states[lane, :, :3], speeds=states[lane, :, 3:], torques=taus[lane],
            step_seconds=step_seconds, info=info, robot=full.robot, controller=controller.name,
            obstacles=side.obstacle_shapes(), plan=plan,
        )  # fmt: skip
        _finish(outcome, result)


def _finish(outcome: Outcome, result: RunResult) -> None:
    """Fill ``outcome`` from a run that completed: its metrics, its path and whether it diverged."""
    metrics = result.metrics
    late = metrics["max_abs_error"].get("position_steady")
    outcome.status = "diverged" if late is not None and late > DIVERGED else "ok"
    outcome.metrics, outcome.pose = metrics, np.asarray(result.pose[:, :2])


def _one(side: dict[str, Any], full: dict[str, Any]) -> tuple[str | None, RunResult | None]:
    """One run of a pooled group, in a worker: the scenario's controller on the drawn plant."""
    from cnpc.pipeline import build_plant, build_scenario_controller, plan_scenario
    from cnpc.simulate import simulate

    try:
        side_scenario, drawn = load_scenario(side), load_scenario(full)
        planned = plan_scenario(side_scenario)
        controller = build_scenario_controller(side_scenario)
        result = simulate(build_plant(drawn), controller, planned.reference, drawn.initial_pose,
                          obstacles=side_scenario.obstacle_shapes())  # fmt: skip
        return None, result
    except CnpcError as exc:
        return str(exc), None
    except Exception as exc:  # a failed run is a row, never the end of the batch
        return f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"[:300], None


def _pooled(side: Scenario, members: list[tuple[Outcome, Scenario]], workers: int | None):
    """A group whose controller has no compiled step: its runs in a process pool, one by one."""
    workers = max(1, min(workers or os.cpu_count() or 1, len(members)))
    context = multiprocessing.get_context("spawn")  # JAX is not fork-safe
    side_data = side.resolved()
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        futures = [pool.submit(_one, side_data, full.resolved()) for _, full in members]
        for (outcome, _), future in zip(members, futures, strict=True):
            error, result = future.result()
            if result is None:
                outcome.status, outcome.error = "failed", error
            else:
                _finish(outcome, result)
            yield 1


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

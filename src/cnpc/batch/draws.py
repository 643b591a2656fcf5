"""The drawn keys of a batch: ``--vary KEY=SPEC`` parsed (`Vary`), and each run's values drawn (`draws`)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from cnpc.errors import ScenarioError
from cnpc.scenario import Scenario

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


def setting(key: str, value: Any) -> str:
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

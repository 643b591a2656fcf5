"""The scenario: one run described by a TOML file, validated, with overrides.

Every key has a default, so an empty file is the thesis's lemniscate case
study (§5.4.1).  `docs/scenario.md` lists every key with its unit and meaning.

Loading never raises anything but `ScenarioError`, whose message is one line
that names the key and the problem, e.g.
``robot.mass: must be greater than 0 (got -1.0)``.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal, Union

import tomli_w
from pydantic import Field, ValidationError, model_validator

from cnpc.errors import ScenarioError
from cnpc.identify import IdentifierSettings
from cnpc.robot import Disturbance, Integrator, RobotParams
from cnpc.settings import Settings
from cnpc.trajectory import Reference, circle, lemniscate, square, waypoints

Point = Annotated[tuple[float, ...], Field(min_length=2, max_length=2)]
Pose = Annotated[tuple[float, ...], Field(min_length=3, max_length=3)]
PositivePair = Annotated[tuple[Annotated[float, Field(gt=0)], ...], Field(min_length=2, max_length=2)]


class Simulation(Settings):
    """How the closed loop is simulated (``[simulation]``)."""

    sample_time: float = Field(0.5, gt=0, description="Ts, s")
    samples: int | None = Field(None, ge=2, description="K; default: the trajectory's own")
    duration: float | None = Field(None, gt=0, description="K Ts, s; alternative to samples")
    initial_pose: Pose | None = Field(None, description="[x, y, θ] at k = 0 (m, m, rad); default: the case study's")
    seed: int = Field(0, description="seed of every random draw of the run")
    disturbance: Disturbance = Field(default_factory=Disturbance)
    integrator: Integrator = Field("rk4", description="'rk4' sub-steps or the thesis's 'euler' (3.20-3.22)")
    substeps: int = Field(20, ge=1, description="integration sub-steps per sample")

    @model_validator(mode="after")
    def _samples_or_duration(self) -> Simulation:
        if self.samples is not None and self.duration is not None:
            raise ValueError("give samples or duration, not both")
        if self.duration is not None and round(self.duration / self.sample_time) < 2:
            raise ValueError("duration must cover at least 2 samples")
        return self


class Lemniscate(Settings):
    """(5.306–5.308): x = c_x + a_x sin(2πt/P), y = c_y + a_y sin(4πt/P)."""

    kind: Literal["lemniscate"] = "lemniscate"
    center: Point = (0.75, 0.0)
    amplitude: PositivePair = (0.75, 1.0)
    period: float = Field(50.0, gt=0, description="P, s")

    def build(self, samples: int | None, sample_time: float) -> Reference:
        return lemniscate(samples or 100, sample_time, self.center, self.amplitude, self.period)


class Circle(Settings):
    """(5.309–5.311): x = c_x + R cos(Ωt), y = c_y + R sin(Ωt)."""

    kind: Literal["circle"] = "circle"
    center: Point = (0.0, 0.0)
    radius: float = Field(1.0, gt=0, description="R, m")
    angular_rate: float = Field(0.1, description="Ω, rad/s (negative: clockwise)")

    @model_validator(mode="after")
    def _turns(self) -> Circle:
        if self.angular_rate == 0:
            raise ValueError("angular_rate must not be zero")
        return self

    def build(self, samples: int | None, sample_time: float) -> Reference:
        return circle(samples or 130, sample_time, self.center, self.radius, self.angular_rate)


class Square(Settings):
    """The square of §5.3.3 (DESIGN.md decision 1), counter-clockwise from ``origin``."""

    kind: Literal["square"] = "square"
    origin: Point = (0.0, 0.0)
    side: float = Field(1.0, gt=0, description="side length, m")
    samples_per_side: int = Field(16, ge=1)

    def build(self, samples: int | None, sample_time: float) -> Reference:
        return square(samples, sample_time, self.origin, self.side, self.samples_per_side)


class Waypoints(Settings):
    """A polyline through ``points`` at a constant path ``speed``."""

    kind: Literal["waypoints"] = "waypoints"
    points: tuple[Point, ...] = Field(min_length=2, description="[[x, y], ...], m")
    speed: float = Field(0.125, gt=0, description="path speed, m/s")

    def build(self, samples: int | None, sample_time: float) -> Reference:
        return waypoints(self.points, self.speed, sample_time, samples)


Trajectory = Annotated[Union[Lemniscate, Circle, Square, Waypoints], Field(discriminator="kind")]


class Kanayama(Settings):
    """The classical comparator: Kanayama's law (5.214) plus an inverse-dynamics step.

    Gains are in the units of (5.214): k_x in 1/s, k_y in 1/m², k_θ in 1/m.
    The defaults are the best of a 5 × 5 × 5 grid over the three case studies
    (``benchmarks/tune_kanayama.py``).
    """

    kind: Literal["kanayama"] = "kanayama"
    kx: float = Field(1.5, gt=0, description="k_x, 1/s")
    ky: float = Field(25.0, gt=0, description="k_y, 1/m^2")
    ktheta: float = Field(8.0, gt=0, description="k_θ, 1/m")


Controller = Annotated[Union[Kanayama], Field(discriminator="kind")]


class Obstacle(Settings):
    """A static axis-aligned box obstacle (§6.3)."""

    center: Point = Field(description="[x, y] of the box's centre, m")
    size: PositivePair = Field(description="[length along x, width along y], m")


class Scenario(Settings):
    """One run: robot, simulation, trajectory, controller, identifier and obstacles."""

    name: str = Field("lemniscate", description="label of the run")
    robot: RobotParams = Field(default_factory=RobotParams)
    simulation: Simulation = Field(default_factory=Simulation)
    trajectory: Trajectory = Field(default_factory=Lemniscate)
    controller: Controller = Field(default_factory=Kanayama)
    identifier: IdentifierSettings = Field(default_factory=IdentifierSettings)
    obstacles: tuple[Obstacle, ...] = ()

    @model_validator(mode="before")
    @classmethod
    def _default_kinds(cls, data: Any) -> Any:
        if isinstance(data, dict):
            data = dict(data)
            for section, kind in (("trajectory", "lemniscate"), ("controller", "kanayama")):
                value = data.get(section)
                if isinstance(value, dict) and "kind" not in value:
                    data[section] = {"kind": kind, **value}
        return data

    @property
    def samples(self) -> int | None:
        """K from ``samples`` or ``duration``; None for the trajectory's own default."""
        sim = self.simulation
        if sim.duration is not None:
            return round(sim.duration / sim.sample_time)
        return sim.samples

    @property
    def initial_pose(self) -> tuple[float, float, float]:
        """The initial pose: the given one, or the case study's (§5.4), or the path's start."""
        if self.simulation.initial_pose is not None:
            return self.simulation.initial_pose
        traj = self.trajectory
        if isinstance(traj, Lemniscate):
            return (0.75, -0.25, math.pi / 2)
        if isinstance(traj, Circle):
            return (1.1, -0.5, math.pi / 2)
        if isinstance(traj, Square):
            return (traj.origin[0], traj.origin[1] - 0.1, 0.0)
        ref = self.reference()
        return (float(ref.pose[0, 0]), float(ref.pose[0, 1]), float(ref.pose[0, 2]))

    def reference(self) -> Reference:
        """Build the reference trajectory this scenario describes."""
        return self.trajectory.build(self.samples, self.simulation.sample_time)

    def resolved(self) -> dict[str, Any]:
        """Every key with its value, defaults filled in: a file that repeats the run exactly."""
        data = self.model_dump(mode="python")
        data["simulation"]["initial_pose"] = list(self.initial_pose)
        if data["simulation"]["samples"] is None and data["simulation"]["duration"] is None:
            data["simulation"]["samples"] = self.reference().samples
        return _drop_none(data)


def _drop_none(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _drop_none(v) for k, v in value.items() if v is not None}
    if isinstance(value, (list, tuple)):
        return [_drop_none(v) for v in value]
    return value


def _describe(error: dict[str, Any]) -> str:
    """One line for one pydantic error: ``key.path: problem``."""
    tags = {"lemniscate", "circle", "square", "waypoints", "kanayama"}  # discriminated-union tags in error paths
    loc = [str(p) for p in error["loc"] if not (isinstance(p, str) and p in tags)]
    kind, ctx, value = error["type"], error.get("ctx") or {}, error.get("input")
    path = ".".join(loc)
    if kind == "extra_forbidden":
        return f"{path}: unknown key"
    if kind == "union_tag_invalid":
        return f"{path}.kind: unknown kind {ctx.get('tag')!r} (expected one of {ctx.get('expected_tags')})"
    if kind == "missing":
        return f"{path}: required key is missing"
    if kind == "finite_number":
        return f"{path}: must be a finite number (got {value})"
    if kind in ("greater_than", "greater_than_equal"):
        op = ">" if kind == "greater_than" else ">="
        bound = ctx.get("gt", ctx.get("ge"))
        return f"{path}: must be {op} {bound} (got {value!r})"
    if kind == "too_short":
        return f"{path}: needs at least {ctx.get('min_length')} items (got {ctx.get('actual_length')})"
    if kind == "too_long":
        return f"{path}: takes at most {ctx.get('max_length')} items (got {ctx.get('actual_length')})"
    if kind == "value_error":
        return f"{path or 'scenario'}: {error['msg'].removeprefix('Value error, ')}"
    return f"{path}: {error['msg'].lower()} (got {value!r})"


def _validation_message(exc: ValidationError) -> str:
    errors = exc.errors()
    line = _describe(errors[0])
    if len(errors) > 1:
        line += f" (and {len(errors) - 1} more problem{'s' if len(errors) > 2 else ''})"
    return line


def parse_override(text: str) -> tuple[list[str], Any]:
    """Split ``key.path=value`` into the key path and a TOML-typed value.

    The value is read as a TOML value (``0.7``, ``true``, ``[1, 2]``,
    ``"circle"``); a bare word that is not valid TOML is taken as a string,
    so ``--set trajectory.kind=circle`` works without shell quoting.
    """
    key, sep, raw = text.partition("=")
    path = key.strip().split(".")
    if not sep or not all(path):
        raise ScenarioError(f"--set {text!r}: expected key.path=value")
    raw = raw.strip()
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        if not raw or any(c in raw for c in "[]{}\"'=,"):
            raise ScenarioError(f"--set {key.strip()}: {raw!r} is not a valid value") from None
        value = raw
    return path, value


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """A copy of ``data`` with each ``key.path=value`` of ``overrides`` set in it."""
    result = _copy_tree(data)
    for text in overrides:
        path, value = parse_override(text)
        node = result
        for i, part in enumerate(path[:-1]):
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ScenarioError(f"--set {'.'.join(path)}: {'.'.join(path[: i + 1])} is not a table")
            node = child
        node[path[-1]] = value
    return result


def _copy_tree(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _copy_tree(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_copy_tree(v) for v in value]
    return value


def read_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file into a dictionary, or raise `ScenarioError` naming the problem."""
    p = Path(path)
    if not p.exists():
        raise ScenarioError(f"{p}: no such file")
    if not p.is_file():
        raise ScenarioError(f"{p}: not a file")
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{p}: not valid TOML ({exc})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{p}: cannot be read ({exc})") from None


def load_scenario(source: str | Path | dict[str, Any] | None = None, overrides: list[str] = ()) -> Scenario:
    """Load and validate a scenario.

    Parameters
    ----------
    source : path, dict or None
        A TOML file, a dictionary of the same shape, or None for the defaults
        (the thesis's lemniscate case).
    overrides : list of str
        ``key.path=value`` settings applied on top (the CLI's ``--set``).

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        With a one-line message naming the key and the problem.

    Examples
    --------
    >>> load_scenario({"trajectory": {"kind": "circle"}}).initial_pose
    (1.1, -0.5, 1.5707963267948966)
    """
    where = ""
    if source is None:
        data: dict[str, Any] = {}
    elif isinstance(source, dict):
        data = source
    else:
        data = read_toml(source)
        where = f"{source}: "
        data.setdefault("name", Path(source).stem)
    data = apply_overrides(data, list(overrides))
    try:
        scenario = Scenario.model_validate(data)
        scenario.reference()  # a reference that cannot be built is a bad scenario
    except ValidationError as exc:
        raise ScenarioError(where + _validation_message(exc)) from None
    except ScenarioError:
        raise
    except ValueError as exc:  # TrajectoryError and friends
        raise ScenarioError(f"{where}trajectory: {exc}") from None
    return scenario


def dump_scenario(scenario: Scenario) -> str:
    """The fully resolved scenario as TOML text (see `Scenario.resolved`)."""
    return tomli_w.dumps(scenario.resolved())

"""Particle swarm re-planning (§6.2.1.3, 6.9–6.16), vectorised over the particles.

The search space: n_v = φ − 2 via-points between the start and end points, in
the frame of the start→end chord (u along it, w across), each free to move
along the chord as well as across it (dimension 2 n_v; docs/thesis.md, S2:
the thesis's x-parametrisation fails on a vertical side and, with u fixed on
a grid, cannot clear a box that spans most of the chord efficiently).  A
particle's path is start → via-points sorted by u → end.

Fitness (6.11–6.15): Fit = MD / CA, with MD the path length (6.14) and
CA = CA₁ & CA₂: no via-point inside a grown obstacle by the obstacle model
(6.11), no segment through one (6.12, judged with a small margin); an
infeasible particle has Fit = ∞.

Update (6.9, 6.10) with an inertia weight and a velocity clamp: the plain
update (no inertia term, c₁ = c₂ = 2) lets velocities grow without bound; we
use V ← ω V + c₁ r₁ (pbest − y) + c₂ r₂ (gbest − y) with ω = 0.72 and
|V| ≤ 0.2 of the chord length per coordinate, the usual stabilisation.
The swarm starts around the spline's knots on the chosen side lifted by a
millimetre (every particle a jittered copy, `cnpc.cognition.planner`), so
the search begins feasible; the dimension is 2 max(φ − 2, inner knots).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cnpc.cognition.obstacle import ObstacleModel
from cnpc.geometry import Obstacle, segments_cross


@dataclass(frozen=True)
class ChordFrame:
    """The start→end chord's frame: u along the chord from ``start``, w to its left."""

    start: np.ndarray
    axis: np.ndarray  # unit vector along the chord
    length: float

    @classmethod
    def of(cls, start: np.ndarray, end: np.ndarray) -> ChordFrame:
        d = np.asarray(end, dtype=float) - start
        length = float(np.hypot(*d))
        return cls(np.asarray(start, dtype=float), d / length, length)

    def to_world(self, uw: np.ndarray) -> np.ndarray:
        """World points of chord coordinates (..., 2)."""
        u, w = uw[..., 0:1], uw[..., 1:2]
        normal = np.array([-self.axis[1], self.axis[0]])
        return self.start + u * self.axis + w * normal

    def to_chord(self, p: np.ndarray) -> np.ndarray:
        """Chord coordinates of world points (..., 2)."""
        d = np.asarray(p, dtype=float) - self.start
        normal = np.array([-self.axis[1], self.axis[0]])
        return np.stack([d @ self.axis, d @ normal], axis=-1)


def fitness(paths: np.ndarray, grown: tuple[Obstacle, ...], models: list[ObstacleModel], margin: float) -> np.ndarray:
    """Fit (6.15) of each path (P, n, 2) in world coordinates: its length, or ∞ when it is not clear."""
    md = np.sum(np.hypot(*np.moveaxis(np.diff(paths, axis=1), -1, 0)), axis=-1)  # (6.14)
    clear = np.ones(paths.shape[0], dtype=bool)
    for obstacle, model in zip(grown, models, strict=True):
        clear &= ~model.inside(paths[:, 1:-1]).any(axis=1)  # CA₁ (6.11)
        clear &= ~segments_cross(paths[:, :-1], paths[:, 1:], obstacle.vertices, margin).any(axis=1)  # CA₂ (6.12)
    return np.where(clear, md, np.inf)  # MD / CA (6.15), CA ∈ {0, 1}


@dataclass(frozen=True)
class SwarmResult:
    """The best path found, its fitness and the iterations run."""

    path: np.ndarray
    fitness: float
    iterations: int


def swarm(
    frame: ChordFrame,
    initial: np.ndarray,
    grown: tuple[Obstacle, ...],
    models: list[ObstacleModel],
    margin: float,
    rng: np.random.Generator,
    population: int = 100,
    iterations: int = 100,
    c1: float = 2.0,
    c2: float = 2.0,
    inertia: float = 0.72,
    clamp: float = 0.2,
) -> SwarmResult:
    """Search via-points (n_v, 2 chord coordinates) starting around ``initial`` (n_v, 2).

    ``models`` are the grown obstacles' networks, for CA₁.  Returns the best
    path in world coordinates, start and end included.
    """
    n_v = initial.shape[0]
    scale = frame.length
    ends = np.array([[0.0, 0.0], [frame.length, 0.0]])

    def paths_of(y: np.ndarray) -> np.ndarray:
        vias = np.take_along_axis(y, np.argsort(y[..., 0], axis=-1)[..., None], axis=-2)
        chord = np.concatenate([np.broadcast_to(ends[0], (y.shape[0], 1, 2)), vias,
                                np.broadcast_to(ends[1], (y.shape[0], 1, 2))], axis=1)  # fmt: skip
        return frame.to_world(chord)

    y = initial[None] + rng.normal(0.0, 0.02 * scale, (population, n_v, 2))
    y[0] = initial
    v = rng.uniform(-0.05 * scale, 0.05 * scale, (population, n_v, 2))
    fit = fitness(paths_of(y), grown, models, margin)
    pbest, pbest_fit = y.copy(), fit.copy()
    g = int(np.argmin(pbest_fit))
    vmax = clamp * scale
    for _ in range(iterations):
        r1, r2 = rng.uniform(size=y.shape), rng.uniform(size=y.shape)
        v = inertia * v + c1 * r1 * (pbest - y) + c2 * r2 * (pbest[g] - y)  # (6.9)
        v = np.clip(v, -vmax, vmax)
        y = y + v  # (6.10)
        fit = fitness(paths_of(y), grown, models, margin)
        better = fit < pbest_fit
        pbest[better], pbest_fit[better] = y[better], fit[better]
        g = int(np.argmin(pbest_fit))
    return SwarmResult(paths_of(pbest[g : g + 1])[0], float(pbest_fit[g]), iterations)

"""Detection (§6.2.1.1, Figs. 6.5–6.6): where the reference enters and leaves the grown obstacles, and the side.

The reference's samples are put through the obstacle models one by one.  The
start point is the sample before the first one inside a grown obstacle; the
end point is the first sample after it that is outside every grown obstacle
again (so obstacles that touch or overlap along the path make one detour); φ
is the number of samples from start to end.  The side is chosen from the
start, centre and end points (Fig. 6.6): the detour passes on the side of the
start–end chord away from the obstacles' centre, which is the shorter way
round a convex obstacle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cnpc.cognition.obstacle import ObstacleModel
from cnpc.cognition.shortest import PlanningError
from cnpc.geometry import Obstacle


@dataclass(frozen=True)
class Encounter:
    """One stretch of the reference that runs through grown obstacles.

    Attributes
    ----------
    start, end : int
        Sample indices of the start point (last sample before) and the end point (first sample after).
    obstacles : tuple of int
        Indices of the grown obstacles the stretch enters.
    side : int
        +1: pass on the left of the start→end chord, −1: on the right.
    """

    start: int
    end: int
    obstacles: tuple[int, ...]
    side: int

    @property
    def samples(self) -> int:
        """φ, the number of sample intervals between start and end."""
        return self.end - self.start


def inside_matrix(points: np.ndarray, models: list[ObstacleModel]) -> np.ndarray:
    """C_o > ½ for each point (K, 2) and model: (K, n_obstacles) booleans."""
    if not models:
        return np.zeros((len(points), 0), dtype=bool)
    return np.column_stack([m.inside(points) for m in models])


def choose_side(start: np.ndarray, end: np.ndarray, centre: np.ndarray) -> int:
    """Fig. 6.6: +1 (left of start→end) when the centre lies right of the chord, else −1."""
    chord, to_centre = end - start, centre - start
    return -1 if chord[0] * to_centre[1] - chord[1] * to_centre[0] > 0 else 1


def first_encounter(
    points: np.ndarray, grown: tuple[Obstacle, ...], models: list[ObstacleModel], from_sample: int = 0
) -> Encounter | None:
    """The first stretch at or after ``from_sample`` that enters a grown obstacle, or None.

    ``models`` are the grown obstacles' networks (`ObstacleModel.of`), one each.

    Raises
    ------
    PlanningError
        If a grown obstacle covers the path's first or last sample.
    """
    inside = inside_matrix(points, models)
    hit = inside.any(axis=1)
    if hit[0]:
        raise PlanningError(f"obstacle {int(np.argmax(inside[0]))} (grown by the robot's size) covers the start")
    if hit[-1]:
        raise PlanningError(f"obstacle {int(np.argmax(inside[-1]))} (grown by the robot's size) covers the goal")
    candidates = np.flatnonzero(hit[from_sample:])
    if candidates.size == 0:
        return None
    first = from_sample + int(candidates[0])
    end = first + int(np.argmax(~hit[first:]))
    touched = tuple(int(i) for i in np.flatnonzero(inside[first:end].any(axis=0)))
    centre = np.mean([grown[i].vertices.mean(axis=0) for i in touched], axis=0)
    return Encounter(first - 1, end, touched, choose_side(points[first - 1], points[end], centre))

"""The exact yardstick: the shortest path between two points around convex obstacles (a visibility graph).

Nodes are the two end points and the obstacles' vertices pushed out by a
hair; an edge joins two nodes whose segment does not pass through any
obstacle's interior (grown by ``margin``); Dijkstra finds the shortest path.
With convex polygonal obstacles the shortest collision-free path is a
polyline through such vertices, so this is exact (up to the push).  It serves
as `method = "shortest"` and as the check every other planner is judged by
(docs/thesis.md, S4).
"""

from __future__ import annotations

import heapq

import numpy as np

from cnpc.errors import CnpcError
from cnpc.geometry import Obstacle, segments_cross

PUSH = 1e-7  # m: how far a vertex node is moved out of its polygon, so paths along edges count as clear


class PlanningError(CnpcError, ValueError):
    """No collision-free detour exists (an obstacle covers the start or goal, or no passage is left)."""


def _nodes(obstacles: tuple[Obstacle, ...], margin: float) -> np.ndarray:
    nodes = []
    for obstacle in obstacles:
        v = obstacle.vertices
        centre = v.mean(axis=0)
        out = v - centre
        out /= np.hypot(out[:, 0], out[:, 1])[:, None]
        nodes.append(v + (margin + PUSH) * 1.5 * out)
    return np.vstack(nodes) if nodes else np.empty((0, 2))


def shortest_path(
    start: np.ndarray, end: np.ndarray, obstacles: tuple[Obstacle, ...], margin: float = 0.0
) -> np.ndarray:
    """The shortest polyline from ``start`` to ``end`` (2,) that stays out of every obstacle, (n, 2).

    Raises
    ------
    PlanningError
        When no such path exists.
    """
    points = np.vstack([start, end, _nodes(obstacles, margin)])
    n = len(points)
    a, b = np.repeat(points, n, axis=0), np.tile(points, (n, 1))
    blocked = np.zeros(n * n, dtype=bool)
    for obstacle in obstacles:
        blocked |= segments_cross(a, b, obstacle.vertices, margin)
    length = np.hypot(*(b - a).T).reshape(n, n)
    free = ~blocked.reshape(n, n)
    best, previous = np.full(n, np.inf), np.full(n, -1)
    best[0] = 0.0
    queue = [(0.0, 0)]
    while queue:
        d, i = heapq.heappop(queue)
        if d > best[i]:
            continue
        if i == 1:
            break
        for j in np.flatnonzero(free[i]):
            nd = d + length[i, j]
            if nd < best[j]:
                best[j], previous[j] = nd, i
                heapq.heappush(queue, (nd, int(j)))
    if not np.isfinite(best[1]):
        raise PlanningError("no collision-free passage between the detour's start and end points")
    path, i = [1], 1
    while i != 0:
        i = int(previous[i])
        path.append(i)
    return points[path[::-1]]


def path_length(path: np.ndarray) -> float:
    """D of (6.7): the summed lengths of a polyline's segments, m."""
    return float(np.sum(np.hypot(*np.diff(path, axis=0).T)))

"""Plane geometry shared by the metrics, the plots and the planners.

Angles are wrapped to (−π, π].  A footprint or an obstacle is a convex polygon,
an ``(n, 2)`` array of vertices in counter-clockwise order, in metres.  An
`Obstacle` is such a shape (rectangles from centre and size are one
constructor); `ObstacleSettings` is its row in a scenario file.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Any

import numpy as np
from pydantic import Field, model_validator

from cnpc.errors import GeometryError
from cnpc.settings import Point, Settings

MAX_VERTICES = 64


def wrap_angle(angle: Any, xp: Any = np) -> Any:
    """Wrap angles to (−π, π], NumPy or ``xp`` arrays (differentiable: the derivative is 1).

    The one statement of the wrap, for the robot-frame error of every controller, the metrics and
    the excitation; −π, wherever it comes out, is taken to π, so NumPy and JAX agree at the boundary
    (they gave ±π before).  NumPy arrays take ``mod(a + π, 2π) − π``; JAX's traced arrays take
    ``atan2(sin a, cos a)``, smooth everywhere for autodiff.  The two agree to an ulp; each keeps the
    arithmetic its callers had, bit for bit (a change of an ulp in the excitation's bearing
    re-trains every identifier slightly differently, and moved the neural N = 1 square off its path).

    Examples
    --------
    >>> float(wrap_angle(np.pi)), float(wrap_angle(-np.pi)), round(float(wrap_angle(3 * np.pi / 2)), 12)
    (3.141592653589793, 3.141592653589793, -1.570796326795)
    """
    a = xp.asarray(angle, dtype=float)
    if xp is np:
        wrapped = np.mod(a + np.pi, 2.0 * np.pi) - np.pi
    else:
        wrapped = xp.arctan2(xp.sin(a), xp.cos(a))
    return xp.where(wrapped == -np.pi, np.pi, wrapped)


def mean_speeds(q_prev: Any, q: Any, sample_time: float, xp: Any = np) -> Any:
    """Mean ``[v̄, ω̄]`` over a sample from its two poses ``(..., 3)``: ``(..., 2)``, NumPy or ``xp`` arrays.

    ``v̄ = (Δp · [cos θ̄, sin θ̄]) / Ts`` with θ̄ the mean heading, ``ω̄ = Δθ / Ts``, Δθ as given (θ
    unwrapped along a run).  The one statement of this estimate: the identifier's body form, the
    controllers' speed estimates, the predictive cost and the identifier's speed bands use it.

    Examples
    --------
    >>> mean_speeds(np.zeros(3), np.array([0.05, 0.0, 0.0]), 0.5).tolist()
    [0.1, 0.0]
    """
    d = q - q_prev
    heading = q_prev[..., 2] + 0.5 * d[..., 2]
    v = (d[..., 0] * xp.cos(heading) + d[..., 1] * xp.sin(heading)) / sample_time
    return xp.stack([v, d[..., 2] / sample_time], axis=-1)


def footprint(pose: np.ndarray, length: float, width: float) -> np.ndarray:
    """The robot's rectangular footprint at ``pose``, centred on the axle's midpoint.

    Parameters
    ----------
    pose : array_like, shape (3,)
        ``[x, y, θ]``.
    length, width : float
        Extent along and across the heading, m.

    Returns
    -------
    numpy.ndarray, shape (4, 2)
        Corners, counter-clockwise.
    """
    x, y, theta = np.asarray(pose, dtype=float)
    hl, hw = 0.5 * length, 0.5 * width
    local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
    c, s = np.cos(theta), np.sin(theta)
    return local @ np.array([[c, s], [-s, c]]) + [x, y]


def box(center: np.ndarray, size: np.ndarray) -> np.ndarray:
    """An axis-aligned box as a polygon: ``center = [x, y]``, ``size = [length_x, width_y]``."""
    cx, cy = center
    hx, hy = 0.5 * size[0], 0.5 * size[1]
    return np.array([[cx + hx, cy + hy], [cx - hx, cy + hy], [cx - hx, cy - hy], [cx + hx, cy - hy]])


def _edge_normals(poly: np.ndarray) -> np.ndarray:
    edges = np.roll(poly, -1, axis=0) - poly
    return np.column_stack([edges[:, 1], -edges[:, 0]])


def polygons_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """True when two convex polygons share interior points (separating axis theorem).

    Polygons that only touch along an edge or at a corner do not overlap.
    """
    for axis in np.vstack([_edge_normals(a), _edge_normals(b)]):
        pa, pb = a @ axis, b @ axis
        if pa.max() <= pb.min() or pb.max() <= pa.min():
            return False
    return True


def _point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances from points ``p`` (n, 2) to the segment a–b."""
    ab = b - a
    t = np.clip(((p - a) @ ab) / (ab @ ab), 0.0, 1.0)
    return np.hypot(*(p - (a + t[:, None] * ab)).T)


def polygon_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Euclidean distance between two convex polygons, 0 when they overlap or touch.

    Examples
    --------
    >>> polygon_distance(box([0, 0], [1, 1]), box([3, 0], [1, 1]))
    2.0
    """
    if polygons_overlap(a, b):
        return 0.0
    best = np.inf
    for p, q in ((a, b), (b, a)):
        for i in range(len(q)):
            best = min(best, float(_point_segment_distance(p, q[i], q[(i + 1) % len(q)]).min()))
    return best


def convex_hull(points: np.ndarray) -> np.ndarray:
    """The convex hull of ``points`` (n, 2), counter-clockwise, without collinear vertices (monotone chain)."""
    pts = sorted(set(map(tuple, np.asarray(points, dtype=float))))
    if len(pts) < 3:
        return np.array(pts)

    def cross(o: tuple, a: tuple, b: tuple) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list[tuple] = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    upper: list[tuple] = []
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])


def segments_cross(a: np.ndarray, b: np.ndarray, polygon: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """Which segments a–b (..., 2) pass through the interior of a convex ``polygon`` (n, 2) grown by ``margin``.

    Separating-axis test, vectorised over the segments: a segment is clear
    when an edge normal of the polygon or the segment's own normal separates
    them by more than ``margin`` (m), so a segment that grazes a corner in
    floating point is not called clear when ``margin`` > 0.
    """
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    normals = _edge_normals(polygon)
    normals = normals / np.hypot(normals[:, 0], normals[:, 1])[:, None]
    proj = polygon @ normals.T  # (n, n_axes)
    pa, pb = a @ normals.T, b @ normals.T  # (..., n_axes)
    separated = (np.minimum(pa, pb) >= proj.max(axis=0) + margin) | (np.maximum(pa, pb) <= proj.min(axis=0) - margin)
    d = b - a
    own = np.stack([d[..., 1], -d[..., 0]], axis=-1)
    length = np.hypot(own[..., 0], own[..., 1])
    own = own / np.where(length > 0, length, 1.0)[..., None]
    on_axis = np.einsum("...k,nk->...n", own, polygon)  # polygon projected on each segment's normal
    at = np.sum(own * a, axis=-1)
    own_separated = (length > 0) & ((on_axis.min(axis=-1) >= at + margin) | (on_axis.max(axis=-1) <= at - margin))
    return ~(separated.any(axis=-1) | own_separated)


def _signed_area(poly: np.ndarray) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def convex_problem(vertices: np.ndarray) -> str | None:
    """Why ``vertices`` (n, 2) is not a proper convex polygon, or None when it is (either orientation)."""
    if vertices.ndim != 2 or vertices.shape[1] != 2 or vertices.shape[0] < 3:
        return "a polygon needs at least 3 [x, y] vertices"
    edges = np.roll(vertices, -1, axis=0) - vertices
    lengths = np.hypot(edges[:, 0], edges[:, 1])
    scale = float(np.max(lengths))
    if np.min(lengths) <= 1e-9 * max(scale, 1e-300):
        return "two consecutive vertices coincide"
    area = _signed_area(vertices)
    if abs(area) <= 1e-12 * scale**2:
        return "the vertices enclose no area"
    cross = edges[:, 0] * np.roll(edges[:, 1], -1) - edges[:, 1] * np.roll(edges[:, 0], -1)
    if np.any(np.sign(area) * cross < -1e-12 * scale**2):
        return "the polygon is not convex (or its edges cross)"
    return None


@dataclass(frozen=True, eq=False)
class Obstacle:
    """A static obstacle: a convex polygon, vertices ``(n, 2)`` counter-clockwise, m.

    Examples
    --------
    >>> Obstacle.box([0.5, 0.0], [0.2, 0.2]).vertices.tolist()
    [[0.6, 0.1], [0.4, 0.1], [0.4, -0.1], [0.6, -0.1]]
    """

    vertices: np.ndarray

    def __post_init__(self) -> None:
        v = np.array(self.vertices, dtype=float)
        problem = convex_problem(v)
        if problem is not None:
            raise GeometryError(f"obstacle: {problem}")
        if _signed_area(v) < 0:
            v = v[::-1].copy()
        v.setflags(write=False)
        object.__setattr__(self, "vertices", v)

    @classmethod
    def box(cls, center: Any, size: Any) -> Obstacle:
        """An axis-aligned rectangle: ``center = [x, y]``, ``size = [length along x, width along y]``, m."""
        return cls(box(np.asarray(center, dtype=float), np.asarray(size, dtype=float)))


MIN_SIZE = 1e-3
"""m: the smallest side of a box obstacle (a millimetre; a box 1e-300 m wide has coinciding vertices)."""


class ObstacleSettings(Settings):
    """One ``[[obstacles]]`` row: a box (``center`` and ``size``) or a convex polygon (``vertices``)."""

    center: Point | None = Field(None, description="[x, y] of a box's centre, m")
    size: tuple[Annotated[float, Field(ge=MIN_SIZE, le=1000)], ...] | None = Field(
        None, min_length=2, max_length=2, description="[length along x, width along y] of a box, m"
    )
    vertices: tuple[Point, ...] | None = Field(
        None, min_length=3, max_length=MAX_VERTICES, description="[[x, y], ...] of a convex polygon, m"
    )

    @model_validator(mode="after")
    def _one_shape(self) -> ObstacleSettings:
        is_box = self.center is not None or self.size is not None
        if is_box and self.vertices is not None:
            raise ValueError("give center and size (a box) or vertices (a polygon), not both")
        if self.vertices is None and (self.center is None or self.size is None):
            raise ValueError("a box needs both center and size (or give vertices)")
        if self.vertices is not None:
            problem = convex_problem(np.asarray(self.vertices, dtype=float))
            if problem is not None:
                raise ValueError(f"vertices: {problem}")
        return self

    def shape(self) -> Obstacle:
        """The obstacle this row describes."""
        if self.vertices is not None:
            return Obstacle(np.asarray(self.vertices, dtype=float))
        return Obstacle.box(self.center, self.size)

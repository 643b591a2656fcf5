"""Plane geometry shared by the metrics, the plots and the planners.

Angles are wrapped to (−π, π].  A footprint or an obstacle is a convex polygon,
an ``(n, 2)`` array of vertices in counter-clockwise order, in metres.
"""

from __future__ import annotations

import numpy as np


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Wrap angles to (−π, π].

    Examples
    --------
    >>> float(wrap_angle(np.pi)), float(wrap_angle(-np.pi)), float(wrap_angle(3 * np.pi / 2))
    (3.141592653589793, 3.141592653589793, -1.5707963267948966)
    """
    a = np.asarray(angle, dtype=float)
    wrapped = np.mod(a + np.pi, 2.0 * np.pi) - np.pi
    return np.where(wrapped == -np.pi, np.pi, wrapped)


def mean_body_speeds(q_prev: np.ndarray, q: np.ndarray, sample_time: float) -> tuple[float, float]:
    """Mean linear and angular speed over the last sample, from two poses ``(3,)``.

    ``v̂ = (Δp · [cos θ̄, sin θ̄]) / Ts`` with θ̄ the mean heading and
    ``ŵ = Δθ / Ts`` (Δθ wrapped), the speed estimate of the Kanayama
    controller and of the identifier's body form.

    Examples
    --------
    >>> mean_body_speeds(np.zeros(3), np.array([0.05, 0.0, 0.0]), 0.5)
    (0.1, 0.0)
    """
    dx, dy = q[0] - q_prev[0], q[1] - q_prev[1]
    dth = float(wrap_angle(q[2] - q_prev[2]))
    heading = q_prev[2] + 0.5 * dth
    return float((dx * np.cos(heading) + dy * np.sin(heading)) / sample_time), dth / sample_time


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

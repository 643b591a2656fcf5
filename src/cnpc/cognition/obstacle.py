"""The neural obstacle model of §6.2.1.1 (6.1–6.4, Figs. 6.3–6.4), and the growth by the robot's size.

Equations
---------
One hidden neuron per edge m of a convex obstacle (M edges = M vertices)::

    IH_m = xw_m x + yw_m y + φ_Im              (6.1)
    OH_m = f(IH_m)                              (6.2)
    C_o  = f(Σ_m OH_m − φ_o),  φ_o = M − 0.5    (6.3)
    f(r) = 1 / (1 + exp(−r / p))                (6.4)

The weights (xw_m, yw_m) are the inward unit normal of edge m and φ_Im its
"free element", so IH_m is the signed distance (m) of (x, y) inside the line
of edge m: every OH_m is near 1 inside the polygon, so the sum is near M and
C_o near f(0.5) ≈ 1; outside at least one OH_m is near 0 and C_o near
f(−0.5) ≈ 0.  p (m) sets how sharp the edges are; a point is inside when
C_o > ½.

Growth (Fig. 6.4): before planning, an obstacle is grown by the robot's half
length Δψ along x and half width Δσ along y (docs/thesis.md, chapter 6, the Fig. 6.4 row; the thesis
allows L/2 ≤ Δψ < L, W/2 ≤ Δσ < W): the grown polygon is the convex hull of
the vertices moved by (±Δψ, ±Δσ), which for a box is the box widened by 2Δψ
and 2Δσ.  Collisions are always judged against the real obstacle and the
robot's real footprint (`cnpc.metrics`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cnpc.geometry import Obstacle, convex_hull


def _sigmoid(r: np.ndarray, steepness: float) -> np.ndarray:
    """f(r) = 1/(1 + e^{−r/p}) (6.4), without overflow for large |r/p|."""
    z = np.clip(np.asarray(r, dtype=float) / steepness, -700.0, 700.0)
    return 1.0 / (1.0 + np.exp(-z))


@dataclass(frozen=True)
class ObstacleModel:
    """The network of Fig. 6.3 for one convex obstacle.

    Attributes
    ----------
    weights : numpy.ndarray, shape (M, 2)
        (xw_m, yw_m): the inward unit normals of the edges.
    biases : numpy.ndarray, shape (M,)
        φ_Im, m.
    steepness : float
        p of (6.4), m.
    """

    weights: np.ndarray
    biases: np.ndarray
    steepness: float

    @classmethod
    def of(cls, obstacle: Obstacle, steepness: float = 1e-3) -> ObstacleModel:
        """The model of ``obstacle`` (vertices counter-clockwise)."""
        v = obstacle.vertices
        edges = np.roll(v, -1, axis=0) - v
        inward = np.column_stack([-edges[:, 1], edges[:, 0]]) / np.hypot(edges[:, 0], edges[:, 1])[:, None]
        return cls(inward, -np.sum(inward * v, axis=1), steepness)

    def output(self, points: np.ndarray) -> np.ndarray:
        """C_o (6.3) at ``points`` (..., 2): near 1 inside the obstacle, near 0 outside."""
        p = np.asarray(points, dtype=float)
        hidden = _sigmoid(p @ self.weights.T + self.biases, self.steepness)  # OH_m (6.1, 6.2)
        return _sigmoid(hidden.sum(axis=-1) - (self.weights.shape[0] - 0.5), self.steepness)

    def inside(self, points: np.ndarray) -> np.ndarray:
        """C_o > ½ at ``points`` (..., 2), booleans."""
        return self.output(points) > 0.5


def grow(obstacle: Obstacle, dpsi: float, dsigma: float) -> Obstacle:
    """The obstacle grown by Δψ along x and Δσ along y (Fig. 6.4): the hull of the shifted vertices."""
    offsets = np.array([[dpsi, dsigma], [-dpsi, dsigma], [-dpsi, -dsigma], [dpsi, -dsigma]])
    moved = (obstacle.vertices[:, None, :] + offsets[None, :, :]).reshape(-1, 2)
    return Obstacle(convex_hull(moved))


def round_corners(obstacle: Obstacle, radius: float, sides: int = 8) -> Obstacle:
    """The obstacle widened by a disk of ``radius`` (a Minkowski sum), the disk drawn as a ``sides``-gon around it.

    A path that clears the result keeps ``radius`` from the obstacle and goes
    round each of its corners on (a polygon about) an arc of that radius, so
    its heading turns over a stretch of path instead of at a point.  The
    polygon circumscribes the disk, so the clearance is at least ``radius``.
    """
    if radius <= 0:
        return obstacle
    angles = np.linspace(0.0, 2.0 * np.pi, sides, endpoint=False)
    disk = radius / np.cos(np.pi / sides) * np.column_stack([np.cos(angles), np.sin(angles)])
    return Obstacle(convex_hull((obstacle.vertices[:, None, :] + disk[None, :, :]).reshape(-1, 2)))

"""The constrained cubic spline of Appendix H (6.5), the no-overshoot interpolant of §6.2.1.2.

Equations (Appendix H; Kruger's constrained cubic spline), for knots
(x_0, y_0) … (x_n, y_n) with increasing x and segment i on [x_{i−1}, x_i]::

    f′(x_i) = 2 / ((x_{i+1} − x_i)/(y_{i+1} − y_i) + (x_i − x_{i−1})/(y_i − y_{i−1}))
              (0 when the slopes on either side differ in sign or one is 0)
    f′(x_0) = 3 (y_1 − y_0) / (2 (x_1 − x_0)) − f′(x_1)/2
    f′(x_n) = 3 (y_n − y_{n−1}) / (2 (x_n − x_{n−1})) − f′(x_{n−1})/2
    f″_i(x_{i−1}) = −2 (f′(x_i) + 2 f′(x_{i−1})) / (x_i − x_{i−1}) + 6 (y_i − y_{i−1}) / (x_i − x_{i−1})²
    f″_i(x_i)     =  2 (2 f′(x_i) + f′(x_{i−1})) / (x_i − x_{i−1}) − 6 (y_i − y_{i−1}) / (x_i − x_{i−1})²
    d_i = (f″_i(x_i) − f″_i(x_{i−1})) / (6 (x_i − x_{i−1}))
    c_i = (x_i f″_i(x_{i−1}) − x_{i−1} f″_i(x_i)) / (2 (x_i − x_{i−1}))
    b_i = ((y_i − y_{i−1}) − c_i (x_i² − x_{i−1}²) − d_i (x_i³ − x_{i−1}³)) / (x_i − x_{i−1})
    a_i = y_{i−1} − b_i x_{i−1} − c_i x_{i−1}² − d_i x_{i−1}³

The thesis's print of f″_i(x_{i−1}) and d_i carries sign slips (its f″_i(x_{i−1})
has +2[…] and its d_i a sum); these are Kruger's published forms, the ones
for which the spline interpolates its knots (tested).  With slopes set to 0
where the data turn, the spline never overshoots its knots.
"""

from __future__ import annotations

import numpy as np


def _slopes(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    dx, dy = np.diff(x), np.diff(y)
    secant = dy / dx
    slope = np.zeros_like(x)
    for i in range(1, len(x) - 1):
        if secant[i - 1] * secant[i] > 0:
            slope[i] = 2.0 / (dx[i] / dy[i] + dx[i - 1] / dy[i - 1])
    if len(x) == 2:
        slope[:] = secant[0]
        return slope
    slope[0] = 1.5 * secant[0] - 0.5 * slope[1]
    slope[-1] = 1.5 * secant[-1] - 0.5 * slope[-2]
    return slope


def coefficients(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(a_i, b_i, c_i, d_i) of each segment, shape (n, 4), for knots ``x`` (increasing) and ``y``."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if x.ndim != 1 or x.shape != y.shape or x.size < 2 or np.any(np.diff(x) <= 0):
        raise ValueError("a spline needs at least 2 knots with increasing x")
    s = _slopes(x, y)
    x0, x1, y0, y1, s0, s1 = x[:-1], x[1:], y[:-1], y[1:], s[:-1], s[1:]
    h, dy = x1 - x0, y1 - y0
    f2_left = -2.0 * (s1 + 2.0 * s0) / h + 6.0 * dy / h**2
    f2_right = 2.0 * (2.0 * s1 + s0) / h - 6.0 * dy / h**2
    d = (f2_right - f2_left) / (6.0 * h)
    c = (x1 * f2_left - x0 * f2_right) / (2.0 * h)
    b = (dy - c * (x1**2 - x0**2) - d * (x1**3 - x0**3)) / h
    a = y0 - b * x0 - c * x0**2 - d * x0**3
    return np.column_stack([a, b, c, d])


def evaluate(x: np.ndarray, y: np.ndarray, at: np.ndarray) -> np.ndarray:
    """The spline through knots (``x``, ``y``) at the abscissae ``at`` (clamped to [x_0, x_n])."""
    coef = coefficients(x, y)
    t = np.clip(np.asarray(at, dtype=float), x[0], x[-1])
    i = np.clip(np.searchsorted(x, t, side="right") - 1, 0, len(x) - 2)
    a, b, c, d = coef[i].T
    return a + b * t + c * t**2 + d * t**3

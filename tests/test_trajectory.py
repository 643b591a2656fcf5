"""References (§5.4): analytic speeds against finite differences, polylines by hand."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cnpc.errors import TrajectoryError
from cnpc.trajectory import circle, lemniscate, square, waypoints


def central(values: np.ndarray, h: float) -> np.ndarray:
    return (values[2:] - values[:-2]) / (2 * h)


@pytest.mark.parametrize(
    "build",
    [
        lambda n, h: lemniscate(n, h),
        lambda n, h: lemniscate(n, h, center=(0.1, 0.2), amplitude=(0.5, 0.3), period=20.0),
        lambda n, h: circle(n, h),
        lambda n, h: circle(n, h, center=(1.0, -1.0), radius=0.5, angular_rate=-0.3),
    ],
)
def test_analytic_speeds_match_finite_differences(build):
    h = 1e-3
    ref = build(20001, h)
    x, y, theta = ref.pose.T
    xd, yd = central(x, h), central(y, h)
    v_fd = np.hypot(xd, yd)  # (5.212)
    np.testing.assert_allclose(ref.v[1:-1], v_fd, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(ref.w[1:-1], central(theta, h), rtol=1e-4, atol=1e-6)  # (5.213) = θ̇_r
    np.testing.assert_allclose(ref.dv[2:-2], central(ref.v, h)[1:-1], rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(ref.dw[2:-2], central(ref.w, h)[1:-1], rtol=1e-4, atol=1e-5)
    # The heading is the direction of motion (5.208–5.209).
    np.testing.assert_allclose(np.cos(theta[1:-1]) * v_fd, xd, atol=1e-6)


def test_lemniscate_is_the_thesis_case():
    ref = lemniscate()
    assert ref.samples == 100 and ref.sample_time == 0.5
    t = ref.t
    np.testing.assert_allclose(ref.pose[:, 0], 0.75 + 0.75 * np.sin(2 * np.pi * t / 50))  # (5.306)
    np.testing.assert_allclose(ref.pose[:, 1], np.sin(4 * np.pi * t / 50), atol=1e-15)  # (5.307)
    # (5.308) is the half-angle form of atan2(ẏ, ẋ); unwrapped, θ_r is continuous.
    assert np.max(np.abs(np.diff(ref.pose[:, 2]))) < 0.5
    assert ref.v.max() == pytest.approx(np.hypot(0.75 * 2 * np.pi / 50, 4 * np.pi / 50), rel=1e-3)


def test_circle_is_the_thesis_case():
    ref = circle()
    assert ref.samples == 130
    np.testing.assert_allclose(ref.pose[:, 2], np.pi / 2 + ref.t / 10)  # (5.311)
    np.testing.assert_allclose(ref.v, 0.1)
    np.testing.assert_allclose(ref.w, 0.1)
    np.testing.assert_allclose(ref.dv, 0.0, atol=1e-15)


def test_square_is_decision_1():
    ref = square()
    assert ref.samples == 65
    corners = {0: (0, 0, 0), 16: (1, 0, np.pi / 2), 32: (1, 1, np.pi), 48: (0, 1, 1.5 * np.pi), 64: (0, 0, 1.5 * np.pi)}
    for k, pose in corners.items():
        np.testing.assert_allclose(ref.pose[k], pose, atol=1e-12)
    np.testing.assert_allclose(ref.pose[5, :2], [5 * 0.0625, 0.0])
    np.testing.assert_allclose(ref.v[:-1], 0.125)
    assert ref.v[-1] == 0.0
    # The turn is taken in the sample before each corner.
    turning = np.flatnonzero(ref.w)
    np.testing.assert_array_equal(turning, [15, 31, 47])
    np.testing.assert_allclose(ref.w[turning], np.pi / 2 / 0.5)
    assert ref.corners == (16, 32, 48)
    assert lemniscate().corners == () and circle().corners == ()
    # The obstacle start and end points of §6.3.3 fall on the grid.
    assert 0.3125 in ref.pose[:17, 0] and 0.6875 in ref.pose[:17, 0]


def test_waypoints_sample_at_the_path_speed_and_stop_at_the_end():
    ref = waypoints([[0, 0], [1, 0], [1, 0.5]], speed=0.2, sample_time=0.5)
    assert ref.samples == 16  # 1.5 m at 0.1 m a sample, plus the start
    np.testing.assert_allclose(ref.pose[-1], [1, 0.5, np.pi / 2])
    np.testing.assert_allclose(ref.pose[12], [1, 0.2, np.pi / 2])
    longer = waypoints([[0, 0], [1, 0]], speed=0.2, sample_time=0.5, samples=15)
    np.testing.assert_allclose(longer.pose[-5:, :2], [[1, 0]] * 5)
    assert np.all(longer.v[-5:] == 0)


def test_window_clamps_at_the_end():
    ref = circle(samples=10)
    assert ref.window(0, 3).tolist() == [0, 1, 2, 3]
    assert ref.window(8, 3).tolist() == [8, 9, 9, 9]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"points": [[0, 0]]}, "at least 2 points"),
        ({"points": [[0, 0], [0, 0]]}, "coincide"),
        ({"points": [[0, 0], [1, np.nan]]}, "finite"),
        ({"points": [[0, 0], [1, 1]], "speed": 0.0}, "speed"),
        ({"points": [0, 1, 2]}, "pairs"),
    ],
)
def test_bad_waypoints_are_refused(kwargs, message):
    with pytest.raises(TrajectoryError, match=message):
        waypoints(**kwargs)


def test_other_bad_parameters_are_refused():
    with pytest.raises(TrajectoryError, match="at least 2 samples"):
        lemniscate(samples=1)
    with pytest.raises(TrajectoryError, match="radius"):
        circle(radius=-1.0)
    with pytest.raises(TrajectoryError, match="zero"):
        circle(angular_rate=0.0)
    with pytest.raises(TrajectoryError, match="side"):
        square(side=0.0)


points = st.lists(st.tuples(st.floats(-3, 3), st.floats(-3, 3)), min_size=2, max_size=6)


@settings(max_examples=50, deadline=None)
@given(points, st.floats(0.05, 0.5))
def test_polyline_samples_lie_on_the_path_and_keep_the_speed(pts, speed):
    pts = np.array(pts)
    if np.any(np.hypot(*np.diff(pts, axis=0).T) <= 1e-12):
        with pytest.raises(TrajectoryError):
            waypoints(pts, speed)
        return
    ref = waypoints(pts, speed)
    steps = np.hypot(*np.diff(ref.pose[:, :2], axis=0).T)
    assert np.all(steps <= speed * 0.5 + 1e-9)  # a chord is never longer than the arc
    np.testing.assert_allclose(ref.pose[0, :2], pts[0])
    np.testing.assert_allclose(ref.pose[-1, :2], pts[-1], atol=1e-9)

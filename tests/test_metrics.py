"""Metrics and geometry against hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest

from cnpc.control.base import Diagnostics
from cnpc.geometry import Obstacle, box, footprint, polygon_distance, polygons_overlap, wrap_angle
from cnpc.metrics import compute_metrics, obstacle_metrics, world_errors
from cnpc.record import Record
from cnpc.robot import RobotParams
from cnpc.trajectory import Reference


def make_result(errors: np.ndarray, torques: np.ndarray | None = None, obstacles=()) -> Record:
    k = errors.shape[0]
    t = np.arange(k) * 0.5
    ref_pose = np.column_stack([t, np.zeros(k), np.zeros(k)])
    ref = Reference(t, ref_pose, np.ones(k), np.zeros(k), np.zeros(k), np.zeros(k), 0.5, "line")
    pose = ref_pose - errors
    if torques is None:
        torques = np.zeros((k, 2))
    speeds = np.column_stack([np.linspace(0, 1, k), np.linspace(0, -2, k)])
    return Record(ref, pose, speeds, torques, np.full(k, 1e-4), Diagnostics(), RobotParams(), "test", tuple(obstacles))


def test_mse_leaves_out_the_initial_offset():
    e = np.zeros((4, 3))
    e[0] = [1.0, 1.0, 1.0]  # k = 0: the initial offset
    e[1:, 0] = [0.1, 0.2, 0.3]
    e[1:, 1] = [0.0, 0.0, -0.3]
    m = compute_metrics(make_result(e))
    assert m["mse"]["x"] == pytest.approx((0.01 + 0.04 + 0.09) / 3)
    assert m["mse"]["y"] == pytest.approx(0.09 / 3)
    assert m["mse"]["theta"] == 0.0
    assert m["mse_all"]["x"] == pytest.approx((1 + 0.14) / 4)
    assert m["max_abs_error"]["x"] == pytest.approx(0.3)
    assert m["max_abs_error"]["position"] == pytest.approx(np.hypot(0.3, 0.3))
    assert m["samples"] == 4


def test_steady_mse_keeps_t_from_ten_seconds():
    e = np.zeros((30, 3))
    e[:20, 0] = 1.0  # t < 10 s
    e[20:, 0] = 0.5
    m = compute_metrics(make_result(e))
    assert m["mse_steady"]["x"] == pytest.approx(0.25)
    short = compute_metrics(make_result(np.zeros((5, 3))))
    assert short["mse_steady"] == {"x": None, "y": None, "theta": None}


def test_speed_error_rms_sees_ringing_by_hand():
    # v_r = 1, w_r = 0; the robot's v runs linearly from 0 to 1 and w from 0 to -2 over 30 samples.
    m = compute_metrics(make_result(np.zeros((30, 3))))
    k = np.arange(20, 30)  # t >= 10 s
    v, w = k / 29, -2 * k / 29
    assert m["speed_error_rms"]["linear"] == pytest.approx(np.sqrt(np.mean((v - 1) ** 2)))
    assert m["speed_error_rms"]["angular"] == pytest.approx(np.sqrt(np.mean(w**2)))
    assert compute_metrics(make_result(np.zeros((5, 3))))["speed_error_rms"] == {"linear": None, "angular": None}


def test_theta_error_is_wrapped():
    e = world_errors(np.array([[0, 0, 3.0]]), np.array([[0, 0, -3.0]]))
    assert e[0, 2] == pytest.approx(6.0 - 2 * np.pi)


def test_peaks_energy_and_smoothness():
    tau = np.array([[0.1, -0.2], [0.236, 0.0], [0.0, 0.05]])
    m = compute_metrics(make_result(np.zeros((3, 3)), tau))
    assert m["peak"]["torque_right"] == pytest.approx(0.236)
    assert m["peak"]["torque_left"] == pytest.approx(0.2)
    assert m["peak"]["linear_speed"] == pytest.approx(1.0)
    assert m["peak"]["angular_speed"] == pytest.approx(2.0)
    assert m["control_energy"] == pytest.approx(0.01 + 0.04 + 0.236**2 + 0.05**2)
    assert m["torque_smoothness"] == pytest.approx(0.136**2 + 0.2**2 + 0.236**2 + 0.05**2)
    assert m["saturated_fraction"] == pytest.approx(1 / 3)
    assert m["path_length"] == pytest.approx(1.0)
    assert m["compute"]["step_ms_median"] == pytest.approx(0.1)


def test_collisions_and_clearance_by_hand():
    robot = RobotParams()  # 0.12 long, 0.14 wide
    obstacle = Obstacle.box((1.0, 0.0), (0.2, 0.2))
    # Robot's front edge at x = 0.06 + 0.5; box's left edge at 0.9: 0.34 m apart.
    far = obstacle_metrics(np.array([[0.5, 0.0, 0.0]]), robot, (obstacle,))
    assert far == {"collisions": 0, "min_clearance": pytest.approx(0.34)}
    poses = np.array([[0.5, 0.0, 0.0], [0.85, 0.0, 0.0], [1.0, 0.0, 1.0]])
    near = obstacle_metrics(poses, robot, (obstacle,))
    assert near == {"collisions": 2, "min_clearance": 0.0}
    assert obstacle_metrics(poses, robot, ()) == {"collisions": 0, "min_clearance": None}


def test_rotated_footprint_is_used():
    robot = RobotParams()
    obstacle = Obstacle.box((0.0, 0.125), (0.1, 0.1))  # bottom edge at y = 0.075
    # Facing x, the footprint reaches y = 0.07; facing y it reaches 0.06.
    facing_x = obstacle_metrics(np.array([[0.0, 0.0, 0.0]]), robot, (obstacle,))
    assert facing_x == {"collisions": 0, "min_clearance": pytest.approx(0.005)}
    turned = obstacle_metrics(np.array([[0.0, 0.0, np.pi / 2]]), robot, (obstacle,))
    assert turned["min_clearance"] == pytest.approx(0.015)
    diagonal = obstacle_metrics(np.array([[0.0, 0.0, np.pi / 4]]), robot, (obstacle,))
    assert diagonal["collisions"] == 1  # a corner reaches y = 0.092


def test_geometry_primitives():
    fp = footprint([1.0, 2.0, np.pi / 2], 0.2, 0.1)
    np.testing.assert_allclose(fp.min(axis=0), [0.95, 1.9])
    np.testing.assert_allclose(fp.max(axis=0), [1.05, 2.1])
    a, b = box([0, 0], [1, 1]), box([1, 1], [1, 1])
    assert not polygons_overlap(a, b)
    assert polygon_distance(a, b) == pytest.approx(0.0)  # corners touch
    assert polygons_overlap(a, box([0.9, 0.0], [1, 1]))
    assert polygon_distance(a, box([3, 4], [1, 1])) == pytest.approx(np.hypot(2, 3))
    wrapped = wrap_angle([np.pi, -np.pi, 2 * np.pi, 3 * np.pi / 2])
    np.testing.assert_allclose(wrapped, [np.pi, np.pi, 0, -np.pi / 2], atol=1e-15)

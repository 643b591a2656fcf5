"""The plant of chapter 3 against closed forms, its integrators and its guards."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from cnpc.errors import PlantError
from cnpc.robot import (
    Disturbance,
    Plant,
    RobotParams,
    body_speeds,
    body_torques,
    controllability_matrix,
    is_controllable,
    nonholonomic_residual,
    state_derivative,
    tracking_controllability_det,
    tracking_controllability_matrix,
    wheel_speeds,
    wheel_torques,
)

ROBOT = RobotParams()
QUIET = Disturbance(amplitude=0.0)
finite = st.floats(-1.0, 1.0, allow_nan=False)


def rollout(plant: Plant, torques: np.ndarray, steps: int, pose=(0.0, 0.0, 0.0)) -> np.ndarray:
    state = plant.initial_state(pose)
    states = [state]
    for k in range(steps):
        state = plant.step(state, torques, k * plant.sample_time)
        states.append(state)
    return np.array(states)


def test_straight_line_matches_constant_acceleration():
    # Equal torques: v̇ = 2τ/(rM), θ̇ = 0; x = a t²/2 exactly.
    tau = 0.002
    plant = Plant(ROBOT, QUIET, 0.5)
    states = rollout(plant, np.array([tau, tau]), 4)
    a = 2 * tau / (ROBOT.wheel_radius * ROBOT.mass)
    t = np.arange(5) * 0.5
    np.testing.assert_allclose(states[:, 0], 0.5 * a * t**2, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(states[:, 3], a * t, rtol=1e-12)
    np.testing.assert_allclose(states[:, [1, 2, 4]], 0.0, atol=1e-15)


def test_pure_rotation_stays_in_place():
    # Opposite torques: τ_I = 0, ω̇ = (L/2r)(2τ)/I; the right wheel forward turns counter-clockwise.
    tau = 0.01
    plant = Plant(ROBOT, QUIET, 0.5)
    states = rollout(plant, np.array([tau, -tau]), 3, pose=(0.3, -0.2, 0.1))
    alpha = ROBOT.wheel_base / (2 * ROBOT.wheel_radius) * 2 * tau / ROBOT.inertia
    t = np.arange(4) * 0.5
    np.testing.assert_allclose(states[:, 2], 0.1 + 0.5 * alpha * t**2, rtol=1e-12)
    np.testing.assert_allclose(states[:, :2], [[0.3, -0.2]] * 4, atol=1e-15)
    assert alpha > 0


def test_kinetic_energy_of_a_torque_pulse_matches_the_work_done():
    # One sample of (τ_R, τ_L) from rest: ½Mv² + ½Iω² with v = Ts τ_I/M, ω = Ts τ_a/I.
    tau = np.array([0.05, -0.02])
    ts = 0.5
    state = Plant(ROBOT, QUIET, ts).step(Plant.initial_state([0, 0, 0]), tau, 0.0)
    tau_i, tau_a = body_torques(tau, ROBOT)
    expected = 0.5 * (ts * tau_i) ** 2 / ROBOT.mass + 0.5 * (ts * tau_a) ** 2 / ROBOT.inertia
    energy = 0.5 * ROBOT.mass * state[3] ** 2 + 0.5 * ROBOT.inertia * state[4] ** 2
    assert energy == pytest.approx(expected, rel=1e-12)


def test_disturbance_integrates_to_its_closed_form():
    # No torque: v(t) = ω(t) = (A/f)(1 − cos f t).
    dist = Disturbance(amplitude=0.01, frequency=2.0)
    plant = Plant(ROBOT, dist, 0.5, substeps=40)
    states = rollout(plant, np.zeros(2), 6)
    t = np.arange(7) * 0.5
    expected = 0.01 / 2.0 * (1 - np.cos(2.0 * t))
    np.testing.assert_allclose(states[:, 3], expected, atol=1e-10)
    np.testing.assert_allclose(states[:, 4], expected, atol=1e-10)
    assert dist(np.pi / 4) == pytest.approx(0.01)


def test_euler_converges_to_rk4_as_the_step_shrinks():
    tau = np.array([0.004, 0.001])
    reference = rollout(Plant(ROBOT, Disturbance(), 0.5, "rk4", 20), tau, 8)[-1]
    errors = []
    for substeps in (1, 4, 16, 64):
        euler = rollout(Plant(ROBOT, Disturbance(), 0.5, "euler", substeps), tau, 8)[-1]
        errors.append(np.linalg.norm(euler[:3] - reference[:3]))
    errors = np.array(errors)
    assert np.all(np.diff(errors) < 0)
    # First order: four times the steps, about a quarter of the error.
    np.testing.assert_allclose(errors[1:] / errors[:-1], 0.25, atol=0.08)


def test_rk4_is_fourth_order_against_a_fine_solution():
    tau = np.array([0.004, 0.001])
    fine = rollout(Plant(ROBOT, Disturbance(), 0.5, "rk4", 400), tau, 8)[-1]
    e1 = np.linalg.norm(rollout(Plant(ROBOT, Disturbance(), 0.5, "rk4", 2), tau, 8)[-1] - fine)
    e2 = np.linalg.norm(rollout(Plant(ROBOT, Disturbance(), 0.5, "rk4", 4), tau, 8)[-1] - fine)
    assert e2 < e1 / 10  # 2⁴ = 16 in the limit


def test_thesis_euler_form_one_step():
    # (3.20–3.22) with substeps = 1: speeds first, then θ, then x, y with the new θ.
    plant = Plant(ROBOT, QUIET, 0.5, "euler", 1)
    tau = np.array([0.003, 0.001])
    state = plant.step(Plant.initial_state([1.0, 2.0, 0.3], [0.1, 0.2]), tau, 0.0)
    tau_i, tau_a = body_torques(tau, ROBOT)
    v = 0.1 + 0.5 * tau_i / ROBOT.mass
    w = 0.2 + 0.5 * tau_a / ROBOT.inertia
    theta = 0.3 + 0.5 * w
    np.testing.assert_allclose(state, [1 + 0.5 * v * np.cos(theta), 2 + 0.5 * v * np.sin(theta), theta, v, w])


def test_nonholonomic_constraint_holds_along_a_run():
    plant = Plant(ROBOT, Disturbance(), 0.5)
    rng = np.random.default_rng(1)
    state = plant.initial_state([0.0, 0.0, 0.4])
    for k in range(10):
        rate = np.asarray(state_derivative(state, rng.uniform(-0.01, 0.01, 2), k * 0.5, ROBOT, Disturbance()))
        assert abs(nonholonomic_residual(state[:3], rate[:3])) < 1e-15
        state = plant.step(state, rng.uniform(-0.01, 0.01, 2), k * 0.5)
    # A sideways velocity violates it.
    assert nonholonomic_residual([0, 0, 0], [0, 1, 0]) == pytest.approx(1.0)


@pytest.mark.parametrize("bad", [[np.nan, 0.0], [0.0, np.inf], [-np.inf, 1.0]])
def test_non_finite_torques_are_refused(bad):
    plant = Plant(ROBOT, QUIET, 0.5)
    with pytest.raises(PlantError, match="finite"):
        plant.step(plant.initial_state([0, 0, 0]), np.array(bad), 0.0)


def test_torques_of_the_wrong_shape_are_refused():
    plant = Plant(ROBOT, QUIET, 0.5)
    with pytest.raises(PlantError, match="shape"):
        plant.step(plant.initial_state([0, 0, 0]), np.zeros(3), 0.0)


def test_wheel_speed_limit_saturates_each_wheel():
    limited = RobotParams(limit_wheel_speed=True)
    plant = Plant(limited, QUIET, 0.5)
    states = rollout(plant, np.array([0.2, 0.1]), 6)
    wheels = wheel_speeds(states[:, 3:], limited.wheel_base)
    assert np.max(np.abs(wheels)) <= limited.max_speed + 1e-12
    assert np.max(np.abs(wheels)) == pytest.approx(limited.max_speed)
    free = rollout(Plant(ROBOT, QUIET, 0.5), np.array([0.2, 0.1]), 6)
    assert np.max(np.abs(wheel_speeds(free[:, 3:], ROBOT.wheel_base))) > 1.0  # the thesis's plant has no limit


@given(finite, finite)
def test_wheel_and_body_speeds_are_inverse(v, w):
    back = body_speeds(wheel_speeds(np.array([v, w]), 0.105), 0.105)
    np.testing.assert_allclose(back, [v, w], atol=1e-12)


@given(finite, finite)
def test_wheel_and_body_torques_are_inverse(tr, tl):
    back = wheel_torques(body_torques(np.array([tr, tl]), ROBOT), ROBOT)
    np.testing.assert_allclose(back, [tr, tl], atol=1e-12)


def test_angular_speed_sign_convention():
    # ω = (v_R − v_L)/L: a faster right wheel turns counter-clockwise.
    assert body_speeds(np.array([0.2, 0.1]), 0.1)[1] == pytest.approx(1.0)


@given(st.floats(-10, 10))
def test_kinematics_are_controllable_everywhere(theta):
    assert is_controllable(theta, 0.105)
    assert np.linalg.det(controllability_matrix(theta, 0.105)) == pytest.approx(1 / 0.105**2)


@given(st.floats(-2, 2), st.floats(-2, 2))
def test_tracking_controllability_determinant(v_r, w_r):
    s = tracking_controllability_matrix(v_r, w_r)
    assert np.linalg.det(s @ s.T) == pytest.approx(tracking_controllability_det(v_r, w_r), rel=1e-9, abs=1e-12)


def test_controllability_is_lost_when_the_reference_stops():
    assert tracking_controllability_det(0.0, 0.0) == 0.0
    assert np.linalg.matrix_rank(tracking_controllability_matrix(0.0, 0.0)) < 3
    assert tracking_controllability_det(0.1, 0.0) > 0


def test_robot_params_are_validated():
    with pytest.raises(ValueError, match=r"greater than or equal to 0\.001"):
        RobotParams(mass=0.0)
    with pytest.raises(ValueError, match="finite"):
        RobotParams(inertia=float("nan"))


def test_jax_step_is_differentiable_and_matches_finite_differences():
    import jax

    plant = Plant(ROBOT, Disturbance(), 0.5)
    state = plant.initial_state([0.2, 0.1, 0.3], [0.05, 0.1])
    tau = np.array([0.003, -0.001])
    jac = np.asarray(jax.jacobian(plant.jax_step, argnums=1)(state, tau, 1.0))
    h = 1e-7
    fd = np.column_stack(
        [(plant.step(state, tau + h * e, 1.0) - plant.step(state, tau - h * e, 1.0)) / (2 * h) for e in np.eye(2)]
    )
    np.testing.assert_allclose(jac, fd, rtol=1e-5, atol=1e-8)

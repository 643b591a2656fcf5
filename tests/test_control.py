"""The controller contract, which every controller passes, and the Kanayama law by hand."""

from __future__ import annotations

import numpy as np
import pytest

from cnpc.control import (
    KINDS,
    Controller,
    KanayamaController,
    KanayamaSettings,
    build_controller,
    robot_frame_error,
)
from cnpc.control.base import Diagnostics, speed_estimate
from cnpc.control.kanayama import torque_stage
from cnpc.pipeline import build_plant
from cnpc.robot import Disturbance, Plant, RobotParams
from cnpc.scenario import load_scenario
from cnpc.simulate import simulate
from cnpc.trajectory import circle, lemniscate, square

ROBOT = RobotParams()
CONTROLLERS = [{"kind": kind} for kind in KINDS]  # every registered kind passes the contract


@pytest.fixture(params=CONTROLLERS, ids=lambda c: c["kind"])
def scenario(request, default_identifier):
    scenario = load_scenario({"controller": request.param, "simulation": {"samples": 30}})
    scenario._test_identifier = default_identifier
    return scenario


class TestControllerContract:
    """What the closed loop relies on; every controller kind must pass (cf. Gymnasium's check_env)."""

    def build(self, scenario) -> Controller:
        sim = scenario.simulation
        return build_controller(scenario.controller, scenario.robot, sim.sample_time, None, scenario._test_identifier)

    def test_sets_off_along_the_path_from_rest(self, scenario):
        """On the reference's first pose, at rest, with the reference moving off: the first torques drive
        both wheels forward (τ_R + τ_L > 0), and turn the way the reference turns next (the sign of τ_R − τ_L,
        a faster right wheel turning left, docs/thesis.md D1)."""
        ctrl = self.build(scenario)
        ref = load_scenario({"trajectory": {"kind": "circle"}, "simulation": {"samples": 30}}).reference()
        assert ref.w[1] > 0.05  # counter-clockwise
        pose = np.array(ref.pose[0])
        state = ctrl.reset(ref, pose)
        tau = np.zeros(2)
        for k in range(2):  # at rest: the same pose twice
            state, tau, _ = ctrl.step(state, pose, k)
        assert tau[0] + tau[1] > 0
        assert np.sign(tau[0] - tau[1]) == np.sign(ref.w[1])

    def test_step_returns_bounded_finite_torques_and_its_diagnostics(self, scenario):
        ctrl = self.build(scenario)
        ref = scenario.reference()
        state = ctrl.reset(ref, np.array(scenario.initial_pose))
        pose = np.array(scenario.initial_pose)
        for k in range(3):
            state, tau, info = ctrl.step(state, pose, k)
            assert tau.shape == (2,) and np.all(np.isfinite(tau))
            assert isinstance(info, Diagnostics) and info.figures()
            assert all(np.ndim(v) == 0 and np.isfinite(v) for v in info.figures().values())

    def test_step_does_not_mutate_its_inputs(self, scenario):
        ctrl = self.build(scenario)
        ref = scenario.reference()
        before = ref.pose.copy()
        state = ctrl.reset(ref, np.array(scenario.initial_pose))
        pose = np.array(scenario.initial_pose)
        _, tau1, _ = ctrl.step(state, pose, 0)
        _, tau2, _ = ctrl.step(state, pose, 0)  # same state in, same torques out
        np.testing.assert_array_equal(tau1, tau2)
        np.testing.assert_array_equal(ref.pose, before)
        np.testing.assert_array_equal(pose, scenario.initial_pose)

    def test_runs_are_deterministic(self, scenario):
        plant = build_plant(scenario)
        ref = scenario.reference()
        a = simulate(plant, self.build(scenario), ref, scenario.initial_pose)
        b = simulate(plant, self.build(scenario), ref, scenario.initial_pose)
        np.testing.assert_array_equal(a.pose, b.pose)
        np.testing.assert_array_equal(a.torques, b.torques)

    def test_tracks_from_an_offset(self, scenario):
        result = simulate(build_plant(scenario), self.build(scenario), scenario.reference(), scenario.initial_pose)
        errors = np.hypot(*(result.reference.pose[:, :2] - result.pose[:, :2]).T)
        assert errors[-5:].max() < 0.5 * errors[0]


def test_robot_frame_error_is_3_37():
    e = robot_frame_error([1.0, 2.0, 0.5], [0.5, 1.0, np.pi / 6])
    c, s = np.cos(np.pi / 6), np.sin(np.pi / 6)
    np.testing.assert_allclose(e, [c * 0.5 + s * 1.0, -s * 0.5 + c * 1.0, 0.5 - np.pi / 6])


def test_kanayama_law_by_hand():
    settings = KanayamaSettings(kx=2.0, ky=10.0, ktheta=3.0)
    ctrl = KanayamaController(settings, ROBOT, 0.5)
    ref = circle()
    pose = ref.pose[0] + [0.0, -0.1, 0.2]  # robot at (1, -0.1) facing π/2 + 0.2
    target, e = ctrl.command(ref, pose, 0)
    v_r, w_r = ref.v[1], ref.w[1]  # the feedforward is the reference's at k + 1
    assert target[0] == pytest.approx(v_r * np.cos(e[2]) + 2.0 * e[0])  # (5.214)
    assert target[1] == pytest.approx(w_r + v_r * (10.0 * e[1] + 3.0 * np.sin(e[2])))


def test_inverse_dynamics_reaches_the_target_in_one_sample():
    plant = Plant(ROBOT, Disturbance(amplitude=0.0), 0.5)
    state = plant.initial_state([0, 0, 0], [0.05, 0.1])
    tau, saturated = torque_stage(state[3:], [0.08, 0.3], ROBOT, 0.5)
    assert not saturated
    np.testing.assert_allclose(plant.step(state, tau, 0.0)[3:], [0.08, 0.3], atol=1e-12)


def test_inverse_dynamics_saturates_each_wheel():
    tau, saturated = torque_stage([0.0, 0.0], [0.0, 5.0], ROBOT, 0.5)
    assert saturated
    np.testing.assert_allclose(np.abs(tau), ROBOT.max_torque)
    assert tau[0] > 0 > tau[1]  # counter-clockwise: right wheel forward


def test_speed_estimate_is_exact_without_disturbance():
    plant = Plant(ROBOT, Disturbance(amplitude=0.0), 0.5)
    ctrl = KanayamaController(KanayamaSettings(), ROBOT, 0.5)
    ref = lemniscate()
    state = plant.initial_state(ref.pose[0])
    cstate = ctrl.reset(ref, state[:3])
    for k in range(6):
        if cstate.started:
            estimate = speed_estimate(cstate.last_pose, state[:3], cstate.last_torques, ROBOT, 0.5)
            np.testing.assert_allclose(estimate, state[3:], atol=2e-3)
        cstate, tau, _ = ctrl.step(cstate, state[:3], k)
        state = plant.step(state, tau, k * 0.5)


def test_starting_at_rest_on_a_straight_reference_converges_onto_it():
    # The reference moves at 0.125 m/s from k = 0, the robot starts at rest: it lags 3 cm after
    # one sample (half the reference's step), then the error decays (hand-checked run).
    plant = Plant(ROBOT, Disturbance(amplitude=0.0), 0.5)
    ref = square(samples=16)
    ctrl = KanayamaController(KanayamaSettings(), ROBOT, 0.5)
    result = simulate(plant, ctrl, ref, ref.pose[0])
    error = np.hypot(*(result.pose[:, :2] - ref.pose[:, :2]).T)
    assert error[1] == pytest.approx(0.03125)
    peaks = [error[k : k + 3].max() for k in range(1, 16, 3)]
    assert np.all(np.diff(peaks) < 0)
    assert error[-1] < 1e-4


def test_diagnostics_are_a_typed_record_that_stacks_by_sample():
    rows = [Diagnostics.of({"cost": c, "v_estimate": 0.1 * c}, {"kp_x": 2.0 * c}) for c in (1.0, 2.0, 3.0)]
    run = Diagnostics.stack(rows)
    np.testing.assert_array_equal(run.cost, [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(run.tuned["kp_x"], [2.0, 4.0, 6.0])
    assert run.lyapunov is None and sorted(run.figures()) == ["cost", "kp_x", "v_estimate"]
    assert Diagnostics.stack([]) == Diagnostics()
    with pytest.raises(TypeError):
        Diagnostics.of({"cots": 1.0})  # a misspelt figure is an error, not a silent new key

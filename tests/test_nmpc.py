"""The NMPC peer: its model is the plant's, it holds its bounds, it tracks, it repeats itself."""

from __future__ import annotations

import numpy as np
import pytest

import cnpc
from cnpc.control import NmpcController, NmpcSettings
from cnpc.control.nmpc import model_step
from cnpc.errors import ScenarioError
from cnpc.robot import Disturbance, Plant, RobotParams
from cnpc.simulate import simulate
from cnpc.trajectory import waypoints

ROBOT = RobotParams()
CALM = Disturbance(amplitude=0.0)


@pytest.mark.parametrize("substeps", [1, 20])
def test_the_discretised_model_is_the_plants_own_step(substeps):
    plant = Plant(ROBOT, CALM, 0.5, "rk4", substeps)
    step = model_step(ROBOT, CALM, 0.5, substeps)
    rng = np.random.default_rng(0)
    for _ in range(20):
        state = np.concatenate([rng.uniform(-2, 2, 2), rng.uniform(-4, 4, 1), rng.uniform(-1, 1, 2)])
        tau = rng.uniform(-0.236, 0.236, 2)
        t = float(rng.uniform(0, 50))
        ours = np.asarray(step(state, tau, t)).ravel()
        np.testing.assert_allclose(ours, plant.step(state, tau, t), rtol=0, atol=1e-10)


def test_the_model_knows_the_disturbance_only_when_asked():
    dist = Disturbance()
    with_d, without = model_step(ROBOT, dist, 0.5, 20), model_step(ROBOT, CALM, 0.5, 20)
    plant = Plant(ROBOT, dist, 0.5)
    state, tau = np.array([0.0, 0.0, 0.3, 0.1, 0.0]), np.array([0.01, 0.02])
    np.testing.assert_allclose(np.asarray(with_d(state, tau, 0.7)).ravel(), plant.step(state, tau, 0.7), atol=1e-10)
    assert not np.allclose(np.asarray(without(state, tau, 0.7)).ravel(), plant.step(state, tau, 0.7), atol=1e-6)


def test_a_zero_error_start_on_a_straight_reference_stays_on_it():
    ref = waypoints([[0.0, 0.0], [3.0, 0.0]], speed=0.1, sample_time=0.5, samples=40)
    plant = Plant(ROBOT, CALM, 0.5)
    ctrl = NmpcController(NmpcSettings(), ROBOT, 0.5)
    result = simulate(plant, ctrl, ref, ref.pose[0])
    error = np.abs(ref.pose - result.pose)
    assert error[:, 1].max() < 1e-9 and error[:, 2].max() < 1e-9  # never leaves the line
    assert error[:, 0].max() < 0.06  # only the start from rest lags along it, and it closes
    # until the horizon sees the reference's end (where the window holds the last sample and it slows early)
    assert error[20:-6, 0].max() < 1e-3


def test_the_bounds_hold():
    scenario = cnpc.load_scenario(
        {
            "trajectory": {"kind": "circle"},
            "controller": {"kind": "nmpc", "speed_bound": True},
            "simulation": {"samples": 40, "disturbance": {"amplitude": 0.0}},
        }
    )
    result = cnpc.run(scenario)
    assert np.all(np.abs(result.torques) <= ROBOT.max_torque)
    # the plant itself has no speed limit here: the bound is the controller's doing (exact model, no disturbance)
    assert not scenario.robot.limit_wheel_speed
    assert np.abs(result.wheel_speeds).max() <= ROBOT.max_speed * (1 + 1e-3)  # IPOPT's constraint tolerance
    free = cnpc.run({**scenario.resolved(), "controller": {"kind": "nmpc", "speed_bound": False}})
    assert np.abs(free.wheel_speeds).max() > 1.0  # without it, it sprints past 1 m/s to close the offset


def test_the_thesis_cases_track_near_the_independent_figures():
    result = cnpc.run({"controller": {"kind": "nmpc"}})  # the lemniscate, with the disturbance
    mse = result.metrics["mse"]
    for axis, expected in (("x", 1.75e-4), ("y", 1.18e-4), ("theta", 1.08e-2)):
        assert mse[axis] == pytest.approx(expected, rel=0.2)
    assert result.metrics["solver"] == {"failures": 0, "iterations_median": pytest.approx(5.0, abs=3)}


def test_a_run_repeats_bit_for_bit():
    scenario = {"trajectory": {"kind": "square"}, "controller": {"kind": "nmpc"}, "simulation": {"samples": 20}}
    a, b = cnpc.run(scenario), cnpc.run(scenario)
    np.testing.assert_array_equal(a.torques, b.torques)
    np.testing.assert_array_equal(a.pose, b.pose)


def test_settings_are_validated():
    for bad, key in (({"horizon": 0}, "controller.horizon"), ({"q": [1, -1, 0]}, "controller.q.1"),
                     ({"r": [1]}, "controller.r"), ({"kx": 1}, "controller.kx: unknown key")):  # fmt: skip
        with pytest.raises(ScenarioError, match=key):
            cnpc.load_scenario({"controller": {"kind": "nmpc", **bad}})


def test_a_failed_solve_still_applies_a_clipped_iterate_and_is_counted():
    scenario = {"controller": {"kind": "nmpc", "max_iterations": 1}, "simulation": {"samples": 6}}
    result = cnpc.run(scenario)
    assert result.metrics["solver"]["failures"] > 0
    assert np.all(np.isfinite(result.torques)) and np.all(np.abs(result.torques) <= ROBOT.max_torque)

"""The wheel-speed limit in the predictive problem: the governor's maths, the predictor and the runs."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import cnpc
from cnpc._jax import jnp
from cnpc.control import adaptive, predictive
from cnpc.control.base import robot_frame_error
from cnpc.control.limits import SpeedLimits
from cnpc.control.methods import lyapunov
from cnpc.control.registry import build_controller
from cnpc.identify import cache_path
from cnpc.metrics import ringing
from cnpc.pipeline import build_plant, identifier_plant
from cnpc.robot import Disturbance, Plant, RobotParams, wheel_speeds
from cnpc.scenario import load_scenario

ROBOT = RobotParams()
LIMITS = SpeedLimits(ROBOT, 0.5, 0.9 * ROBOT.max_speed)
RNG = np.random.default_rng(7)


def _wheels(s):
    return np.asarray(wheel_speeds(np.asarray(s), ROBOT.wheel_base))


def _feasible_start():
    """Body speeds with both wheels inside the box."""
    wheels = RNG.uniform(-LIMITS.max_wheel, LIMITS.max_wheel, 2)
    return jnp.asarray([0.5 * wheels.sum(), (wheels[0] - wheels[1]) / ROBOT.wheel_base])


def test_governed_torques_end_every_sample_inside_both_limits():
    for _ in range(200):
        s_hat = _feasible_start()
        tau = jnp.asarray(RNG.uniform(-1, 1, 2) * ROBOT.max_torque)
        governed = LIMITS.govern(s_hat, tau)
        assert np.all(np.abs(np.asarray(governed)) <= ROBOT.max_torque + 1e-15)
        assert np.all(np.abs(_wheels(LIMITS.end_speeds(s_hat, governed))) <= LIMITS.max_wheel + 1e-12)


def test_the_governor_leaves_feasible_torques_alone():
    s_hat = jnp.asarray([0.05, 0.2])
    tau = jnp.asarray([1e-3, -5e-3])  # ends at v = 0.04 m/s, ω ≈ 0.0 rad/s: well inside
    np.testing.assert_allclose(LIMITS.govern(s_hat, tau), tau, atol=1e-15)


def test_the_turn_comes_first_at_the_limit():
    # Both wheels asked past the limit while turning: the turn is kept and the speed gives way to it.
    s_hat = jnp.asarray([0.1, 0.0])
    end = LIMITS.reachable(s_hat, jnp.asarray([1.0, 1.0]))
    assert float(end[1]) == pytest.approx(1.0)
    assert float(end[0]) == pytest.approx(LIMITS.max_wheel - 0.5 * ROBOT.wheel_base * 1.0)


def test_a_turn_is_limited_by_the_differential_torque():
    lo, hi = LIMITS.turn_range(jnp.asarray(0.0))
    reserve = ROBOT.wheel_radius * ROBOT.mass * LIMITS.max_wheel / 0.5
    reach = 0.5 * ROBOT.wheel_base * (ROBOT.max_torque - reserve) / (ROBOT.wheel_radius * ROBOT.inertia)
    assert float(hi) == pytest.approx(reach) and float(lo) == pytest.approx(-reach)  # about 1 rad/s a sample


def test_the_governed_torques_are_exact_on_the_plant():
    plant = Plant(ROBOT, Disturbance(amplitude=0.0), 0.5)
    state = plant.initial_state([0.0, 0.0, 0.0], [0.1, -0.5])
    s_hat = jnp.asarray(state[3:])
    for f in ([1.0, 1.0], [-0.3, 0.2], [0.7, -1.0]):
        tau = np.asarray(LIMITS.from_fractions(s_hat, jnp.asarray(f)))
        end = plant.step(state, tau, 0.0)[3:]
        np.testing.assert_allclose(end, LIMITS.end_speeds(s_hat, tau), atol=1e-10)
        assert np.all(np.abs(_wheels(end)) <= LIMITS.max_wheel + 1e-10)


def test_fractions_invert_from_fractions_along_a_sequence():
    s0 = _feasible_start()
    f = jnp.asarray(RNG.uniform(-0.95, 0.95, (4, 2)))
    s, taus = s0, []
    for fi in f:
        taus.append(LIMITS.from_fractions(s, fi))
        s = LIMITS.end_speeds(s, taus[-1])
    np.testing.assert_allclose(LIMITS.fractions(s0, jnp.stack(taus)), f, atol=1e-9)


def test_a_full_fraction_drives_at_the_room_the_turn_leaves():
    s_hat = jnp.asarray([0.0, 0.0])
    end = LIMITS.end_speeds(s_hat, LIMITS.from_fractions(s_hat, jnp.asarray([1.0, 0.0])))
    np.testing.assert_allclose(end, [LIMITS.max_wheel, 0.0], atol=1e-12)


def test_the_default_limit_follows_the_robot():
    free = load_scenario({})
    limited = load_scenario({"robot": {"limit_wheel_speed": True}})
    assert free.controller.wheel_limit(free.robot) is None
    assert free.controller.coast_samples(free.robot) == 1
    assert limited.controller.wheel_limit(limited.robot) == pytest.approx(0.95 * 0.165)
    assert limited.controller.coast_samples(limited.robot) == 3
    asked = load_scenario({"controller": {"max_wheel_speed": 0.12}})
    assert asked.controller.wheel_limit(asked.robot) == 0.12


def test_a_limited_robot_is_identified_without_its_clip():
    limited = load_scenario({"robot": {"limit_wheel_speed": True}})
    free = load_scenario({})
    assert build_plant(limited).robot.limit_wheel_speed  # the plant keeps its servos
    assert not identifier_plant(limited).robot.limit_wheel_speed
    args = (limited.identifier, limited.simulation.seed)
    assert cache_path(identifier_plant(limited), *args) == cache_path(build_plant(free), *args)


def test_ringing_is_the_second_difference_and_the_reversals():
    t = np.arange(12)
    smooth = np.stack([0.1 + 0.01 * t, np.full(12, 0.3)], axis=1)  # linear in time: no ringing
    r = ringing(smooth, np.full(12, 0.1))
    assert r["linear"] == pytest.approx(0.0, abs=1e-15) and r["angular"] == 0.0 and r["reversals"] == 0
    alternating = np.stack([0.1 + 0.2 * (-1.0) ** t, np.zeros(12)], axis=1)  # 0.3, -0.1, 0.3, ...
    r = ringing(alternating, np.full(12, 0.1))
    assert r["linear"] == pytest.approx(0.8)  # 4 × the amplitude 0.2
    assert r["reversals"] == 11
    assert ringing(alternating, (-1.0) ** t)["reversals"] == 0  # the reference reverses with it
    assert ringing(alternating[:2], np.ones(2)) == {"linear": None, "angular": None, "reversals": 0}


@pytest.mark.parametrize("kind", ["neural", "pid", "inverse-dynamics"])
def test_the_predicted_wheel_speeds_stay_within_the_bound(kind):
    # On the exact model the predicted poses and the governor's speeds agree: the bound holds on every
    # predicted sample of every solve, not only on the applied one.  The peak is read back from the
    # predicted poses (`speed_estimate`), exact on an arc and within a few mm/s where ω changes in a sample.
    run = cnpc.run(
        {
            "robot": {"limit_wheel_speed": True},
            "trajectory": {"kind": "square"},
            "controller": {"kind": kind, "predictor": "model"},
            "simulation": {"samples": 20},
        }
    )
    w_max = 0.95 * 0.165
    assert np.all(run.info.wheel_limit == pytest.approx(w_max))
    assert np.max(run.info.predicted_wheel_peak) <= w_max + 3e-3
    assert run.metrics["peak"]["wheel_speed"] <= w_max + 0.01  # the disturbance moves a wheel ≤ 0.005 m/s


def _limited_problem(kind, limited=True, **settings):
    """Sample 0's problem on the circle, on the exact model, at N = 2 (a controller with its feedforward trained)."""
    scenario = load_scenario(
        {
            "robot": {"limit_wheel_speed": limited},
            "trajectory": {"kind": "circle"},
            "controller": {"kind": kind, "predictor": "model", "horizon": 2, **settings},
            "simulation": {"samples": 20},
        }
    )
    ctrl = build_controller(scenario.controller, scenario.robot, 0.5, None, None)
    st = ctrl.reset(scenario.reference(), scenario.initial_pose)
    args = (st["state"], jnp.asarray(scenario.initial_pose), jnp.asarray(0), st["track"])
    return st["cfg"], predictive.problem(st["cfg"], *args), args


def test_under_a_limit_the_coast_holds_the_last_fractions():
    # Move blocking: the coast samples apply the last pair of fractions, from the governor's own end speeds;
    # without a limit they apply the reference torques alone.
    cfg, prob, _ = _limited_problem("neural")
    assert (cfg.horizon, cfg.coast) == (2, 3)
    p = jnp.asarray([0.3, -0.2, 0.8, 0.5])
    _, (_, taus) = prob.rollout(p)
    s = jnp.zeros(2)  # at rest at sample 0
    for i, tau in enumerate(np.asarray(taus)):
        pair = p[2 * min(i, 1) : 2 * min(i, 1) + 2]
        np.testing.assert_allclose(tau, np.asarray(cfg.limits.from_fractions(s, pair)), atol=1e-12)
        s = cfg.limits.end_speeds(s, tau)
    free, prob, _ = _limited_problem("neural", limited=False)
    assert free.coast == 1 and free.terminal_weight == 0.0
    _, (_, taus) = prob.rollout(jnp.full(4, 0.01))
    np.testing.assert_allclose(np.asarray(taus[2]), np.clip(np.asarray(prob.tau_ff[2]), -0.236, 0.236), atol=1e-12)


@pytest.mark.parametrize("kind", ["neural", "pid"])
def test_the_terminal_cost_is_the_lyapunov_function_5_217_over_l2(kind):
    cfg, prob, args = _limited_problem(kind)
    assert cfg.terminal_weight == 10.0 and cfg.terminal_ky == 25.0
    p = jnp.full(cfg.method.size(), 0.5)
    r, (poses, _) = prob.rollout(p)
    r0, _ = predictive.problem(dataclasses.replace(cfg, terminal_weight=0.0), *args).rollout(p)
    e = np.asarray(robot_frame_error(prob.ref[-1], poses[-1], jnp))
    v = lyapunov(e, 25.0)  # ½(e_x² + e_y²) + (1 − cos e_θ)/k_y
    assert v > 1e-3
    assert 0.5 * float(r @ r) - 0.5 * float(r0 @ r0) == pytest.approx(10.0 * v / 0.05**2, rel=1e-10)
    assert adaptive.NeuralSettings(cost="thesis").terminal(RobotParams(limit_wheel_speed=True)) == 0.0


def test_a_controller_limit_holds_on_the_unlimited_plant(default_identifier):
    # The thesis's "never above 0.165 m/s" asked of the controller: the plant does not clip, the
    # governor alone keeps the wheels below the bound, within what the disturbance adds in a sample.
    run = cnpc.run({"controller": {"max_wheel_speed": 0.15}, "simulation": {"samples": 30}})
    assert run.metrics["peak"]["wheel_speed"] <= 0.15 + 0.01
    assert np.max(run.info.predicted_wheel_peak) < 0.2  # the identifier's poses agree within its error


# Issue 16's targets under the servos' limit (N = 5, the default identifier, disturbance on): position MSE
# x + y within 1.5 × the exact-model NMPC's and below Kanayama's (both measured under the same limit).
NMPC_LIMITED = {"lemniscate": 0.146, "circle": 1.39e-2, "square": 8.3e-4}
KANAYAMA_LIMITED = {"lemniscate": 0.295, "circle": 1.97e-2, "square": 4.47e-3}


@pytest.mark.parametrize(
    ("case", "kind", "horizon"),
    [("lemniscate", "neural", 5), ("circle", "neural", 5), ("square", "neural", 5), ("square", "pid", 5),
     ("square", "inverse-dynamics", 5), ("circle", "neural", 1), ("square", "pid", 1)],
)  # fmt: skip
def test_under_the_servos_limit_the_methodologies_track(case, kind, horizon, default_identifier):
    # N = 1: the two cases that ran late (0.10 and 0.26 m after 10 s) before the coast held p's last set and
    # the terminal cost (5.217) came in.
    controller = {"kind": kind, "horizon": horizon}
    m = cnpc.run({"trajectory": {"kind": case}, "robot": {"limit_wheel_speed": True}, "controller": controller}).metrics
    position = m["mse"]["x"] + m["mse"]["y"]
    assert position < KANAYAMA_LIMITED[case], m["mse"]
    if kind == "neural" and horizon == 5:
        assert position <= 1.5 * NMPC_LIMITED[case], m["mse"]
    if case != "lemniscate":  # the lemniscate's reference runs at up to 0.268 m/s: no robot keeps up
        assert m["max_abs_error"]["position_steady"] < 0.1, m["max_abs_error"]
    assert m["peak"]["wheel_speed"] < 0.165  # the plant's clip never acts

"""The cognitive layer: the obstacle network, growth, detection, the spline, the swarm and the shortest path."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import cnpc
from cnpc.cognition import ObstacleModel, PlannerSettings, PlanningError, grow, path_length, plan, shortest_path
from cnpc.cognition.pso import ChordFrame, fitness
from cnpc.cognition.spline import coefficients, evaluate
from cnpc.geometry import Obstacle, segments_cross
from cnpc.robot import RobotParams

ROBOT = RobotParams()
THESIS = {  # case: (obstacle centre, trajectory kind); every obstacle 0.18 x 0.16 m, grown to 0.30 x 0.30 (6.17-6.32)
    "lemniscate": ((1.2965, 0.998), "lemniscate"),
    "circle": ((0.0, 1.0), "circle"),
    "square": ((0.5, 0.0), "square"),
}
SHORTEST = {"circle": 0.5738, "square": 0.6092}  # docs/thesis.md, chapter 6: between the thesis's start and end points
POINTS = {  # docs/thesis.md, chapter 6: the thesis's on the circle and the square; ours on the lemniscate
    "circle": ((0.17, 0.9854), (-0.1782, 0.984)),
    "square": ((0.3125, 0.0), (0.6875, 0.0)),
    "lemniscate": ((1.1113, 0.8443), (1.4072, 0.8443)),
}
QUOTED = {  # docs/thesis.md, chapter 6, in the thesis's set-up
    "lemniscate": {"spline": 0.2959, "pso": 0.2959, "shortest": 0.2959},
    "circle": {"pso": 0.5758, "spline": 0.5774},
    "square": {"pso": 0.6107, "spline": 0.6135},
}


def _inside_exactly(poly: np.ndarray, p: np.ndarray) -> np.ndarray:
    edges = np.roll(poly, -1, axis=0) - poly
    cross = edges[:, 0] * (p[:, None, 1] - poly[:, 1]) - edges[:, 1] * (p[:, None, 0] - poly[:, 0])
    return cross.min(axis=1)  # > 0 inside a counter-clockwise polygon (times the edge lengths)


@given(st.integers(0, 10_000))
def test_the_obstacle_network_is_point_in_polygon(seed):
    rng = np.random.default_rng(seed)
    angles = np.sort(rng.uniform(0, 2 * np.pi, rng.integers(3, 9)))
    poly = Obstacle(np.column_stack([np.cos(angles), np.sin(angles)]) * rng.uniform(0.1, 2.0) + rng.uniform(-3, 3, 2))
    points = rng.uniform(-5, 5, (300, 2))
    margin = _inside_exactly(poly.vertices, points)
    lengths = np.hypot(*(np.roll(poly.vertices, -1, axis=0) - poly.vertices).T).max()
    clear = np.abs(margin) > 0.02 * lengths  # away from the edges, where the sigmoid decides
    model = ObstacleModel.of(poly, steepness=1e-3)
    np.testing.assert_array_equal(model.inside(points)[clear], (margin > 0)[clear])
    out = model.output(points)
    assert np.all((out >= 0) & (out <= 1))


def test_growth_gives_the_thesis_boxes():
    for centre, _ in THESIS.values():
        grown = grow(Obstacle.box(centre, (0.18, 0.16)), 0.06, 0.07)
        np.testing.assert_allclose(grown.vertices.min(axis=0), np.array(centre) - 0.15, atol=1e-12)
        np.testing.assert_allclose(grown.vertices.max(axis=0), np.array(centre) + 0.15, atol=1e-12)


def test_the_spline_interpolates_and_never_overshoots():
    rng = np.random.default_rng(1)
    for _ in range(50):
        x = np.cumsum(rng.uniform(0.1, 1.0, 6))
        y = rng.normal(0, 1, 6)
        np.testing.assert_allclose(evaluate(x, y, x), y, atol=1e-9)
        for i in range(5):  # between two knots the spline stays within their values
            t = np.linspace(x[i], x[i + 1], 50)
            f = evaluate(x, y, t)
            assert f.min() >= min(y[i], y[i + 1]) - 1e-9 and f.max() <= max(y[i], y[i + 1]) + 1e-9
    assert coefficients(np.array([0.0, 1.0]), np.array([0.0, 2.0]))[0].tolist() == pytest.approx([0, 2, 0, 0])


def test_the_shortest_path_around_a_box_is_over_its_corners():
    box = Obstacle.box((0.5, 0.0), (0.3, 0.3))
    path = shortest_path(np.array([0.0, 0.0]), np.array([1.0, 0.0]), (box,))
    assert path_length(path) == pytest.approx(2 * np.hypot(0.35, 0.15) + 0.3, abs=1e-6)
    assert not segments_cross(path[:-1], path[1:], box.vertices).any()
    walls = (Obstacle.box((0.5, 0.0), (0.1, 4.0)),)
    path = shortest_path(np.array([0.0, 0.0]), np.array([1.0, 0.0]), walls)
    assert path_length(path) > 4.0


def test_fitness_by_hand():
    box = Obstacle.box((0.5, 0.0), (0.2, 0.2))
    model = ObstacleModel.of(box)
    over = np.array([[[0.0, 0.0], [0.4, 0.2], [0.6, 0.2], [1.0, 0.0]]])
    through = np.array([[[0.0, 0.0], [0.5, 0.05], [1.0, 0.0]]])
    np.testing.assert_allclose(fitness(over, (box,), [model], 1e-9), [2 * np.hypot(0.4, 0.2) + 0.2])
    assert fitness(through, (box,), [model], 1e-9)[0] == np.inf  # CA = 0: Fit = MD / CA
    frame = ChordFrame.of(np.array([1.0, 1.0]), np.array([1.0, 3.0]))  # a vertical chord
    np.testing.assert_allclose(frame.to_world(np.array([1.0, 0.5])), [0.5, 2.0])
    np.testing.assert_allclose(frame.to_chord(frame.to_world(np.array([0.3, -0.2]))), [0.3, -0.2])


@pytest.mark.parametrize("case", THESIS)
def test_thesis_cases_plan_with_every_method(case):
    centre, kind = THESIS[case]
    ref = cnpc.load_scenario({"trajectory": {"kind": kind}}).reference()
    obstacle = (Obstacle.box(centre, (0.18, 0.16)),)
    lengths = {}
    for method in ("spline", "pso", "shortest"):
        faithful = PlannerSettings(method=method, growth=(0.06, 0.07), margin=0.0, rounding=0.0, lead=0)  # thesis
        result = plan(ref, obstacle, ROBOT, faithful, np.random.default_rng(0))
        (detour,) = result.detours
        lengths[method] = detour.distance
        new = result.reference
        # the speed the new reference asks for, from its own poses (not the planner's claim): within the limit
        chords = np.hypot(*np.diff(new.pose[detour.start : detour.end + 1, :2], axis=0).T)
        assert np.max(chords) / new.sample_time <= ROBOT.max_speed + 1e-9
        start, end = POINTS[case]
        np.testing.assert_allclose(detour.start_point, start, atol=6e-4)
        np.testing.assert_allclose(detour.end_point, end, atol=6e-4)
        assert detour.replaced == detour.samples  # no lead in the thesis's set-up
        assert new.samples == ref.samples + detour.planned_samples - detour.replaced
        stretch = new.pose[detour.start : detour.end + 1, :2]
        assert not segments_cross(stretch[:-1], stretch[1:], result.grown[0].vertices).any()
    assert lengths["pso"] <= lengths["spline"] + 1e-12
    assert lengths["pso"] <= 1.05 * lengths["shortest"]
    if case in SHORTEST:  # our start and end points are the thesis's: the yardstick of docs/thesis.md S4
        assert lengths["shortest"] == pytest.approx(SHORTEST[case], abs=1e-3)
    for method, length in QUOTED[case].items():  # the lengths docs/thesis.md quotes
        assert lengths[method] == pytest.approx(length, abs=6e-4)


def test_the_swarm_is_seeded():
    ref = cnpc.load_scenario({"trajectory": {"kind": "square"}}).reference()
    obstacle = (Obstacle.box((0.5, 0.0), (0.18, 0.16)),)
    a, b = (plan(ref, obstacle, ROBOT, PlannerSettings(method="pso"), np.random.default_rng(3)) for _ in range(2))
    np.testing.assert_array_equal(a.reference.pose, b.reference.pose)


def test_impossible_cases_are_clear_errors():
    ref = cnpc.load_scenario({"trajectory": {"kind": "square"}}).reference()
    with pytest.raises(PlanningError, match="covers the start"):
        plan(
            ref, (Obstacle.box((0.0, 0.0), (0.3, 0.3)),), ROBOT, PlannerSettings(method="pso"), np.random.default_rng(0)
        )
    with pytest.raises(cnpc.CnpcError, match="covers the start"):
        cnpc.run({"trajectory": {"kind": "square"}, "obstacles": [{"center": [0, 0], "size": [0.3, 0.3]}],
                  "planner": {"method": "shortest"}})  # fmt: skip


def test_two_obstacles_and_a_diagonal_stretch_get_clear_detours():
    ref = cnpc.waypoints([[0.0, 0.0], [2.0, 2.0]], speed=0.1)
    obstacles = (Obstacle.box((0.6, 0.6), (0.1, 0.1)), Obstacle.box((1.4, 1.4), (0.1, 0.1)))
    result = plan(ref, obstacles, ROBOT, PlannerSettings(method="pso"), np.random.default_rng(0))
    assert len(result.detours) == 2
    path = result.reference.pose[:, :2]
    for grown in result.grown:
        assert not segments_cross(path[:-1], path[1:], grown.vertices).any()


def test_a_run_with_a_planner_reports_its_detours():
    scenario = {"trajectory": {"kind": "square"}, "obstacles": [{"center": [0.5, 0.0], "size": [0.18, 0.16]}],
                "planner": {"method": "shortest"}}  # fmt: skip
    metrics = cnpc.run(scenario).metrics
    (replan,) = metrics["replans"]
    assert replan["method"] == "shortest" and replan["samples"] >= 6
    assert replan["samples"] < replan["replaced"] <= replan["samples"] + 8  # the lead: up to 4 samples each way
    assert replan["planned_samples"] >= replan["replaced"]
    assert metrics["obstacles"]["collisions"] == 0
    assert set(replan["window_mse"]) == {"x", "y", "theta"} and len(metrics["compute"]["planning_ms"]) == 1
    # The planner's default and its off switch, tracked by Kanayama's law: what is re-planned comes before the
    # run and is the same whichever controller tracks it (the default's would train a network for each plan).
    quick = {**scenario, "controller": {"kind": "kanayama"}}
    assert cnpc.run({**quick, "planner": {}}).metrics["replans"][0]["method"] == "pso"  # the default
    assert cnpc.run({**quick, "planner": {"method": "none"}}).metrics["replans"] == []


def test_cnpc_plan_writes_the_plan_and_its_plot(tmp_path):
    import json
    import subprocess
    import sys

    args = ["--set", "trajectory.kind=square", "--set", "obstacles=[{center=[0.5, 0], size=[0.18, 0.16]}]"]
    done = subprocess.run([sys.executable, "-m", "cnpc", "plan", *args, "--out", "p"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr
    plan_file = json.loads((tmp_path / "p" / "plan.json").read_text())
    assert plan_file["method"] == "pso" and len(plan_file["detours"]) == 1
    assert len(plan_file["reference"]["pose"]) == plan_file["samples"]["planned"]
    assert (tmp_path / "p" / "plots" / "plan.png").read_bytes()[:4] == b"\x89PNG"
    heavy = ["--set", "planner.population=1000", "--set", "planner.iterations=1000"]
    bad = subprocess.run([sys.executable, "-m", "cnpc", "plan", *heavy], cwd=tmp_path, capture_output=True, text=True)
    assert bad.returncode == 2 and "population × iterations" in bad.stderr


@pytest.mark.parametrize("controller", ["kanayama", "nmpc"])
@pytest.mark.parametrize("method", ["pso", "spline", "shortest"])
def test_the_thesis_detours_are_tracked_without_collision(controller, method):
    for centre, kind in THESIS.values():
        scenario = {"trajectory": {"kind": kind}, "controller": {"kind": controller}, "planner": {"method": method},
                    "obstacles": [{"center": list(centre), "size": [0.18, 0.16]}]}  # fmt: skip
        metrics = cnpc.run(scenario).metrics
        assert metrics["obstacles"]["collisions"] == 0 and len(metrics["replans"]) == 1, (kind, metrics["obstacles"])


@pytest.mark.parametrize(
    "scenario",
    [
        {"trajectory": {"kind": "square"}, "obstacles": [{"center": [1.0, 0.5], "size": [0.18, 0.16]}]},
        {"trajectory": {"kind": "waypoints", "points": [[0, 0], [2, 2]], "speed": 0.1},
         "obstacles": [{"center": [0.6, 0.6], "size": [0.1, 0.1]}, {"vertices": [[1.3, 1.4], [1.5, 1.3], [1.5, 1.5]]}]},
        {"trajectory": {"kind": "square"},
         "obstacles": [{"center": [0.45, 0.0], "size": [0.1, 0.16]}, {"center": [0.55, 0.0], "size": [0.1, 0.16]}]},
        {"trajectory": {"kind": "waypoints", "points": [[0, 0], [1.5, 0], [1.5, 1.5]], "speed": 0.12},
         "obstacles": [{"center": [0.8, 0.0], "size": [0.2, 0.2]}, {"center": [1.5, 0.8], "size": [0.2, 0.2]}]},
    ],
    ids=["vertical side", "diagonal, two obstacles, a triangle", "two touching boxes", "waypoints, two obstacles"],
)  # fmt: skip
@pytest.mark.parametrize("controller", ["kanayama", "nmpc"])
def test_other_cases_get_collision_free_runs(scenario, controller):
    metrics = cnpc.run({**scenario, "controller": {"kind": controller}}).metrics
    assert metrics["obstacles"]["collisions"] == 0 and metrics["replans"]

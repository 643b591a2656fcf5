"""``cnpc batch``: the draws, the vmapped runs against single runs, the fall-back pool, the folder, bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cnpc.batch import DIVERGED, Vary, draws, run_batch, save_batch
from cnpc.errors import ScenarioError
from cnpc.pipeline import build_plant, build_scenario_controller, run
from cnpc.scenario import load_scenario
from cnpc.simulate import simulate

CIRCLE = {"trajectory": {"kind": "circle"}, "simulation": {"samples": 40}, "controller": {"kind": "kanayama"}}


@pytest.mark.parametrize(
    "text",
    [
        "robot.mass=mismatch:0.2",
        "robot.inertia=uniform:0.3,0.4",
        "simulation.disturbance.amplitude=normal:0.01,0.002",
        "controller.horizon=choice:1,5",
        "simulation.initial_pose=box:0.1,0.1,0.2",
        "simulation.initial_pose=normal:0.05,0.05,0.1",
    ],
)
def test_each_kind_of_spec_parses(text):
    vary = Vary.parse(text)
    assert vary.key == text.split("=")[0]


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("robot.mass", "expected KEY=KIND:VALUES"),
        ("robot.mass=0.7", "expected KEY=KIND:VALUES"),
        ("robot.mass=gamma:1,2", "unknown kind 'gamma'"),
        ("robot.mass=uniform:1", "uniform takes 2 numbers, got 1"),
        ("robot.mass=uniform:2,1", "uniform takes a <= b"),
        ("robot.mass=uniform:a,b", "uniform takes numbers"),
        ("robot.mass=normal:1,nan", "must be finite"),
        ("robot.mass=normal:1,-1", "sigma must be >= 0"),
        ("robot.mass=mismatch:1", "mismatch takes 0 <= f < 1"),
        ("controller.horizon=mismatch:0.1", "mismatch is for a plant key"),
        ("robot.mass=box:1,1,1", "box is for simulation.initial_pose"),
        ("simulation.initial_pose=uniform:0,1", "takes box:dx,dy,dθ or normal:sx,sy,sθ"),
        ("simulation.initial_pose=box:0.1,-0.1,0", "the spreads must be >= 0"),
        ("controller.horizon=choice:1,,5", "choice needs one or more values"),
    ],
)
def test_a_bad_spec_is_one_line_naming_it(text, problem):
    with pytest.raises(ScenarioError, match=problem) as caught:
        Vary.parse(text)
    assert "\n" not in str(caught.value) and "--vary" in str(caught.value)


def test_draws_are_reproducible_and_within_their_spec():
    base = load_scenario(CIRCLE)
    varies = [Vary.parse("robot.mass=mismatch:0.3"), Vary.parse("simulation.initial_pose=box:0.1,0.2,0.3")]
    first, again, other = draws(base, varies, 200, 7), draws(base, varies, 200, 7), draws(base, varies, 200, 8)
    assert first == again and first != other
    mass = np.array([d["robot.mass"] for d in first])
    assert np.all(np.abs(mass / base.robot.mass - 1) <= 0.3) and np.ptp(mass) > 0.3 * base.robot.mass
    pose = np.array([d["simulation.initial_pose"] for d in first]) - np.array(base.initial_pose)
    assert np.all(np.abs(pose) <= [0.1, 0.2, 0.3]) and np.all(np.ptp(pose, axis=0) > [0.15, 0.3, 0.45])
    with pytest.raises(ScenarioError, match="drawn twice"):
        draws(base, [varies[0], varies[0]], 3, 0)
    with pytest.raises(ScenarioError, match="--runs must be 1 to"):
        draws(base, varies, 0, 0)


def test_an_undrawn_batch_is_the_single_run_to_rounding():
    """Three lanes of one vmapped program, each the scenario itself: each is `cnpc.run`'s run."""
    _, outcomes = run_batch(CIRCLE, [Vary.parse("robot.mass=mismatch:0")], 3)
    single = run(CIRCLE)
    for outcome in outcomes:
        assert outcome.status == "ok"
        np.testing.assert_allclose(outcome.pose, single.pose[:, :2], rtol=0, atol=1e-12)
        assert outcome.metrics["mse"] == pytest.approx(single.metrics["mse"], rel=1e-9)


def test_the_neural_methodology_batches_too(default_identifier):
    scenario = {"simulation": {"samples": 30}}
    _, outcomes = run_batch(scenario, [Vary.parse("simulation.initial_pose=box:0,0,0")], 2)
    single = run(scenario)
    for outcome in outcomes:
        np.testing.assert_allclose(outcome.pose, single.pose[:, :2], rtol=0, atol=1e-9)


def test_each_runs_metrics_are_a_single_runs_of_its_draws():
    """Drawn starts and a drawn gain (two groups, two programs): every metric but the wall-clock ones is
    that of `cnpc run` on the scenario with the run's drawn values set, to 1e-9."""
    from cnpc.batch.draws import setting
    from cnpc.columns import flatten

    varies = [Vary.parse("simulation.initial_pose=box:0.1,0.1,0.3"), Vary.parse("controller.kx=choice:1.5,3")]
    _, outcomes = run_batch(CIRCLE, varies, 5, seed=5)
    assert {o.drawn["controller.kx"] for o in outcomes} == {"1.5", "3"}
    for outcome in outcomes:
        single = run(load_scenario(CIRCLE, [setting(k, v) for k, v in outcome.drawn.items()])).metrics
        got, want = flatten(outcome.metrics), flatten(single)
        assert got.keys() == want.keys()
        for key, value in want.items():
            if key.startswith("compute."):
                continue
            assert got[key] == (pytest.approx(value, rel=1e-9, abs=1e-15) if isinstance(value, float) else value), key


@pytest.mark.parametrize("kind", ["kanayama", "neural"])
def test_restart_gives_the_carry_reset_gives(kind, default_identifier):
    """`Compiled.restart` (how a batch starts its runs from one `reset`) is `reset` from the other pose."""
    scenario = load_scenario({"simulation": {"samples": 20}, "controller": {"kind": kind}})
    controller, reference = build_scenario_controller(scenario), scenario.reference()
    first = controller.compiled(controller.reset(reference, np.array(scenario.initial_pose)))
    other = np.array([0.3, -0.2, 1.0])
    want = controller.compiled(controller.reset(reference, other)).carry
    got = first.restart(first.carry, other)
    import jax

    assert jax.tree.structure(got) == jax.tree.structure(want)
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_a_plant_draw_moves_the_plant_and_not_the_controller():
    """Each run is the scenario's controller (its model: the scenario's mass) on a robot of the drawn mass,
    starting at the drawn pose: the same run written out by hand."""
    varies = [Vary.parse("robot.mass=uniform:0.4,0.9"), Vary.parse("simulation.initial_pose=normal:0.05,0.05,0.1")]
    _, outcomes = run_batch(CIRCLE, varies, 4, seed=3, lanes=3)  # two programs' worth: a full and a padded chunk
    base = load_scenario(CIRCLE)
    poses = set()
    for outcome in outcomes:
        mass, pose = outcome.drawn["robot.mass"], outcome.drawn["simulation.initial_pose"]
        drawn = load_scenario(CIRCLE, [f"robot.mass={mass!r}"])
        hand = simulate(build_plant(drawn), build_scenario_controller(base), base.reference(), np.array(pose))
        np.testing.assert_allclose(outcome.pose, hand.pose[:, :2], rtol=0, atol=1e-12)
        poses.add(tuple(outcome.pose[-1].round(6)))
    assert len(poses) == 4  # four different runs


def test_a_draw_out_of_bounds_is_a_refused_row_and_the_batch_goes_on():
    _, outcomes = run_batch(CIRCLE, [Vary.parse("robot.mass=normal:0.002,0.01")], 20, seed=1)
    refused = [o for o in outcomes if o.status == "refused"]
    assert refused and len(refused) < 20
    assert all("robot.mass" in o.error and "\n" not in o.error for o in refused)
    assert all(o.metrics is not None for o in outcomes if o.status != "refused")


def test_a_run_that_leaves_the_path_is_marked_diverged():
    scenario = {**CIRCLE, "simulation": {"samples": 60}, "controller": {"kind": "kanayama", "kx": 0.001}}
    _, outcomes = run_batch(scenario, [Vary.parse("simulation.initial_pose=box:0,0,0")], 1)
    assert outcomes[0].metrics["max_abs_error"]["position_steady"] > DIVERGED
    assert outcomes[0].status == "diverged"


def test_the_nmpc_peer_runs_in_the_pool_with_the_same_draws():
    scenario = {**CIRCLE, "simulation": {"samples": 12}, "controller": {"kind": "nmpc"}}
    _, outcomes = run_batch(scenario, [Vary.parse("robot.mass=choice:0.6,0.7")], 2, seed=2, workers=1)
    base = load_scenario(scenario)
    for outcome in outcomes:
        assert outcome.status == "ok", outcome.error
        drawn = load_scenario(scenario, [f"robot.mass={outcome.drawn['robot.mass']}"])
        hand = simulate(build_plant(drawn), build_scenario_controller(base), base.reference(), base.initial_pose)
        np.testing.assert_allclose(outcome.pose, hand.pose[:, :2], rtol=0, atol=1e-9)


def test_the_folder_has_one_row_a_run_in_parquet_and_json(tmp_path):
    import pyarrow.parquet as pq

    varies = [Vary.parse("robot.mass=normal:0.65,0.3"), Vary.parse("simulation.initial_pose=box:0.1,0.1,0.1")]
    base, outcomes = run_batch(CIRCLE, varies, 6, seed=4)
    out = save_batch(tmp_path / "b", base, outcomes, varies, 4)
    names = {p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()}
    assert {"runs.parquet", "runs.json", "summary.md", "scenario.toml", "batch.json"} <= names
    assert {"plots/distributions.png", "plots/paths.png"} <= names
    frame = pq.read_table(out / "runs.parquet").to_pylist()
    rows = json.loads((out / "runs.json").read_text())
    assert [r["run"] for r in frame] == list(range(6)) and len(rows) == 6
    for got, outcome in zip(frame, outcomes, strict=True):
        assert got["status"] == outcome.status and got["robot.mass"] == outcome.drawn["robot.mass"]
        assert got["simulation.initial_pose.theta"] == outcome.drawn["simulation.initial_pose"][2]
        if outcome.metrics is not None:
            assert got["metrics.mse.x"] == outcome.metrics["mse"]["x"]
    text = (out / "summary.md").read_text()
    assert "| mse.x |" in text and "robot.mass" in text and "| sample_time |" not in text  # constants left out
    assert load_scenario(out / "scenario.toml").resolved() == base.resolved()
    _read_back_elsewhere(out / "runs.parquet", outcomes)


def _read_back_elsewhere(path, outcomes):
    """DuckDB runs the README's query on the file, and polars reads the documented columns."""
    import duckdb
    import polars as pl

    readme = (Path(__file__).parents[1] / "README.md").read_text()
    query = readme.split("```sql\n", 1)[1].split("```", 1)[0]
    assert "FROM 'results/circle-batch/runs.parquet'" in query
    got = duckdb.sql(query.replace("results/circle-batch/runs.parquet", str(path))).fetchall()
    ran = [o for o in outcomes if o.metrics is not None]
    by_status = {status: (runs, mse) for status, runs, mse in got}
    assert sum(runs for runs, _ in by_status.values()) == len(outcomes)
    expected = np.median([o.metrics["mse"]["x"] + o.metrics["mse"]["y"] for o in ran if o.status == "ok"])
    assert by_status["ok"][1] == pytest.approx(expected, rel=1e-12)
    frame = pl.read_parquet(path)
    assert frame.height == len(outcomes)
    assert {"run", "status", "error", "robot.mass", "simulation.initial_pose.x", "metrics.mse.x"} <= set(frame.columns)
    assert frame["status"].to_list() == [o.status for o in outcomes]


def _cnpc(*args, cwd):
    return subprocess.run([sys.executable, "-m", "cnpc", *args], cwd=cwd, capture_output=True, text=True, timeout=300)


def test_the_command_writes_the_folder_and_refuses_bad_input_on_one_line(tmp_path):
    scenario = ["--set", "trajectory.kind=circle", "--set", "controller.kind=kanayama"]
    scenario += ["--set", "simulation.samples=30"]
    done = _cnpc("batch", "--runs", "5", "--vary", "robot.inertia=mismatch:0.3", *scenario, "--out", "b", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "5 ok" in done.stdout and (tmp_path / "b" / "runs.parquet").is_file()
    for bad, problem in [
        (["--runs", "0"], "must be 1 to 100000"),
        (["--runs", "3", "--vary", "robot.mass=uniform:2,1"], "uniform takes a <= b"),
        (["--runs", "3", "--vary", "robot.mass=mismatch:0.1", "--vary", "robot.mass=mismatch:0.2"], "drawn twice"),
        (["--runs", "3", "--set", "robot.mass=-1"], "robot.mass"),
        (["--runs", "3", "--seed", "x"], "not a whole number"),
    ]:
        failed = _cnpc("batch", *bad, *scenario, "--out", "refused", cwd=tmp_path)
        assert failed.returncode == 2, (bad, failed.stderr)
        last = failed.stderr.strip().splitlines()[-1]  # argparse's usage lines come before its error
        assert problem in last and "error:" in last and "Traceback" not in failed.stderr
        assert not (tmp_path / "refused").exists()


def test_a_figure_that_is_one_value_to_within_rounding_is_one_bin(tmp_path):
    # Kanayama's 1000 limited lemniscate runs: every peak wheel speed the limit, give or take an ulp, and
    # NumPy's 30 bins of that range raised (``Too many bins for data range``) after all the runs had run.
    from cnpc.plots import plot_distributions

    limit = 0.165
    ulps = np.array([limit, np.nextafter(limit, 1.0), limit, np.nextafter(np.nextafter(limit, 1.0), 1.0)])
    figures = {"peak": (ulps, False), "peak, log": (ulps, True), "zero": (np.zeros(5), False),
               "spread": (np.geomspace(1e-6, 1e-2, 50), True), "none": (np.array([np.nan]), False)}  # fmt: skip
    fig = plot_distributions(figures, "ulps", tmp_path / "d.png")
    assert (tmp_path / "d.png").stat().st_size > 0
    counts = [sum(p.get_height() for p in ax.patches) for ax in fig.axes[:5]]
    assert counts == [4, 4, 5, 50, 0]

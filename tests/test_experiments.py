"""Many runs at once: `cnpc compare` and `cnpc sweep`, their job lists, tables, files and failed rows."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from cnpc.control.registry import KINDS
from cnpc.errors import ScenarioError
from cnpc.experiments import (
    COLUMNS,
    _label,
    run_job,
    spec_jobs,
    sweep_cells,
    sweep_jobs,
    table_rows,
    thesis_jobs,
)

EXAMPLES = Path(__file__).parents[1] / "examples"


def cnpc_cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cnpc", *args], cwd=cwd, capture_output=True, text=True, timeout=300)


def test_the_thesis_set_is_every_case_by_every_controller_at_n_1_and_5():
    jobs = thesis_jobs()
    predictive = [k for k, r in KINDS.items() if "horizon" in r.settings.model_fields]
    assert len(jobs) == 3 * (len(KINDS) + len(predictive))
    seen = {(j["scenario"]["name"], j["scenario"]["controller"]["kind"], j["scenario"]["controller"].get("horizon"))
            for j in jobs}  # fmt: skip
    assert (
        ("square", "pid", 1) in seen
        and ("circle", "inverse-dynamics", 5) in seen
        and ("lemniscate", "kanayama", None) in seen
    )


def test_a_spec_file_names_scenarios_relative_to_itself_and_each_controller_table(tmp_path):
    spec = tmp_path / "spec.toml"
    spec.write_text(
        f'scenarios = ["{EXAMPLES / "circle.toml"}"]\nset = ["simulation.samples=10"]\n'
        '[[controllers]]\nkind = "kanayama"\n'
        '[[controllers]]\nkind = "pid"\nmixing = "thesis"\nfeedforward = {online_rate = 0}\n'
    )
    jobs = spec_jobs(spec)
    assert [j["set"] for j in jobs] == [
        ["simulation.samples=10", 'controller={kind = "kanayama"}'],
        ["simulation.samples=10", 'controller={kind = "pid", mixing = "thesis", feedforward = {online_rate = 0}}'],
    ]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('scenarios = ["a.toml"]\nruns = 3\n', "unknown key 'runs'"),
        ("scenarios = []\n", "scenarios must be a non-empty list"),
        ('scenarios = ["a.toml"]\ncontrollers = [1]\n', "controllers must be an array of tables"),
        ('scenarios = ["a.toml"]\nset = [1]\n', "set must be a list of KEY=VALUE strings"),
        ("scenarios = [\n", "spec.toml"),
    ],
)
def test_a_bad_spec_file_is_one_line_naming_the_problem(tmp_path, text, message):
    spec = tmp_path / "spec.toml"
    spec.write_text(text)
    with pytest.raises(ScenarioError, match=r"spec\.toml") as info:
        spec_jobs(spec)
    assert message in str(info.value) and "\n" not in str(info.value)


def test_a_sweep_is_the_product_of_its_grid():
    jobs = sweep_jobs(None, {"controller.horizon": ["1", "5"], "controller.r": ["0.3", "1", "3"]}, ["a=1"])
    assert len(jobs) == 6
    assert jobs[0]["set"] == ["a=1", "controller.horizon=1", "controller.r=0.3"]
    assert jobs[-1]["point"] == {"controller.horizon": "5", "controller.r": "3"}


def test_a_failed_run_is_a_row_with_its_error_and_the_others_still_run():
    good = run_job({"scenario": None, "set": ["controller.kind=kanayama", "simulation.samples=10"]})
    bad = run_job({"scenario": None, "set": ["controller.kind=pid", "controller.gain_limit=-1"]})
    assert "metrics" in good and good["metrics"]["samples"] == 10
    assert "gain_limit" in bad["error"] and "metrics" not in bad
    cells = table_rows([good, bad])
    assert len(cells[0]) == len(COLUMNS) == len(cells[1])
    assert cells[1][2].startswith("failed: ") and cells[0][1] == "kanayama"


def test_a_label_names_what_differs_from_the_kinds_defaults():
    assert _label({"kind": "pid", "horizon": 5, "mixing": "differential"}) == "pid N=5"
    label = _label({"kind": "pid", "horizon": 1, "mixing": "thesis", "feedforward": {"online_rate": 0.0, "hidden": 16}})
    assert label == "pid N=1 (mixing=thesis, feedforward.online_rate=0.0)"


def test_compare_and_sweep_write_their_tables_and_plot(tmp_path):
    spec = tmp_path / "spec.toml"
    spec.write_text(
        f'scenarios = ["{EXAMPLES / "circle.toml"}", "{EXAMPLES / "square.toml"}"]\nset = ["simulation.samples=12"]\n'
        '[[controllers]]\nkind = "kanayama"\n[[controllers]]\nkind = "kanayama"\nkx = -1\n'
    )
    done = cnpc_cli("compare", "spec.toml", "--out", "cmp", "--jobs", "2", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    rows = json.loads((tmp_path / "cmp" / "compare.json").read_text())
    assert len(rows) == 4 and sum("error" in r for r in rows) == 2  # kx = -1 is refused, the others run
    assert all(r["metrics"]["samples"] == 12 for r in rows if "error" not in r)
    text = (tmp_path / "cmp" / "compare.md").read_text()
    assert (
        "| circle | kanayama |" in text and "failed: " in text and "controller.kx" in text and "max pos. error" in text
    )
    frame = pq.read_table(tmp_path / "cmp" / "compare.parquet").to_pylist()  # the same rows, as columns
    assert [f["scenario"] for f in frame] == [r.get("scenario") for r in rows]
    for got, row in zip(frame, rows, strict=True):
        assert (got["error"] is None) == ("error" not in row)
        if "error" not in row:
            assert got["metrics.mse.x"] == row["metrics"]["mse"]["x"] and got["scenario.simulation.samples"] == 12
            assert got["scenario.controller.kind"] == "kanayama" and got["scenario.robot.mass"] == 0.65

    done = cnpc_cli("sweep", str(EXAMPLES / "circle.toml"), "--grid", "simulation.samples=10,14", "--set",
                    "controller.kind=kanayama", "--out", "sw", cwd=tmp_path)  # fmt: skip
    assert done.returncode == 0, done.stderr
    rows = json.loads((tmp_path / "sw" / "sweep.json").read_text())
    assert [r["metrics"]["samples"] for r in rows] == [10, 14]
    header, cells = sweep_cells(rows, ["simulation.samples"])
    assert header[0] == "simulation.samples" and [c[0] for c in cells] == ["10", "14"]
    assert (tmp_path / "sw" / "sweep.png").stat().st_size > 1000
    frame = pq.read_table(tmp_path / "sw" / "sweep.parquet").to_pylist()
    assert [f["point.simulation.samples"] for f in frame] == ["10", "14"]
    assert [f["metrics.samples"] for f in frame] == [10, 14]


@pytest.mark.parametrize("command", [["compare"], ["sweep", "--grid", "robot.inertia=0.3,0.4"]])
def test_a_bad_set_is_one_line_not_a_table_of_failed_rows(tmp_path, command):
    """Every run would be refused: the command refuses (status 2, one line, nothing written) instead of
    writing a table whose every row is the same error."""
    done = cnpc_cli(*command, "--set", "robot.mass=-1", "--out", "out", cwd=tmp_path)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and lines == ["error: robot.mass: must be >= 0.001 (got -1)"], done.stderr
    assert list(tmp_path.iterdir()) == []


def test_a_bad_grid_is_refused(tmp_path):
    done = cnpc_cli("sweep", "--grid", "controller.horizon", cwd=tmp_path)
    assert done.returncode == 2 and done.stderr.startswith("error: --grid") and "Traceback" not in done.stderr
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("name", "kinds"),
    [("variants", {"lemniscate", "circle", "square"}), ("limit", {"lemniscate", "circle", "square"}),
     ("untuned", {"lemniscate", "circle", "waypoints"}), ("untuned-limit", {"lemniscate", "circle", "waypoints"})],
)  # fmt: skip
def test_the_shipped_compare_files_load(name, kinds):
    from cnpc.scenario import load_scenario

    jobs = spec_jobs(EXAMPLES / "compare" / f"{name}.toml")
    scenarios = [load_scenario(job["scenario"], job["set"]) for job in jobs]
    assert len(jobs) >= 15 and {s.trajectory.kind for s in scenarios} == kinds
    if name.endswith("limit"):
        assert all(s.robot.limit_wheel_speed for s in scenarios)

"""`cnpc reproduce`: the runs it makes, the tables it writes beside the thesis's numbers, its files."""

from __future__ import annotations

import json
import subprocess
import sys

from cnpc import reproduce
from cnpc.control.adaptive import THESIS_Q
from cnpc.experiments import run_jobs
from cnpc.scenario import load_scenario


def test_every_table_runs_both_set_ups_and_the_faithful_one_is_the_thesis():
    jobs = reproduce.jobs()
    count = {t: sum(j["table"] == t for j in jobs) for t in reproduce.TABLES}
    # 3 cases x 3 methodologies x N = 1, 5; 3 cases x 2 planners; 6 (Q, R); N = 1 ... 10; each in 2 set-ups
    assert count == {"5.1-5.3": 36, "6.1-6.3": 12, "fig5.8": 12, "fig5.11": 20}
    for job in jobs:
        scenario = load_scenario(job["scenario"])  # every run is a valid scenario
        c = scenario.controller
        if job["setup"] == "faithful":
            assert (c.cost, c.optimiser, c.gradient, c.steps(scenario.robot)) == ("thesis", "thesis", "thesis", 1)
            assert c.feedforward.online == "thesis"
            if c.kind == "pid":
                assert (c.mixing, c.tuning) == ("thesis", "per-step")
            if c.kind == "inverse-dynamics":
                assert (c.gains, c.xi, c.wn, c.sigma, c.tuning) == ("placement", 0.2, 5.0, 10.0, "per-step")
            if job["table"] == "5.1-5.3":
                assert c.weights(scenario.reference().name) == (THESIS_Q[job["case"]], 1.0)
            if job["table"] == "6.1-6.3":
                p = scenario.planner
                assert (tuple(p.growth), p.margin, p.rounding, p.lead) == ((0.06, 0.07), 0.0, 0.0, 0)
        else:
            assert (c.cost, c.optimiser, c.gradient) == ("scaled", "lm", "exact")
        if job["table"] == "6.1-6.3":
            assert len(scenario.obstacles) == 1 and scenario.planner.method == job["method"]


def _metrics(x, y, theta):
    return {
        "mse": {"x": x, "y": y, "theta": theta},
        "max_abs_error": {"position_steady": 0.01},
        "peak": {"wheel_speed": 0.2},
        "speed_error_rms": {"linear": 0.004},
        "compute": {"step_ms_median": 1.5},
        "sample_time": 0.5,
        "obstacles": {"collisions": 0},
        "replans": [
            {"distance": 0.6014, "speed": 0.1, "samples": 7, "window_mse": {"x": 1e-4, "y": 2e-4, "theta": 3e-3}}
        ],
    }


def test_the_report_sets_ours_beside_the_thesis_with_the_ratio_and_keeps_failures():
    rows = []
    for job in reproduce.jobs(("5.1-5.3", "6.1-6.3")):
        job = {k: v for k, v in job.items() if k != "scenario"}
        rows.append({"job": job, "metrics": _metrics(3.6e-4, 8.1e-4, 5.23e-3)})
    rows[0] = {"job": rows[0]["job"], "error": "the robot left the map"}
    text = reproduce.report(rows)
    # Table 5.1, neural N = 5 on the lemniscate: thesis 1.8e-4 / 8.1e-4 / 5.23e-3, ours 3.6e-4 / 8.1e-4 / 5.23e-3
    line = next(x for x in text.splitlines() if x.startswith("| lemniscate | neural | 5 | faithful"))
    assert "1.80e-04 / 8.10e-04 / 5.23e-03" in line and "| 2 / 1 / 1 |" in line
    assert "| lemniscate | neural | 1 | faithful | failed: the robot left the map |" in text
    # Table 6.2, PSO on the circle: D 0.4983 in the thesis, 0.6014 here: ratio 1.2; T = 7 x 0.5 s
    line = next(x for x in text.splitlines() if x.startswith("| circle | pso | defaults"))
    assert "| 0.6014 | 0.1000 | 3.5 |" in line and "0.4983 / 0.1423 / 3.5" in line and "| 1.2 |" in line


def test_a_reproduction_writes_its_tables_and_figures(default_identifier, tmp_path):
    jobs = [j for j in reproduce.jobs(("fig5.11",)) if j["controller"]["horizon"] <= 2 and j["setup"] == "defaults"]
    for job in jobs:
        job["set"] = ["simulation.samples=6"]
    rows = run_jobs(jobs, 2)
    assert [r["job"]["controller"]["horizon"] for r in rows] == [1, 2] and not any("error" in r for r in rows)
    out = reproduce.save(tmp_path / "reproduce", rows, reproduce.report(rows))
    assert {p.name for p in out.iterdir()} >= {"reproduce.md", "reproduce.json", "fig5.11.png"}
    assert len(json.loads((out / "reproduce.json").read_text())) == 2
    assert "## Fig. 5.11" in (out / "reproduce.md").read_text()


def test_a_bad_override_is_one_line_and_writes_nothing(tmp_path):
    out = tmp_path / "reproduce"
    for bad in (["--set", "controller.horizon=99"], ["--only", "5.4"]):
        done = subprocess.run(
            [sys.executable, "-m", "cnpc", "reproduce", "--out", str(out), *bad], capture_output=True, text=True
        )
        assert done.returncode == 2 and "Traceback" not in done.stderr
        assert done.stderr.strip().splitlines()[-1].count("error") == 1
        assert not out.exists()

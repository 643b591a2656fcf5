"""``--ray``: the same rows from Ray tasks as from the process pool and this process; its absence is one line."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from cnpc import cluster
from cnpc.batch import Vary, run_batch
from cnpc.experiments import run_jobs

ray = pytest.importorskip("ray")  # an optional extra; the test extra installs it, so CI runs these


@pytest.fixture(scope="module", autouse=True)
def local_ray():
    """A local Ray of 2 CPUs for the module (`cnpc.cluster.start` keeps a connection it finds)."""
    ray.init(num_cpus=2, include_dashboard=False, logging_level="ERROR", log_to_driver=False)
    yield
    ray.shutdown()


def _figures(metrics):
    return {k: v for k, v in metrics.items() if k != "compute"}  # compute: wall-clock step times


def test_compare_jobs_on_ray_give_the_pools_rows():
    jobs = [{"scenario": None, "set": ["controller.kind=kanayama", f"simulation.samples={n}"]} for n in (10, 14)]
    jobs.append({"scenario": None, "set": ["controller.kind=kanayama", "controller.kx=-1"]})
    pooled, on_ray = run_jobs(jobs, 2), run_jobs(jobs, ray="")
    assert [r.get("error") for r in pooled] == [r.get("error") for r in on_ray] and "kx" in on_ray[2]["error"]
    for a, b in zip(pooled[:2], on_ray[:2], strict=True):
        assert _figures(a["metrics"]) == _figures(b["metrics"]) and a["settings"] == b["settings"]


def test_a_batch_on_ray_is_the_batch_here_bit_for_bit():
    scenario = {"trajectory": {"kind": "circle"}, "simulation": {"samples": 30}, "controller": {"kind": "kanayama"}}
    varies = [Vary.parse("robot.mass=mismatch:0.3"), Vary.parse("simulation.initial_pose=box:0.1,0.1,0.2")]
    _, here = run_batch(scenario, varies, 5, lanes=2)  # three chunks, the last padded
    _, there = run_batch(scenario, varies, 5, lanes=2, ray="")
    for a, b in zip(here, there, strict=True):
        assert a.status == b.status == "ok" and a.drawn == b.drawn
        assert _figures(a.metrics) == _figures(b.metrics) and np.array_equal(a.pose, b.pose)


def test_without_ray_asking_for_it_is_one_line(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray now raises ImportError
    with pytest.raises(cluster.ClusterError, match=r"pip install 'cnpc\[ray\]'"):
        cluster.start(None)


def test_an_unreachable_cluster_is_one_line(tmp_path):
    done = subprocess.run(
        [sys.executable, "-m", "cnpc", "compare", "--ray", "127.0.0.1:9", "--out", "c"],
        cwd=tmp_path, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 2, done.stderr
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith("error: --ray 127.0.0.1:9") and "Traceback" not in done.stderr
    assert not (tmp_path / "c").exists()


def test_the_batch_command_runs_on_a_local_ray(tmp_path):
    args = ["--set", "trajectory.kind=circle", "--set", "controller.kind=kanayama", "--set", "simulation.samples=20"]
    done = subprocess.run(
        [sys.executable, "-m", "cnpc", "batch", "--runs", "3", "--vary", "robot.mass=mismatch:0.2", *args, "--ray",
         "--out", "b"],
        cwd=tmp_path, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "3 ok" in done.stdout and (tmp_path / "b" / "runs.parquet").is_file()

"""The reproducers of issue 11, each through the command a user types: one line, exit 2, nothing lost.

Also: cnpc's own folders are known by their manifest, a user's file is never
deleted, an interrupted run leaves no temporary folder, and two runs in two
processes agree on everything but the documented timing blocks.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import cnpc
from cnpc.errors import OutputError
from cnpc.folders import MANIFEST, check_target, sweep_stale

EXAMPLES = Path(__file__).parents[1] / "examples"


def cnpc_cli(*args: str, cwd: Path, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "cnpc", *args], cwd=cwd, capture_output=True, text=True, timeout=timeout
    )


def refused(done: subprocess.CompletedProcess, message: str) -> None:
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2, done.stderr
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], done.stderr
    assert "Traceback" not in done.stderr and "Warning" not in done.stderr


REPRODUCERS = [
    (["--set", "simulation.duration=1e308", "--set", "simulation.sample_time=1e-10"], "simulation.sample_time"),
    (["--set", "simulation.duration=1e308"], "simulation.duration"),
    (["--set", "trajectory.kind=waypoints", "--set", "trajectory.points=[[0,0],[1000,0]]",
      "--set", "trajectory.speed=0.001"], "needs more than 100000 samples"),
    (["--set", "trajectory.kind=waypoints", "--set", "trajectory.points=[[0,0],[1,0]]",
      "--set", "trajectory.speed=5e-324"], "trajectory.speed: must be >= 0.0001"),
    (["--set", "controller.kind=kanayama", "--set", "obstacles=[{center=[-0.9, 0.23], size=[1e-300, 0.1]}]"],
     "obstacles.0.size.0: must be >= 0.001"),
    (["--set", "trajectory.kind=circle", "--set", "trajectory.radius=1e-300"], "trajectory.radius: must be >= 0.001"),
    (["--set", "trajectory.kind=waypoints", "--set", "trajectory.points=[[0,0],[1e308,0]]"], "trajectory.points"),
    (["--set", "trajectory.kind=circle", "--set", "trajectory.angular_rate=1e308"], "trajectory.angular_rate"),
    (["--set", "simulation.samples=10000000000"], "simulation.samples: must be <= 100000"),
    (["--set", "simulation.duration=1.1e9"], "simulation.duration"),
    (["--set", "simulation.substeps=4611686018427387904"], "simulation.substeps"),
    (["--set", "simulation.samples=1000000"], "simulation.samples"),
    (["--set", "simulation.samples=100000", "--set", "simulation.substeps=1000"], "samples × substeps"),
    (["--set", "trajectory.kind=waypoints", "--set", "trajectory.points=[[0,0],[1000,0]]",
      "--set", "trajectory.speed=0.05", "--set", "simulation.substeps=1000"], "samples × substeps is 40001000"),
    (["--set", "simulation.initial_pose=[1e200, 0, 0]"], "simulation.initial_pose.0"),
    (["--set", "obstacles=[{center=[0, 0], size=[1e300, 1]}]"], "obstacles.0.size.0"),
    (["--set", 'name="a\\u0000b"'], "name:"),
    (["--set", "name=" + "a" * 300], "name:"),
    (["--set", 'name="../x"'], "name:"),
    (["--set", 'name="/abs"'], "name:"),
    (["--set", "robot.inertia=5e-324"], "robot.inertia"),
    (["--set", "simulation.disturbance.amplitude=1e308"], "simulation.disturbance.amplitude"),
    (["--set", "trajectory.kind=square", "--set", "trajectory.side=1e308"], "trajectory.side"),
    (["--set", "robot.mass=" + "[" * 500 + "]" * 500], "robot.mass: the value nests too deeply"),
    (["--set", "robot." + "a." * 500 + "b=1"], "at most 16 parts"),
    (["--set", "robot.mass=" + "x" * 5000], "robot.mass"),
]  # fmt: skip


@pytest.mark.parametrize(("args", "message"), REPRODUCERS, ids=[m for _, m in REPRODUCERS])
def test_each_reproducer_gets_one_line_and_exit_2(tmp_path, args, message):
    done = cnpc_cli("run", *args, cwd=tmp_path, timeout=60)
    refused(done, message)
    assert len(done.stderr) < 400  # a refusal never echoes the whole bad value
    assert list(tmp_path.iterdir()) == []


IDENTIFY = [
    (["--set", "simulation.seed=-1"], "simulation.seed"),
    (["--set", "identifier.seed=18446744073709551616"], "identifier.seed"),
    (["--set", "identifier.window=50", "--set", "identifier.test_samples=50"], "identifier: window"),
    (["--set", "identifier.learning_rate=1e6"], "identifier.learning_rate"),
    (
        [
            "--set",
            "identifier.train_samples=20",
            "--set",
            "identifier.test_samples=20",
            "--set",
            "identifier.parallel_stride=17",
        ],
        "identifier: parallel_stride",
    ),
]


@pytest.mark.parametrize(("args", "message"), IDENTIFY, ids=[m for _, m in IDENTIFY])
def test_identify_reproducers(tmp_path, args, message):
    refused(cnpc_cli("identify", *args, "--out", "x", cwd=tmp_path), message)
    assert list(tmp_path.iterdir()) == []


def test_identify_divergence_is_detected_and_nothing_is_written(tmp_path):
    fast = ["--set", "identifier.train_samples=60", "--set", "identifier.test_samples=30",
            "--set", "identifier.series_epochs=3", "--set", "identifier.parallel_epochs=2",
            "--set", "identifier.restarts=1", "--set", "identifier.learning_rate=10",
            "--set", "identifier.training=patterns"]  # fmt: skip
    refused(cnpc_cli("identify", *fast, "--out", "x", cwd=tmp_path), "training diverged")
    assert list(tmp_path.iterdir()) == []


def test_a_bom_file_is_accepted(tmp_path):
    (tmp_path / "bom.toml").write_bytes(b"\xef\xbb\xbf[simulation]\nsamples = 5\n")
    assert cnpc.load_scenario(tmp_path / "bom.toml").samples == 5


def test_deep_toml_is_refused(tmp_path):
    (tmp_path / "deep.toml").write_text("a = " + "[" * 500 + "]" * 500 + "\n")
    refused(cnpc_cli("run", "deep.toml", cwd=tmp_path), "nest too deeply")
    (tmp_path / "tables.toml").write_text("[" + ".".join(["t"] * 40) + "]\nx = 1\n")
    refused(cnpc_cli("run", "tables.toml", cwd=tmp_path), "nest deeper than 16 levels")


def test_a_deep_api_dict_is_refused():
    deep: dict = {}
    node = deep
    for _ in range(600):
        node["a"] = {}
        node = node["a"]
    with pytest.raises(cnpc.ScenarioError, match="nest deeper than 16 levels"):
        cnpc.load_scenario({"robot": deep})


# ---------------------------------------------------------------- never lose a file


def test_a_folder_with_a_file_named_metrics_json_is_not_cnpcs(tmp_path):
    d = tmp_path / "d"
    d.mkdir()
    (d / "metrics.json").write_text("{}")
    (d / "notes.tex").write_text("x")
    refused(cnpc_cli("run", "--set", "simulation.samples=5", "--out", "d", cwd=tmp_path), "not a cnpc results folder")
    assert (d / "notes.tex").read_text() == "x" and (d / "metrics.json").read_text() == "{}"


def test_a_users_file_in_a_results_folder_is_kept(tmp_path):
    out = cnpc.run({"simulation": {"samples": 5}}).save(tmp_path / "run")
    assert (out / MANIFEST).is_file()
    (out / "notes.tex").write_text("mine")
    with pytest.raises(OutputError, match=r"'notes\.tex' that cnpc did not write"):
        cnpc.run({"simulation": {"samples": 6}}).save(out)
    assert (out / "notes.tex").read_text() == "mine" and cnpc.output.load_metrics(out)["samples"] == 5
    (out / "notes.tex").unlink()
    (out / "scenario.toml").write_text("# edited by hand\n")  # an edited file is the user's too
    with pytest.raises(OutputError, match=r"scenario\.toml"):
        check_target(out)
    assert (out / "scenario.toml").read_text() == "# edited by hand\n"


def test_a_run_folder_with_its_export_is_still_cnpcs(tmp_path):
    scenario = {"simulation": {"samples": 8}, "robot": {"limit_wheel_speed": True}, "controller": {"kind": "kanayama"}}
    out = cnpc.run(scenario).save(tmp_path / "run")
    cnpc.export_boebot(out)
    check_target(out)  # the export's files are in the manifest: the folder may be replaced
    (out / "boebot.csv").write_text("edited\n")
    with pytest.raises(cnpc.CnpcError, match=r"boebot\.csv"):
        cnpc.export_boebot(out)
    assert (out / "boebot.csv").read_text() == "edited\n"


def test_a_replanned_run_exports(tmp_path):
    """Found by the fuzzing at 400 examples: a detour round an obstacle lengthened the reference (28 samples to
    29), and `cnpc export` refused the run's own folder, counting rows against the scenario's samples."""
    data = {
        "robot": {"limit_wheel_speed": True}, "simulation": {"samples": 28, "seed": 28},
        "trajectory": {"kind": "waypoints", "speed": 0.1301, "points": [[-1.8034, 1.5291], [-1.7490, -1.2723], [0, 0]]},
        "controller": {"kind": "kanayama"},
        "obstacles": [{"center": [0.0, 0.0], "size": [0.05, 0.3956]},
                      {"center": [-1.5534, 0.3752], "size": [0.1486, 0.3703]}],
    }  # fmt: skip
    result = cnpc.run(data)
    assert result.plan is not None and result.reference.samples > cnpc.load_scenario(data).reference().samples
    done = cnpc.export_boebot(result.save(tmp_path / "run"))
    assert done.table.samples == result.reference.samples


def test_export_reproducers(tmp_path):
    run = tmp_path / "run"
    assert cnpc_cli("run", "--set", "robot.limit_wheel_speed=true", "--out", "run", cwd=tmp_path).returncode == 0
    lines = (run / "trajectory.csv").read_text().splitlines()
    (run / "trajectory.csv").write_text("\n".join(lines[:34]) + "\n")
    refused(cnpc_cli("export", "boebot", "run", cwd=tmp_path), "has 33 rows but the run has 100 samples")
    assert not list(run.glob("boebot*"))
    (run / "trajectory.csv").write_text("\n".join(lines) + "\n")
    refused(cnpc_cli("export", "boebot", "run", "--out", "/proc/x.bs2", cwd=tmp_path), "/proc/x.bs2")
    refused(cnpc_cli("export", "boebot", "run", "--out", "run/metrics.json/x.bs2", cwd=tmp_path), "not a folder")


@pytest.mark.parametrize(
    ("content", "message"),
    [('{"mse": 1}', "mse: must be a table"), ('{"mse": {"x": 1, "y": 2, "theta": 3}}', "mse_all"),
     ("[" * 100_000, "cannot be read"), ('{"mse": NaN}', "not a cnpc metrics file")],
)  # fmt: skip
def test_show_reproducers(tmp_path, content, message):
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "metrics.json").write_text(content)
    refused(cnpc_cli("show", "r", cwd=tmp_path), message)


def test_out_targets_are_checked_before_the_run(tmp_path):
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere")
    refused(cnpc_cli("run", "--out", "dangling", cwd=tmp_path), "symbolic link")
    refused(cnpc_cli("run", "--out", "/proc/x", cwd=tmp_path), "cannot be created")
    refused(cnpc_cli("run", "--out", "x" * 300, cwd=tmp_path), "longer than 255 bytes")
    assert [p.name for p in tmp_path.iterdir()] == ["dangling"]


# ---------------------------------------------------------------- interrupts


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("after", [0.02, 0.3, 1.0, 2.5])
def test_an_interrupted_run_leaves_nothing(tmp_path_factory, signum, after):
    """A signal at any moment after the interpreter is up: 128 + signum, no traceback, nothing left behind.

    The clock starts when the child's ``sitecustomize`` runs, at the end of the interpreter's own start-up (a
    SIGINT inside ``site`` is the interpreter's "Fatal Python error", before any of cnpc runs); the moments
    fall in cnpc's imports, JAX's imports, the identifier's loading, the compilation and the loop.
    """
    hook, work = tmp_path_factory.mktemp("hook"), tmp_path_factory.mktemp("work")
    ready = hook / "ready"
    # runpy and what cnpc/__init__ imports, loaded here: a SIGINT while the interpreter loads them for ``-m`` is
    # its own "Could not import runpy module", and no handler of a package can catch one in its own import
    (hook / "sitecustomize.py").write_text(f"import importlib, runpy, typing\nopen({str(ready)!r}, 'w').close()\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(hook), os.environ.get("PYTHONPATH")]))}
    proc = subprocess.Popen(
        [sys.executable, "-m", "cnpc", "run", "--set", "simulation.samples=60000", "--out", "out"],
        cwd=work, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    deadline = time.monotonic() + 30
    while not ready.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.001)
    time.sleep(after)
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=60)
    # 128 + signum from cnpc's handler; -signum if it beat the handler's installation (the default action kills)
    assert proc.returncode in (128 + signum, -signum), err
    assert "Traceback" not in err and "Fatal" not in err, err
    assert list(work.iterdir()) == []


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_the_interrupt_handler_leaves_with_its_status_whatever_fails_in_it(signum):
    # A SIGINT 0.02 s in landed inside rich's import of weakref, and the handler's own import of
    # multiprocessing.util then failed on the half-made module: a traceback instead of status 130.  The handler
    # imports nothing now, and leaves as it says even when what it calls raises.
    code = (
        "import cnpc.cli as cli, cnpc.pending as pending\n"
        "def boom():\n    raise AttributeError('half-made module')\n"
        f"cli.abandon = pending.abandon = boom\ncli.Interrupts._handle({int(signum)}, None)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 128 + signum, proc.stderr
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip() == ("interrupted" if signum == signal.SIGINT else "terminated")


def test_stale_temporary_folders_are_swept(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    stale = tmp_path / f".run.tmp-{int(dead.stdout)}-abc123"
    stale.mkdir()
    (stale / "metrics.json").write_text("{}")
    mine = tmp_path / f".run.tmp-{os.getpid()}-xyz789"  # a live process's: left alone
    mine.mkdir()
    user = tmp_path / ".notes.tmp-1-x"  # a user's file named like ours, but a file
    user.write_text("keep")
    assert sweep_stale(tmp_path) == [stale]
    assert mine.is_dir() and user.read_text() == "keep"


# ---------------------------------------------------------------- exact repeatability


def test_two_processes_agree_on_everything_but_the_timing_blocks(tmp_path):
    fast = ["--set", "identifier.train_samples=60", "--set", "identifier.test_samples=30",
            "--set", "identifier.series_epochs=3", "--set", "identifier.parallel_epochs=2",
            "--set", "identifier.restarts=1"]  # fmt: skip
    for out in ("a", "b"):
        assert cnpc_cli("run", str(EXAMPLES / "square.toml"), "--out", f"run-{out}", cwd=tmp_path).returncode == 0
        assert cnpc_cli("identify", *fast, "--out", f"id-{out}", cwd=tmp_path).returncode == 0
    for name, block in (("run-{}/metrics.json", "compute"), ("id-{}/identify.json", "timing")):
        a, b = (json.loads((tmp_path / name.format(x)).read_text()) for x in "ab")
        assert set(a[block]) and a.pop(block) is not None and b.pop(block) is not None
        assert a == b
    for name in ("run-{}/trajectory.csv", "run-{}/scenario.toml", "id-{}/scenario.toml"):
        assert (tmp_path / name.format("a")).read_bytes() == (tmp_path / name.format("b")).read_bytes()


def test_a_cached_file_missed_by_two_processes_at_once_is_made_once(tmp_path):
    """The second process waits on the first's lock (`cnpc.pending.made_once`) and then finds the file."""
    from cnpc.pending import made_once

    target, started = tmp_path / "cache" / "entry.npz", tmp_path / "started"
    maker = (
        "import sys, time, pathlib; from cnpc.pending import made_once\n"
        "target, started = map(pathlib.Path, sys.argv[1:])\n"
        "with made_once(target):\n"
        "    started.touch(); time.sleep(1.0); target.parent.mkdir(); target.write_text('made by the first')\n"
    )
    first = subprocess.Popen([sys.executable, "-c", maker, str(target), str(started)])
    try:
        deadline = time.monotonic() + 60
        while not started.exists():
            assert first.poll() is None and time.monotonic() < deadline, "the first process never took the lock"
            time.sleep(0.02)
        with made_once(target):  # waits for the first process to finish making it
            assert target.read_text() == "made by the first"
    finally:
        assert first.wait(timeout=60) == 0


def test_the_locks_stay_out_of_the_cache_folders_and_where_none_can_be_made_the_block_runs_unlocked(
    tmp_path, monkeypatch
):
    from cnpc import pending

    target = tmp_path / "cache" / "entry.npz"
    with pending.made_once(target):
        target.parent.mkdir()
        target.write_text("made")
    assert pending.lock_path(target).is_file() and [p.name for p in target.parent.iterdir()] == ["entry.npz"]
    (tmp_path / "not-a-folder").write_text("a user's file")  # where the locks would go: no lock, no error
    monkeypatch.setattr(pending, "lock_path", lambda path: tmp_path / "not-a-folder" / "x.lock")
    ran = False
    with pending.made_once(target):
        ran = True
    assert ran and (tmp_path / "not-a-folder").read_text() == "a user's file"

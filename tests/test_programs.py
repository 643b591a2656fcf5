"""Exported programs kept across processes (`cnpc.programs`): the same results, rebuilt when damaged."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pytest

import cnpc
from cnpc import programs
from cnpc._jax import jax, jit, jnp


class Pair(NamedTuple):
    a: jnp.ndarray
    b: jnp.ndarray


@pytest.fixture
def on_disk(monkeypatch):
    monkeypatch.setenv("CNPC_JAX_CACHE", "1")  # the suite keeps programs in memory (conftest)


def _build(calls):
    def build():
        calls.append(1)
        return jit(lambda p, x: (Pair(p.b, p.a * x), {"sum": p.a.sum() + x}))

    return build


def test_an_entry_is_written_once_read_back_and_rebuilt_when_damaged(on_disk, tmp_path):
    args = (Pair(jnp.arange(3.0), jnp.ones(2)), jnp.asarray(2.0))
    calls = []
    first = programs.compiled("pair v1", _build(calls), args, tmp_path)(*args)
    (entry,) = tmp_path.iterdir()
    assert programs.compiled("pair v1", _build(calls), args, tmp_path) is programs.compiled("pair v1", None, args)
    programs.forget()  # as a new process
    again = programs.compiled("pair v1", _build(calls), args, tmp_path)(*args)
    assert calls == [1]  # the second process's work: read back, nothing traced
    for x, y in zip(jax.tree.leaves(first), jax.tree.leaves(again), strict=True):
        np.testing.assert_array_equal(x, y)
    assert isinstance(again[0], Pair) and set(again[1]) == {"sum"}
    np.testing.assert_array_equal(again[0].b, [0.0, 2.0, 4.0])

    entry.write_bytes(b"damaged")
    programs.forget()
    programs.compiled("pair v1", _build(calls), args, tmp_path)(*args)
    assert calls == [1, 1] and entry.read_bytes() != b"damaged"  # derived data: built again, replaced
    programs.compiled("pair v2", _build(calls), args, tmp_path)  # another description, another entry
    programs.compiled("pair v1", _build(calls), (Pair(jnp.arange(4.0), jnp.ones(2)), jnp.asarray(2.0)), tmp_path)
    assert len(calls) == 4 and len(list(tmp_path.iterdir())) == 3  # and other shapes too


def test_the_commands_cache_settings_wait_for_jaxs_first_use(tmp_path):
    """``use_compilation_cache(when_imported=True)`` (the command's) imports no JAX, and its settings are in
    place at cnpc's first use of JAX, before anything is compiled."""
    script = (
        "import sys\nfrom cnpc._jax import jnp, use_compilation_cache\n"
        "use_compilation_cache(when_imported=True)\nprint('jax' in sys.modules)\n"
        "jnp.zeros(1)\nimport jax\nprint(jax.config.jax_compilation_cache_dir)\n"
    )
    env = {**os.environ, "CNPC_CACHE_DIR": str(tmp_path)}
    done = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=120)
    assert done.stdout.split() == ["False", str(tmp_path / "xla-lru")], done.stdout + done.stderr


@pytest.mark.parametrize("disk", ["1", "0"])
def test_cnpcs_programs_compile_with_its_options_and_a_nested_jit_without(monkeypatch, tmp_path, disk):
    """`cnpc._jax.jit` hands `COMPILER_OPTIONS` to XLA when called from Python, and to no nested jit (which
    JAX refuses them); `programs.compiled` too, on disk or in memory.  An option XLA does not know shows it."""
    import cnpc._jax

    monkeypatch.setattr(cnpc._jax, "COMPILER_OPTIONS", {"xla_cpu_no_such_option": True})
    monkeypatch.setenv("CNPC_JAX_CACHE", disk)
    double = jit(lambda x: 2 * x)
    assert float(jax.jit(lambda x: double(x) + 1)(1.0)) == 3.0  # nested: the outer jit's options, none
    with pytest.raises(Exception, match="No such compile option"):
        double(1.0)
    with pytest.raises(Exception, match="No such compile option"):
        programs.compiled(f"double {disk}", lambda: jit(lambda x: 2 * x), (jnp.asarray(1.0),), tmp_path)


def test_with_the_disk_cache_off_a_program_is_compiled_once_a_process(monkeypatch, tmp_path):
    # CNPC_JAX_CACHE=0: nothing on disk, but a process's second call (a training's next LM chunk) reuses the
    # first's program; it compiled every call before, sixteen times in one feedforward training
    monkeypatch.setenv("CNPC_JAX_CACHE", "0")
    monkeypatch.setattr(programs, "default_cache_dir", lambda: tmp_path)
    args = (Pair(jnp.arange(3.0), jnp.ones(2)), jnp.asarray(2.0))
    calls = []
    first = programs.compiled("pair in memory", _build(calls), args)
    assert programs.compiled("pair in memory", _build(calls), args) is first and calls == [1]
    np.testing.assert_array_equal(first(*args)[0].b, [0.0, 2.0, 4.0])
    programs.forget()
    programs.compiled("pair in memory", _build(calls), args)
    assert calls == [1, 1] and not list(tmp_path.iterdir())


def test_what_cannot_be_named_across_processes_is_not_kept(on_disk, tmp_path):
    args = (Pair(jnp.arange(3.0), jnp.ones(2)), jnp.asarray(2.0))
    programs.compiled(f"built for {object()!r}", _build([]), args, tmp_path)  # "<object object at 0x…>"
    assert not list(tmp_path.iterdir())
    assert programs.describe(programs.describe).endswith("programs.describe({})")


def test_a_run_through_the_exported_loop_is_the_written_out_run(on_disk, monkeypatch, tmp_path):
    from test_simulate import _same_run, _written_out

    monkeypatch.setattr(programs, "default_cache_dir", lambda: tmp_path)
    scenario = cnpc.load_scenario({"trajectory": {"kind": "circle"}, "simulation": {"samples": 30}})
    first = cnpc.run(scenario)
    entries = sorted((tmp_path / programs.FOLDER).iterdir())  # the loop (and a feedforward training's)
    programs.forget()  # as a new process
    second = cnpc.run(scenario)  # reads the exported loop back
    assert entries and sorted((tmp_path / programs.FOLDER).iterdir()) == entries
    _same_run(first, second, 0.0)
    _same_run(first, _written_out(scenario))


def test_the_caches_of_trained_things_key_on_the_code_that_trains_them(monkeypatch):
    """A feedforward network or an identifier cached by other code is not read back (docs/thesis.md, D7a)."""
    from cnpc.control import feedforward
    from cnpc.identify import cache
    from cnpc.robot import Disturbance, Plant, RobotParams

    root = Path(programs.__file__).parent
    assert programs.source_digest(("nn",)) != programs.source_digest(("identify",)) != programs.source_digest()
    assert programs.source_digest(("nn", "no-such-part")) == programs.source_digest(("nn",))
    assert (root / "nn").is_dir() and all((root / part).exists() for part in (*feedforward.CODE, *cache.CODE))
    plant = Plant(RobotParams(), Disturbance(), 0.5)
    settings = cnpc.identify.IdentifierSettings()
    keys = {}
    for code in ("today's", "tomorrow's"):
        monkeypatch.setattr(programs, "source_digest", lambda parts, code=code: f"{parts} {code}")
        ff = feedforward.cache_key("predictor", {"w": np.ones(2)}, (np.zeros(3),), {"hidden": 16})
        keys[code] = (ff, cache.cache_key(plant, settings, 0))
    assert keys["today's"][0] != keys["tomorrow's"][0] and keys["today's"][1] != keys["tomorrow's"][1]


def test_the_feedforward_training_runs_exported_programs_and_gives_the_plain_jits_network(
    on_disk, tmp_path, monkeypatch
):
    """Its stages are exported programs on disk (issue 18, item 2): a new process loads them instead of tracing
    the training again, and the network is the one the plain jit trains, bit for bit."""
    from cnpc._jax import float64
    from cnpc.control import feedforward
    from cnpc.control.predictor import make_predictor
    from cnpc.robot import RobotParams

    robot = RobotParams()
    scenario = cnpc.load_scenario({"trajectory": {"kind": "circle"}, "simulation": {"samples": 12}})
    ref = scenario.reference()
    predictor, pparams = make_predictor("model", None, robot, 0.5)
    settings = feedforward.FeedforwardSettings(fit_iterations=5, indirect_iterations=3)

    @float64
    def train():
        ff, report = feedforward.train_feedforward(
            predictor, pparams, ref.pose, ref.v, ref.w, robot, 0.5, np.array([0.05, 0.05, 0.1]), settings
        )
        return [np.asarray(leaf) for leaf in jax.tree.leaves(ff)], report

    monkeypatch.setattr(programs, "default_cache_dir", lambda: tmp_path)
    programs.forget()  # another test of this process may have loaded the same programs from its own folder
    first = train()
    entries = sorted((tmp_path / programs.FOLDER).iterdir())
    assert len(entries) == 2  # each stage's LM chunk (which gives the costs too; the initial weights are NumPy's)
    programs.forget()  # as a new process: loaded, not traced
    traced = []
    monkeypatch.setattr(feedforward, "_stage_residual", lambda *a: traced.append(a))  # called when traced
    again = train()
    monkeypatch.undo()
    monkeypatch.setenv("CNPC_JAX_CACHE", "0")  # the plain jit, compiled in memory
    plain = train()
    assert not traced and sorted((tmp_path / programs.FOLDER).iterdir()) == entries
    for other in (again, plain):
        assert all(np.array_equal(a, b) for a, b in zip(first[0], other[0], strict=True)) and first[1] == other[1]
    monkeypatch.setattr(programs, "default_cache_dir", lambda: tmp_path)
    ref = cnpc.load_scenario({"trajectory": {"kind": "circle"}, "simulation": {"samples": 15}}).reference()
    train()  # another length in the same bucket of `feedforward.BUCKET`: the same programs, nothing new
    assert sorted((tmp_path / programs.FOLDER).iterdir()) == entries


def test_a_warm_run_compiles_no_program_but_the_exported_ones(default_identifier, tmp_path):
    # Host values go to the device by `cnpc._jax.on_device`: JAX's ``jnp.asarray`` of a NumPy array, and
    # ``jnp.zeros``, are eager programs compiled per shape (fourteen of them in a warm default run, 15-40 ms
    # each here).  A second process of the same run loads its exported programs (``jit(call)``) and compiles
    # nothing else.
    import re

    def run(out, **env):
        args = [sys.executable, "-m", "cnpc", "run", "--set", "simulation.samples=20", "--out", str(out)]
        done = subprocess.run(args, capture_output=True, text=True, timeout=300, env={**os.environ, **env})
        assert done.returncode == 0, done.stderr
        return done.stderr

    run(tmp_path / "first")
    compiled = re.findall(r"Compiling jit\((\w+)\)", run(tmp_path / "second", JAX_LOG_COMPILES="1"))
    assert compiled and set(compiled) == {"call"}, compiled

"""Importing cnpc changes no global setting of JAX (issue 19, item 5), and its public paths compute in float64.

The suite itself asks for JAX's 64-bit mode globally (conftest: it calls internals directly); here a
fresh interpreter that never asks runs the public entry points, and must get the same figures, bit for
bit, with the user's own JAX still in single precision before and after.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

from cnpc._jax import jax

KINDS = ("kanayama", "neural", "nmpc")  # pid and inverse-dynamics share the predictive entry points
BATCH = {"controller": {"kind": "kanayama"}, "simulation": {"samples": 12}}
TINY = {"train_samples": 60, "test_samples": 30, "series_epochs": 3, "parallel_epochs": 1, "restarts": 1}

SCRIPT = f"""
import json, sys
import numpy as np
import jax, jax.numpy as jnp
import cnpc
from cnpc.batch import Vary, run_batch
from cnpc.pipeline import identify

def figures():
    out = {{}}
    for kind in {KINDS!r}:
        result = cnpc.run({{"controller": {{"kind": kind}}, "simulation": {{"samples": 12}}}})
        assert result.pose.dtype == np.float64 and result.torques.dtype == np.float64, kind
        out[kind] = [result.pose.tolist(), result.torques.tolist()]
    plant = cnpc.Plant(cnpc.RobotParams(), cnpc.Disturbance(), 0.5)
    out["plant"] = plant.step(plant.initial_state([0.0, 0.0, 0.0]), np.array([0.001, 0.002]), 0.0).tolist()
    _, runs = run_batch({BATCH!r}, [Vary.parse("simulation.initial_pose=box:0.1,0.1,0.1")], 3, seed=0)
    out["batch"] = [run.pose.tolist() for run in runs]
    _, report, _ = identify({{"identifier": {TINY!r}}})
    out["identify"] = [report.summary()["series_parallel"], report.summary()["test"]]
    return out

if __name__ == "__main__":
    assert not jax.config.jax_enable_x64
    assert jnp.ones(3).dtype == jnp.float32
    # XLA's programs from the session's cache folder, as a user's cnpc.use_compilation_cache() would: a program
    # that computed in float32 here would be another program, compiled anew, and its figures would differ
    cnpc.use_compilation_cache()
    out = figures()
    assert not jax.config.jax_enable_x64, "a cnpc call left JAX's 64-bit mode on"
    assert jnp.ones(3).dtype == jnp.float32 and (jnp.ones(3) / 3).dtype == jnp.float32
    print(json.dumps(out))
"""


def test_import_sets_nothing_and_the_public_paths_compute_in_float64(default_identifier, tmp_path):
    assert jax.config.jax_enable_x64  # this process asked for it (conftest)
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
    code = subprocess.run(
        [sys.executable, "-c", "import cnpc, cnpc.pipeline, jax; print(jax.config.jax_enable_x64)"],
        capture_output=True, text=True, env=env, check=True,
    )  # fmt: skip
    assert code.stdout.strip() == "False"
    script = tmp_path / "x64.py"
    script.write_text(SCRIPT)
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, env=env, timeout=1500)
    assert done.returncode == 0, done.stderr[-3000:]
    theirs = json.loads(done.stdout.strip().splitlines()[-1])
    namespace: dict = {}
    exec(compile(SCRIPT, "x64", "exec"), namespace)  # the same calls here, under the global setting
    ours = json.loads(json.dumps(namespace["figures"]()))
    assert set(theirs) == set(ours)
    for key in ours:
        assert theirs[key] == ours[key], key  # JSON keeps every float64 exactly

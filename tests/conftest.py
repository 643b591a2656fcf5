"""Test configuration: property tests are derandomised, so every run of the suite is the same run."""

import contextlib
import ctypes
import gc
import os
import sys
import tempfile
from collections.abc import Callable

import pytest
from hypothesis import settings

# The tests call cnpc's internals (networks, optimisers, steps) directly, outside the public entry points
# that switch JAX's 64-bit mode on for themselves (`cnpc._jax.float64`): the suite asks for it globally.
# Its CLI subprocesses do not, and tests/test_x64.py checks that the public paths need no global setting.
from cnpc._jax import COMPILER_OPTIONS, use_float64

use_float64()


def _compile_everything_as_cnpc_does() -> None:
    """Every program of the suite's processes compiled with cnpc's compile options, through ``XLA_FLAGS``.

    cnpc gives its own programs XLA's elemental emitters (`cnpc._jax.COMPILER_OPTIONS`) and leaves a user's
    programs alone.  The suite's other programs, the tests' own eager operations and jits (each eager
    operation is a small program of its own), compiled with XLA's defaults, about 1.5 times as slowly: set
    process-wide here, before JAX starts its backend (it reads the variable then), the workers, their CLI
    subprocesses and the warm-up inherit it.  cnpc's programs are the same either way (docs/architecture.md,
    *XLA's elemental emitters*).  A flag already in ``XLA_FLAGS`` is left as it is.
    """
    flags = os.environ.get("XLA_FLAGS", "")
    for name, value in COMPILER_OPTIONS.items():
        if f"--{name}=" not in flags:
            flags = f"{flags} --{name}={str(value).lower()}".strip()
    if flags:
        os.environ["XLA_FLAGS"] = flags


_compile_everything_as_cnpc_does()

settings.register_profile("cnpc", derandomize=True, deadline=None, print_blob=True)
settings.load_profile("cnpc")


@pytest.fixture(scope="module", autouse=True)
def _release_compiled_programs():
    """Drop every compiled program when a test module ends (JAX's caches and cnpc's own).

    One process runs the whole suite; the programs each module compiled (a controller step per
    configuration, the plant per robot) otherwise stay in memory to the end: the resident size grew to
    1.2 GB by the suite's 40 % here (3 GB by 60 % with the caches dropped but the heap kept), and a CI
    run aborted inside XLA's compiler three quarters through.
    """
    yield
    if "cnpc._jax" not in sys.modules:
        return
    from cnpc._jax import jax
    from cnpc.robot import make_step
    from cnpc.simulate import clear_compiled

    clear_compiled()
    make_step.cache_clear()
    jax.clear_caches()
    gc.collect()
    with contextlib.suppress(OSError, AttributeError):  # glibc keeps freed memory unless asked to hand it back
        ctypes.CDLL("libc.so.6").malloc_trim(0)


def pytest_configure(config: pytest.Config) -> None:
    """One cache folder for the whole run, its workers and their CLI subprocesses, unless one is set.

    The default scenario's controller predicts with the learned identifier:
    the first test that needs it trains it (about half a minute), every later one,
    in any worker, loads it (a worker that misses while another trains waits
    for it: `cnpc.pending.made_once`).  XLA's compiled programs and cnpc's
    exported loops are kept there too (`cnpc._jax.use_compilation_cache`), so
    a CLI subprocess, a module after `_release_compiled_programs` or another
    worker loads what an earlier one compiled: a full run here took 1935 s
    with them in memory only and 1452 s so.  (The suite kept them in memory
    only after two full runs aborted in XLA's serialisation while processes
    shared the unbounded cache; the bounded cache has taken a file lock round
    every read and write since.)  The folder is made here, before pytest-xdist
    starts its workers, which inherit the environment.
    """
    if "CNPC_CACHE_DIR" in os.environ or hasattr(config, "workerinput"):
        return
    folder = tempfile.TemporaryDirectory(prefix="cnpc-cache-")
    os.environ["CNPC_CACHE_DIR"] = folder.name
    config.add_cleanup(folder.cleanup)
    config.add_cleanup(lambda: os.environ.pop("CNPC_CACHE_DIR", None))
    if getattr(config.option, "numprocesses", None):  # after the folder's cleanup is registered: runs before it
        config.add_cleanup(_warm_the_default_run())


_WARM = "import cnpc; cnpc.use_compilation_cache(); cnpc.run({})"


def _warm_the_default_run() -> Callable[[], None]:
    """Start the default scenario's run in a process of its own, in the run's cache folder; return its stop.

    Its identifier, its reference's feedforward network and its loop are what the first tests of several
    modules need: the first to miss one trains or compiles it and every other waits for that
    (`cnpc.pending.made_once`).  A worker waiting so sat idle, 15-20 s of one core of a run here (a
    planner test waited 20 s for the identifier the other worker was training).  Begun with the run, in
    the controller process's otherwise idle wait, the work is the same and nobody waits on a core that
    computes nothing.  The tests stay independent of it: each one trains what it misses, as before, and a
    failure here shows only as time.
    """
    import subprocess

    child = subprocess.Popen([sys.executable, "-c", _WARM], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    def stop() -> None:
        child.terminate()
        with contextlib.suppress(subprocess.TimeoutExpired):
            child.wait(timeout=30)

    return stop


_NO_DEFAULT_IDENTIFIER = (
    "test_architecture.py", "test_error_walk.py", "test_lint.py", "test_metrics.py", "test_robot.py",
    "test_scenario.py", "test_trajectory.py",
)  # fmt: skip
"""Light modules that never need the default scenario's identifier."""
_OWN_IDENTIFIERS = "test_identify.py"
"""The heavy module that trains identifiers of its own (about 80 s of CPU here) and never the default one."""


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Under pytest-xdist, each worker's first tests are ones that need no default identifier.

    The warm-up (`_warm_the_default_run`) trains the default identifier in its first 17-20 s; a test that
    needs it meanwhile waits.  In the order of collection both workers' first batches held such a test
    (the batch runner's neural methodology, the planner's report), and each waited 18-20 s on an idle
    core.  pytest-xdist hands each worker a first batch of ``len(items) // workers // 4`` consecutive
    tests: each batch here begins with a share of `_OWN_IDENTIFIERS`' tests, in file order (with today's
    counts every test of its module fixture ``trained`` falls in the first share, so one worker trains it),
    and is filled with `_NO_DEFAULT_IDENTIFIER`'s.  Only the order
    changes, and only in the workers (they must collect the same order); every test still runs.
    """
    workers = int(getattr(config, "workerinput", {}).get("workercount", 1))
    if workers < 2:
        return
    own = [item for item in items if item.path.name == _OWN_IDENTIFIERS]
    if not own:
        return
    light = [item for item in items if item.path.name in _NO_DEFAULT_IDENTIFIER]
    batch = max(len(items) // workers // 4, 2)
    share = -(-len(own) // workers)
    front: list[pytest.Item] = []
    for w in range(workers):
        first = own[w * share : (w + 1) * share]
        fill = max(0, batch - len(first))
        front += first + light[:fill]
        light = light[fill:]
    chosen = {id(item) for item in front + light}
    items[:] = front + light + [item for item in items if id(item) not in chosen]


def pytest_xdist_auto_num_workers(config: pytest.Config) -> int:
    """``-n auto`` (pytest-xdist; the README's and CI's command): a worker a core, at most four (each holds a
    gigabyte or more).

    On the developers' 2-core machine two workers ran the suite in 623 s against 842 s for one process
    (0.74×; clean clones, one after the other).  Its tests already keep both cores partly busy (XLA's
    compiler and thread pool, OpenBLAS), and a worker waiting on the other's identifier training sits idle.
    """
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    return max(1, min(4, cores))


@pytest.fixture(scope="session", autouse=True)
def _identifier_cache():
    """The run's cache folder (`pytest_configure`) for XLA's programs and cnpc's exported loops too."""
    from cnpc._jax import use_compilation_cache

    use_compilation_cache()
    return os.environ["CNPC_CACHE_DIR"]


@pytest.fixture(scope="session")
def default_identifier(_identifier_cache):
    """The default scenario's identifier from the session's cache (trained by the first test that needs it)."""
    from cnpc.identify import load_or_train
    from cnpc.pipeline import build_plant
    from cnpc.scenario import load_scenario

    scenario = load_scenario({})
    return load_or_train(build_plant(scenario), scenario.identifier, scenario.simulation.seed)

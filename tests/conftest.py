"""Test configuration: property tests are derandomised, so every run of the suite is the same run."""

import os
import tempfile

import pytest
from hypothesis import settings

# No on-disk XLA cache for the suite and its CLI subprocesses (see cnpc._jax): set before cnpc is imported.
os.environ["CNPC_JAX_CACHE"] = "0"

settings.register_profile("cnpc", derandomize=True, deadline=None, print_blob=True)
settings.load_profile("cnpc")


@pytest.fixture(scope="session", autouse=True)
def _identifier_cache():
    """One identifier cache for the whole session (and its CLI subprocesses), unless one is set.

    The default scenario's controller predicts with the learned identifier:
    the first test that needs it trains it (about a minute), every later one
    loads it.
    """
    if "CNPC_CACHE_DIR" in os.environ:
        yield
        return
    with tempfile.TemporaryDirectory(prefix="cnpc-cache-") as folder:
        os.environ["CNPC_CACHE_DIR"] = folder
        try:
            yield
        finally:
            del os.environ["CNPC_CACHE_DIR"]


@pytest.fixture(scope="session")
def default_identifier(_identifier_cache):
    """The default scenario's identifier from the session's cache (trained by the first test that needs it)."""
    from cnpc.identify import load_or_train
    from cnpc.pipeline import build_plant
    from cnpc.scenario import load_scenario

    scenario = load_scenario({})
    return load_or_train(build_plant(scenario), scenario.identifier, scenario.simulation.seed)

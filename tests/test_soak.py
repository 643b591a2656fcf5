"""The short soak of the learning controllers (`benchmarks/soak.py`; the note gives the 10,000-sample table)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

SCRIPT = Path(__file__).parents[1] / "benchmarks" / "soak.py"


def _soak():
    spec = importlib.util.spec_from_file_location("soak", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("kind", ["neural", "pid", "inverse-dynamics"])
def test_a_short_soak_holds_every_bound(kind, default_identifier):
    # Six laps of the lemniscate adapting on-line: finite, flat memory and (fastest-chunk) step time, no identifier
    # drift, on the path.
    r = _soak().soak(kind, 600, window=200)
    assert all(r[name] for name in ("finite", "memory", "step", "identifier", "tracking")), r

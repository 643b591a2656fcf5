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
    # Six laps of the lemniscate adapting on-line: finite, flat memory, no program lowered inside the loop, no
    # identifier drift, on the path.  The step time's bound is the script's: eight chunks of a 200-sample window
    # on a shared host are the host's timing as much as the loop's (a CI run failed it with nothing recompiled).
    module = _soak()
    r = module.soak(kind, 600, window=200)
    failed = [name for name in module.BOUNDS if name != "step" and not r[name]]
    assert not failed, (failed, r)

"""cnpc: cognitive neural predictive control of differential-drive robots.

An implementation of Al-Araji's thesis *Design of a Cognitive Neural Predictive
Controller for Mobile Robot* (Brunel University).  The public API:

>>> import cnpc
>>> result = cnpc.run(cnpc.load_scenario({"simulation": {"samples": 10}}))
>>> sorted(result.metrics["mse"])
['theta', 'x', 'y']

The names below are imported on first use (PEP 562), so ``import cnpc`` and
the ``cnpc`` command start without loading JAX or matplotlib until a command
needs them, and an interrupt in the first second is handled like any other.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

_HOMES = {
    "cnpc._jax": ("use_compilation_cache",),
    "cnpc.errors": ("CnpcError", "OutputError", "PlantError", "ScenarioError", "TrajectoryError"),
    "cnpc.geometry": ("Obstacle",),
    "cnpc.pipeline": ("RunResult", "build_plant", "export_boebot", "run"),
    "cnpc.record": ("Record",),
    "cnpc.robot": ("Disturbance", "Plant", "RobotParams"),
    "cnpc.scenario": ("Scenario", "dump_scenario", "load_scenario"),
    "cnpc.simulate": ("simulate",),
    "cnpc.trajectory": ("Reference", "circle", "lemniscate", "square", "waypoints"),
}
_HOME = {name: module for module, names in _HOMES.items() for name in names}

__all__ = sorted(_HOME)


def __getattr__(name: str) -> Any:
    """Import a public name from its module the first time it is asked for."""
    if name not in _HOME:
        raise AttributeError(f"module 'cnpc' has no attribute {name!r}")
    return getattr(importlib.import_module(_HOME[name]), name)


def __dir__() -> list[str]:
    return sorted([*__all__, "__version__"])

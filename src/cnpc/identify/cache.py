"""A cache of trained identifiers, keyed on everything that changes the training's result."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from cnpc import programs
from cnpc._jax import default_cache_dir, float64
from cnpc.identify.model import FILE_VERSION, Identifier
from cnpc.identify.series import Progress
from cnpc.identify.settings import IdentifierSettings
from cnpc.identify.training import train
from cnpc.pending import made_once
from cnpc.robot import Plant

CODE = ("identify", "nn", "robot.py", "_jax.py")
"""The package's code an identifier's training runs through (`cnpc.programs.source_digest`): part of its key."""


def cache_key(plant: Plant, settings: IdentifierSettings, seed: int) -> str:
    """A key that changes with anything that changes the trained identifier, the code that trains it included."""
    blob = {
        "version": FILE_VERSION,
        "code": programs.source_digest(CODE),
        "robot": plant.robot.model_dump(mode="json"),
        "disturbance": plant.disturbance.model_dump(mode="json"),
        "sample_time": plant.sample_time,
        "integrator": [plant.integrator, plant.substeps],
        "settings": settings.model_dump(mode="json"),
        "seed": settings.seed if settings.seed is not None else seed,
    }
    return hashlib.sha256(json.dumps(blob, sort_keys=True).encode()).hexdigest()[:20]


def cache_path(plant: Plant, settings: IdentifierSettings, seed: int, cache_dir: Path | None = None) -> Path:
    """Where the identifier for these settings is (or will be) cached."""
    return (cache_dir or default_cache_dir()) / "identifiers" / f"{cache_key(plant, settings, seed)}.npz"


@float64
def load_or_train(
    plant: Plant,
    settings: IdentifierSettings,
    seed: int,
    cache_dir: Path | None = None,
    progress: Progress | None = None,
) -> Identifier:
    """The cached identifier for these settings, training (and caching) it on a miss.

    A corrupt cache entry is an error naming the file, never silently retrained over.  A process that
    misses while another trains the same identifier waits for it (`cnpc.pending.made_once`).
    """
    path = cache_path(plant, settings, seed, cache_dir)
    with made_once(path):
        if path.exists():
            return Identifier.load(path, plant.robot, plant.sample_time)
        ident, _, _ = train(plant, settings, seed, progress)
        ident.save(path)
    return ident

"""The exceptions cnpc raises for problems a user can fix.

Every one of them carries a single-line message that names the problem; the
CLI prints it as ``error: <message>`` and exits with status 2, without a
traceback.
"""

from __future__ import annotations


class CnpcError(Exception):
    """Base class of the errors a user can act on (bad input, bad files)."""


class ScenarioError(CnpcError, ValueError):
    """A scenario file, dictionary or ``--set`` override is invalid."""


class TrajectoryError(CnpcError, ValueError):
    """A reference trajectory cannot be built from the given parameters."""


class GeometryError(CnpcError, ValueError):
    """A shape cannot be built (an obstacle's vertices coincide or are not convex)."""


class PlantError(CnpcError, ValueError):
    """The plant was given an input it cannot integrate (e.g. a NaN torque)."""


class OutputError(CnpcError, OSError):
    """A results folder cannot be written or read."""


def one_line(exc: BaseException) -> str:
    """An unexpected exception as the one line a results row records: its type and its first line."""
    text = str(exc)
    return f"{type(exc).__name__}: {text.splitlines()[0] if text else ''}"[:300]

"""The record of one closed-loop run (`RunResult`): plain data that the loop fills.

The metrics (`cnpc.metrics`), the figures (`cnpc.plots`) and the results
folder (`cnpc.output`) read it; its convenience methods ``.metrics``,
``.plot()``, ``.to_csv()`` and ``.save()`` hand it to them.  Row k holds the
reference, the pose and the speeds at t_k and the torques applied from t_k on.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cnpc.cognition.planner import PlanResult
from cnpc.geometry import Obstacle
from cnpc.robot import RobotParams, wheel_speeds
from cnpc.trajectory import Reference

if TYPE_CHECKING:
    from matplotlib.figure import Figure


@dataclass(frozen=True)
class RunResult:
    """Every signal of one closed-loop run, one row per sample.

    Attributes
    ----------
    reference : Reference
        What was tracked (K samples).
    pose : numpy.ndarray, shape (K, 3)
        Measured pose q(k) = [x, y, θ], θ continuous (not wrapped).
    speeds : numpy.ndarray, shape (K, 2)
        Body speeds [v, ω] at t_k, m/s and rad/s.
    torques : numpy.ndarray, shape (K, 2)
        [τ_R, τ_L] applied over [t_k, t_k+1), N m.
    step_seconds : numpy.ndarray, shape (K,)
        Wall time of each controller step, s.
    info : dict of str to numpy.ndarray (K,)
        The controller's per-sample diagnostics.
    robot : RobotParams
    controller : str
        The controller's name.
    obstacles : tuple of Obstacle
        The static obstacles of the run (shapes), for the metrics and plots.
    scenario : dict, optional
        The resolved scenario as plain data (what ``scenario.toml`` holds), when
        the run came from one; `cnpc.output.save_run` writes it beside the run.
    plan : PlanResult, optional
        What the cognitive layer did before the run (the original reference,
        the grown obstacles, the detours); ``reference`` is its re-planned one.
    """

    reference: Reference
    pose: np.ndarray
    speeds: np.ndarray
    torques: np.ndarray
    step_seconds: np.ndarray
    info: dict[str, np.ndarray]
    robot: RobotParams
    controller: str
    obstacles: tuple[Obstacle, ...] = ()
    scenario: dict[str, Any] | None = field(default=None, compare=False)
    plan: PlanResult | None = field(default=None, compare=False)

    @property
    def t(self) -> np.ndarray:
        """Sample times, s, shape (K,)."""
        return self.reference.t

    @property
    def wheel_speeds(self) -> np.ndarray:
        """[v_R, v_L] at t_k, m/s, shape (K, 2)."""
        return wheel_speeds(self.speeds, self.robot.wheel_base)

    @cached_property
    def metrics(self) -> dict[str, Any]:
        """The thesis's figures of merit; see `cnpc.metrics.compute_metrics`."""
        from cnpc.metrics import compute_metrics

        return compute_metrics(self)

    def to_csv(self, path: str | Path | None = None) -> str:
        """The record as ``trajectory.csv`` text (`cnpc.output.trajectory_csv`); also written to ``path``."""
        from cnpc.output import trajectory_csv

        text = trajectory_csv(self)
        if path is not None:
            Path(path).write_text(text)
        return text

    def plot(self, directory: str | Path | None = None) -> dict[str, Figure]:
        """Draw the run's figures (see `cnpc.plots.plot_run`); save them as PNG in ``directory`` if given."""
        from cnpc.plots import plot_run

        return plot_run(self, directory)

    def save(self, directory: str | Path) -> Path:
        """Write metrics, trajectory, resolved scenario and plots to ``directory`` (see `cnpc.output.save_run`)."""
        from cnpc.output import save_run

        return save_run(self, directory)

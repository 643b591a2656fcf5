"""The record of one closed-loop run (`Record`): plain data that the loop fills.

The metrics (`cnpc.metrics`), the figures (`cnpc.plots`) and the results
folder (`cnpc.output`) read it; `cnpc.output.RunResult`, what `cnpc.run`
returns, is the record with the convenience of ``.metrics``, ``.plot()``,
``.to_csv()`` and ``.save()``.  Row k holds the reference, the pose and the
speeds at t_k and the torques applied from t_k on.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cnpc.cognition.planner import PlanResult
from cnpc.control.base import Diagnostics
from cnpc.geometry import Obstacle
from cnpc.robot import RobotParams, wheel_speeds
from cnpc.trajectory import Reference


@dataclass(frozen=True)
class Record:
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
    info : Diagnostics
        The controller's per-sample diagnostics (`cnpc.control.base.Diagnostics`), each (K,).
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
    info: Diagnostics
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

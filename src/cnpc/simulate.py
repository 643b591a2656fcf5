"""The closed loop, written out plainly, and the record it leaves (`RunResult`).

For k = 0 … K−1: the controller reads the measured pose q(k) and the reference,
returns the torques held over [t_k, t_k+1); the plant moves to q(k+1).  Every
signal is recorded one row per sample: row k holds the reference, the pose and
the speeds at t_k and the torques applied from t_k on.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cnpc.control.base import Controller
from cnpc.robot import Plant, RobotParams, wheel_speeds
from cnpc.trajectory import Reference

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from cnpc.scenario import Obstacle, Scenario

CSV_COLUMNS = (
    "t,x_r,y_r,theta_r,v_r,w_r,x,y,theta,torque_right,torque_left,"
    "wheel_speed_right,wheel_speed_left,linear_speed,angular_speed"
).split(",")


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
    scenario : Scenario or None
        The scenario the run came from, when it came from one.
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
    scenario: Scenario | None = field(default=None, compare=False)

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

    def table(self) -> np.ndarray:
        """The record as one (K, 15) array in the order of `CSV_COLUMNS`."""
        ref = self.reference
        return np.column_stack([ref.t, ref.pose, ref.v, ref.w, self.pose, self.torques, self.wheel_speeds, self.speeds])

    def to_csv(self, path: str | Path | None = None) -> str:
        """The record as CSV text with a header row; also written to ``path`` if given."""
        rows = "\n".join(",".join(f"{v:.10g}" for v in row) for row in self.table())
        text = ",".join(CSV_COLUMNS) + "\n" + rows + "\n"
        if path is not None:
            Path(path).write_text(text)
        return text

    def plot(self, directory: str | Path | None = None) -> dict[str, Figure]:
        """Draw the run's figures (see `cnpc.plots.plot_run`); save them as PNG in ``directory`` if given."""
        from cnpc.plots import plot_run

        return plot_run(self, directory)

    def save(self, directory: str | Path, *, replace: bool = True) -> Path:
        """Write metrics, trajectory, resolved scenario and plots to ``directory`` (see `cnpc.output`)."""
        from cnpc.output import save_run

        return save_run(self, directory, replace=replace)


def simulate(
    plant: Plant,
    controller: Controller,
    reference: Reference,
    initial_pose: np.ndarray,
    *,
    obstacles: tuple[Obstacle, ...] = (),
    scenario: Scenario | None = None,
    progress: Callable[[int], None] | None = None,
) -> RunResult:
    """Run the closed loop over every sample of ``reference``.

    Parameters
    ----------
    plant : Plant
    controller : Controller
    reference : Reference
        K samples; the run has K rows.
    initial_pose : array_like, shape (3,)
        q(0); the robot starts at rest.
    obstacles : tuple of Obstacle
        Only recorded, for the metrics and plots.
    scenario : Scenario, optional
        Recorded with the result.
    progress : callable, optional
        Called with the number of samples done after each sample.

    Returns
    -------
    RunResult
    """
    K = reference.samples
    ts = reference.sample_time
    pose = np.empty((K, 3))
    speeds = np.empty((K, 2))
    torques = np.empty((K, 2))
    step_seconds = np.empty(K)
    info: dict[str, list[float]] = {}

    state = plant.initial_state(initial_pose)
    ctrl_state = controller.reset(reference, state[:3].copy())
    for k in range(K):
        pose[k], speeds[k] = state[:3], state[3:]
        start = time.perf_counter()
        ctrl_state, tau, step_info = controller.step(ctrl_state, pose[k].copy(), k)
        tau = np.asarray(tau, dtype=float)
        step_seconds[k] = time.perf_counter() - start
        torques[k] = tau
        for key, value in step_info.items():
            info.setdefault(key, []).append(value)
        state = plant.step(state, tau, k * ts)
        if progress is not None:
            progress(k + 1)
    return RunResult(
        reference=reference,
        pose=pose,
        speeds=speeds,
        torques=torques,
        step_seconds=step_seconds,
        info={key: np.asarray(values, dtype=float) for key, values in info.items()},
        robot=plant.robot,
        controller=controller.name,
        obstacles=tuple(obstacles),
        scenario=scenario,
    )

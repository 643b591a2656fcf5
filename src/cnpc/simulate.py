"""The closed loop, written out plainly; it fills a `cnpc.record.RunResult`.

For k = 0 … K−1: the controller reads the measured pose q(k) and the reference,
returns the torques held over [t_k, t_k+1); the plant moves to q(k+1).  Every
signal is recorded one row per sample: row k holds the reference, the pose and
the speeds at t_k and the torques applied from t_k on.  The loop knows nothing
of scenario files, figures or results folders.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from cnpc.control.base import Controller
from cnpc.geometry import Obstacle
from cnpc.record import RunResult
from cnpc.robot import Plant
from cnpc.trajectory import Reference


def simulate(
    plant: Plant,
    controller: Controller,
    reference: Reference,
    initial_pose: np.ndarray,
    *,
    obstacles: tuple[Obstacle, ...] = (),
    scenario: dict[str, Any] | None = None,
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
    scenario : dict, optional
        The resolved scenario as plain data, recorded with the result.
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

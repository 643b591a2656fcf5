"""The classical comparator: Kanayama's tracking law with an inverse-dynamics step.

Equations
---------
Robot-frame error (3.37, 5.14): ``e = R(θ)(q_r(k) − q(k))``.

Kanayama's velocity law, the same law as (5.214)::

    v_c = v_r cos e_θ + k_x e_x
    ω_c = w_r + v_r (k_y e_y + k_θ sin e_θ)

with the error e measured at sample k and the reference speeds (v_r, w_r)
taken at sample k+1: the torques held over [t_k, t_k+1) set the speeds the
robot has at t_k+1, so that is where the feedforward must match the
reference.  (With v_r(k), w_r(k) the loop lags by a sample; measured on the
lemniscate this triples the heading MSE, 1.4e-2 against 2.5e-3.)

Inverse dynamics (the sampled form of 5.207 with 3.62, 3.63 and τ_d unknown):
the body torques that take the current speeds (v, ω) to (v_c, ω_c) by the next
sample, ``τ_I = M (v_c − v)/Ts``, ``τ_a = I (ω_c − ω)/Ts``, turned into wheel
torques by inverting (3.48) and saturated at ±max_torque per wheel.

Speeds are not measured, only poses: the controller estimates the speeds at
sample k from the last two poses (the mean speed over the last sample) plus
half of the acceleration its own last torques gave, which is exact for torques
held over a sample when the disturbance is zero.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import Field

from cnpc.control.base import estimate_speeds, robot_frame_error
from cnpc.robot import RobotParams, wheel_torques
from cnpc.settings import Settings
from cnpc.trajectory import Reference


class KanayamaSettings(Settings):
    """Settings of the classical comparator (``[controller]`` with ``kind = "kanayama"``).

    Gains are in the units of (5.214): k_x in 1/s, k_y in 1/m², k_θ in 1/m,
    each in (0, 10⁴].  The defaults are the best of a 5 × 5 × 5 grid over the
    three case studies (``benchmarks/tune_kanayama.py``).
    """

    kind: Literal["kanayama"] = "kanayama"
    kx: float = Field(1.5, gt=0, le=1e4, description="k_x, 1/s")
    ky: float = Field(25.0, gt=0, le=1e4, description="k_y, 1/m^2")
    ktheta: float = Field(8.0, gt=0, le=1e4, description="k_θ, 1/m")


def inverse_dynamics(
    speeds: np.ndarray, target: np.ndarray, robot: RobotParams, sample_time: float
) -> tuple[np.ndarray, bool]:
    """Wheel torques that move body speeds ``[v, ω]`` to ``target`` in one sample.

    Parameters
    ----------
    speeds, target : array_like, shape (2,)
        Current and wanted ``[v, ω]`` (m/s, rad/s).
    robot : RobotParams
    sample_time : float
        Ts, s.

    Returns
    -------
    torques : numpy.ndarray, shape (2,)
        ``[τ_R, τ_L]``, N m, each clipped to ±max_torque.
    saturated : bool
        Whether a wheel hit the limit.

    Examples
    --------
    >>> robot = RobotParams()
    >>> tau, _ = inverse_dynamics([0.0, 0.0], [0.01, 0.0], robot, 0.5)
    >>> np.allclose(tau, 0.5 * robot.wheel_radius * robot.mass * 0.01 / 0.5)
    True
    """
    dv = (np.asarray(target, dtype=float) - np.asarray(speeds, dtype=float)) / sample_time
    body = np.array([robot.mass * dv[0], robot.inertia * dv[1]])
    tau = wheel_torques(body, robot)
    clipped = np.clip(tau, -robot.max_torque, robot.max_torque)
    return clipped, bool(np.any(clipped != tau))


@dataclass(frozen=True)
class KanayamaState:
    """Memory of the Kanayama controller between samples."""

    reference: Reference
    last_pose: np.ndarray  # (3,) pose at k−1, or the initial pose
    last_torques: np.ndarray  # (2,) torques applied over [k−1, k)
    started: bool  # False until the first step


class KanayamaController:
    """Kanayama's law (5.214) + inverse dynamics; the classical baseline.

    Parameters
    ----------
    settings : KanayamaSettings
        Gains k_x (1/s), k_y (1/m²), k_θ (1/m).
    robot : RobotParams
    sample_time : float
        Ts, s.

    Examples
    --------
    >>> from cnpc.trajectory import circle
    >>> ctrl = KanayamaController(KanayamaSettings(), RobotParams(), 0.5)
    >>> ref = circle()
    >>> state = ctrl.reset(ref, ref.pose[0])
    >>> state, tau, info = ctrl.step(state, ref.pose[0], 0)
    >>> bool(np.all(np.abs(tau) <= 0.236))
    True
    """

    name = "kanayama"

    def __init__(self, settings: KanayamaSettings, robot: RobotParams, sample_time: float) -> None:
        self.settings = settings
        self.robot = robot
        self.sample_time = sample_time

    def reset(self, reference: Reference, initial_pose: np.ndarray) -> KanayamaState:
        """Start on ``reference``; the robot is at rest at ``initial_pose``."""
        return KanayamaState(reference, np.asarray(initial_pose, dtype=float), np.zeros(2), False)

    def estimate_speeds(self, state: KanayamaState, pose: np.ndarray) -> np.ndarray:
        """Body speeds ``[v, ω]`` at this sample from the last two poses and the last torques."""
        if not state.started:
            return np.zeros(2)
        return estimate_speeds(state.last_pose, pose, state.last_torques, self.robot, self.sample_time)

    def command(self, reference: Reference, pose: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Kanayama's law (5.214): wanted ``[v_c, ω_c]`` at t_k+1 and the robot-frame error at sample k."""
        s = self.settings
        e = robot_frame_error(reference.pose[k], pose)
        # The torques set the speeds reached at t_k+1, so the feedforward is the reference's then.
        ahead = reference.window(k, 1)[-1]
        v_r, w_r = reference.v[ahead], reference.w[ahead]
        v_c = v_r * np.cos(e[2]) + s.kx * e[0]
        w_c = w_r + v_r * (s.ky * e[1] + s.ktheta * np.sin(e[2]))
        return np.array([v_c, w_c]), e

    def step(self, state: KanayamaState, pose: np.ndarray, k: int) -> tuple[KanayamaState, np.ndarray, dict]:
        """Torques for sample k from the measured pose q(k)."""
        pose = np.asarray(pose, dtype=float)
        speeds = self.estimate_speeds(state, pose)
        target, _ = self.command(state.reference, pose, k)
        tau, saturated = inverse_dynamics(speeds, target, self.robot, self.sample_time)
        info = {
            "v_command": float(target[0]),
            "w_command": float(target[1]),
            "v_estimate": float(speeds[0]),
            "w_estimate": float(speeds[1]),
            "saturated": float(saturated),
        }
        return KanayamaState(state.reference, pose, tau, True), tau, info

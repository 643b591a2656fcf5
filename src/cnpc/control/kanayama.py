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
from functools import lru_cache, partial
from typing import Any, Literal

import numpy as np
from pydantic import Field

from cnpc._jax import float64, jnp, on_device
from cnpc.control.base import Compiled, Diagnostics, kanayama_law, robot_frame_error, speed_estimate
from cnpc.control.feedforward import repeat_last
from cnpc.control.track import bucket
from cnpc.robot import RobotParams, inverse_dynamics
from cnpc.settings import Settings
from cnpc.trajectory import Reference


class KanayamaSettings(Settings):
    """Settings of the classical comparator (``[controller]`` with ``kind = "kanayama"``).

    Gains are in the units of (5.214): k_x in 1/s, k_y in 1/m², k_θ in 1/m,
    each in (0, 10⁴].  The defaults are the best of a 5 × 5 × 5 grid over the
    three case studies (``benchmarks/tune_kanayama.py``).
    """

    kind: Literal["kanayama"] = "kanayama"
    kx: float = Field(1.5, ge=1e-3, le=1e4, description="k_x, 1/s")
    ky: float = Field(25.0, ge=1e-3, le=1e4, description="k_y, 1/m^2")
    ktheta: float = Field(8.0, ge=1e-3, le=1e4, description="k_θ, 1/m")


def torque_stage(speeds: Any, target: Any, robot: RobotParams, sample_time: float, xp: Any = np) -> tuple[Any, Any]:
    """Wheel torques that move body speeds ``[v, ω]`` to ``target`` in one sample, saturated (NumPy or ``xp``).

    `cnpc.robot.inverse_dynamics` of the change, each wheel then clipped to ±max_torque.

    Parameters
    ----------
    speeds, target : array_like, shape (2,)
        Current and wanted ``[v, ω]`` (m/s, rad/s).
    robot : RobotParams
    sample_time : float
        Ts, s.
    xp : module
        The array namespace (``jax.numpy`` for the compiled loop).

    Returns
    -------
    torques : array, shape (2,)
        ``[τ_R, τ_L]``, N m, each clipped to ±max_torque.
    saturated : bool
        Whether a wheel hit the limit (a boolean array with ``xp``).
    """
    change = xp.asarray(target, dtype=float) - xp.asarray(speeds, dtype=float)
    tau = inverse_dynamics(change, robot, sample_time, xp)
    clipped = xp.clip(tau, -robot.max_torque, robot.max_torque)
    saturated = xp.any(clipped != tau)
    return clipped, (bool(saturated) if xp is np else saturated)


def _info(target: Any, speeds: Any, saturated: Any) -> dict[str, Any]:
    return {
        "v_command": target[0],
        "w_command": target[1],
        "v_estimate": speeds[0],
        "w_estimate": speeds[1],
        "saturated": saturated,
    }


def pure_step(args: tuple, carry: tuple, pose: Any, k: Any, *, robot: RobotParams, sample_time: float) -> tuple:
    """`KanayamaController.step` in JAX, for the compiled loop (`cnpc.control.base.Compiled`).

    ``args = (q_r (K, 3), v_r (K,), w_r (K,), gains (3,))`` with the speeds already taken a sample ahead,
    ``carry = (q(k−1), τ(k−1), started)``.  The heading is not wrapped in the speed estimate: θ is
    continuous along a run.
    """
    ref_pose, v_ahead, w_ahead, gains = args
    last_pose, last_tau, started = carry
    speeds = jnp.where(started, speed_estimate(last_pose, pose, last_tau, robot, sample_time, jnp), 0.0)
    target = kanayama_law(robot_frame_error(ref_pose[k], pose, jnp), v_ahead[k], w_ahead[k], gains, jnp)
    tau, saturated = torque_stage(speeds, target, robot, sample_time, jnp)
    return (pose, tau, jnp.asarray(True)), tau, _info(target, speeds, saturated.astype(jnp.float64))


@lru_cache(maxsize=32)
def step_function(robot: RobotParams, sample_time: float) -> Any:
    """`pure_step` for a robot and Ts (one function object each, for jit's caches)."""
    return partial(pure_step, robot=robot, sample_time=sample_time)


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

    def command(self, reference: Reference, pose: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Kanayama's law (5.214): wanted ``[v_c, ω_c]`` at t_k+1 and the robot-frame error at sample k."""
        e = robot_frame_error(reference.pose[k], pose)
        # The torques set the speeds reached at t_k+1, so the feedforward is the reference's then.
        ahead = reference.window(k, 1)[-1]
        return kanayama_law(e, reference.v[ahead], reference.w[ahead], self.gains), e

    @property
    def gains(self) -> tuple[float, float, float]:
        """``(k_x, k_y, k_θ)``."""
        return self.settings.kx, self.settings.ky, self.settings.ktheta

    def step(self, state: KanayamaState, pose: np.ndarray, k: int) -> tuple[KanayamaState, np.ndarray, Diagnostics]:
        """Torques for sample k from the measured pose q(k)."""
        pose = np.asarray(pose, dtype=float)
        speeds = (
            speed_estimate(state.last_pose, pose, state.last_torques, self.robot, self.sample_time)
            if state.started
            else np.zeros(2)
        )
        target, _ = self.command(state.reference, pose, k)
        tau, saturated = torque_stage(speeds, target, self.robot, self.sample_time)
        return KanayamaState(state.reference, pose, tau, True), tau, Diagnostics.of(_info(target, speeds, saturated))

    @float64
    def compiled(self, state: KanayamaState, vectorised: bool = False) -> Compiled:
        """The step as `pure_step`, for the compiled loop; the gains travel as an argument (the same step
        serves under vmap: ``vectorised`` changes nothing).

        The reference's rows are repeated on to a multiple of `cnpc.control.track.TRACK_BUCKET`, as the
        predictive step's track is: their shape is part of what the loop is compiled for, and the rows past
        the reference's end are read only by the samples the loop's last chunk runs and drops.
        """
        ref = state.reference
        ahead = np.minimum(np.arange(ref.samples) + 1, ref.samples - 1)  # `Reference.window(k, 1)[-1]`
        extra = bucket(ref.samples) - ref.samples
        rows = (repeat_last(a, extra) for a in (ref.pose, ref.v[ahead], ref.w[ahead]))
        args = tuple(on_device(a, np.float64) for a in (*rows, self.gains))
        carry = (on_device(state.last_pose), on_device(state.last_torques), on_device(state.started))
        return Compiled(step_function(self.robot, self.sample_time), args, carry, Diagnostics.of, restart)


def restart(carry: tuple, pose: Any) -> tuple:
    """The carry of `KanayamaController.compiled` for a run from ``pose`` (`cnpc.control.base.Compiled`)."""
    return (jnp.asarray(pose, dtype=jnp.float64), carry[1], carry[2])  # traced: under vmap in the batch runner

"""The controller contract and the pieces every methodology shares.

A controller is built once from its settings, the robot's parameters and the
sample time, then driven by the closed loop (`cnpc.simulate`) as::

    state = controller.reset(reference, initial_pose)
    for k in range(K):
        state, torques, info = controller.step(state, measured_pose, k)

``torques`` is ``[τ_R, τ_L]`` in N m, held over the next sample; ``info`` is a
flat mapping of floats for the record and the plots (commanded speeds, tuned
gains, predicted poses, cost).  All of a controller's memory is in ``state``,
so a run can be repeated, saved or vectorised; the controller object itself is
never mutated by `step`.

Not ``reset(scenario, reference)`` (docs/thesis.md, D9): the scenario's parts a
controller needs (its settings, the robot, Ts) are given to its constructor,
so that controllers do not depend on the scenario schema.  A controller whose step is pure JAX may also offer
``compiled(state)`` (`Compiled`), and the loop then runs compiled.  This module
names no concrete controller: the kinds are listed in `cnpc.control.registry`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy as np

from cnpc.geometry import mean_speeds, wrap_angle
from cnpc.robot import RobotParams
from cnpc.trajectory import Reference


@runtime_checkable
class Controller(Protocol):
    """What the closed loop needs of a controller (see the module docstring)."""

    name: str

    def reset(self, reference: Reference, initial_pose: np.ndarray) -> Any:
        """Start a run on ``reference`` from ``initial_pose``; return the controller state."""
        ...

    def step(self, state: Any, pose: np.ndarray, k: int) -> tuple[Any, np.ndarray, dict[str, float]]:
        """One sample: the measured pose q(k) in, torques ``[τ_R, τ_L]`` for [t_k, t_k+1) out."""
        ...


class Compiled(NamedTuple):
    """A controller's step as a pure JAX function, for the compiled loop (`cnpc.simulate`).

    A controller whose step is JAX offers it by a method ``compiled(state) -> Compiled``, called with the
    state `reset` returned; the loop then runs ``step(args, carry, pose, k) -> (carry, torques, info)``
    inside one ``jax.lax.scan`` with the plant, and ``rows`` turns the info stacked over samples (each
    leaf with a leading axis K) into the flat arrays that `step`'s info would have given, one (K,) array
    a key.  ``step`` must be the same object for the same configuration (jit caches on it); ``args`` are
    what it reads and never changes (the numbers of its settings, the reference), ``carry`` its initial
    state: both pytrees, passed as arguments, so new values do not recompile.  ``restart(carry, pose)``,
    where given, is the pure map to the carry `reset` gives for another initial pose (the robot at rest
    there): a batch of runs from many starts (`cnpc.batch`) builds all their carries from one, without
    a `reset` a run.
    """

    step: Callable[..., tuple[Any, Any, Any]]
    args: Any
    carry: Any
    rows: Callable[[Any], dict[str, np.ndarray]]
    restart: Callable[[Any, Any], Any] | None = None


def robot_frame_error(reference_pose: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """The configuration error in the robot's frame (3.37, 5.14).

    ``[e_x, e_y, e_θ] = R(θ) (q_r − q)`` with ``R(θ) = [[cos θ, sin θ, 0],
    [−sin θ, cos θ, 0], [0, 0, 1]]``; e_θ is wrapped to (−π, π].

    Parameters
    ----------
    reference_pose, pose : array_like, shape (..., 3)

    Returns
    -------
    numpy.ndarray, shape (..., 3)

    Examples
    --------
    >>> robot_frame_error([1.0, 1.0, 0.0], [0.0, 0.0, np.pi / 2]).round(12).tolist()
    [1.0, -1.0, -1.570796326795]
    """
    qr = np.asarray(reference_pose, dtype=float)
    q = np.asarray(pose, dtype=float)
    d = qr - q
    c, s = np.cos(q[..., 2]), np.sin(q[..., 2])
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1], wrap_angle(d[..., 2])], axis=-1)


def estimate_speeds(
    last_pose: np.ndarray, pose: np.ndarray, last_torques: np.ndarray, robot: RobotParams, sample_time: float
) -> np.ndarray:
    """Body speeds ``[v, ω]`` at this sample from the last two poses and the torques held between them.

    The mean speeds over the last sample (`cnpc.geometry.mean_speeds`, Δθ wrapped)
    plus half of the acceleration the torques gave, ``(Ts/2) [τ_I/M, τ_a/I]``
    (3.62, 3.63): exact for torques held over a sample when the disturbance
    is zero.  Only poses are measured; every controller that needs the speeds
    sees them through this.
    """
    last = np.asarray(last_pose, dtype=float)
    pose = np.array(pose, dtype=float)
    pose[2] = last[2] + wrap_angle(pose[2] - last[2])
    return speed_estimate(last, pose, np.asarray(last_torques, dtype=float), robot, sample_time)


def speed_estimate(q_prev: Any, q: Any, tau_prev: Any, robot: RobotParams, sample_time: float, xp: Any = np) -> Any:
    """`estimate_speeds` on JAX (``xp=jax.numpy``) or NumPy arrays, differentiable; ``(2,)``.

    The same estimate written with array operations only, for the predictive
    controllers' jit-compiled steps and rollouts (the heading change is not
    wrapped: θ is unwrapped along a run).
    """
    mean = mean_speeds(q_prev, q, sample_time, xp)
    r, half_l = robot.wheel_radius, 0.5 * robot.wheel_base
    accel_v = (tau_prev[0] + tau_prev[1]) / r / robot.mass
    accel_w = half_l / r * (tau_prev[0] - tau_prev[1]) / robot.inertia
    return mean + 0.5 * sample_time * xp.stack([accel_v, accel_w])

"""Excitation signals for identifying the robot (§4.3.1, §4.4; docs/thesis.md, D19).

Torque drives acceleration, so an open-loop torque sequence makes the speed a
random walk and soon leaves the region the controllers use.  The default
excitation (``kind = "setpoints"``) therefore draws random speed set-points
(v*, ω*), holds each for a random few samples, and follows them with a mild
speed loop — each sample's torques move the speeds a fraction ``gain`` of the
way to the set-point, through the inverse dynamics — plus a zero-mean dither
on the commanded speed change, so that the torques stay rich.  When the robot
strays beyond ``radius`` from its start, the angular set-point turns it back.

``kind = "aprbs"`` is the thesis's amplitude-modulated pseudo-random binary
signal on each wheel's torque (random levels held for random durations) and
``kind = "prbs"`` its binary form (±amplitude); both are open loop.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from pydantic import Field, model_validator

from cnpc._jax import float64, jax, jit, jnp
from cnpc.geometry import wrap_angle
from cnpc.robot import Plant, PlantError, RobotParams, inverse_dynamics
from cnpc.settings import Settings


class ExcitationSettings(Settings):
    """How the identification data are excited (``[identifier.excitation]``).

    Attributes
    ----------
    kind : {"setpoints", "aprbs", "prbs"}
    max_speed : float
        Linear speed set-points are drawn in [−0.3 max_speed, max_speed], m/s
        (1.5: the predictive controllers sprint past 1 m/s to close an initial
        offset, and a model is only good where its data went; docs/thesis.md,
        chapter 5, the identifier's envelope).
    max_turn : float
        Angular speed set-points in ±max_turn, rad/s (2.0).
    hold : tuple of int
        A set-point (or an APRBS level) is held between hold[0] and hold[1] samples.
    gain : float
        Fraction of the speed error the loop removes in a sample (0.5).
    dither : tuple of float
        Standard deviations of the speed-change dither, (m/s, rad/s) a sample.
    amplitude : float
        APRBS / PRBS wheel-torque amplitude, N m.
    radius : float
        Beyond this distance from the start the set-points turn the robot back, m (4).

    Bounds (beyond them a value is meaningless for a small robot and is
    refused): max_speed 0.01–10 m/s, max_turn 0.01–100 rad/s, hold ≤ 10 000
    samples, gain 0.01–1, dither ≤ 10, amplitude 10⁻⁶–100 N m, radius
    0.01–1000 m; data slower than the floors do not excite the robot.
    """

    kind: Literal["setpoints", "aprbs", "prbs"] = "setpoints"
    max_speed: float = Field(1.5, ge=0.01, le=10)
    max_turn: float = Field(2.0, ge=0.01, le=100)
    hold: tuple[int, ...] = Field((2, 6), min_length=2, max_length=2)
    gain: float = Field(0.5, ge=0.01, le=1)
    dither: tuple[float, ...] = Field((0.01, 0.15), min_length=2, max_length=2)
    amplitude: float = Field(0.005, ge=1e-6, le=100)
    radius: float = Field(4.0, ge=0.01, le=1000)

    @model_validator(mode="after")
    def _hold_range(self) -> ExcitationSettings:
        if not 1 <= self.hold[0] <= self.hold[1] <= 10_000:
            raise ValueError("hold must be [min, max] samples with 1 <= min <= max <= 10000")
        if min(self.dither) < 0 or max(self.dither) > 10:
            raise ValueError("dither must be in [0, 10]")
        return self


@dataclass(frozen=True)
class Excitation:
    """Identification data: the torques applied and the plant's response.

    Attributes
    ----------
    torques : numpy.ndarray, shape (K, 2)
        [τ_R, τ_L] held over sample k, N m.
    states : numpy.ndarray, shape (K + 1, 5)
        Plant state [x, y, θ, v, ω] at samples 0 … K (only the poses are
        "measured" by the identifier).
    sample_time : float
    """

    torques: np.ndarray
    states: np.ndarray
    sample_time: float

    @property
    def poses(self) -> np.ndarray:
        """Measured poses, shape (K + 1, 3)."""
        return self.states[:, :3]

    @property
    def samples(self) -> int:
        """K, the number of torque samples."""
        return int(self.torques.shape[0])


def _levels(rng: np.random.Generator, samples: int, hold: tuple[int, int], draw: Callable[[], Any]) -> np.ndarray:
    """A piecewise-constant sequence: values from ``draw()`` held for random durations."""
    out, k = [], 0
    while k < samples:
        n = int(rng.integers(hold[0], hold[1] + 1))
        out.extend([draw()] * n)
        k += n
    return np.array(out[:samples])


@float64
def excite(plant: Plant, samples: int, settings: ExcitationSettings, seed: int) -> Excitation:
    """Drive ``plant`` from rest at the origin with the excitation ``settings`` describe.

    The random draws come first (the set-point levels and the dither, or the open-loop torques); the
    run itself is one compiled loop over the samples (`_run`).

    Parameters
    ----------
    plant : Plant
        The simulated robot (disturbance included: it is part of what is measured).
    samples : int
        K, torque samples (1000 by default, the thesis's 125 as an option).
    settings : ExcitationSettings
    seed : int
        Seed of the generator; another seed gives an independent test set (Fig. 4.12).

    Returns
    -------
    Excitation

    Raises
    ------
    PlantError
        If the plant's state overflowed.
    """
    rng = np.random.default_rng(seed)
    if settings.kind == "setpoints":
        v_set = _levels(rng, samples, settings.hold, lambda: rng.uniform(-0.3 * settings.max_speed, settings.max_speed))
        w_set = _levels(rng, samples, settings.hold, lambda: rng.uniform(-settings.max_turn, settings.max_turn))
        drawn = np.column_stack([v_set, w_set, rng.standard_normal((samples, 2)) * np.asarray(settings.dither)])
    else:
        amp = settings.amplitude
        draw = (lambda: rng.uniform(-amp, amp, 2)) if settings.kind == "aprbs" else (lambda: rng.choice([-amp, amp], 2))
        drawn = np.column_stack([_levels(rng, samples, settings.hold, draw), np.zeros((samples, 2))])
    run = _run(plant.jax_step, plant.robot, plant.sample_time, settings.kind == "setpoints", settings.gain,
               settings.radius, settings.max_turn)  # fmt: skip
    state = jnp.asarray(plant.initial_state([0.0, 0.0, 0.0]))
    chunks = -(-samples // RUN_CHUNK)
    padded = np.zeros((chunks * RUN_CHUNK, 4))
    padded[:samples] = drawn
    states, torques = [np.asarray(state)[None]], []
    for c in range(chunks):
        state, (new_states, taus) = run(state, c * RUN_CHUNK, jnp.asarray(padded[c * RUN_CHUNK : (c + 1) * RUN_CHUNK]))
        states.append(np.asarray(new_states))
        torques.append(np.asarray(taus))
    data = Excitation(np.concatenate(torques)[:samples], np.concatenate(states)[: samples + 1], plant.sample_time)
    if not np.all(np.isfinite(data.states)):
        raise PlantError(f"the excitation's plant state overflowed (seed {seed}): lower the excitation's speeds")
    return data


RUN_CHUNK = 1000
"""Samples of the excitation a call of its compiled loop runs: one program serves every length."""


@functools.lru_cache(maxsize=16)
def _run(step: Callable, robot: RobotParams, ts: float, closed: bool, gain: float, radius: float, turn: float) -> Any:
    """The compiled excitation loop ``(state, k0, drawn (n, 4)) -> (state, (states (n, 5), torques (n, 2)))``.

    ``drawn[k]`` holds ``[v*, ω*, dither_v, dither_ω]`` (``closed``: the speed loop of the module
    docstring) or ``[τ_R, τ_L, 0, 0]`` (open loop); sample k's torques are clipped to ±max_torque and
    held over [k Ts, (k + 1) Ts).
    """
    limit = robot.max_torque

    def torques(s: jnp.ndarray, row: jnp.ndarray) -> jnp.ndarray:
        if not closed:
            return row[:2]
        bearing = wrap_angle(jnp.arctan2(-s[1], -s[0]) - s[2], jnp)  # beyond the radius: turn back
        w_target = jnp.where(jnp.hypot(s[0], s[1]) > radius, turn * jnp.clip(bearing, -1.0, 1.0), row[1])
        change = jnp.stack([gain * (row[0] - s[3]) + row[2], gain * (w_target - s[4]) + row[3]])
        return inverse_dynamics(change, robot, ts, jnp)

    def body(s: jnp.ndarray, inputs: tuple) -> tuple:
        k, row = inputs
        tau = jnp.clip(torques(s, row), -limit, limit)
        s = step(s, tau, k * ts)
        return s, (s, tau)

    @jit
    def run(state: jnp.ndarray, k0: int, drawn: jnp.ndarray) -> tuple:
        return jax.lax.scan(body, state, (k0 + jnp.arange(drawn.shape[0]), drawn))

    return run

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

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from pydantic import Field, model_validator

from cnpc.geometry import wrap_angle
from cnpc.robot import Plant, inverse_dynamics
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


def excite(plant: Plant, samples: int, settings: ExcitationSettings, seed: int) -> Excitation:
    """Drive ``plant`` from rest at the origin with the excitation ``settings`` describe.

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
    """
    rng = np.random.default_rng(seed)
    robot, ts = plant.robot, plant.sample_time
    limit = robot.max_torque
    states = np.empty((samples + 1, 5))
    torques = np.empty((samples, 2))
    states[0] = plant.initial_state([0.0, 0.0, 0.0])
    if settings.kind == "setpoints":
        v_set = _levels(rng, samples, settings.hold, lambda: rng.uniform(-0.3 * settings.max_speed, settings.max_speed))
        w_set = _levels(rng, samples, settings.hold, lambda: rng.uniform(-settings.max_turn, settings.max_turn))
    else:
        amp = settings.amplitude
        draw = (lambda: rng.uniform(-amp, amp, 2)) if settings.kind == "aprbs" else (lambda: rng.choice([-amp, amp], 2))
        open_loop = _levels(rng, samples, settings.hold, draw)
    for k in range(samples):
        s = states[k]
        if settings.kind == "setpoints":
            w_target = w_set[k]
            if np.hypot(s[0], s[1]) > settings.radius:  # turn back towards the start
                bearing = wrap_angle(np.arctan2(-s[1], -s[0]) - s[2])
                w_target = settings.max_turn * float(np.clip(bearing, -1.0, 1.0))
            dv = settings.gain * (v_set[k] - s[3]) + rng.normal(0.0, settings.dither[0])
            dw = settings.gain * (w_target - s[4]) + rng.normal(0.0, settings.dither[1])
            tau = np.clip(inverse_dynamics(np.array([dv, dw]), robot, ts), -limit, limit)
        else:
            tau = np.clip(open_loop[k], -limit, limit)
        torques[k] = tau
        states[k + 1] = plant.step(s, tau, k * ts)
    return Excitation(torques, states, ts)

"""The three feedback methodologies of §5.3.2, as policies over the prediction horizon.

Each methodology says what its decision vector p is and how, at horizon step
i (time k+i), it turns p and what the rollout knows there (`Context`) into the
feedback torques ``[τ₁, τ₂]`` that are added to the reference torques
(5.51–5.52).  `cnpc.control.predictive` rolls the predictor forward under
this policy and minimises the cost over p.

``Neural`` (§5.3.2.1, 5.38–5.50, 5.53–5.88)
    p = the feedback torque sequence ``τ_fb(k … k+N−1)`` (2N values).  Under
    a wheel-speed limit p is that sequence in other coordinates: 2N
    fractions ``[f_v, f_ω] ∈ [−1, 1]²`` of each sample's feasible end speeds
    (`cnpc.control.limits.SpeedLimits.from_fractions`), ``τ_fb = τ(f) − τ_ref``,
    so that the box of p is the limit itself.
``Pid`` (§5.3.2.2, 5.89–5.206)
    p = the nine gains ``[Kp, Ki, Kd]`` for x, y and θ, one set over the
    horizon (the working default), or one set for each horizon step, 9N
    values, as (5.147–5.204) write Kp′(k … k+N−1); (5.96–5.98)::

        netu_γ = e_γ(k) Kp_γ + (e_γ(k) + e_γ(k−1)) Ki_γ + (e_γ(k) − e_γ(k−1)) Kd_γ
        u_γ = τ_max H(netu_γ),   τ₁ = u_x + u_y,   τ₂ = u_θ          (5.91–5.95)

    with the robot-frame errors over ``error_scale`` (m, m, rad: 1, 1, 1 by
    default, the thesis's units) and the bipolar sigmoid's (−1, 1) read in
    units of max_torque (the thesis leaves that unit open).  Under a
    wheel-speed limit it is read in units of w_max, as corrections to the
    reference's wheel speeds at k+1, made feasible by the governor
    (`cnpc.control.limits`): a torque read of it asks this light,
    frictionless robot for metres a second in one sample, which the
    governor clips, so the gains would have no gradient.
``InverseDynamics`` (§5.3.2.3, 5.207–5.305)
    p = the corrections ``Δk = [Δk_x, Δk_y, Δk_θ]`` to the gains k*, one set
    over the horizon or one for each horizon step (5.283–5.305); the
    velocity law (5.214) with ``k = k* + Δk``::

        v_c = v_r cos e_θ + k_x e_x
        ω_c = w_r + k_y v_r e_y + k_θ v_r sin e_θ

    (reference speeds at k+1, where the torques held over the sample take
    the robot), and the torques of (5.207) in the sampled form
    ``τ = B⁻¹ M [(v_c − v̂)/Ts − Δv_r/Ts]``: the change of speed the law asks
    for beyond the reference's own, which the reference torques supply.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from cnpc._jax import jax, jnp
from cnpc.control.base import kanayama_law, robot_frame_error
from cnpc.control.limits import SpeedLimits
from cnpc.robot import RobotParams, body_speeds, inverse_dynamics, wheel_speeds


class Context(NamedTuple):
    """What a policy knows at horizon step i (all JAX arrays)."""

    q_prev: jnp.ndarray  # (3,) pose at k+i−1 (measured at i = 0, else predicted)
    q: jnp.ndarray  # (3,) pose at k+i
    tau_prev: jnp.ndarray  # (2,) torques over [k+i−1, k+i)
    ref: jnp.ndarray  # (3,) q_r(k+i)
    v_r: jnp.ndarray  # () v_r(k+i)
    w_r: jnp.ndarray  # () w_r(k+i)
    v_next: jnp.ndarray  # () v_r(k+i+1)
    w_next: jnp.ndarray  # () w_r(k+i+1)
    tau_ref: jnp.ndarray  # (2,) the reference torques τ_ref(k+i)
    speeds: jnp.ndarray  # (2,) [v, ω] at k+i: estimated from the poses (`speed_estimate`) at i = 0, and after
    # it too without a limit; under one, the end speeds of the governed torques before (`predictive.rollout`)


def step_set(p: jnp.ndarray, i: Any, width: int, sets: int) -> jnp.ndarray:
    """The ``width`` values of p that horizon step i uses: its own set, or the last one past ``sets``.

    ``i`` may be traced (the rollout's scan counter).
    """
    return jax.lax.dynamic_slice_in_dim(p, width * jnp.minimum(i, sets - 1), width)


def moved_on(p: jnp.ndarray, width: int) -> jnp.ndarray:
    """The next sample's warm start of a sequence of sets: moved on by one, the last set repeated."""
    return jnp.concatenate([p[width:], p[-width:]])


@dataclass(frozen=True)
class Neural:
    """Neural predictive feedback: p is the feedback torque sequence (2N), or its fractions under a limit."""

    horizon: int
    max_torque: float
    limits: SpeedLimits | None = None
    law: Any = None  # under a limit, the stabilising law whose rollout is the second warm start (InverseDynamics)

    def size(self) -> int:
        return 2 * self.horizon

    def initial(self) -> np.ndarray:
        return np.zeros(self.size())

    def bounds(self, tau_ff: jnp.ndarray, p_last: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
        """The box that keeps every total torque τ_ref + τ_fb within ±max_torque (under a limit: [−1, 1])."""
        if self.limits is not None:
            return -jnp.ones(self.size()), jnp.ones(self.size())
        t = self.max_torque
        return (-t - tau_ff[: self.horizon]).ravel(), (t - tau_ff[: self.horizon]).ravel()

    def feedback(self, p: jnp.ndarray, i: Any, ctx: Context, carry: Any) -> tuple[jnp.ndarray, Any]:
        pair = step_set(p, i, 2, self.horizon)
        if self.limits is None:
            return pair, carry
        return self.limits.from_fractions(ctx.speeds, pair) - ctx.tau_ref, carry

    def shift(self, p: jnp.ndarray) -> jnp.ndarray:
        """The warm start of the next sample: the sequence moved on by one, its last pair repeated."""
        return moved_on(p, 2)


@dataclass(frozen=True)
class Pid:
    """Self-tuning nonlinear PID feedback: p is the nine gains, or nine for each of ``sets`` horizon steps."""

    max_torque: float
    error_scale: tuple[float, float, float]
    initial_gains: tuple[float, float, float]
    gain_limit: float
    mixing: str = "differential"
    limits: SpeedLimits | None = None
    sets: int = 1  # 1: one set over the horizon; N: the thesis's Kp'(k … k+N−1) (5.147–5.204)

    def size(self) -> int:
        return 9 * self.sets

    def initial(self) -> np.ndarray:
        return np.tile(np.asarray(self.initial_gains, dtype=float), 3 * self.sets)

    def bounds(self, tau_ff: jnp.ndarray, p_last: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
        return -jnp.full(self.size(), self.gain_limit), jnp.full(self.size(), self.gain_limit)

    def feedback(self, p: jnp.ndarray, i: Any, ctx: Context, carry: Any) -> tuple[jnp.ndarray, Any]:
        raw = robot_frame_error(ctx.ref, ctx.q, jnp)
        scale = jnp.asarray(self.error_scale)
        e, e_prev = raw / scale, carry / scale
        gains = step_set(p, i, 9, self.sets).reshape(3, 3)  # rows x, y, θ; columns Kp, Ki, Kd
        net = e * gains[:, 0] + (e + e_prev) * gains[:, 1] + (e - e_prev) * gains[:, 2]
        h = jnp.tanh(0.5 * net)  # H(netu), the bipolar sigmoid (5.93-5.95)
        if self.mixing == "differential":  # u_x drives both wheels, u_y + u_θ steers
            wheels = jnp.stack([h[0] + h[1] + h[2], h[0] - h[1] - h[2]])
        else:
            wheels = jnp.stack([h[0] + h[1], h[2]])  # (5.91)-(5.92)
        if self.limits is None:
            return self.max_torque * wheels, raw
        # Under a wheel-speed limit the sigmoid's unit is w_max and the pair corrects the reference's wheel
        # speeds at k+1; the governor turns the corrected speeds into feasible torques.
        lim, base = self.limits, self.limits.robot.wheel_base
        target = wheel_speeds(jnp.stack([ctx.v_next, ctx.w_next]), base, jnp) + lim.max_wheel * wheels
        end = lim.reachable(ctx.speeds, body_speeds(target, base, jnp))
        return lim.torques(ctx.speeds, end) - ctx.tau_ref, raw

    def shift(self, p: jnp.ndarray) -> jnp.ndarray:
        """The next sample's warm start: the same gains, or the sets moved on by one, the last repeated."""
        return p if self.sets == 1 else moved_on(p, 9)


@dataclass(frozen=True)
class InverseDynamics:
    """Nonlinear inverse-dynamic feedback: p is the gain corrections Δk, or one Δk for each of ``sets`` steps."""

    robot: RobotParams
    ts: float
    gains: tuple[float, float, float]  # k* = (k_x 1/s, k_y 1/m², k_θ 1/m)
    lower: tuple[float, float, float]  # the corrected gains' box
    upper: tuple[float, float, float]
    schedule: tuple[float, float] | None = None  # (z₁ + z₂ + z₃ + 3, σ): k* placed at every v_r (5.232, 5.235)
    sets: int = 1  # 1: one Δk over the horizon; N: the thesis's Δk′(k … k+N−1) (5.283–5.305)

    def base_gains(self, v_r: Any) -> jnp.ndarray:
        """k* at reference speed ``v_r``: the fixed gains, or the placement's schedule (5.232, 5.235).

        Scheduled, ``k_x* = k_θ* = (z₁ + z₂ + z₃ + 3) / (Ts (1 + v_r))`` and ``k_y* = σ |v_r|`` at the
        speed of the sample the law is applied at; the corrections Δk are added to them.
        """
        if self.schedule is None:
            return jnp.asarray(self.gains)
        total, sigma = self.schedule
        k = total / (self.ts * (1.0 + v_r))
        return jnp.stack([k, sigma * jnp.abs(v_r), k])

    def size(self) -> int:
        return 3 * self.sets

    def initial(self) -> np.ndarray:
        return np.zeros(self.size())

    def bounds(self, tau_ff: jnp.ndarray, p_last: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
        k = jnp.asarray(self.gains)
        return jnp.tile(jnp.asarray(self.lower) - k, self.sets), jnp.tile(jnp.asarray(self.upper) - k, self.sets)

    def command(self, p: jnp.ndarray, ctx: Context) -> jnp.ndarray:
        """The velocity law (5.214): ``[v_c, ω_c]``."""
        gains = self.base_gains(ctx.v_next) + p
        return kanayama_law(robot_frame_error(ctx.ref, ctx.q, jnp), ctx.v_next, ctx.w_next, gains, jnp)

    def feedback(self, p: jnp.ndarray, i: Any, ctx: Context, carry: Any) -> tuple[jnp.ndarray, Any]:
        speeds = ctx.speeds
        target = self.command(step_set(p, i, 3, self.sets), ctx)
        # The reference torques already supply the reference's own change of speed.
        own = jnp.stack([ctx.v_next - ctx.v_r, ctx.w_next - ctx.w_r])
        return inverse_dynamics(target - speeds - own, self.robot, self.ts, jnp), carry

    def shift(self, p: jnp.ndarray) -> jnp.ndarray:
        """The next sample's warm start: the same Δk, or the sets moved on by one, the last repeated."""
        return p if self.sets == 1 else moved_on(p, 3)


def lyapunov(error: np.ndarray, ky: float) -> np.ndarray:
    """V = ½(e_x² + e_y²) + (1 − cos e_θ)/k_y (5.217), for errors ``(..., 3)``."""
    e = np.asarray(error, dtype=float)
    return 0.5 * (e[..., 0] ** 2 + e[..., 1] ** 2) + (1.0 - np.cos(e[..., 2])) / ky


def placement_sum(xi: float, wn: float, ts: float) -> float:
    """``z₁ + z₂ + z₃ + 3`` of the desired poles (5.225–5.227), the numerator of (5.232).

    ``z₁ = −e^{−2ξω_nTs}``, ``z₂,₃ = −e^{(−ξ ± j√(1−ξ²)) ω_n Ts}``.
    """
    z1 = -np.exp(-2 * xi * wn * ts)
    z23 = -np.exp((-xi + 1j * np.sqrt(1 - xi**2)) * wn * ts)
    return float(z1 + 2 * z23.real + 3)


def pole_placement(xi: float, wn: float, ts: float, v_r: float, sigma: float) -> tuple[float, float, float]:
    """The gains k* of (5.225–5.232) with the gain schedule (5.235) for k_y*, at one reference speed.

    ``k_x* = k_θ* = (z₁ + z₂ + z₃ + 3) / (Ts (1 + v_r))`` (`placement_sum`); ``k_y* = σ |v_r|``.
    """
    k = placement_sum(xi, wn, ts) / (ts * (1 + v_r))
    return k, float(sigma * abs(v_r)), k


def appendix_f_radius(gains: tuple[float, float, float], v_r: float, w_r: float, ts: float) -> float:
    """Spectral radius of the thesis's own sampled loop: (F-2) by forward differences, ``I + Ts A``.

    ``A = [[−k_x, w_r, 0], [−w_r, 0, v_r], [0, −k_y v_r, −k_θ v_r]]`` is (5.219) linearised about
    e = 0 with the speeds tracked exactly; its characteristic polynomial is (5.228), and (5.232) sets its
    Z² coefficient (the sum of the poles) to the desired one.  It leaves out the sample the torques take to
    change the speeds, which `loop_radius` keeps.
    """
    kx, ky, kt = gains
    a = np.array([[-kx, w_r, 0.0], [-w_r, 0.0, v_r], [0.0, -ky * v_r, -kt * v_r]])
    return float(np.max(np.abs(np.linalg.eigvals(np.eye(3) + ts * a))))


def loop_radius(gains: tuple[float, float, float], v_r: float, w_r: float, ts: float) -> float:
    """Spectral radius of our sampled, linearised closed loop (docs/thesis.md, the Appendix F row).

    State ``[e_x, e_y, e_θ, δv, δω]`` (δ: speed minus the reference's).  The
    inverse dynamics take the speeds from δ(k) to the law's (5.214) by k+1
    with a constant torque, so over the sample the robot moves at their mean;
    the kinematic error (5.211), linearised about e = 0, is stepped with that
    mean speed::

        c(k)   = [k_x e_x,  v_r (k_y e_y + k_θ e_θ)]         (the law's δ)
        e_x'   = e_x + Ts (w_r e_y − (δv + c_v)/2)
        e_y'   = e_y + Ts (−w_r e_x + v_r e_θ)
        e_θ'   = e_θ − Ts (δω + c_ω)/2
        δ'     = c(k)

    Below 1: stable.  The tuned defaults give 0.72–0.96 on the three cases'
    speeds; the thesis's pole-placement k_x* = k_θ* ≈ 6.5 s⁻¹ gives 1.28.
    """
    kx, ky, kt = gains
    cv = np.array([kx, 0.0, 0.0, 0.0, 0.0])
    cw = np.array([0.0, v_r * ky, v_r * kt, 0.0, 0.0])
    A = np.array(
        [
            np.array([1.0, ts * w_r, 0.0, 0.0, 0.0]) - 0.5 * ts * (np.array([0.0, 0.0, 0.0, 1.0, 0.0]) + cv),
            np.array([-ts * w_r, 1.0, ts * v_r, 0.0, 0.0]),
            np.array([0.0, 0.0, 1.0, 0.0, 0.0]) - 0.5 * ts * (np.array([0.0, 0.0, 0.0, 0.0, 1.0]) + cw),
            cv,
            cw,
        ]
    )
    return float(np.max(np.abs(np.linalg.eigvals(A))))

"""Wheel-speed limits inside the predictive problem: the speed governor.

The servos cap each wheel's speed (``robot.max_speed``, 0.165 m/s on the
Boe-Bot, §7.1); the thesis's controller is meant to keep the robot below it
(abstract, §5.4, chapter 7).  A penalty on predicted speeds beyond the limit
stalls the optimiser when stiff and lets the robot through when soft, so
here the limit is built into the map from the decision vector to the
torques: every torque pair a predictive controller predicts with or applies
is one that ends its sample inside the limits.

Equations
---------
Over one sample with the torques held, the frictionless plant (3.62, 3.63)
moves the body speeds ``s = [v, ω]`` from ``ŝ`` (`cnpc.control.base.speed_estimate`,
exact for held torques without the disturbance) to::

    v' = v̂ + 2 Ts τ_c / (r M),        τ_c = (τ_R + τ_L)/2
    ω' = ω̂ + Ts L τ_d / (r I),        τ_d = (τ_R − τ_L)/2

and the wheels to ``v' ± (L/2) ω'``.  The end speeds are *feasible* when
``|v' ± (L/2) ω'| ≤ w_max`` and ``|τ_R|, |τ_L| ≤ τ_max``.  The governor
maps a wanted end speed ``s_t`` to a feasible one, in this order:

1. ω' = ω_t clipped to what the differential torque reaches in a sample,
   ``|ω' − ω̂| ≤ Ts L (τ_max − τ_c*) / (r I)``, and to ``|ω'| ≤ 2 w_max / L``;
   τ_c* = min(r M w_max / Ts, τ_max / 2) is held back for the common mode
   (the torque that takes v across the whole box in one sample);
2. v' = v_t clipped to the room the turn leaves, ``|v'| ≤ w_max − (L/2)|ω'|``,
   and to what the common torque reaches, ``|v' − v̂| ≤ 2 Ts (τ_max − |τ_d|) / (r M)``;
3. τ = B⁻¹ M (s' − ŝ)/Ts (`cnpc.robot.wheel_torques`), clipped at ±τ_max.

Turning first keeps the robot's heading under control at the limit: a pair
of wheels both at the clip cannot turn (docs/thesis.md, D7).  On the Boe-Bot
(I = 0.36 kg m², τ_max = 0.236 N m) the turn is what the torque limits, at
about 1 rad/s of change a sample; the common mode needs only about 3 % of it.

`reachable` is that map; `govern` applies it to a torque pair (the PID and
the inverse dynamics propose torques); `from_fractions` is the neural
methodology's change of variables, fractions ``f ∈ [−1, 1]²`` of the
feasible set (f_ω across the reachable ω' interval, f_v across the room
left), so that every point of its box is feasible and has a gradient.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from cnpc._jax import clip, jnp, maximum
from cnpc.robot import RobotParams, accelerations, inverse_dynamics


@dataclass(frozen=True)
class SpeedLimits:
    """The wheel-speed and torque limits of one robot at one sample time (static, hashable).

    Attributes
    ----------
    robot : RobotParams
    ts : float
        Ts, s.
    max_wheel : float
        w_max, m/s: the bound on each wheel's speed at the end of every predicted sample.
    """

    robot: RobotParams
    ts: float
    max_wheel: float

    @property
    def _reserve(self) -> float:
        r = self.robot
        return min(r.wheel_radius * r.mass * self.max_wheel / self.ts, 0.5 * r.max_torque)

    def turn_range(self, w_hat: Any) -> tuple[Any, Any]:
        """The interval of ω' reachable from ω̂ in one sample within the limits (step 1)."""
        r = self.robot
        reach = self.ts * r.wheel_base * (r.max_torque - self._reserve) / (r.wheel_radius * r.inertia)
        cap = 2.0 * self.max_wheel / r.wheel_base
        lo, hi = w_hat - reach, w_hat + reach
        return clip(-cap, lo, hi), clip(cap, lo, hi)

    def room(self, w_end: Any) -> Any:
        """The largest |v'| that leaves both wheels within w_max while turning at ω' (step 2)."""
        return maximum(self.max_wheel - 0.5 * self.robot.wheel_base * jnp.abs(w_end), 0.0)

    def torques(self, s_hat: Any, s_end: Any) -> jnp.ndarray:
        """The held torques ``[τ_R, τ_L]`` that take ŝ to ``s_end`` in one sample (step 3)."""
        r = self.robot
        return clip(inverse_dynamics(s_end - s_hat, r, self.ts, jnp), -r.max_torque, r.max_torque)

    def _speed(self, s_hat: Any, v_t: Any, w_end: Any) -> Any:
        r = self.robot
        room = self.room(w_end)
        tau_d = r.wheel_radius * r.inertia * jnp.abs(w_end - s_hat[1]) / (self.ts * r.wheel_base)
        reach = 2.0 * self.ts * maximum(r.max_torque - tau_d, 0.0) / (r.wheel_radius * r.mass)
        return clip(clip(v_t, -room, room), s_hat[0] - reach, s_hat[0] + reach)

    def reachable(self, s_hat: Any, s_t: Any) -> jnp.ndarray:
        """The feasible end speeds ``[v', ω']`` nearest ``s_t`` in the governor's order (steps 1–2)."""
        lo, hi = self.turn_range(s_hat[1])
        w_end = clip(s_t[1], lo, hi)
        return jnp.stack([self._speed(s_hat, s_t[0], w_end), w_end])

    def end_speeds(self, s_hat: Any, tau: Any) -> jnp.ndarray:
        """The body speeds a held torque pair ends the sample at (the plant without the disturbance)."""
        return s_hat + self.ts * jnp.stack(accelerations(tau[0], tau[1], self.robot))

    def govern(self, s_hat: Any, tau: Any) -> jnp.ndarray:
        """``tau`` made feasible: the torques to the reachable end speeds nearest the ones it asks for."""
        return self.torques(s_hat, self.reachable(s_hat, self.end_speeds(s_hat, tau)))

    def from_fractions(self, s_hat: Any, f: Any) -> jnp.ndarray:
        """The torques of fractions ``f = [f_v, f_ω] ∈ [−1, 1]²`` of the feasible end speeds.

        ``ω' = lo + (hi − lo)(f_ω + 1)/2`` over `turn_range`, then ``v' = f_v · room(ω')`` (reach-clipped).
        """
        lo, hi = self.turn_range(s_hat[1])
        w_end = lo + 0.5 * (hi - lo) * (f[1] + 1.0)
        return self.torques(s_hat, jnp.stack([self._speed(s_hat, f[0] * self.room(w_end), w_end), w_end]))

    def fractions(self, s_hat: Any, taus: Any) -> jnp.ndarray:
        """The fractions ``(n, 2)`` whose `from_fractions` torques are ``taus`` ``(n, 2)`` (feasible ones) from ŝ.

        The inverse of `from_fractions` along a sequence, the speeds carried on by `end_speeds`: how a
        torque sequence from another policy (the stabilising law) becomes a warm start of the neural one.
        """
        out = []
        for tau in taus:
            s_end = self.end_speeds(s_hat, tau)
            lo, hi = self.turn_range(s_hat[1])
            f_w = jnp.where(hi > lo, 2.0 * (s_end[1] - lo) / maximum(hi - lo, 1e-12) - 1.0, 0.0)
            room = self.room(s_end[1])
            f_v = jnp.where(room > 0, s_end[0] / maximum(room, 1e-12), 0.0)
            out.append(clip(jnp.stack([f_v, f_w]), -1.0, 1.0))
            s_hat = s_end
        return jnp.stack(out)

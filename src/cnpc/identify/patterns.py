"""The identifier's data: pattern k maps the measured history at k to q(k+1), and the MSE (4.10)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import NamedTuple

import numpy as np

from cnpc._jax import jax, jit, jnp, on_device
from cnpc.nn import posture
from cnpc.nn.excitation import Excitation


@dataclass(frozen=True)
class Patterns:
    """A data set as the identifier sees it: pattern k maps the history at k to q(k+1).

    ``q_prev[k] = q(k−1)`` (q(0) at k = 0, the robot starting at rest),
    ``tau_prev[k] = τ(k−1)`` (0 at k = 0).  All arrays have K rows: poses
    ``(K, 3)`` (m, m, rad), torques ``(K, 2)`` (N m).
    """

    q_prev: np.ndarray
    q: np.ndarray
    tau_prev: np.ndarray
    tau: np.ndarray
    q_next: np.ndarray

    @classmethod
    def from_excitation(cls, data: Excitation) -> Patterns:
        """The patterns of one excitation run (K + 1 poses, K torques → K patterns)."""
        poses, tau = data.poses, data.torques
        q_prev = np.vstack([poses[:1], poses[:-2]])
        tau_prev = np.vstack([np.zeros((1, 2)), tau[:-1]])
        return cls(q_prev, poses[:-1], tau_prev, tau, poses[1:])

    def arrays(self) -> tuple[np.ndarray, ...]:
        """``(q_prev, q, tau_prev, tau, q_next)``, the order every jitted pass takes."""
        return self.q_prev, self.q, self.tau_prev, self.tau, self.q_next

    def device_arrays(self) -> tuple[jnp.ndarray, ...]:
        """`arrays` as JAX arrays (`cnpc._jax.on_device`: copied, no program compiled per shape)."""
        return tuple(on_device(a) for a in self.arrays())

    @property
    def count(self) -> int:
        """K, the number of patterns."""
        return int(self.q.shape[0])


class Features(NamedTuple):
    """What the network sees and must say at each pattern in series-parallel mode, before normalisation.

    Both come from the measured data alone, so a training computes them once (`features`) rather than in
    every epoch: the body form's inputs and target take two sines and two cosines a pattern, which XLA's
    CPU backend evaluates slowly in float64 (the parallel stage's forward pass 5.8 → 1.7 ms on the default set;
    docs/thesis.md, D18c).
    """

    inputs: jnp.ndarray
    """``(K, ni)``: G(k), `cnpc.nn.posture.Form.raw_inputs`."""
    targets: jnp.ndarray
    """``(K, 3)``: `cnpc.nn.posture.Form.raw_target`."""


@partial(jit, static_argnums=(0, 1))
def features(form: posture.Form, ts: float, data: tuple) -> Features:
    """The `Features` of the patterns ``data`` (`Patterns.device_arrays`) for ``form`` at sample time ``ts``."""
    q_prev, q, tau_prev, tau, q_next = data
    inputs = jax.vmap(lambda qp, qk, tp, t: form.raw_inputs(qp, qk, tp, t, ts))(q_prev, q, tau_prev, tau)
    return Features(inputs, jax.vmap(form.raw_target)(q, q_next))


def pose_mse(pred: jnp.ndarray, true: jnp.ndarray) -> jnp.ndarray:
    """(4.10): mean over patterns of the summed squared pose errors, m² + rad²."""
    return jnp.mean(jnp.sum((pred - true) ** 2, axis=-1))

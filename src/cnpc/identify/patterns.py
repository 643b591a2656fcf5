"""The identifier's data: pattern k maps the measured history at k to q(k+1), and the MSE (4.10)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cnpc._jax import jnp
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
        """`arrays` as JAX arrays."""
        return tuple(jnp.asarray(a) for a in self.arrays())

    @property
    def count(self) -> int:
        """K, the number of patterns."""
        return int(self.q.shape[0])


def pose_mse(pred: jnp.ndarray, true: jnp.ndarray) -> jnp.ndarray:
    """(4.10): mean over patterns of the summed squared pose errors, m² + rad²."""
    return jnp.mean(jnp.sum((pred - true) ** 2, axis=-1))

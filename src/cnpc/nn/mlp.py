"""The feedforward network of the reference torques (§5.3.1, Figs. 5.3–5.4), stateless.

Equations
---------
One hidden layer of bipolar sigmoids and linear outputs (5.1–5.5)::

    net(k)  = V Z(k) − Vb            (nh,)
    h(k)    = tanh(net(k) / 2)       the bipolar sigmoid 2/(1 + e^−net) − 1
    τ_ref(k) = W h(k) − Wb           (2,) = [τ_ref1 (right), τ_ref2 (left)]

with a bias input of −1, as the identifier's cell.  Z(k) is the normalised
input vector (docs/thesis.md, chapter 5: its inputs Z(k); `cnpc.control.feedforward` builds it).
Shapes: V ``(nh, ni)``, Vb ``(nh,)``, W ``(no, nh)``, Wb ``(no,)``; the
thesis's network is 8-16-2.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from cnpc._jax import jax, jnp
from cnpc.nn.elman import BIAS, bipolar_sigmoid, matvec


class MlpParams(NamedTuple):
    """Weights of the feedforward network (a JAX pytree)."""

    V: jnp.ndarray  # (nh, ni) input → hidden
    Vb: jnp.ndarray  # (nh,)   bias → hidden
    W: jnp.ndarray  # (no, nh) hidden → output
    Wb: jnp.ndarray  # (no,)   bias → output


def init_mlp(key: jax.Array, n_in: int, n_hidden: int, n_out: int, scale: float = 0.5) -> MlpParams:
    """Random weights, uniform in ±scale/√fan-in; the output layer starts at zero (τ_ref = 0)."""
    k1, k2 = jax.random.split(key)
    bound = scale / np.sqrt(n_in + 1)
    return MlpParams(
        V=jax.random.uniform(k1, (n_hidden, n_in), jnp.float64, -bound, bound),
        Vb=jax.random.uniform(k2, (n_hidden,), jnp.float64, -bound, bound),
        W=jnp.zeros((n_out, n_hidden)),
        Wb=jnp.zeros(n_out),
    )


def mlp(params: MlpParams, inputs: jnp.ndarray) -> jnp.ndarray:
    """The network's output for normalised ``inputs`` ``(ni,)``: ``(no,)`` (5.1–5.5).

    Examples
    --------
    >>> p = MlpParams(jnp.zeros((16, 8)), jnp.zeros(16), jnp.ones((2, 16)), jnp.ones(2))
    >>> mlp(p, jnp.zeros(8)).tolist()
    [-1.0, -1.0]
    """
    hidden = bipolar_sigmoid(matvec(params.V, inputs) + BIAS * params.Vb)
    return matvec(params.W, hidden) + BIAS * params.Wb

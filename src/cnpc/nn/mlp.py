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

from typing import Any, NamedTuple

import numpy as np

from cnpc._jax import jnp, on_device
from cnpc.nn import prng
from cnpc.nn.elman import BIAS, bipolar_sigmoid, matvec


class MlpParams(NamedTuple):
    """Weights of the feedforward network (a JAX pytree)."""

    V: jnp.ndarray  # (nh, ni) input → hidden
    Vb: jnp.ndarray  # (nh,)   bias → hidden
    W: jnp.ndarray  # (no, nh) hidden → output
    Wb: jnp.ndarray  # (no,)   bias → output


def init_mlp(key: Any, n_in: int, n_hidden: int, n_out: int, scale: float = 0.5) -> MlpParams:
    """Random weights, uniform in ±scale/√fan-in; the output layer starts at zero (τ_ref = 0).

    ``key`` is a JAX raw key (``uint32[2]``); the numbers are `jax.random`'s, drawn in NumPy (`cnpc.nn.prng`).
    """
    k1, k2 = prng.split(np.asarray(key), 2)
    bound = scale / np.sqrt(n_in + 1)
    return MlpParams(
        V=on_device(prng.uniform(k1, (n_hidden, n_in), -bound, bound)),
        Vb=on_device(prng.uniform(k2, (n_hidden,), -bound, bound)),
        W=on_device(np.zeros((n_out, n_hidden))),
        Wb=on_device(np.zeros(n_out)),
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

"""The modified Elman recurrent cell (§4.3.2, Fig. 4.2, Appendix D), stateless.

Equations
---------
Context units with fixed self-feedback (4.3), one per hidden unit::

    h°(k) = α ⊙ h°(k−1) + β ⊙ h(k−1)            α, β ∈ (0, 1)^nh, not trained

Hidden units, bipolar sigmoid (4.4–4.6), with a bias input of −1::

    net(k) = VH G(k) + VC h°(k) − Vb
    h(k)   = 2 / (1 + exp(−net(k))) − 1 = tanh(net(k) / 2)

Linear outputs (4.7, 4.8)::

    O(k) = W h(k) − Wb

Shapes: G is ``(ni,)``, VH ``(nh, ni)``, VC ``(nh, nh)``, Vb ``(nh,)``,
W ``(no, nh)``, Wb ``(no,)``.  The recurrent state is the pair
``(h°(k−1), h(k−1))``; it is passed in and returned, never stored, so a
rollout never mutates the network (as no controller step mutates its controller: `cnpc.control.base`).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from cnpc._jax import jnp, on_device
from cnpc.nn import prng

BIAS = -1.0


class ElmanParams(NamedTuple):
    """Trainable weights of the cell (a JAX pytree)."""

    VH: jnp.ndarray  # (nh, ni) input → hidden
    VC: jnp.ndarray  # (nh, nh) context → hidden
    Vb: jnp.ndarray  # (nh,)    bias → hidden
    W: jnp.ndarray  # (no, nh) hidden → output
    Wb: jnp.ndarray  # (no,)    bias → output


class ElmanState(NamedTuple):
    """Recurrent state: the context h°(k−1) and the hidden activation h(k−1), each ``(nh,)``."""

    context: jnp.ndarray
    hidden: jnp.ndarray


def bipolar_sigmoid(net: jnp.ndarray) -> jnp.ndarray:
    """H(net) = 2/(1 + e^−net) − 1 (4.6); its derivative is (1 − H²)/2."""
    return jnp.tanh(0.5 * net)


def init_params(key: Any, n_in: int, n_hidden: int, n_out: int, scale: float = 0.5) -> ElmanParams:
    """Random weights, uniform in ±scale/√fan-in (Appendix D: "initialise with random values").

    ``key`` is a JAX raw key (``uint32[2]``); the numbers are `jax.random`'s, drawn in NumPy
    (`cnpc.nn.prng`: no program to compile).
    """
    k1, k2, k3, k4, k5 = prng.split(np.asarray(key), 5)

    def uniform(k: np.ndarray, shape: tuple[int, ...], fan_in: int) -> jnp.ndarray:
        bound = scale / np.sqrt(fan_in)
        return on_device(prng.uniform(k, shape, -bound, bound))

    return ElmanParams(
        VH=uniform(k1, (n_hidden, n_in), n_in + n_hidden + 1),
        VC=uniform(k2, (n_hidden, n_hidden), n_in + n_hidden + 1),
        Vb=uniform(k3, (n_hidden,), n_in + n_hidden + 1),
        W=uniform(k4, (n_out, n_hidden), n_hidden + 1),
        Wb=uniform(k5, (n_out,), n_hidden + 1),
    )


def zero_state(n_hidden: int) -> ElmanState:
    """The recurrent state before the first sample."""
    return ElmanState(jnp.zeros(n_hidden), jnp.zeros(n_hidden))


def matvec(matrix: jnp.ndarray, vector: jnp.ndarray) -> jnp.ndarray:
    """``matrix @ vector`` written as a product and a sum, ``(m, n), (n,) -> (m,)``.

    XLA's CPU backend runs every ``dot`` as a kernel of its own (a library call), however small; a product
    and a sum it fuses with the operations around them.  The cells here are 8 units wide and the
    predictive step evaluates them hundreds of times a sample: measured on the default lemniscate, the
    compiled loop's step from 1.39–1.44 ms to 0.81–0.94 ms (min of ten runs), the same figures to the
    fourth digit.

    Examples
    --------
    >>> matvec(jnp.array([[1.0, 2.0], [3.0, 4.0]]), jnp.array([1.0, -1.0])).tolist()
    [-1.0, -1.0]
    """
    return jnp.sum(matrix * vector, axis=-1)


def elman_step(
    params: ElmanParams, alpha: jnp.ndarray, beta: jnp.ndarray, inputs: jnp.ndarray, state: ElmanState
) -> tuple[jnp.ndarray, ElmanState, jnp.ndarray]:
    """One sample of the cell.

    Parameters
    ----------
    params : ElmanParams
    alpha, beta : array, shape (nh,)
        Context self-feedback and hidden-to-context gains (4.3).
    inputs : array, shape (ni,)
        G(k), normalised.
    state : ElmanState
        ``(h°(k−1), h(k−1))``.

    Returns
    -------
    outputs : array, shape (no,)
        O(k), normalised.
    state : ElmanState
        ``(h°(k), h(k))`` for the next sample.
    net : array, shape (nh,)
        The hidden units' net inputs (for the thesis's Jacobians, 5.19).
    """
    context = alpha * state.context + beta * state.hidden
    net = matvec(params.VH, inputs) + matvec(params.VC, context) + BIAS * params.Vb
    hidden = bipolar_sigmoid(net)
    outputs = matvec(params.W, hidden) + BIAS * params.Wb
    return outputs, ElmanState(context, hidden), net

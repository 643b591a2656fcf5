"""The series-parallel stage (Fig. 4.5, Appendix D): measured poses in, one update per pattern.

Each pattern's update is the gradient of ``½‖O(k) − target(k)‖²`` in
normalised units with the recurrent state held fixed, which is exactly
Appendix D's rule (optionally with momentum, §4.3.5).  The stage starts from
the best of several random weight draws and anneals its learning rate.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial

import numpy as np

from cnpc._jax import jax, jnp
from cnpc.identify.model import initial_model
from cnpc.identify.patterns import Patterns, pose_mse
from cnpc.identify.settings import IdentifierSettings
from cnpc.nn import posture
from cnpc.nn.elman import ElmanParams, zero_state

Progress = Callable[[str, int, int, float], None]

EPOCH_UNROLL = 4
"""Patterns of a per-pattern epoch laid out per iteration of its compiled loop (see `posture.UNROLL`).

Measured on the default set, an epoch took 17.7 / 13.1 / 17.4 ms (in another run 9.5 / 7.4 / 8.6) unrolled
by 1 / 4 / 8: the update's gradient is larger than a forward step, so fewer fit in one iteration.
"""


def sgd(
    params: ElmanParams, velocity: ElmanParams, grads: ElmanParams, rate: float, momentum: float
) -> tuple[ElmanParams, ElmanParams]:
    """One (momentum) gradient step on every weight: ``v ← μ v − η g``, ``w ← w + v``."""
    velocity = jax.tree.map(lambda v, g: momentum * v - rate * g, velocity, grads)
    return jax.tree.map(lambda p, v: p + v, params, velocity), velocity


def annealed(rate: float, decay: float, epoch: int, epochs: int) -> float:
    """The rate of ``epoch``: geometric from ``rate`` to ``decay · rate`` at the last epoch."""
    return rate * decay ** (epoch / max(epochs - 1, 1))


@partial(jax.jit, static_argnums=(0, 1))
def series_pass(form: posture.Form, ts: float, model: posture.PostureModel, data: tuple) -> tuple:
    """Series-parallel forward pass: one-step predictions and the state before each pattern."""

    def body(state, pattern):
        q_prev, q, tau_prev, tau, _ = pattern
        pred, new_state, _ = posture.step(form, ts, model, state, q_prev, q, tau_prev, tau)
        return new_state, (pred, state)

    nh = model.alpha.shape[0]
    _, (preds, states) = jax.lax.scan(body, zero_state(nh), data, unroll=posture.UNROLL)
    return preds, states


@partial(jax.jit, static_argnums=(0, 1))
def series_epoch(form: posture.Form, ts: float, model, velocity, data, rate: float, momentum: float) -> tuple:
    """One epoch of Appendix D: per-pattern updates in order, the recurrent state carried along."""

    def loss(params, state, pattern):
        q_prev, q, tau_prev, tau, q_next = pattern
        m = model._replace(params=params)
        out, new_state, _ = posture.normalised_output(form, ts, m, state, q_prev, q, tau_prev, tau)
        err = out - (form.raw_target(q, q_next) - m.out_mean) / m.out_std
        pred = form.compose(q, out * m.out_std + m.out_mean)
        return 0.5 * jnp.sum(err**2), (new_state, pred)

    def body(carry, pattern):
        params, vel, state = carry
        (_, (new_state, pred)), grads = jax.value_and_grad(loss, has_aux=True)(params, state, pattern)
        params, vel = sgd(params, vel, grads, rate, momentum)
        return (params, vel, jax.lax.stop_gradient(new_state)), pred

    nh = model.alpha.shape[0]
    init = (model.params, velocity, zero_state(nh))
    (params, velocity, _), preds = jax.lax.scan(body, init, data, unroll=EPOCH_UNROLL)
    return params, velocity, pose_mse(preds, data[4])


def zeros_like(params: ElmanParams) -> ElmanParams:
    """Zero momentum for ``params``."""
    return jax.tree.map(jnp.zeros_like, params)


def best_draw(settings: IdentifierSettings, patterns: Patterns, ts: float, seed: int) -> int:
    """The weight draw (of ``settings.restarts``) with the lowest MSE after ``restart_epochs``.

    The draws train side by side, one `series_epoch` mapped over them (`jax.vmap`): on the default set
    an epoch of four draws costs about two of one.
    """
    if settings.restarts == 1:
        return 0
    form, data = settings.posture_form, patterns.device_arrays()
    draws = [initial_model(settings, patterns, ts, seed, draw) for draw in range(settings.restarts)]
    models = jax.tree.map(lambda *a: jnp.stack(a), *draws)
    velocity = zeros_like(models.params)
    for _ in range(settings.restart_epochs):
        params, velocity, mse = _draws_epoch(form, ts, models, velocity, data, settings.rate, settings.momentum)
        models = models._replace(params=params)
    scores = np.asarray(mse)
    return int(np.argmin(np.where(np.isfinite(scores), scores, np.inf)))


@partial(jax.jit, static_argnums=(0, 1))
def _draws_epoch(form: posture.Form, ts: float, models, velocity, data, rate: float, momentum: float) -> tuple:
    """`series_epoch` of every draw at once (the leading axis of ``models`` and ``velocity``)."""
    return jax.vmap(lambda m, v: series_epoch(form, ts, m, v, data, rate, momentum))(models, velocity)


def train_series(
    settings: IdentifierSettings, patterns: Patterns, ts: float, seed: int, progress: Progress | None = None
) -> tuple[posture.PostureModel, int, np.ndarray]:
    """The whole stage: the best draw, then annealed epochs until the bound or the limit.

    Returns the model, the draw it started from and the learning curve (MSE 4.10 per epoch).
    """
    form, data = settings.posture_form, patterns.device_arrays()
    draw = best_draw(settings, patterns, ts, seed)
    model = initial_model(settings, patterns, ts, seed, draw)
    velocity = zeros_like(model.params)
    curve: list[float] = []
    for epoch in range(settings.series_epochs):
        rate = annealed(settings.rate, settings.rate_decay, epoch, settings.series_epochs)
        params, velocity, mse = series_epoch(form, ts, model, velocity, data, rate, settings.momentum)
        model = model._replace(params=params)
        curve.append(float(mse))
        if progress:
            progress("series-parallel", epoch + 1, settings.series_epochs, curve[-1])
        if not np.isfinite(curve[-1]) or curve[-1] < settings.series_mse:
            break
    return model, draw, np.array(curve)

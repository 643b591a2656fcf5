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

from cnpc._jax import jax, jit, jnp, on_device
from cnpc.identify.model import initial_model
from cnpc.identify.patterns import Features, Patterns, features, pose_mse
from cnpc.identify.settings import IdentifierSettings
from cnpc.nn import posture
from cnpc.nn.elman import ElmanParams, ElmanState, zero_state

Progress = Callable[[str, int, int, float], None]

EPOCH_UNROLL = 4
"""Patterns of a per-pattern epoch laid out per iteration of its compiled loop (see `posture.UNROLL`).

Measured on the default set, an epoch took 17.7 / 13.1 / 17.4 ms (in another run 9.5 / 7.4 / 8.6) unrolled
by 1 / 4 / 8: the update's gradient is larger than a forward step, so fewer fit in one iteration.
"""


def sgd(
    params: ElmanParams, velocity: ElmanParams, grads: ElmanParams, rate: float, momentum: float
) -> tuple[ElmanParams, ElmanParams]:
    """One (momentum) gradient step on every weight: ``v ← μ v − η g``, ``w ← w + v``.

    ``momentum`` is a number known when tracing (the epochs take it as a static argument): at 0, the
    default, the step is ``w ← w − η g`` and ``velocity`` comes back as it went in, unused.  Leaving the
    velocity out of the program made a series-parallel epoch a quarter faster (6.5 → 4.6–4.8 ms on
    the default set; docs/thesis.md, D18c), for the same weights to 2e-13 after a whole training.
    """
    if momentum == 0:
        return jax.tree.map(lambda p, g: p - rate * g, params, grads), velocity
    velocity = jax.tree.map(lambda v, g: momentum * v - rate * g, velocity, grads)
    return jax.tree.map(lambda p, v: p + v, params, velocity), velocity


def annealed(rate: float, decay: float, epoch: int, epochs: int) -> float:
    """The rate of ``epoch``: geometric from ``rate`` to ``decay · rate`` at the last epoch."""
    return rate * decay ** (epoch / max(epochs - 1, 1))


def _cells(model: posture.PostureModel, inputs: jnp.ndarray) -> tuple:
    """The cell along the inputs G(k) before normalisation ``(K, ni)``: outputs O(k) and the state before each."""

    def body(state, g):
        out, new_state, _ = posture.cell(model, state, g)
        return new_state, (out, state)

    _, (outputs, states) = jax.lax.scan(body, zero_state(model.alpha.shape[0]), inputs, unroll=posture.UNROLL)
    return outputs, states


@partial(jit, static_argnums=(0, 1))
def series_pass(form: posture.Form, ts: float, model: posture.PostureModel, data: tuple) -> tuple:
    """Series-parallel forward pass: one-step predictions and the state before each pattern."""
    outputs, states = _cells(model, features(form, ts, data).inputs)
    return jax.vmap(form.compose)(data[1], outputs * model.out_std + model.out_mean), states


@jit
def series_states(model: posture.PostureModel, inputs: jnp.ndarray) -> ElmanState:
    """The recurrent state before each pattern of a series-parallel pass on `Features.inputs` ``(K, ni)``."""
    return _cells(model, inputs)[1]


def output_error(model: posture.PostureModel, state: ElmanState, g: jnp.ndarray, target: jnp.ndarray) -> tuple:
    """One pattern's normalised output error ``O(k) − (target − mean)/std`` (3,), the next state and O(k).

    ``g`` and ``target`` are the pattern's `Features` rows; the error is what Appendix D's rule descends
    (half its square) and what the LM stage's series-parallel residual is (`cnpc.identify.batch`).
    """
    out, new_state, _ = posture.cell(model, state, g)
    return out - (target - model.out_mean) / model.out_std, new_state, out


@partial(jit, static_argnames="momentum")
def series_epoch(model: posture.PostureModel, velocity, data: Features, rate: float, momentum: float) -> tuple:
    """One epoch of Appendix D on the patterns' `Features`: per-pattern updates in order, the state carried along.

    Returns the weights, the momentum and the MSE (4.10) of the epoch's one-step predictions, each made
    before its pattern's update.
    """

    def loss(params, state, pattern):
        err, new_state, out = output_error(model._replace(params=params), state, *pattern)
        return 0.5 * jnp.sum(err**2), (new_state, out)

    def body(carry, pattern):
        params, vel, state = carry
        (_, (new_state, out)), grads = jax.value_and_grad(loss, has_aux=True)(params, state, pattern)
        params, vel = sgd(params, vel, grads, rate, momentum)
        return (params, vel, jax.lax.stop_gradient(new_state)), out

    nh = model.alpha.shape[0]
    init = (model.params, velocity, zero_state(nh))
    (params, velocity, _), outputs = jax.lax.scan(body, init, tuple(data), unroll=EPOCH_UNROLL)
    return params, velocity, pose_mse(outputs * model.out_std + model.out_mean, data.targets)  # see Form.compose


def zeros_like(params: ElmanParams) -> ElmanParams:
    """Zero momentum for ``params`` (made on the host: ``jnp.zeros_like`` is a program per shape)."""
    return jax.tree.map(lambda a: on_device(np.zeros(a.shape, a.dtype)), params)


def best_draw(settings: IdentifierSettings, patterns: Patterns, ts: float, seed: int) -> int:
    """The weight draw (of ``settings.restarts``) with the lowest MSE after ``restart_epochs``.

    The draws train side by side, one `series_epoch` mapped over them (`jax.vmap`): on the default set
    an epoch of four draws costs about two of one.
    """
    if settings.restarts == 1:
        return 0
    data = features(settings.posture_form, ts, patterns.device_arrays())
    draws = [initial_model(settings, patterns, ts, seed, draw) for draw in range(settings.restarts)]
    models = jax.tree.map(lambda *a: on_device(np.stack(a)), *draws)  # stacked on the host: no program
    velocity = zeros_like(models.params)
    for _ in range(settings.restart_epochs):
        params, velocity, mse = _draws_epoch(models, velocity, data, settings.rate, settings.momentum)
        models = models._replace(params=params)
    scores = np.asarray(mse)
    return int(np.argmin(np.where(np.isfinite(scores), scores, np.inf)))


@partial(jit, static_argnames="momentum")
def _draws_epoch(models, velocity, data: Features, rate: float, momentum: float) -> tuple:
    """`series_epoch` of every draw at once (the leading axis of ``models`` and ``velocity``)."""
    return jax.vmap(lambda m, v: series_epoch(m, v, data, rate, momentum))(models, velocity)


def train_series(
    settings: IdentifierSettings, patterns: Patterns, ts: float, seed: int, progress: Progress | None = None
) -> tuple[posture.PostureModel, int, np.ndarray]:
    """The whole stage: the best draw, then annealed epochs until the bound or the limit.

    Returns the model, the draw it started from and the learning curve (MSE 4.10 per epoch).
    """
    data = features(settings.posture_form, ts, patterns.device_arrays())
    draw = best_draw(settings, patterns, ts, seed)
    model = initial_model(settings, patterns, ts, seed, draw)
    velocity = zeros_like(model.params)
    curve: list[float] = []
    for epoch in range(settings.series_epochs):
        rate = annealed(settings.rate, settings.rate_decay, epoch, settings.series_epochs)
        params, velocity, mse = series_epoch(model, velocity, data, rate, settings.momentum)
        model = model._replace(params=params)
        curve.append(float(mse))
        if progress:
            progress("series-parallel", epoch + 1, settings.series_epochs, curve[-1])
        if not np.isfinite(curve[-1]) or curve[-1] < settings.series_mse:
            break
    return model, draw, np.array(curve)

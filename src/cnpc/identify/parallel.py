"""The parallel stage (Fig. 4.6): the network's own poses fed back.

``parallel = "thesis"`` updates one step at a time along a free run of the
whole training sequence, back-propagating through that step only (as the
thesis does; it diverges easily).  ``parallel = "windows"`` (the default)
starts a free run of ``window`` samples (5, the controllers' horizon) from the
measured history at every sample and back-propagates through the whole window,
with a smaller learning rate, summing the gradients of ``parallel_batch``
windows an update and, with ``parallel_stride`` k, training each epoch on
every k-th window, the first one moving on by a sample each epoch
(`epoch_plans`).  Both back-track: an epoch that more than triples the
error is undone and the rate halved.
"""

from __future__ import annotations

from functools import partial

import numpy as np

from cnpc._jax import jax, jit, jnp
from cnpc.identify.patterns import Patterns, features, pose_mse
from cnpc.identify.series import Progress, annealed, series_states, sgd, zeros_like
from cnpc.identify.settings import IdentifierSettings
from cnpc.identify.validate import window_error, window_mse, window_speeds, window_starts
from cnpc.nn import posture
from cnpc.nn.elman import zero_state


def one_step_pose_loss(
    form: posture.Form, ts: float, model, params, state, q_prev, q, tau_prev, tau, q_next
) -> tuple[jnp.ndarray, tuple]:
    """½‖(q_m(k+1) − q(k+1)) / pose_scale‖² with ``params`` in ``model``; aux: (prediction, next state)."""
    m = model._replace(params=params)
    pred, new_state, _ = posture.step(form, ts, m, state, q_prev, q, tau_prev, tau)
    return 0.5 * jnp.sum(((pred - q_next) / posture.pose_scale(m)) ** 2), (pred, new_state)


@partial(jit, static_argnums=(0, 1, 6))  # momentum static: see `sgd`
def thesis_parallel_epoch(form: posture.Form, ts: float, model, velocity, data, rate: float, momentum: float) -> tuple:
    """The thesis's parallel stage: a free run, one-step back-propagation at each sample."""

    loss = partial(one_step_pose_loss, form, ts, model)

    def body(carry, pattern):
        params, vel, state, q_prev, q = carry
        _, _, tau_prev, tau, q_next = pattern
        (_, (pred, new_state)), grads = jax.value_and_grad(loss, has_aux=True)(
            params, state, q_prev, q, tau_prev, tau, q_next
        )
        params, vel = sgd(params, vel, grads, rate, momentum)
        pred = jax.lax.stop_gradient(pred)
        return (params, vel, jax.lax.stop_gradient(new_state), q, pred), pred

    nh = model.alpha.shape[0]
    init = (model.params, velocity, zero_state(nh), data[0][0], data[1][0])
    (params, velocity, *_), preds = jax.lax.scan(body, init, data)
    return params, velocity, pose_mse(preds, data[4])


def window_weights(speeds: np.ndarray, slow_speed: float | None) -> np.ndarray:
    """Each window's weight in the parallel stage's loss, ``1/(1 + (v/v₀)²)`` normalised to mean 1.

    ``speeds`` are the windows' speeds (`cnpc.identify.validate.window_speeds`), m/s; ``slow_speed`` is v₀
    (None: every window weighs 1).  A window's squared error grows with its speed, so an unweighted loss
    spends the network on the fast windows; weighting by the targets' ratio (1.5 cm below 0.3 m/s against
    4 cm above 1 m/s) gives each band its share.
    """
    if slow_speed is None:
        return np.ones_like(speeds)
    w = 1.0 / (1.0 + (speeds / slow_speed) ** 2)
    return w / np.mean(w)


def batched(starts: np.ndarray, batch: int, size: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``starts`` in rows of ``batch`` and each entry's weight, 1 or 0 (padding, start 0).

    The last row is padded, and with ``size`` the rows hold at least that many entries.

    >>> rows, mask = batched(np.arange(5), 2)
    >>> rows.tolist(), mask.tolist()
    ([[0, 1], [2, 3], [4, 0]], [[1.0, 1.0], [1.0, 1.0], [1.0, 0.0]])
    >>> batched(np.arange(2), 1, size=3)[1].tolist()
    [[1.0], [1.0], [0.0]]
    """
    rows = -(-max(starts.size, size) // batch)
    pad = rows * batch - starts.size
    padded = np.concatenate([starts, np.zeros(pad, dtype=starts.dtype)])
    mask = np.concatenate([np.ones(starts.size), np.zeros(pad)])
    return padded.reshape(rows, batch), mask.reshape(rows, batch)


def epoch_plans(count: int, window: int, batch: int, stride: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """The `batched` window starts of ``stride`` epochs in turn (``identifier.parallel_stride``).

    Epoch e trains on the windows at starts e mod stride, e mod stride + stride, …, in rows of
    ⌈batch / stride⌉ (the same samples as a row of ``batch`` consecutive windows), every plan the same shape.

    >>> [rows.tolist() for rows, _ in epoch_plans(9, 5, 4, 2)]
    [[[0, 2], [4, 0]], [[1, 3], [0, 0]]]
    """
    starts = window_starts(count, window)
    size = -(-starts.size // stride)
    return [batched(starts[offset::stride], -(-batch // stride), size) for offset in range(stride)]


@partial(jit, static_argnums=(0, 1, 2, 11))  # momentum static: see `sgd`
def window_epoch(
    form: posture.Form, ts: float, window: int, model, velocity, data, states, starts, mask, weights, rate, momentum
) -> tuple:
    """Parallel stage through free-run windows: one update per row of ``starts``, gradients through the windows.

    ``starts`` is ``(updates, batch)`` (`batched`) and ``mask`` its weights (0 for padding): each update
    steps along the sum of its row's window gradients, so a row of one window is Appendix D's
    per-pattern update and a row of ``batch`` approximates ``batch`` of them at the same rate.  A row
    of padding alone leaves the weights and the momentum as they are.
    """

    def loss(params, s, keep):
        m = model._replace(params=params)
        err = window_error(form, ts, window, m, data, states, s)
        scaled = 0.5 * jnp.mean(jnp.sum((err / posture.pose_scale(m)) ** 2, axis=-1))
        return keep * weights[s] * scaled, keep * jnp.sum(err**2, axis=-1)

    def row_loss(params, row, keep):
        losses, sq_err = jax.vmap(loss, in_axes=(None, 0, 0))(params, row, keep)
        return jnp.sum(losses), sq_err

    def body(carry, update):
        params, vel = carry
        (_, sq_err), grads = jax.value_and_grad(row_loss, has_aux=True)(params, *update)
        stepped = sgd(params, vel, grads, rate, momentum)
        return jax.tree.map(partial(jnp.where, jnp.any(update[1] > 0)), stepped, (params, vel)), sq_err

    (params, velocity), errors = jax.lax.scan(body, (model.params, velocity), (starts, mask))
    return params, velocity, jnp.sum(errors) / (jnp.sum(mask) * window)


def train_parallel(
    settings: IdentifierSettings,
    model: posture.PostureModel,
    patterns: Patterns,
    ts: float,
    progress: Progress | None = None,
) -> tuple[posture.PostureModel, np.ndarray]:
    """The whole stage from the series-parallel ``model``; returns the model and the learning curve."""
    form, data = settings.posture_form, patterns.device_arrays()
    inputs = features(form, ts, data).inputs
    curve: list[float] = []
    velocity = zeros_like(model.params)
    stride = settings.parallel_stride
    plans = [tuple(jnp.asarray(a) for a in plan)
             for plan in epoch_plans(patterns.count, settings.window, settings.parallel_batch, stride)]  # fmt: skip
    speeds = window_speeds(patterns, ts, settings.window)
    weights = jnp.asarray(stride * window_weights(speeds, settings.slow_speed))
    epochs = settings.parallel_epochs if settings.parallel != "none" else 0
    # Backtracking: an epoch that more than triples the error is undone and the rate halved
    # (measured: without it, one seed in five blows up at the first epoch and never recovers).
    best_mse, best_params, scale = np.inf, model.params, 1.0
    if epochs:
        best_mse = window_mse(form, ts, model, patterns, settings.window)
    for epoch in range(epochs):
        rate = scale * annealed(settings.parallel_rate, settings.rate_decay, epoch, epochs)
        if settings.parallel == "thesis":
            params, velocity, mse = thesis_parallel_epoch(form, ts, model, velocity, data, rate, settings.momentum)
        else:
            states = series_states(model, inputs)
            params, velocity, mse = window_epoch(form, ts, settings.window, model, velocity, data, states,
                                                 *plans[epoch % stride], weights, rate, settings.momentum)  # fmt: skip
        mse = float(mse)
        curve.append(mse)
        if not np.isfinite(mse) or mse > 3.0 * best_mse:
            model, velocity, scale = model._replace(params=best_params), zeros_like(best_params), 0.5 * scale
        else:
            model = model._replace(params=params)
            if mse < best_mse:
                best_mse, best_params = mse, params
        if progress:
            progress("parallel", epoch + 1, epochs, mse)
        if best_mse < settings.parallel_mse:
            break
    if curve and not curve[-1] <= 1.5 * best_mse:
        model = model._replace(params=best_params)  # ended on a bad epoch: take the best one
    return model, np.array(curve)

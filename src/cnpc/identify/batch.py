"""Both stages as full-batch Levenberg–Marquardt fits (``identifier.training = "lm"``).

The per-pattern rule of Appendix D (`cnpc.identify.series`,
`cnpc.identify.parallel`) makes one small update per pattern, 6000 a pass
and hundreds of passes, each waiting on the one before.  The same two losses
are sums of squares of a few thousand residuals in 147 weights (8 hidden
units), which is what Levenberg–Marquardt solves in tens of iterations:

    (JᵀJ + λ diag(JᵀJ)) δ = −Jᵀ r,    w ← w + δ if ‖r(w + δ)‖² < ‖r(w)‖²

with λ divided by 3 after an accepted step and multiplied by 4 after a
rejected one (Marquardt's scaling of the damping by the curvature's diagonal).

Residuals, with the recurrent state of every pattern from a series-parallel
pass at the current weights (`cnpc.identify.series.series_pass`) and held
fixed in the Jacobian, as Appendix D's rule holds it in the gradient:

* series-parallel: ``O(k) − (target(k) − mean)/std`` for every pattern, the
  normalised output error whose half-square Appendix D descends, ``(3K,)``;
* parallel: the free-run windows' pose errors scaled by `posture.pose_scale`
  and by √(w_s / N) with the windows' weights (`parallel.window_weights`),
  the parallel stage's own loss, ``(3NS,)``.

The Jacobian is taken on every ``jacobian_stride``-th pattern or window
(consecutive samples of the excitation are close, and consecutive windows
share N − 1 of their samples), the cost on all of them; on a short data set
the stride is lowered so that J keeps `ROWS_PER_WEIGHT` rows per weight.

Both stages stop at their iteration limit or when an accepted step lowers
the cost by less than ``tolerance`` of it.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any

import numpy as np

from cnpc._jax import jax, jit, jnp
from cnpc.identify.model import initial_model
from cnpc.identify.parallel import window_weights
from cnpc.identify.patterns import Patterns, features, pose_mse
from cnpc.identify.series import Progress, output_error, series_pass
from cnpc.identify.settings import IdentifierSettings
from cnpc.identify.validate import window_error, window_speeds, window_starts
from cnpc.nn import posture
from cnpc.nn.elman import ElmanParams

ROWS_PER_WEIGHT = 20
"""The Jacobian's stride is lowered (to 1 at most) while it would leave fewer rows than this per weight."""
MAX_REJECTIONS = 12
"""Rejected steps in a row (λ × 4 each) after which a stage has converged as far as it can."""


def _flatten(params: ElmanParams) -> jnp.ndarray:
    """The weights as one vector (the order of `ElmanParams`' fields, each row-major)."""
    return jnp.concatenate([jnp.ravel(a) for a in params])


def _unflatten(flat: jnp.ndarray, shapes: tuple[tuple[int, ...], ...]) -> ElmanParams:
    """`_flatten`'s inverse for weights of these ``shapes`` (static, so one compilation serves every draw)."""
    sizes = np.cumsum([0, *(int(np.prod(shape)) for shape in shapes)])
    return ElmanParams(*(flat[a:b].reshape(shape) for a, b, shape in zip(sizes[:-1], sizes[1:], shapes, strict=True)))


def _window_residual(err: jnp.ndarray, model: posture.PostureModel, weight: jnp.ndarray) -> jnp.ndarray:
    """A window's residual rows (3 window,): its errors over `posture.pose_scale`, times √(w_s / N)."""
    return (jnp.sqrt(weight / err.shape[0]) * err / posture.pose_scale(model)).reshape(-1)


def _rows(stage: str, form, ts, window, model, flat, shapes, data, weights) -> tuple:
    """The stage's residual rows as a function ``rows(w, index)`` of the weights, states and predictions at ``flat``.

    The recurrent states come from a series-parallel pass at ``flat`` and are held fixed in ``rows``.
    """
    m = model._replace(params=_unflatten(flat, shapes))
    preds, states = series_pass(form, ts, m, data)
    fixed = features(form, ts, data)

    def rows(w, index):
        mw = model._replace(params=_unflatten(w, shapes))
        if stage == "series":
            state = jax.tree.map(lambda a: a[index], states)
            return output_error(mw, state, fixed.inputs[index], fixed.targets[index])[0]
        return _window_residual(window_error(form, ts, window, mw, data, states, index), mw, weights[index])

    return rows, preds, states


@partial(jit, static_argnums=(0, 1, 2, 3, 6))
def _cost(stage, form, ts, window, model, flat, shapes, data, weights, starts) -> tuple:
    """‖r‖² of the stage at ``flat`` (every pattern or window) and its MSE (4.10), m² + rad².

    The MSE is the one the per-pattern stages record: of the one-step predictions (series-parallel) or
    pooled over the free-run windows' poses, unweighted (parallel).
    """
    rows, preds, states = _rows(stage, form, ts, window, model, flat, shapes, data, weights)
    if stage == "series":
        r = jax.vmap(lambda i: rows(flat, i))(jnp.arange(data[0].shape[0]))
        return jnp.sum(r**2), pose_mse(preds, data[4])
    m = model._replace(params=_unflatten(flat, shapes))
    err = jax.vmap(lambda s: window_error(form, ts, window, m, data, states, s))(starts)
    r = jax.vmap(lambda e, w: _window_residual(e, m, w))(err, weights[starts])
    return jnp.sum(r**2), jnp.mean(jnp.sum(err**2, axis=-1))


@partial(jit, static_argnums=(0, 1, 2, 3, 6, 10))
def _normal_equations(stage, form, ts, window, model, flat, shapes, data, weights, starts, stride) -> tuple:
    """(JᵀJ, Jᵀr) of the stage at ``flat`` on every ``stride``-th pattern or window."""
    rows, _, _ = _rows(stage, form, ts, window, model, flat, shapes, data, weights)
    indices = (jnp.arange(data[0].shape[0]) if stage == "series" else starts)[::stride]
    r = jax.vmap(lambda i: rows(flat, i))(indices).reshape(-1)
    jac = jax.vmap(lambda i: jax.jacrev(rows)(flat, i))(indices).reshape(r.size, -1)
    return jac.T @ jac, r @ jac  # not jac.T @ r, which XLA CPU ran twice as slowly (docs/thesis.md, D18a)


@jit
def _damped_step(hessian: jnp.ndarray, gradient: jnp.ndarray, damping: float) -> jnp.ndarray:
    """δ of (JᵀJ + λ diag(JᵀJ)) δ = −Jᵀr (the diagonal floored at 1e-9 of its largest entry)."""
    d = jnp.diag(hessian)
    return jnp.linalg.solve(hessian + damping * jnp.diag(jnp.maximum(d, 1e-9 * jnp.max(d))), -gradient)


def levenberg_marquardt(
    cost: Callable[[jnp.ndarray], tuple],
    normal_equations: Callable[[jnp.ndarray], tuple],
    x: jnp.ndarray,
    iterations: int,
    tolerance: float,
    on_step: Callable[[int, Any], None] | None = None,
) -> jnp.ndarray:
    """Minimise ``cost`` from ``x`` by at most ``iterations`` accepted steps; the weights reached.

    ``cost(x)`` gives (‖r‖², anything else) and ``normal_equations(x)`` (JᵀJ, Jᵀr); ``on_step(i, other)``
    is called after the i-th accepted step with the rest of its cost's answer.  See the module docstring
    for the damping's schedule.
    """
    current, damping = float(cost(x)[0]), 1e-2
    for iteration in range(iterations):
        hessian, gradient = normal_equations(x)
        for _ in range(MAX_REJECTIONS):
            trial = x + _damped_step(hessian, gradient, damping)
            value, other = cost(trial)
            value = float(value)
            if np.isfinite(value) and value < current:
                break
            damping *= 4.0
        else:
            break
        gain = (current - value) / current
        x, current, damping = trial, value, max(damping / 3.0, 1e-9)
        if on_step:
            on_step(iteration + 1, other)
        if gain < tolerance:
            break
    return x


def _fit(
    stage: str,
    settings: IdentifierSettings,
    model: posture.PostureModel,
    patterns: Patterns,
    ts: float,
    iterations: int,
    progress: Callable[[int, float], None] | None = None,
) -> tuple[posture.PostureModel, np.ndarray]:
    """One stage's LM fit from ``model``; the learning curve is the stage's MSE (4.10) after each step."""
    form, window, lm = settings.posture_form, settings.window, settings.lm
    data = patterns.device_arrays()
    starts = jnp.asarray(window_starts(patterns.count, window))
    weights = jnp.asarray(window_weights(window_speeds(patterns, ts, window), settings.slow_speed))
    shapes = tuple(tuple(int(n) for n in a.shape) for a in model.params)
    args = (shapes, data, weights, starts)
    rows = 3 * (patterns.count if stage == "series" else int(starts.size) * window)
    stride = max(1, min(lm.jacobian_stride, rows // (ROWS_PER_WEIGHT * sum(int(np.prod(s)) for s in shapes))))
    curve: list[float] = []

    def record(i: int, mse: jnp.ndarray) -> None:
        curve.append(float(mse))
        if progress:
            progress(i, curve[-1])

    flat = levenberg_marquardt(
        lambda x: _cost(stage, form, ts, window, model, x, *args),
        lambda x: _normal_equations(stage, form, ts, window, model, x, *args, stride),
        _flatten(model.params),
        iterations,
        lm.tolerance,
        record,
    )
    return model._replace(params=_unflatten(flat, shapes)), np.asarray(curve)


def train_series_lm(
    settings: IdentifierSettings, patterns: Patterns, ts: float, seed: int, progress: Progress | None = None
) -> tuple[posture.PostureModel, int, np.ndarray]:
    """The series-parallel stage by LM: the best of ``restarts`` draws after a few iterations, then the fit.

    Returns the model, the draw it started from and the learning curve (the
    normalised squared output error per pattern after each iteration).
    """
    lm = settings.lm
    candidates = []
    for draw in range(settings.restarts):
        model = initial_model(settings, patterns, ts, seed, draw)
        if settings.restarts > 1:
            model, curve = _fit("series", settings, model, patterns, ts, lm.restart_iterations)
            score = curve[-1] if curve.size else np.inf
            candidates.append((score if np.isfinite(score) else np.inf, draw, model))
        else:
            candidates.append((0.0, draw, model))
    _, draw, model = min(candidates, key=lambda c: (c[0], c[1]))
    report = None if progress is None else (lambda i, mse: progress("series-parallel", i, lm.series_iterations, mse))
    model, curve = _fit("series", settings, model, patterns, ts, lm.series_iterations, report)
    return model, draw, curve


def train_parallel_lm(
    settings: IdentifierSettings,
    model: posture.PostureModel,
    patterns: Patterns,
    ts: float,
    progress: Progress | None = None,
) -> tuple[posture.PostureModel, np.ndarray]:
    """The parallel stage by LM on the free-run windows' loss, from the series-parallel ``model``."""
    lm = settings.lm
    if settings.parallel == "none" or lm.parallel_iterations == 0:
        return model, np.array([])
    report = None if progress is None else (lambda i, mse: progress("parallel", i, lm.parallel_iterations, mse))
    return _fit("parallel", settings, model, patterns, ts, lm.parallel_iterations, report)

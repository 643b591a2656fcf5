"""Validation (§4.3.5): the identifier against a data set, one step, N-step windows, a whole free run.

(4.10) is ``E = (1/np) Σ [(x − x_m)² + (y − y_m)² + (θ − θ_m)²]`` in m² and
rad².  A window of N samples is a parallel-mode run (Fig. 4.6) of N steps
started from the measured history at a sample: what a predictive controller
with horizon N asks of the identifier.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import numpy as np

from cnpc._jax import float64, jax, jit, jnp
from cnpc.geometry import mean_speeds
from cnpc.identify.model import rollout_jit
from cnpc.identify.patterns import Patterns
from cnpc.identify.series import series_pass
from cnpc.nn import posture
from cnpc.nn.elman import ElmanState


def window_starts(n: int, window: int) -> np.ndarray:
    """The samples s = 0 … n − window at which a window of ``window`` samples starts."""
    return np.arange(0, n - window + 1)


def window_run(form: posture.Form, ts: float, window: int, model, data, states, s) -> jnp.ndarray:
    """The free run of ``window`` samples from the measured history at sample ``s``: (window, 3).

    ``states`` are the recurrent states of a series-parallel pass (`series_pass`), ``data`` the
    patterns' `Patterns.device_arrays`.
    """
    q_prev, q, tau_prev, tau, _ = data
    st = jax.tree.map(lambda a: a[s], states)
    taus = jax.lax.dynamic_slice_in_dim(tau, s, window)
    return posture.rollout(form, ts, model, st, q_prev[s], q[s], tau_prev[s], taus, posture.unrolled(window))[0]


def window_error(form: posture.Form, ts: float, window: int, model, data, states, s) -> jnp.ndarray:
    """`window_run`'s pose errors against the measured poses q(s+1 … s+window): (window, 3), m and rad."""
    return window_run(form, ts, window, model, data, states, s) - jax.lax.dynamic_slice_in_dim(data[4], s, window)


@partial(jit, static_argnums=(0, 1, 2))
def window_predictions(form: posture.Form, ts: float, window: int, model, data, states, starts) -> jnp.ndarray:
    """Free runs of ``window`` samples from the measured history at each start: (S, window, 3)."""
    return jax.vmap(lambda s: window_run(form, ts, window, model, data, states, s))(starts)


@float64
def predictions(
    form: posture.Form, ts: float, model: posture.PostureModel, patterns: Patterns, window: int = 5
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The identifier against a data set: one-step, windowed free-run, and whole free-run poses.

    Returns
    -------
    one_step : numpy.ndarray, shape (K, 3)
        Series-parallel predictions of q(k+1) (Fig. 4.5).
    windows : numpy.ndarray, shape (K − window + 1, window, 3)
        Parallel-mode predictions q_m(s+1 … s+window) from the measured history at each s.
    free_run : numpy.ndarray, shape (K, 3)
        One parallel-mode run over the whole set (Fig. 4.6).
    """
    data = patterns.device_arrays()
    one_step, states = series_pass(form, ts, model, data)
    starts = jnp.asarray(window_starts(patterns.count, window))
    windows = window_predictions(form, ts, window, model, data, states, starts)
    nh = model.alpha.shape[0]
    # The zero state and the first rows as NumPy arguments of the jitted run: eager ones would each be a program.
    start = ElmanState(np.zeros(nh), np.zeros(nh))
    free, _ = rollout_jit(form, ts, model, start, patterns.q_prev[0], patterns.q[0], patterns.tau_prev[0], data[3])
    return np.asarray(one_step), np.asarray(windows), np.asarray(free)


def window_errors(windows: np.ndarray, patterns: Patterns) -> np.ndarray:
    """Pose errors (S, N, 3) of windowed free runs (S, N, 3) against the measured poses."""
    n = windows.shape[1]
    return windows - np.stack([patterns.q_next[s : s + n] for s in range(windows.shape[0])])


@float64
def window_mse(form: posture.Form, ts: float, model: posture.PostureModel, patterns: Patterns, window: int) -> float:
    """(4.10) pooled over every free-run window of ``window`` samples."""
    _, windows, _ = predictions(form, ts, model, patterns, window)
    return float(np.mean(np.sum(window_errors(windows, patterns) ** 2, axis=-1)))


@float64
def evaluate(
    form: posture.Form, ts: float, model: posture.PostureModel, patterns: Patterns, window: int = 5
) -> dict[str, Any]:
    """Validation figures on a data set (§4.3.5): one step, N-step windows, a whole free run.

    Returns ``mse_one_step`` (series-parallel, 4.10), ``mse_parallel`` (4.10
    pooled over free-run windows of ``window`` samples started at every
    sample from the measured history), ``mse_free_run`` (4.10 of one free run
    over the whole set, the thesis's parallel configuration), and
    ``five_step_error_m`` (``{"median", "p95"}`` of the position error at the
    window's last step) and ``speed_bands_m_per_s``, the same per band of the
    window's speed (`window_speeds`: ≤ 0.3, 0.3–1, 1–2 m/s; `SPEED_BANDS`).
    """
    one_step, windows, free = predictions(form, ts, model, patterns, window)
    err = window_errors(windows, patterns)
    last = np.hypot(err[:, -1, 0], err[:, -1, 1])
    speed = window_speeds(patterns, ts, window)
    bands = {}
    for lo, hi in SPEED_BANDS:
        inside = last[(speed >= lo) & (speed < hi)]
        bands[f"{lo:g}-{hi:g}"] = {
            "windows": int(inside.size),
            "median": float(np.median(inside)) if inside.size else None,
            "p95": float(np.percentile(inside, 95)) if inside.size else None,
        }
    return {
        "mse_one_step": float(np.mean(np.sum((one_step - patterns.q_next) ** 2, axis=-1))),
        "mse_parallel": float(np.mean(np.sum(err**2, axis=-1))),
        "mse_free_run": float(np.mean(np.sum((free - patterns.q_next) ** 2, axis=-1))),
        f"{_count_word(window)}_step_error_m": {
            "median": float(np.median(last)),
            "p95": float(np.percentile(last, 95)),
        },
        "speed_bands_m_per_s": bands,
        "window": window,
        "patterns": patterns.count,
    }


SPEED_BANDS = ((0.0, 0.3), (0.3, 1.0), (1.0, 2.0))
"""m/s: the bands of `evaluate`'s per-speed errors (by |v̂| at the window's start)."""


def pattern_speeds(patterns: Patterns, ts: float) -> np.ndarray:
    """The mean body speeds ``[v̂, ŵ]`` over the sample before each pattern, ``(K, 2)`` (m/s, rad/s)."""
    return mean_speeds(patterns.q_prev, patterns.q, ts)


def window_speeds(patterns: Patterns, ts: float, window: int) -> np.ndarray:
    """The speed of each free-run window, ``(K − window + 1,)`` m/s.

    The largest |v̂| over the sample before the window's start and the
    ``window`` samples it predicts: a window is "below 0.3 m/s" when the robot
    stays below it throughout, not only where the window starts (a window that
    starts slow and then accelerates to 1.5 m/s belongs with the fast ones).
    """
    before = np.abs(pattern_speeds(patterns, ts)[:, 0])
    during = np.abs(mean_speeds(patterns.q, patterns.q_next, ts)[:, 0])
    starts = window_starts(patterns.count, window)
    inside = np.max(np.stack([during[starts + i] for i in range(window)]), axis=0)
    return np.maximum(before[starts], inside)


def envelope(patterns: Patterns, ts: float) -> dict[str, float]:
    """Where the data went: the largest |v̂| (m/s), |ŵ| (rad/s) and distance from the start (m)."""
    speeds = np.abs(pattern_speeds(patterns, ts))
    reach = np.hypot(*(patterns.q[:, :2] - patterns.q[0, :2]).T)
    return {"max_speed": float(speeds[:, 0].max()), "max_turn": float(speeds[:, 1].max()), "radius": float(reach.max())}


def _count_word(n: int) -> str:
    words = {1: "one", 2: "two", 3: "three", 4: "four", 5: "five", 10: "ten"}
    return words.get(n, str(n))

"""The posture identifier (chapter 4): off-line and on-line learning, validation, files.

Learning is back-propagation with one weight update per pattern, as in
Appendix D (optionally with momentum, §4.3.5), in two stages:

1. **series-parallel** (Fig. 4.5): the plant's measured poses are the
   network's inputs; each pattern's update is the gradient of
   ``½‖O(k) − target(k)‖²`` (normalised units) with the recurrent state held
   fixed, which is exactly Appendix D's rule;
2. **parallel** (Fig. 4.6): the network's own poses are fed back.
   ``parallel = "thesis"`` updates one step at a time along a free run of the
   whole training sequence, back-propagating through that step only (as the
   thesis does; it diverges easily).  ``parallel = "windows"`` (the default)
   starts a free run of ``window`` samples (5, the controllers' horizon) from
   the measured history at every sample and back-propagates through the whole
   window, with a smaller learning rate.

Each stage runs until its MSE (4.10) falls below a bound or an epoch limit;
the learning curves are recorded.  (4.10) is
``E = (1/np) Σ [(x − x_m)² + (y − y_m)² + (θ − θ_m)²]`` in m² and rad².
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field

from cnpc._jax import jax, jnp
from cnpc.errors import CnpcError
from cnpc.nn import posture
from cnpc.nn.elman import ElmanParams, ElmanState, init_params, zero_state
from cnpc.nn.excitation import Excitation, ExcitationSettings, excite
from cnpc.robot import Plant, RobotParams
from cnpc.settings import Settings

FILE_VERSION = 1
THESIS_MSE = {"series_parallel": 4.5e-4, "series_parallel_epochs": 2230, "parallel": 6.9e-6, "parallel_epochs": 3766}


class IdentifierError(CnpcError, ValueError):
    """An identifier file is corrupt, or was trained for another robot or settings."""


class IdentifierSettings(Settings):
    """How the posture identifier is built and trained (``[identifier]``).

    Attributes
    ----------
    form : {"body", "thesis"}
        See `cnpc.nn.posture`.
    hidden : int
        Hidden (and context) units (6, as the thesis's 5-6-6-3).
    alpha, beta : float, optional
        Context gains of (4.3), the same for every unit; by default each unit
        draws its own from the seed, uniform in (0, 1).
    learning_rate : float, optional
        Series-parallel rate; default 0.1 (the thesis's) for the thesis form,
        0.05 for the body form.
    momentum : float
        Momentum of the updates (§4.3.5); 0 is plain Appendix D.
    rate_decay : float
        Each stage's learning rate decays geometrically from its initial value
        to this fraction of it at the stage's last epoch (1: constant, as the
        thesis; 0.03 by default, which removes most of per-pattern SGD's noise).
    restarts, restart_epochs : int
        The series-parallel stage starts from ``restarts`` random weight draws,
        trains each for ``restart_epochs`` and keeps the best (by training
        MSE): per-pattern back-propagation on a recurrent cell is sensitive to
        its initial weights (measured: one draw in four ends 5-10× worse).
    series_epochs, series_mse : int, float
        Series-parallel stage: epoch limit and the MSE (4.10) bound that stops it.
    parallel : {"windows", "thesis", "none"}
        The parallel stage (module docstring).
    parallel_epochs, parallel_mse : int, float
        Its epoch limit and MSE bound (on the parallel stage's own error).
    parallel_learning_rate : float, optional
        Default: ``learning_rate / 25`` (0.002 for the body form): a window's
        gradient sums five steps' sensitivities.
    window : int
        Free-run window of ``parallel = "windows"`` and of the validation, samples.
    train_samples, test_samples : int
        Excitation lengths (1000 by default; the thesis used 125).
    seed : int, optional
        Seed of the weights, α, β and the training excitation (the test set
        uses seed + 1); default: the scenario's ``simulation.seed``.
    excitation : ExcitationSettings
    """

    form: Literal["body", "thesis"] = "body"
    hidden: int = Field(6, ge=1)
    alpha: float | None = Field(None, gt=0, lt=1)
    beta: float | None = Field(None, gt=0, lt=1)
    learning_rate: float | None = Field(None, gt=0)
    momentum: float = Field(0.0, ge=0, lt=1)
    rate_decay: float = Field(0.03, gt=0, le=1)
    restarts: int = Field(4, ge=1)
    restart_epochs: int = Field(60, ge=1)
    series_epochs: int = Field(500, ge=1)
    series_mse: float = Field(0.0, ge=0)
    parallel: Literal["windows", "thesis", "none"] = "windows"
    parallel_epochs: int = Field(500, ge=0)
    parallel_mse: float = Field(0.0, ge=0)
    parallel_learning_rate: float | None = Field(None, gt=0)
    window: int = Field(5, ge=1)
    train_samples: int = Field(1000, ge=10)
    test_samples: int = Field(1000, ge=10)
    seed: int | None = None
    excitation: ExcitationSettings = Field(default_factory=ExcitationSettings)

    @property
    def rate(self) -> float:
        """The series-parallel learning rate in force."""
        if self.learning_rate is not None:
            return self.learning_rate
        return 0.1 if self.form == "thesis" else 0.05

    @property
    def parallel_rate(self) -> float:
        """The parallel-stage learning rate in force."""
        return self.parallel_learning_rate if self.parallel_learning_rate is not None else self.rate / 25


@dataclass(frozen=True)
class Patterns:
    """A data set as the identifier sees it: pattern k maps the history at k to q(k+1).

    ``q_prev[k] = q(k−1)`` (q(0) at k = 0, the robot starting at rest),
    ``tau_prev[k] = τ(k−1)`` (0 at k = 0).  All arrays have K rows.
    """

    q_prev: np.ndarray
    q: np.ndarray
    tau_prev: np.ndarray
    tau: np.ndarray
    q_next: np.ndarray

    @classmethod
    def from_excitation(cls, data: Excitation) -> Patterns:
        poses, tau = data.poses, data.torques
        q_prev = np.vstack([poses[:1], poses[:-2]])
        tau_prev = np.vstack([np.zeros((1, 2)), tau[:-1]])
        return cls(q_prev, poses[:-1], tau_prev, tau, poses[1:])

    def arrays(self) -> tuple[np.ndarray, ...]:
        return self.q_prev, self.q, self.tau_prev, self.tau, self.q_next


def _pose_mse(pred: jnp.ndarray, true: jnp.ndarray) -> jnp.ndarray:
    """(4.10): mean over patterns of the summed squared pose errors."""
    return jnp.mean(jnp.sum((pred - true) ** 2, axis=-1))


# ---------------------------------------------------------------- jitted passes


@partial(jax.jit, static_argnums=(0, 1))
def _series_pass(form: str, ts: float, model: posture.PostureModel, data: tuple) -> tuple:
    """Series-parallel forward pass: one-step predictions and the state before each pattern."""

    def body(state, pattern):
        q_prev, q, tau_prev, tau, _ = pattern
        pred, new_state, _ = posture.step(form, ts, model, state, q_prev, q, tau_prev, tau)
        return new_state, (pred, state)

    nh = model.alpha.shape[0]
    _, (preds, states) = jax.lax.scan(body, zero_state(nh), data)
    return preds, states


def _normalised_target(form: str, model: posture.PostureModel, q: jnp.ndarray, q_next: jnp.ndarray) -> jnp.ndarray:
    return (posture.raw_target(form, q, q_next) - model.out_mean) / model.out_std


def _sgd(params: ElmanParams, velocity: ElmanParams, grads: ElmanParams, rate: float, momentum: float):
    velocity = jax.tree.map(lambda v, g: momentum * v - rate * g, velocity, grads)
    return jax.tree.map(lambda p, v: p + v, params, velocity), velocity


@partial(jax.jit, static_argnums=(0, 1))
def _series_epoch(form: str, ts: float, model, velocity, data, rate: float, momentum: float):
    """One epoch of Appendix D: per-pattern updates in order, the recurrent state carried along."""

    def loss(params, state, pattern):
        q_prev, q, tau_prev, tau, q_next = pattern
        m = model._replace(params=params)
        out, new_state, _ = posture.normalised_output(form, ts, m, state, q_prev, q, tau_prev, tau)
        err = out - _normalised_target(form, m, q, q_next)
        pred = posture.compose(form, q, out * m.out_std + m.out_mean)
        return 0.5 * jnp.sum(err**2), (new_state, pred)

    def body(carry, pattern):
        params, vel, state = carry
        (_, (new_state, pred)), grads = jax.value_and_grad(loss, has_aux=True)(params, state, pattern)
        params, vel = _sgd(params, vel, grads, rate, momentum)
        return (params, vel, jax.lax.stop_gradient(new_state)), pred

    nh = model.alpha.shape[0]
    (params, velocity, _), preds = jax.lax.scan(body, (model.params, velocity, zero_state(nh)), data)
    return params, velocity, _pose_mse(preds, data[4])


def _one_step_pose_loss(form: str, ts: float, model, params, state, q_prev, q, tau_prev, tau, q_next):
    """½‖(q_m(k+1) − q(k+1)) / pose_scale‖² with ``params`` in ``model``; aux: (prediction, next state)."""
    m = model._replace(params=params)
    pred, new_state, _ = posture.step(form, ts, m, state, q_prev, q, tau_prev, tau)
    return 0.5 * jnp.sum(((pred - q_next) / posture.pose_scale(m)) ** 2), (pred, new_state)


@partial(jax.jit, static_argnums=(0, 1))
def _thesis_parallel_epoch(form: str, ts: float, model, velocity, data, rate: float, momentum: float):
    """The thesis's parallel stage: a free run, one-step back-propagation at each sample."""

    loss = partial(_one_step_pose_loss, form, ts, model)

    def body(carry, pattern):
        params, vel, state, q_prev, q = carry
        _, _, tau_prev, tau, q_next = pattern
        (_, (pred, new_state)), grads = jax.value_and_grad(loss, has_aux=True)(
            params, state, q_prev, q, tau_prev, tau, q_next
        )
        params, vel = _sgd(params, vel, grads, rate, momentum)
        pred = jax.lax.stop_gradient(pred)
        return (params, vel, jax.lax.stop_gradient(new_state), q, pred), pred

    nh = model.alpha.shape[0]
    init = (model.params, velocity, zero_state(nh), data[0][0], data[1][0])
    (params, velocity, *_), preds = jax.lax.scan(body, init, data)
    return params, velocity, _pose_mse(preds, data[4])


def _window_starts(n: int, window: int) -> np.ndarray:
    return np.arange(0, n - window + 1)


@partial(jax.jit, static_argnums=(0, 1, 2))
def _window_predictions(form: str, ts: float, window: int, model, data, states, starts) -> jnp.ndarray:
    """Free runs of ``window`` samples from the measured history at each start: (S, window, 3)."""
    q_prev, q, tau_prev, tau, _ = data

    def one(s):
        st = jax.tree.map(lambda a: a[s], states)
        taus = jax.lax.dynamic_slice_in_dim(tau, s, window)
        return posture.rollout(form, ts, model, st, q_prev[s], q[s], tau_prev[s], taus)[0]

    return jax.vmap(one)(starts)


@partial(jax.jit, static_argnums=(0, 1, 2))
def _window_epoch(form: str, ts: float, window: int, model, velocity, data, states, starts, rate, momentum):
    """Parallel stage through free-run windows: one update per window, gradients through the window."""
    q_prev, q, tau_prev, tau, q_next = data

    def loss(params, s):
        m = model._replace(params=params)
        st = jax.tree.map(lambda a: a[s], states)
        taus = jax.lax.dynamic_slice_in_dim(tau, s, window)
        pred = posture.rollout(form, ts, m, st, q_prev[s], q[s], tau_prev[s], taus)[0]
        err = pred - jax.lax.dynamic_slice_in_dim(q_next, s, window)
        return 0.5 * jnp.mean(jnp.sum((err / posture.pose_scale(m)) ** 2, axis=-1)), jnp.sum(err**2, axis=-1)

    def body(carry, s):
        params, vel = carry
        (_, sq_err), grads = jax.value_and_grad(loss, has_aux=True)(params, s)
        params, vel = _sgd(params, vel, grads, rate, momentum)
        return (params, vel), sq_err

    (params, velocity), errors = jax.lax.scan(body, (model.params, velocity), starts)
    return params, velocity, jnp.mean(errors)


# ---------------------------------------------------------------- the identifier


@dataclass(frozen=True)
class Identifier:
    """A trained posture identifier: the model, what it was trained for, how well it does.

    Attributes
    ----------
    form : str
    model : PostureModel
        Weights, α, β and normalisation (plain arrays).
    sample_time : float
    robot : RobotParams
        The robot it was trained on; `check_robot` refuses another.
    meta : dict
        Seed, settings, training and test figures (JSON-ready).
    """

    form: str
    model: posture.PostureModel
    sample_time: float
    robot: RobotParams
    meta: dict[str, Any] = field(default_factory=dict, compare=False)

    @property
    def hidden(self) -> int:
        """Hidden units."""
        return int(self.model.alpha.shape[0])

    def initial_state(self) -> ElmanState:
        """The recurrent state before the first sample."""
        return zero_state(self.hidden)

    def check_robot(self, robot: RobotParams, sample_time: float | None = None) -> None:
        """Refuse a robot (or sample time) other than the one this identifier was trained for."""
        mine, theirs = self.robot.model_dump(), robot.model_dump()
        changed = [k for k in mine if mine[k] != theirs[k] and k != "limit_wheel_speed"]
        if changed:
            diffs = ", ".join(f"{k} {mine[k]} (trained) vs {theirs[k]}" for k in changed)
            raise IdentifierError(f"identifier was trained for another robot: {diffs}")
        if sample_time is not None and sample_time != self.sample_time:
            raise IdentifierError(f"identifier was trained for Ts = {self.sample_time} s, not {sample_time} s")

    def predict(
        self, state: ElmanState, q_prev: np.ndarray, q: np.ndarray, tau_prev: np.ndarray, taus: np.ndarray
    ) -> tuple[np.ndarray, ElmanState]:
        """Parallel-mode prediction of ``len(taus)`` poses (see `cnpc.nn.posture.rollout`)."""
        poses, state = _rollout_jit(self.form, self.sample_time, self.model, state, q_prev, q, tau_prev, taus)
        return np.asarray(poses), state

    # persistence --------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Write the identifier to one ``.npz`` file (written whole, then moved into place)."""
        target = Path(path)
        arrays = {f"params_{k}": np.asarray(v) for k, v in self.model.params._asdict().items()}
        arrays.update({k: np.asarray(v) for k, v in self.model._asdict().items() if k != "params"})
        header = {
            "version": FILE_VERSION,
            "form": self.form,
            "sample_time": self.sample_time,
            "robot": self.robot.model_dump(),
            "meta": self.meta,
        }
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = target.with_name(f".{target.name}.tmp-{os.getpid()}")
        try:
            with tmp.open("wb") as fh:
                np.savez(fh, header=np.array(json.dumps(header)), **arrays)
            tmp.replace(target)
        finally:
            tmp.unlink(missing_ok=True)
        return target

    @classmethod
    def load(cls, path: str | Path, robot: RobotParams | None = None, sample_time: float | None = None) -> Identifier:
        """Read an identifier file; refuse a corrupt one, or one trained for another robot.

        Raises
        ------
        IdentifierError
            With a one-line message naming the file and the problem.
        """
        p = Path(path)
        if not p.is_file():
            raise IdentifierError(f"{p}: no such identifier file")
        try:
            with np.load(p, allow_pickle=False) as f:
                header = json.loads(str(f["header"]))
                params = ElmanParams(*(jnp.asarray(f[f"params_{k}"]) for k in ElmanParams._fields))
                rest = {k: jnp.asarray(f[k]) for k in posture.PostureModel._fields if k != "params"}
        except (OSError, ValueError, KeyError, EOFError) as exc:
            raise IdentifierError(f"{p}: not a cnpc identifier file ({type(exc).__name__}: {exc})") from None
        except Exception as exc:  # zipfile.BadZipFile and friends
            raise IdentifierError(f"{p}: not a cnpc identifier file ({type(exc).__name__})") from None
        if header.get("version") != FILE_VERSION or header.get("form") not in posture.FORMS:
            raise IdentifierError(f"{p}: unsupported identifier file (version {header.get('version')})")
        model = posture.PostureModel(params, **rest)
        _check_shapes(p, header["form"], model)
        ident = cls(header["form"], model, float(header["sample_time"]), RobotParams(**header["robot"]), header["meta"])
        if robot is not None:
            ident.check_robot(robot, sample_time)
        return ident


def _check_shapes(path: Path, form: str, model: posture.PostureModel) -> None:
    nh, ni = model.params.VH.shape if model.params.VH.ndim == 2 else (-1, -1)
    expected = {
        "VC": (nh, nh),
        "Vb": (nh,),
        "W": (3, nh),
        "Wb": (3,),
    }
    ok = ni == posture.N_INPUTS[form] and all(getattr(model.params, k).shape == s for k, s in expected.items())
    ok = ok and model.alpha.shape == (nh,) and model.beta.shape == (nh,) and model.in_std.shape == (ni,)
    ok = ok and model.out_std.shape == (3,) and model.in_mean.shape == (ni,) and model.out_mean.shape == (3,)
    leaves = jax.tree.leaves(model)
    if not ok or not all(bool(jnp.all(jnp.isfinite(a))) for a in leaves):
        raise IdentifierError(f"{path}: corrupt identifier file (inconsistent shapes or non-finite weights)")


@partial(jax.jit, static_argnums=(0, 1))
def _rollout_jit(form, ts, model, state, q_prev, q, tau_prev, taus):
    return posture.rollout(form, ts, model, state, q_prev, q, tau_prev, taus)


@partial(jax.jit, static_argnums=(0, 1))
def online_step(
    form: str,
    ts: float,
    model: posture.PostureModel,
    state: ElmanState,
    q_prev: jnp.ndarray,
    q: jnp.ndarray,
    tau_prev: jnp.ndarray,
    tau: jnp.ndarray,
    q_next: jnp.ndarray,
    rate: float,
) -> tuple[posture.PostureModel, ElmanState, jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """One on-line update from one new measured sample (§4.4, §5.3.2), plus both Jacobians.

    Returns ``(model, state, prediction, thesis_jacobian, exact_jacobian)``:
    the model after one Appendix-D step on the pattern (q(k−1), q(k), τ(k−1),
    τ(k)) → q(k+1), the recurrent state advanced in series-parallel mode, the
    prediction it made before updating, and ∂q_m(k+1)/∂τ(k) both ways for the
    updated model at the next sample's history.
    """

    loss = partial(_one_step_pose_loss, form, ts, model)
    (_, (pred, new_state)), grads = jax.value_and_grad(loss, has_aux=True)(
        model.params, state, q_prev, q, tau_prev, tau, q_next
    )
    params = jax.tree.map(lambda p, g: p - rate * g, model.params, grads)
    model = model._replace(params=params)
    j_thesis = posture.thesis_jacobian(form, ts, model, new_state, q, q_next, tau, tau)
    j_exact = posture.exact_jacobian(form, ts, model, new_state, q, q_next, tau, tau)
    return model, new_state, pred, j_thesis, j_exact


class OnlineLearner:
    """The identifier inside the closed loop: one update per new measured sample, in NumPy.

    The same update as `online_step` (Appendix D's δ rules, with the output
    error taken through the form's pose map), written out for a network this
    small: XLA on a CPU spends about 2 µs on each of the 40 kernels the jitted
    step compiles to, NumPy about 1 µs an operation (measured: 130 µs against
    under 50).  It returns ∂q_m(k+1)/∂τ_R(k) and ∂q_m(k+1)/∂τ_L(k) by the
    thesis's formula (5.46–5.48, 5.81–5.86), which for the one-step map is the
    exact derivative (`tests/test_identify.py` checks it against autodiff and
    finite differences); the exact N-step sensitivity is `posture.rollout_jacobian`.

    Parameters
    ----------
    identifier : Identifier
        Supplies the form, Ts, α, β and the normalisation (fixed on-line).
    rate : float
        On-line learning rate.
    """

    def __init__(self, identifier: Identifier, rate: float) -> None:
        m = identifier.model
        self.form, self.ts, self.rate = identifier.form, identifier.sample_time, rate
        self.alpha, self.beta = np.asarray(m.alpha), np.asarray(m.beta)
        self.in_mean, self.in_std = np.asarray(m.in_mean), np.asarray(m.in_std)
        self.out_mean, self.out_std = np.asarray(m.out_mean), np.asarray(m.out_std)
        self.scale = np.asarray(posture.pose_scale(m))

    @staticmethod
    def pack(model: posture.PostureModel, state: ElmanState) -> tuple[ElmanParams, ElmanState]:
        """The weights and recurrent state as NumPy arrays, for `step`."""
        return ElmanParams(*(np.array(a) for a in model.params)), ElmanState(*(np.array(a) for a in state))

    def _hidden(self, p: ElmanParams, state: ElmanState, q_prev, q, tau_prev, tau):
        """Normalised inputs g, context h°(k) and hidden activations h(k) (4.3–4.6)."""
        context = self.alpha * state.context + self.beta * state.hidden
        if self.form == "thesis":
            raw = np.array([tau[0], tau[1], q[0], q[1], q[2]])
        else:
            # posture.raw_inputs written out (θ unwrapped, as in the JAX form; no helper call on
            # this path: it runs every sample and its budget is 50 µs).
            dx, dy, dth = q[0] - q_prev[0], q[1] - q_prev[1], q[2] - q_prev[2]
            heading = q_prev[2] + 0.5 * dth
            v_hat = (dx * np.cos(heading) + dy * np.sin(heading)) / self.ts
            raw = np.array([tau[0], tau[1], tau_prev[0], tau_prev[1], v_hat, dth / self.ts])
        g = (raw - self.in_mean) / self.in_std
        return g, context, np.tanh(0.5 * (p.VH @ g + p.VC @ context - p.Vb))

    def jacobian(self, p: ElmanParams, state: ElmanState, q_prev, q, tau_prev, tau) -> np.ndarray:
        """∂q_m(k+1)/∂[τ_R(k), τ_L(k)] (5.46–5.48), shape (3, 2)."""
        h = self._hidden(p, state, q_prev, q, tau_prev, tau)[2]
        raw = self.out_std[:, None] * (p.W @ (0.5 * (1.0 - h * h)[:, None] * p.VH[:, :2])) / self.in_std[:2]
        if self.form == "body":
            c, s = np.cos(q[2]), np.sin(q[2])
            raw[:2] = [c * raw[0] - s * raw[1], s * raw[0] + c * raw[1]]
        return raw

    def step(
        self, p: ElmanParams, state: ElmanState, history: np.ndarray
    ) -> tuple[ElmanParams, ElmanState, np.ndarray, np.ndarray]:
        """One update from ``history = [q(k−1), q(k), τ(k−1), τ(k), q(k+1)]`` (13,).

        Returns the new weights, the recurrent state advanced in
        series-parallel mode, the prediction of q(k+1) made before the update,
        and the Jacobian (3, 2) of the updated model at the next sample.
        """
        q_prev, q, tau_prev, tau, q_next = history[0:3], history[3:6], history[6:8], history[8:10], history[10:13]
        g, context, h = self._hidden(p, state, q_prev, q, tau_prev, tau)
        out = (p.W @ h - p.Wb) * self.out_std + self.out_mean
        if self.form == "thesis":
            pred = out
            d_raw = (pred - q_next) / self.scale**2
        else:
            c, s = np.cos(q[2]), np.sin(q[2])
            pred = np.array([q[0] + c * out[0] - s * out[1], q[1] + s * out[0] + c * out[1], q[2] + out[2]])
            e = (pred - q_next) / self.scale**2
            d_raw = np.array([c * e[0] + s * e[1], -s * e[0] + c * e[1], e[2]])  # R(θ)ᵀ on the position
        d_out = d_raw * self.out_std
        d_net = 0.5 * (1.0 - h * h) * (p.W.T @ d_out)
        r = self.rate
        new = ElmanParams(
            VH=p.VH - r * np.outer(d_net, g),
            VC=p.VC - r * np.outer(d_net, context),
            Vb=p.Vb + r * d_net,
            W=p.W - r * np.outer(d_out, h),
            Wb=p.Wb + r * d_out,
        )
        new_state = ElmanState(context, h)
        return new, new_state, pred, self.jacobian(new, new_state, q, q_next, tau, tau)


# ---------------------------------------------------------------- training


@dataclass(frozen=True)
class TrainingReport:
    """Learning curves (MSE (4.10) per epoch) and figures of one training."""

    series_curve: np.ndarray
    parallel_curve: np.ndarray
    train: dict[str, Any]
    test: dict[str, Any]
    wall_s: float

    def summary(self) -> dict[str, Any]:
        """The ``identify.json`` content."""
        return {
            "series_parallel": {"epochs": int(self.series_curve.size), "mse": _last(self.series_curve)},
            "parallel": {"epochs": int(self.parallel_curve.size), "mse": _last(self.parallel_curve)},
            "train": self.train,
            "test": self.test,
            "thesis": THESIS_MSE,
            "wall_s": self.wall_s,
        }


def _last(curve: np.ndarray) -> float | None:
    return float(curve[-1]) if curve.size else None


def _normalisation(form: str, patterns: Patterns, ts: float) -> tuple[np.ndarray, ...]:
    arrays = [jnp.asarray(a) for a in patterns.arrays()]
    inputs = jax.vmap(lambda qp, q, tp, t: posture.raw_inputs(form, qp, q, tp, t, ts))(*arrays[:4])
    targets = jax.vmap(lambda q, qn: posture.raw_target(form, q, qn))(arrays[1], arrays[4])

    def stats(x):
        x = np.asarray(x)
        std = x.std(axis=0)
        return x.mean(axis=0), np.where(std > 1e-9, std, 1.0)

    return (*stats(inputs), *stats(targets))


def initial_model(
    form: str, settings: IdentifierSettings, patterns: Patterns, ts: float, seed: int, draw: int = 0
) -> posture.PostureModel:
    """Random weights (draw number ``draw``), α and β from ``seed``, and the training data's normalisation."""
    key_w, key_a, key_b = jax.random.split(jax.random.PRNGKey(seed), 3)
    key_w = jax.random.fold_in(key_w, draw)
    nh = settings.hidden
    params = init_params(key_w, posture.N_INPUTS[form], nh, posture.N_OUTPUTS)

    def gains(value, key):
        if value is not None:
            return jnp.full(nh, value)
        return jax.random.uniform(key, (nh,), jnp.float64, 0.05, 0.95)

    in_mean, in_std, out_mean, out_std = _normalisation(form, patterns, ts)
    return posture.PostureModel(
        params, gains(settings.alpha, key_a), gains(settings.beta, key_b),
        jnp.asarray(in_mean), jnp.asarray(in_std), jnp.asarray(out_mean), jnp.asarray(out_std),
    )  # fmt: skip


def predictions(
    form: str, ts: float, model: posture.PostureModel, patterns: Patterns, window: int = 5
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
    data = tuple(jnp.asarray(a) for a in patterns.arrays())
    one_step, states = _series_pass(form, ts, model, data)
    starts = jnp.asarray(_window_starts(patterns.q.shape[0], window))
    windows = _window_predictions(form, ts, window, model, data, states, starts)
    nh = model.alpha.shape[0]
    free, _ = _rollout_jit(form, ts, model, zero_state(nh), data[0][0], data[1][0], data[2][0], data[3])
    return np.asarray(one_step), np.asarray(windows), np.asarray(free)


def _window_errors(windows: np.ndarray, patterns: Patterns) -> np.ndarray:
    """Pose errors (S, N, 3) of windowed free runs (S, N, 3) against the measured poses."""
    n = windows.shape[1]
    return windows - np.stack([patterns.q_next[s : s + n] for s in range(windows.shape[0])])


def evaluate(form: str, ts: float, model: posture.PostureModel, patterns: Patterns, window: int = 5) -> dict[str, Any]:
    """Validation figures on a data set (§4.3.5): one step, N-step windows, a whole free run.

    Returns ``mse_one_step`` (series-parallel, 4.10), ``mse_parallel`` (4.10
    pooled over free-run windows of ``window`` samples started at every
    sample from the measured history), ``mse_free_run`` (4.10 of one free run
    over the whole set, the thesis's parallel configuration), and
    ``five_step_error_m`` (``{"median", "p95"}`` of the position error at the
    window's last step).
    """
    one_step, windows, free = predictions(form, ts, model, patterns, window)
    err = _window_errors(windows, patterns)
    last = np.hypot(err[:, -1, 0], err[:, -1, 1])
    return {
        "mse_one_step": float(np.mean(np.sum((one_step - patterns.q_next) ** 2, axis=-1))),
        "mse_parallel": float(np.mean(np.sum(err**2, axis=-1))),
        "mse_free_run": float(np.mean(np.sum((free - patterns.q_next) ** 2, axis=-1))),
        f"{_count_word(window)}_step_error_m": {
            "median": float(np.median(last)),
            "p95": float(np.percentile(last, 95)),
        },
        "window": window,
        "patterns": int(patterns.q.shape[0]),
    }


def _count_word(n: int) -> str:
    words = {1: "one", 2: "two", 3: "three", 4: "four", 5: "five", 10: "ten"}
    return words.get(n, str(n))


def train(
    plant: Plant,
    settings: IdentifierSettings,
    seed: int,
    progress: Callable[[str, int, int, float], None] | None = None,
) -> tuple[Identifier, TrainingReport, dict[str, Patterns]]:
    """Excite the plant, train both stages, validate on a fresh excitation.

    Parameters
    ----------
    plant : Plant
        The robot to identify (its disturbance is part of the data).
    settings : IdentifierSettings
    seed : int
        Used when ``settings.seed`` is None.
    progress : callable, optional
        ``progress(stage, epoch, epochs, mse)`` after each epoch.

    Returns
    -------
    identifier, report, data
        ``data`` holds the ``"train"`` and ``"test"`` patterns.
    """
    start = time.perf_counter()
    seed = settings.seed if settings.seed is not None else seed
    form, ts = settings.form, plant.sample_time
    train_data = Patterns.from_excitation(excite(plant, settings.train_samples, settings.excitation, seed))
    test_data = Patterns.from_excitation(excite(plant, settings.test_samples, settings.excitation, seed + 1))
    data = tuple(jnp.asarray(a) for a in train_data.arrays())
    zeros = partial(jax.tree.map, jnp.zeros_like)
    candidates = []
    for draw in range(settings.restarts):
        model = initial_model(form, settings, train_data, ts, seed, draw)
        velocity = zeros(model.params)
        for _ in range(settings.restart_epochs if settings.restarts > 1 else 0):
            params, velocity, mse = _series_epoch(form, ts, model, velocity, data, settings.rate, settings.momentum)
            model = model._replace(params=params)
        score = float(mse) if settings.restarts > 1 else 0.0
        candidates.append((score if np.isfinite(score) else np.inf, draw))
    best_draw = min(candidates)[1]
    model = initial_model(form, settings, train_data, ts, seed, best_draw)
    velocity = zeros(model.params)

    def annealed(rate: float, epoch: int, epochs: int) -> float:
        return rate * settings.rate_decay ** (epoch / max(epochs - 1, 1))

    series_curve = []
    for epoch in range(settings.series_epochs):
        rate = annealed(settings.rate, epoch, settings.series_epochs)
        params, velocity, mse = _series_epoch(form, ts, model, velocity, data, rate, settings.momentum)
        model = model._replace(params=params)
        series_curve.append(float(mse))
        if progress:
            progress("series-parallel", epoch + 1, settings.series_epochs, series_curve[-1])
        if not np.isfinite(series_curve[-1]) or series_curve[-1] < settings.series_mse:
            break

    parallel_curve: list[float] = []
    velocity = zeros(model.params)
    starts = jnp.asarray(_window_starts(train_data.q.shape[0], settings.window))
    epochs = settings.parallel_epochs if settings.parallel != "none" else 0
    # Backtracking: an epoch that more than triples the error is undone and the rate halved
    # (measured: without it, one seed in five blows up at the first epoch and never recovers).
    best_mse, best_params, scale = np.inf, model.params, 1.0
    if epochs:
        _, windows, _ = predictions(form, ts, model, train_data, settings.window)
        best_mse = float(np.mean(np.sum(_window_errors(windows, train_data) ** 2, axis=-1)))
    for epoch in range(epochs):
        rate = scale * annealed(settings.parallel_rate, epoch, epochs)
        if settings.parallel == "thesis":
            params, velocity, mse = _thesis_parallel_epoch(form, ts, model, velocity, data, rate, settings.momentum)
        else:
            _, states = _series_pass(form, ts, model, data)
            params, velocity, mse = _window_epoch(form, ts, settings.window, model, velocity, data, states,
                                                  starts, rate, settings.momentum)  # fmt: skip
        mse = float(mse)
        parallel_curve.append(mse)
        if not np.isfinite(mse) or mse > 3.0 * best_mse:
            model, velocity, scale = model._replace(params=best_params), zeros(best_params), 0.5 * scale
        else:
            model = model._replace(params=params)
            if mse < best_mse:
                best_mse, best_params = mse, params
        if progress:
            progress("parallel", epoch + 1, epochs, mse)
        if best_mse < settings.parallel_mse:
            break
    if parallel_curve and not parallel_curve[-1] <= 1.5 * best_mse:
        model = model._replace(params=best_params)  # ended on a bad epoch: take the best one

    report_train = evaluate(form, ts, model, train_data, settings.window)
    report_test = evaluate(form, ts, model, test_data, settings.window)
    wall = time.perf_counter() - start
    report = TrainingReport(np.array(series_curve), np.array(parallel_curve), report_train, report_test, wall)
    meta = {"seed": seed, "weight_draw": best_draw, "settings": settings.model_dump(mode="json"), **report.summary()}
    ident = Identifier(form, model, ts, plant.robot, meta)
    return ident, report, {"train": train_data, "test": test_data}


# ---------------------------------------------------------------- cache and size selection


def cache_key(plant: Plant, settings: IdentifierSettings, seed: int) -> str:
    """A key that changes with anything that changes the trained identifier."""
    blob = {
        "version": FILE_VERSION,
        "robot": plant.robot.model_dump(mode="json"),
        "disturbance": plant.disturbance.model_dump(mode="json"),
        "sample_time": plant.sample_time,
        "integrator": [plant.integrator, plant.substeps],
        "settings": settings.model_dump(mode="json"),
        "seed": settings.seed if settings.seed is not None else seed,
    }
    return hashlib.sha256(json.dumps(blob, sort_keys=True).encode()).hexdigest()[:20]


def default_cache_dir() -> Path:
    """``$CNPC_CACHE_DIR``, else ``$XDG_CACHE_HOME/cnpc``, else ``~/.cache/cnpc``."""
    if "CNPC_CACHE_DIR" in os.environ:
        return Path(os.environ["CNPC_CACHE_DIR"])
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
    return base / "cnpc"


def load_or_train(
    plant: Plant,
    settings: IdentifierSettings,
    seed: int,
    cache_dir: Path | None = None,
    progress: Callable[[str, int, int, float], None] | None = None,
) -> Identifier:
    """The cached identifier for these settings, training (and caching) it on a miss.

    A corrupt cache entry is an error naming the file, never silently retrained over.
    """
    folder = (cache_dir or default_cache_dir()) / "identifiers"
    path = folder / f"{cache_key(plant, settings, seed)}.npz"
    if path.exists():
        return Identifier.load(path, plant.robot, plant.sample_time)
    ident, _, _ = train(plant, settings, seed, progress)
    ident.save(path)
    return ident


@dataclass(frozen=True)
class SizeSelection:
    """Appendix G's procedure: the sizes tried, their train/test errors, and the size picked."""

    tried: list[dict[str, float]]
    picked: int


def select_size(
    plant: Plant, settings: IdentifierSettings, seed: int, largest: int | None = None, tolerance: float = 2.0
) -> SizeSelection:
    """Appendix G: start large, remove a hidden node while the network over-learns.

    Over-learning is judged as Appendix G does, by comparing the learning-set
    and test-set errors: the test set's one-step MSE more than ``tolerance``
    times the learning set's.  Starts at ``2 J + 1`` hidden nodes (J inputs)
    and stops at the first size that generalises, or at J (§4.4's minimum).
    """
    n_in = posture.N_INPUTS[settings.form]
    size = largest or 2 * n_in + 1
    tried = []
    while True:
        trial = settings.model_copy(update={"hidden": size})
        _, report, _ = train(plant, trial, seed)
        ratio = report.test["mse_one_step"] / max(report.train["mse_one_step"], 1e-30)
        tried.append({"hidden": size, "train_mse": report.train["mse_one_step"],
                      "test_mse": report.test["mse_one_step"], "ratio": ratio})  # fmt: skip
        if ratio <= tolerance or size <= n_in:
            return SizeSelection(tried, size)
        size -= 1

"""The feedforward neural controller: the reference torques τ_ref (§5.3.1, 5.1–5.28).

Equations
---------
An MLP ``ni``-``hidden``-2 (`cnpc.nn.mlp`, 8-16-2 in the thesis) maps

    Z(k) = [q_r(k+1), q_r(k), τ_ref(k−1)]          (docs/thesis.md, D22)

normalised (poses by the reference's mean and spread, torques by
max_torque) to ``τ_ref(k) = [τ_ref1, τ_ref2]`` (right, left), N m.  Its own
previous output is fed back, so over a horizon the reference torques are a
short recursion (`sequence`).

Training (the indirect method, 5.6–5.28) is off-line on the scenario's
reference, through the predictor: the network's torques, applied to the
predictor from the reference's own history, should land the predictor on the
reference's next pose::

    E = ½ Σ_k ‖(q_m(k+1) − q_r(k+1)) / s‖²,
    q_m(k+1) = predictor(q_r(k−1), q_r(k), τ_ref(k−1), τ_ref(k))

with ``s = (position_scale, position_scale, angle_scale)``.  It starts from
the reference's inverse-dynamics torques ``B⁻¹ M [Δv_r, Δw_r]/Ts``
(3.48, 3.62, 3.63), fitted first (stage 1, through its own fed-back
recursion: a fit with the true previous torques as inputs leaves the
recursion free to run away, measured on the square: E = 6·10⁴ against 0.1
of the fit), and is then refined on E (stage 2); both stages are
Levenberg–Marquardt on the weights (the thesis uses the delta rule; LM
reaches its minimum in tens of iterations instead of thousands of epochs;
the arrays padded, with weight 0, to a multiple of `BUCKET` samples, so
references of similar lengths share one compiled training).  On-line
(5.25–5.28), one gradient step on the current sample's term of E follows
every sample, with rate ``online_rate`` (``online = "reference"``), or the
thesis's step on the error between the measured and the identified pose
(``online = "thesis"``); neither is part of the off-line training.
"""

from __future__ import annotations

import hashlib
import json
from functools import partial
from pathlib import Path
from typing import Any, Literal, NamedTuple

import numpy as np
from pydantic import Field

from cnpc import programs
from cnpc._jax import clip, jax, jit, jnp, on_device
from cnpc.control.base import robot_frame_error, speed_estimate
from cnpc.control.optimiser import levenberg_marquardt
from cnpc.identify.model import save_npz
from cnpc.nn import prng
from cnpc.nn.mlp import MlpParams, init_mlp, mlp
from cnpc.pending import made_once
from cnpc.robot import RobotParams, inverse_dynamics
from cnpc.settings import Settings

N_INPUTS = 8


class FeedforwardSettings(Settings):
    """The feedforward network (``[controller.feedforward]`` of the predictive kinds).

    Attributes
    ----------
    hidden : int
        Hidden units (16, the thesis's 8-16-2), 1 to 64.
    fit_iterations : int
        LM iterations of stage 1, the fit to the reference's inverse dynamics (60).
    indirect_iterations : int
        LM iterations of stage 2, the indirect training through the predictor (20; 0 skips it).
    online_rate : float
        η of the on-line step (5.25–5.28), one step a sample, in [0, 2)
        (0.01; 0 freezes the network).
    online : {"reference", "thesis"}
        What the on-line step learns from.  ``"reference"`` (the working default, `online_update`): the current
        sample's term of E along the reference, a normalised step.  ``"thesis"`` (`thesis_update`): the error
        between the measured pose q(k) and the identifier's q_m(k) for the torques applied, a plain gradient
        step, as §5.3.1 says the weights are updated after each sample "to minimise the error between q and q_m"
        with the chain of (5.20, 5.28).
    leak : float
        σ of the ``"reference"`` step's leakage (σ-modification): after each on-line step the weights move this
        fraction of the way back to the off-line ones, ``w ← w + σ (w₀ − w)`` (0: none, the default; in [0, 1]).
        ``pid`` defaults to 0.003 (a time constant of 333 samples): without it its on-line network, whose
        previous output is one of its inputs, drifted over a long run, its torque at one point of the lemniscate
        moving by 0.09 N m over 15 laps, and the robot then left the path (docs/thesis.md, D22a).  ``neural``
        and ``inverse-dynamics`` hold their soaks without it.  The ``"thesis"`` step is left as written.
    seed : int
        Seed of the initial weights.
    """

    hidden: int = Field(16, ge=1, le=64)
    fit_iterations: int = Field(60, ge=1, le=10_000)
    indirect_iterations: int = Field(20, ge=0, le=10_000)
    online_rate: float = Field(0.01, ge=0, lt=2)
    online: Literal["reference", "thesis"] = "reference"
    leak: float = Field(0.0, ge=0, le=1)
    seed: int = Field(0, ge=0, le=2**31 - 2)

    def offline(self) -> dict[str, int]:
        """What `train_feedforward` reads, a network's cache key's: not the on-line step's rate, rule or leak."""
        return {name: getattr(self, name) for name in ("hidden", "fit_iterations", "indirect_iterations", "seed")}


class Feedforward(NamedTuple):
    """The network and its fixed input normalisation (a pytree)."""

    params: MlpParams
    in_mean: jnp.ndarray  # (8,)
    in_std: jnp.ndarray  # (8,)


def _ravel_pytree(params: Any) -> tuple:
    """``jax.flatten_util.ravel_pytree(params)``: the weights as one vector, and the map back."""
    from jax.flatten_util import ravel_pytree

    return ravel_pytree(params)


def inputs(ff: Feedforward, q_next: Any, q: Any, tau_prev: Any) -> jnp.ndarray:
    """Z(k) normalised, ``(8,)``."""
    return (jnp.concatenate([q_next, q, tau_prev]) - ff.in_mean) / ff.in_std


def torques(ff: Feedforward, q_next: Any, q: Any, tau_prev: Any) -> jnp.ndarray:
    """τ_ref(k) ``(2,)``, N m, saturated at max_torque (so the fed-back recursion stays bounded)."""
    tmax = ff.in_std[-1]
    return clip(mlp(ff.params, inputs(ff, q_next, q, tau_prev)), -tmax, tmax)


def sequence(ff: Feedforward, poses: jnp.ndarray, tau_prev: jnp.ndarray) -> jnp.ndarray:
    """τ_ref(k … k+n−1) ``(n, 2)`` from the reference poses q_r(k … k+n) ``(n+1, 3)``, fed back."""

    def body(prev, i):
        tau = torques(ff, poses[i + 1], poses[i], prev)
        return tau, tau

    _, taus = jax.lax.scan(body, tau_prev, jnp.arange(poses.shape[0] - 1))
    return taus


def reference_torques(v: np.ndarray, w: np.ndarray, robot: RobotParams, ts: float) -> np.ndarray:
    """Wheel torques that take the reference's speeds from sample k to k+1: ``(K, 2)``, clipped to max_torque.

    `cnpc.robot.inverse_dynamics` of the reference's own change of speed (none past its end).
    """
    change = np.stack([np.diff(v, append=v[-1]), np.diff(w, append=w[-1])], axis=-1)
    return np.clip(inverse_dynamics(change, robot, ts), -robot.max_torque, robot.max_torque)


def normalisation(pose: np.ndarray, max_torque: float) -> tuple[np.ndarray, np.ndarray]:
    """Mean and spread of Z over the reference (poses ``(K, 3)``); torques scaled by max_torque."""
    mean, std = pose.mean(axis=0), pose.std(axis=0)
    std = np.where(std > 1e-9, std, 1.0)
    return np.concatenate([mean, mean, [0.0, 0.0]]), np.concatenate([std, std, [max_torque, max_torque]])


def sample_residual(
    predictor, pparams, s, ff: Feedforward, qr_prev, qr, qr_next, tau_prev, tau_id, scale, robot, ts
) -> tuple[jnp.ndarray, Any, jnp.ndarray]:
    """Sample k's term of E: pose residual ``(3,)`` and speed residual ``(2,)`` stacked, and the next recurrent state.

    The network's torque τ_ref(k) (from its previous output ``tau_prev``) is
    applied to the predictor from the reference's history; the pose it
    predicts is compared with q_r(k+1) over ``scale``, and the speeds that
    pose and torque imply at k+1 (`cnpc.control.base.speed_estimate`) with
    those the reference's own poses and inverse-dynamics torque ``tau_id``
    imply (the reference's speeds where it is smooth, speeds a robot can
    reach where it is not), over ``(scale[0], 2 scale[2])`` per second.
    Poses at the samples alone cannot see torques that alternate from sample
    to sample with the right mean speed over each (measured on the circle
    without the speed term: an RMS of v − v_r of 0.066 m/s against 0.012
    before stage 2).
    """
    tau = torques(ff, qr_next, qr, tau_prev)
    q_next, s = predictor.one_step(pparams, s, qr_prev, qr, tau_prev, tau)
    speeds = speed_estimate(qr, q_next, tau, robot, ts, jnp)
    wanted = speed_estimate(qr, qr_next, tau_id, robot, ts, jnp)
    speed_scale = jnp.stack([scale[0], 2.0 * scale[2]])
    return jnp.concatenate([(q_next - qr_next) / scale, (speeds - wanted) / speed_scale]), s, tau


def indirect_residuals(
    predictor, pparams, ff: Feedforward, track: tuple, scale: jnp.ndarray, robot: RobotParams, ts: float
) -> jnp.ndarray:
    """E's residuals along the reference (`sample_residual` at every sample), ``(5 (K − 1),)``.

    ``track = (pose (K, 3), tau_id (K, 2), weight (K,))``; the network's
    torques are its own recursion.  ``weight[k]`` is 0 for a sample whose
    next pose no robot can reach (the heading jumps at a polyline's corner,
    `Reference.corners`), 1 elsewhere: an unreachable target would bend the
    whole network toward it.
    """
    pose, targets, weight = track
    q_prev = jnp.vstack([pose[:1], pose[:-2]])

    def body(carry, k):
        s, tau_prev = carry
        res, s, tau = sample_residual(
            predictor, pparams, s, ff, q_prev[k], pose[k], pose[k + 1], tau_prev, targets[k], scale, robot, ts
        )
        return (s, tau), weight[k] * res

    init = (predictor.init_state(pparams), jnp.zeros(2))
    _, res = jax.lax.scan(body, init, jnp.arange(pose.shape[0] - 1))
    return res.ravel()


def corner_weights(samples: int, corners: tuple[int, ...]) -> np.ndarray:
    """``(K,)``: 0 at the samples that end at or leave from a heading jump, 1 elsewhere."""
    weight = np.ones(samples)
    for corner in corners:
        weight[max(corner - 1, 0) : corner + 1] = 0.0
    return weight


def repeat_last(a: np.ndarray, extra: int) -> np.ndarray:
    """``a`` ``(K, …)`` with its last row repeated ``extra`` times: `_padded`'s, `cnpc.control.track`'s and
    the Kanayama loop's padding."""
    return np.concatenate([a, np.repeat(a[-1:], extra, axis=0)])


BUCKET = 10
"""`_padded`'s lengths are multiples of this: the thesis's references (100, 130, 65 samples) train bit for bit
the networks they trained unpadded (16 moved two of them)."""
SHORTEST = 40
"""`_padded`'s least length: the short references of checks and tests (8 to 40 samples) share one training."""


def _padded(pose: np.ndarray, targets: np.ndarray, corners: tuple[int, ...]) -> tuple[np.ndarray, ...]:
    """Poses ``(K, 3)`` and torques ``(K, 2)`` repeated on to K_b, a multiple of `BUCKET` and at least
    `SHORTEST`, and the samples' weights in the two stages ``(K_b, 2)``: references of similar lengths share
    the compiled training.

    Both stages are causal (a residual at k reads samples ≤ k + 1) and weigh samples from K − 1 on by 0.

    >>> pose, weights = _padded(np.zeros((3, 3)), np.zeros((3, 2)), ())[::2]
    >>> pose.shape, weights[:3].tolist(), float(weights[2:].sum())
    ((40, 3), [[1.0, 1.0], [1.0, 1.0], [0.0, 0.0]], 0.0)
    """
    samples = pose.shape[0]
    extra = max(SHORTEST, -(-samples // BUCKET) * BUCKET) - samples
    valid = (np.arange(samples + extra) < samples - 1).astype(float)
    corner = np.concatenate([corner_weights(samples, corners), np.zeros(extra)])
    return repeat_last(pose, extra), repeat_last(targets, extra), np.stack([valid, valid * corner], axis=1)


CHUNK = 5
"""LM iterations per compiled call of the off-line training: between calls Python runs, so Ctrl-C is
honoured within a few iterations even on a long reference (one XLA call cannot be interrupted)."""


def _ravel(ff0: Feedforward) -> tuple[jnp.ndarray, Any]:
    """``ff0``'s weights as one vector and the map back to a network (`jax.flatten_util.ravel_pytree`)."""
    flat, unravel = _ravel_pytree(ff0.params)
    return flat, lambda x: ff0._replace(params=unravel(x))


def _stage_residual(stage, predictor, pparams, unflat, pose, targets, weights, scale, robot, ts):
    """Stage ``stage``'s residual function of the flat weights; ``weights`` is `_padded`'s ``(K_b, 2)``."""

    def fit(flat):
        ff = unflat(flat)
        error = (sequence(ff, pose, jnp.zeros(2)) - targets[:-1]) / ff.in_std[-1]
        return (weights[:-1, :1] * error).ravel()

    def indirect(flat):
        track = (pose, targets, weights[:, 1])
        return indirect_residuals(predictor, pparams, unflat(flat), track, scale, robot, ts)

    return fit if stage == "fit" else indirect


def _chunk(pparams, ff0, flat, damping, pose, targets, weights, scale, *, stage, predictor, robot, ts, iterations):
    """``iterations`` LM iterations of ``stage`` from ``flat``: the weights and the damping after them, and
    ½‖r‖² there and at ``flat`` (LM's own figures: no program of the cost alone is compiled)."""
    _, unflat = _ravel(ff0)
    residual = _stage_residual(stage, predictor, pparams, unflat, pose, targets, weights, scale, robot, ts)
    big = jnp.full_like(flat, 1e3)
    sol = levenberg_marquardt(residual, flat, -big, big, iterations, damping)
    return sol.p, sol.damping, sol.cost, sol.initial_cost


def _program(function: Any, args: tuple, **settings: Any) -> Any:
    """``function`` with its ``settings`` fixed, compiled for ``args`` through an exported program on disk.

    `cnpc.programs.compiled`: a new process loads the traced program instead of tracing the training again
    (``benchmarks/feedforward_training.py``: a process's first network of a thesis reference in 0.8-1.2 s,
    of which the arithmetic is 0.45-0.85 s).
    """
    bound = partial(function, **settings)
    return programs.compiled(f"feedforward {programs.describe(bound)}", lambda: jit(bound), args)


def _host_ravel(params: MlpParams) -> tuple[jnp.ndarray, Any]:
    """`_ravel`'s vector and map back, in NumPy: the same values, no eager kernels to compile in a new process."""
    leaves = [np.asarray(leaf) for leaf in params]
    ends = np.cumsum([leaf.size for leaf in leaves])

    def unravel(flat: Any) -> MlpParams:
        parts = np.split(np.asarray(flat), ends[:-1])
        return MlpParams(*(on_device(part.reshape(leaf.shape)) for part, leaf in zip(parts, leaves, strict=True)))

    return on_device(np.concatenate([leaf.ravel() for leaf in leaves])), unravel


def _train(predictor, pparams, ff0, pose, targets, weights, scale, fit_iterations, indirect_iterations, robot, ts):
    """Both stages, CHUNK iterations a compiled call: (network, fit cost, E before and after stage 2).

    The costs are LM's own, from the stage's first and last calls (a stage of no iterations is one call of
    none, which evaluates the cost alone): a program of the cost alone per stage cost a new configuration
    two compiles more, 0.8 s of its 3.3 s.
    """
    flat, unravel = _host_ravel(ff0.params)
    data = (pose, targets, weights, scale)
    costs = {}  # a stage's cost before it and after it
    for stage, iterations in (("fit", fit_iterations), ("indirect", indirect_iterations)):
        fixed = {"stage": stage, "predictor": predictor, "robot": robot, "ts": ts}
        damping = on_device(1e-2)
        sizes = [min(CHUNK, iterations - done) for done in range(0, iterations, CHUNK)] or [0]  # [0]: the cost alone
        before = None
        for n in sizes:
            args = (pparams, ff0, flat, damping, *data)
            flat, damping, cost, initial = _program(_chunk, args, **fixed, iterations=n)(*args)
            before = initial if before is None else before
        costs[stage] = before, cost
    return ff0._replace(params=unravel(flat)), costs["fit"][1], *costs["indirect"]


def train_feedforward(
    predictor: Any,
    pparams: Any,
    pose: np.ndarray,
    v: np.ndarray,
    w: np.ndarray,
    robot: RobotParams,
    ts: float,
    scale: np.ndarray,
    settings: FeedforwardSettings,
    corners: tuple[int, ...] = (),
) -> tuple[Feedforward, dict[str, float]]:
    """The off-line training of the feedforward network on one reference (see the module docstring).

    Parameters
    ----------
    predictor, pparams
        A `cnpc.control.predictor` predictor and its parameters.
    pose : numpy.ndarray, shape (K, 3)
        The reference poses; ``v``, ``w`` ``(K,)`` its speeds.
    robot : RobotParams
    ts : float
        Ts, s.
    scale : array, shape (3,)
        Pose scales s of E, m, m, rad.
    settings : FeedforwardSettings
    corners : tuple of int
        Samples where the reference's heading jumps, left out of stage 2.

    Returns
    -------
    ff : Feedforward
    report : dict
        ``fit_cost`` (stage 1), ``indirect_cost_before`` and ``indirect_cost`` (E before and after stage 2).
    """
    mean, std = normalisation(pose, robot.max_torque)
    params = init_mlp(prng.key(settings.seed), N_INPUTS, settings.hidden, 2)  # in NumPy: no program
    ff0 = Feedforward(params, on_device(mean), on_device(std))
    padded, targets, weights = _padded(pose, reference_torques(v, w, robot, ts), corners)
    data = (on_device(a) for a in (padded, targets, weights, scale))
    ff, fit_cost, before, after = _train(
        predictor, pparams, ff0, *data, settings.fit_iterations, settings.indirect_iterations, robot, ts
    )
    return ff, {"fit_cost": float(fit_cost), "indirect_cost_before": float(before), "indirect_cost": float(after)}


def online_update(predictor, pparams, s, ff: Feedforward, window: tuple, scale, robot, ts, rate) -> Feedforward:
    """One on-line step on the current sample's term of E (5.25–5.28; `sample_residual`), normalised.

    ``window = (q_r(k−1), q_r(k), q_r(k+1), τ_ref(k−1), τ_id(k), weight(k))``.
    The step is the gradient's, ``−η Jᵀ r``, divided by ``‖J‖² + 1``
    (normalised least mean squares): ‖J‖² bounds the curvature of the
    sample's term, so every η in (0, 2) is stable whatever the scales.  A
    plain gradient step is not: one N m moves a pose about 12 m in a sample
    (docs/thesis.md, *Scaled cost*), so the curvature is about 6·10⁴ and any rate
    above 3·10⁻⁵ diverges (measured: the weights overflow within 50 samples
    at 10⁻³ and within 130 at 10⁻⁵).
    """
    qr_prev, qr, qr_next, tau_prev, tau_id, weight = window
    flat, unravel = _ravel_pytree(ff.params)

    def residual(x):
        f = ff._replace(params=unravel(x))
        res = sample_residual(predictor, pparams, s, f, qr_prev, qr, qr_next, tau_prev, tau_id, scale, robot, ts)[0]
        return weight * res, weight * res

    J, r = jax.jacrev(residual, has_aux=True)(flat)  # one backward pass in the program gives J, and Jᵀ r from it
    step = (J.T @ r) / (jnp.sum(J**2) + 1.0)
    return ff._replace(params=unravel(flat - rate * step))


def thesis_update(predictor, pparams, s, ff: Feedforward, history: tuple, pose, rate) -> Feedforward:
    """The thesis's on-line step (5.20, 5.28): ``w ← w + η (∂q_m(k)/∂w)ᵀ e``, e = R(θ_m)(q(k) − q_m(k)).

    ``history = (q(k−2), q(k−1), τ(k−2), τ(k−1), q_r(k−1), q_r(k), τ_ref(k−2), τ_ref(k−1))``; ``s`` the
    identifier's recurrent state before pattern k−1.  q_m(k) is the identifier's pose for the torques
    applied, τ(k−1) = τ_ref(k−1) + τ_fb(k−1), in which τ_ref(k−1) = torques(w; q_r(k), q_r(k−1),
    τ_ref(k−2)) varies with the weights (the Jacobian (5.19) through the network, 5.16–5.28); e is the
    robot-frame error of (5.14) with the measured pose in place of the reference
    (`cnpc.control.base.robot_frame_error`, e_θ wrapped).  A plain gradient step on ½‖e‖², as the
    thesis takes it (`online_update` normalises its own).
    """
    q2, q1, tau2, tau1, qr1, qr, ref2, ref1 = history
    flat, unravel = _ravel_pytree(ff.params)

    def error(x):
        f = ff._replace(params=unravel(x))
        applied = tau1 + torques(f, qr, qr1, ref2) - ref1  # the feedback part of τ(k−1) held
        q_m, _ = predictor.one_step(pparams, s, q2, q1, tau2, applied)
        return robot_frame_error(pose, q_m, jnp)

    e, vjp = jax.vjp(error, flat)
    return ff._replace(params=unravel(flat - rate * vjp(e)[0]))


CODE = ("control", "identify", "nn", "robot.py", "_jax.py")
"""The package's code a network's training runs through (`cnpc.programs.source_digest`): part of its cache key."""


def cache_key(predictor: Any, pparams: Any, arrays: tuple[np.ndarray, ...], details: dict[str, Any]) -> str:
    """A key that changes with anything that changes `train_feedforward`'s result, the code that trains included.

    Without the code's digest, a network cached by an older release went on being used after the training
    changed, and one run of a scenario differed from another's by 1e-5 m from its first sample.
    """
    digest = hashlib.sha256(repr(predictor).encode())
    digest.update(programs.source_digest(CODE).encode())
    for leaf in [*jax.tree.leaves(pparams), *arrays]:
        digest.update(np.ascontiguousarray(np.asarray(leaf, dtype=float)).tobytes())
    digest.update(json.dumps(details, sort_keys=True, default=str).encode())
    return digest.hexdigest()[:24]


_TRAINED: dict[str, tuple[Feedforward, dict[str, float]]] = {}
_TRAINED_KEEP = 16


def trained(key: str, train: Any) -> tuple[Feedforward, dict[str, float]]:
    """``train()``'s network and report, computed once per process for each ``key`` (the 16 latest kept).

    A memo of a pure computation, in memory: a controller reset again on the same reference
    does not train again; the cache on disk is the pipeline's (`load_or_train_feedforward`).
    """
    if key not in _TRAINED:
        while len(_TRAINED) >= _TRAINED_KEEP:
            _TRAINED.pop(next(iter(_TRAINED)))
        _TRAINED[key] = train()
    return _TRAINED[key]


def load_or_train_feedforward(folder: Path, key: str, train: Any) -> tuple[Feedforward, dict[str, float]]:
    """The network cached under ``key`` in ``folder``, or ``train()``'s, then cached.

    A cache entry that cannot be read (an older format, a damaged file) is
    trained again and replaced: it is derived data, recomputed in seconds.  A
    process that misses while another trains the same network waits for it
    (`cnpc.pending.made_once`).
    """
    path = folder / f"{key}.npz"
    with made_once(path):
        cached = _load(path)
        if cached is not None:
            return cached
        ff, report = train()
        arrays = {name: np.asarray(getattr(ff.params, name)) for name in MlpParams._fields}
        arrays.update(in_mean=np.asarray(ff.in_mean), in_std=np.asarray(ff.in_std), report=np.array(json.dumps(report)))
        try:
            save_npz(path, **arrays)
        except OSError:
            pass  # a cache that cannot be written costs only the next run's training
    return ff, report


def _load(path: Path) -> tuple[Feedforward, dict[str, Any]] | None:
    """The network cached in ``path`` and its report, or None where it is absent or cannot be read."""
    if not path.is_file():
        return None
    try:  # a damaged entry of any kind (unreadable, arrays of another dtype, a report that is not JSON): None
        with np.load(path, allow_pickle=False) as f:
            arrays = {name: f[name] for name in (*MlpParams._fields, "in_mean", "in_std")}
            report = json.loads(str(f["report"]))
        if not all(np.isfinite(a).all() for a in arrays.values()):  # NumPy: eager jnp checks compile kernels
            return None
        params = MlpParams(*(on_device(arrays[name]) for name in MlpParams._fields))
        ff = Feedforward(params, on_device(arrays["in_mean"]), on_device(arrays["in_std"]))
        return ff, {**report, "cached": True}
    except Exception:
        return None

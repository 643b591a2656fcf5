"""The posture identifier's maths: its two forms, one-step map, rollout and Jacobians.

Two forms share the modified Elman cell (`cnpc.nn.elman`):

``"thesis"`` (§4.3.2, Appendix D), 5-nh-nh-3
    inputs ``G(k) = [τ_R(k), τ_L(k), x(k), y(k), θ(k)]``, output the absolute
    pose ``q_m(k+1)``.

``"body"`` (the default; docs/thesis.md, D16), 6-nh-nh-3
    inputs ``[τ_R(k), τ_L(k), τ_R(k−1), τ_L(k−1), v̂(k), ŵ(k)]`` where v̂, ŵ
    are the speeds implied by the last two poses (the mean speeds over the last
    sample: ``v̂ = (Δp · [cos θ̄, sin θ̄])/Ts`` with θ̄ the mean heading,
    ``ŵ = Δθ/Ts``); output the pose increment over the next sample in the
    robot's frame, ``[R(θ(k))ᵀ (p(k+1) − p(k)), θ(k+1) − θ(k)]``, rotated
    back into the world frame and added to q(k).  The robot's dynamics do not
    depend on where it stands or which way it faces, so this form generalises
    over the workspace; the previous torques carry what a two-pose speed
    estimate misses.

Inputs and outputs are normalised, ``(raw − mean)/std``, with the training
data's statistics, stored with the weights.  Poses are ``(3,)`` (m, m, rad,
θ unwrapped); torques ``(2,)`` N m.  The measured "history" the one-step map
needs is ``(q(k−1), q(k), τ(k−1))``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, NamedTuple

from cnpc._jax import jax, jnp
from cnpc.geometry import mean_speeds
from cnpc.nn.elman import ElmanParams, ElmanState, elman_step

N_OUTPUTS = 3


class PostureModel(NamedTuple):
    """Everything the one-step map needs, as a pytree (weights, fixed gains, normalisation)."""

    params: ElmanParams
    alpha: jnp.ndarray  # (nh,)
    beta: jnp.ndarray  # (nh,)
    in_mean: jnp.ndarray  # (ni,)
    in_std: jnp.ndarray  # (ni,)
    out_mean: jnp.ndarray  # (3,)
    out_std: jnp.ndarray  # (3,)


def pose_scale(model: PostureModel) -> jnp.ndarray:
    """Scales ``[m, m, rad]`` that make pose errors comparable in the parallel and on-line losses.

    The output normalisation is per output channel, and for the body form the
    lateral increment's spread is tiny (a robot does not slide), so pose
    errors are scaled instead by the RMS of the two position channels' spreads
    (the same for x and y, so the loss does not depend on the heading) and by
    the heading channel's.
    """
    position = jnp.sqrt(jnp.mean(model.out_std[:2] ** 2))
    return jnp.stack([position, position, model.out_std[2]])


def _rotate(theta: Any, xy: Any, xp: Any = jnp) -> Any:
    c, s = xp.cos(theta), xp.sin(theta)
    return xp.stack([c * xy[0] - s * xy[1], s * xy[0] + c * xy[1]])


@dataclass(frozen=True)
class Form(ABC):
    """What the identifier's network sees and says: its inputs, its target, how a pose follows.

    A form is chosen once (`FORMS`) and handed to every stage, which never asks
    which form it holds.  Forms are hashable, so jit-compiled functions take
    them as static arguments.  Every method works on JAX arrays (``xp=jnp``,
    the default) and, with ``xp=numpy``, on NumPy arrays.

    Attributes
    ----------
    name : str
        ``"body"`` or ``"thesis"``, as in scenario files and identifier files.
    n_inputs : int
        Length of the input vector G(k).
    """

    name: str
    n_inputs: int

    def __str__(self) -> str:
        return self.name

    @abstractmethod
    def raw_inputs(self, q_prev: Any, q: Any, tau_prev: Any, tau: Any, ts: float, xp: Any = jnp) -> Any:
        """The input vector G(k) before normalisation, ``(n_inputs,)``."""

    @abstractmethod
    def raw_target(self, q: Any, q_next: Any, xp: Any = jnp) -> Any:
        """The training target of the pattern at k before normalisation, ``(3,)``."""

    @abstractmethod
    def compose(self, q: Any, raw_out: Any, xp: Any = jnp) -> Any:
        """The predicted pose q_m(k+1) from q(k) and the denormalised output ``(3,)``.

        Every form's ``compose(q, ·)`` is a rotation and a shift of the output, and
        ``compose(q, raw_target(q, q_next)) = q_next``, so a predicted pose's squared error equals its
        output's, ``‖compose(q, o) − q_next‖² = ‖o − raw_target(q, q_next)‖²``
        (`cnpc.identify.series.series_epoch` records its MSE so).
        """

    @abstractmethod
    def output_jacobian(self, q: Any, xp: Any = jnp) -> Any:
        """∂compose/∂raw_out at q(k), ``(3, 3)``: turns output-space derivatives into pose-space ones."""


@dataclass(frozen=True)
class _ThesisForm(Form):
    """§4.3.2: G(k) = [τ_R, τ_L, x, y, θ], output the absolute pose q_m(k+1)."""

    def raw_inputs(self, q_prev: Any, q: Any, tau_prev: Any, tau: Any, ts: float, xp: Any = jnp) -> Any:
        return xp.concatenate([tau, q])

    def raw_target(self, q: Any, q_next: Any, xp: Any = jnp) -> Any:
        return q_next

    def compose(self, q: Any, raw_out: Any, xp: Any = jnp) -> Any:
        return raw_out

    def output_jacobian(self, q: Any, xp: Any = jnp) -> Any:
        return xp.eye(3)


@dataclass(frozen=True)
class _BodyForm(Form):
    """docs/thesis.md, D16: speeds in, the robot-frame pose increment out."""

    def raw_inputs(self, q_prev: Any, q: Any, tau_prev: Any, tau: Any, ts: float, xp: Any = jnp) -> Any:
        return xp.concatenate([tau, tau_prev, mean_speeds(q_prev, q, ts, xp)])

    def raw_target(self, q: Any, q_next: Any, xp: Any = jnp) -> Any:
        d = q_next - q
        return xp.concatenate([_rotate(-q[2], d[:2], xp), d[2:]])

    def compose(self, q: Any, raw_out: Any, xp: Any = jnp) -> Any:
        return xp.concatenate([q[:2] + _rotate(q[2], raw_out[:2], xp), q[2:] + raw_out[2:]])

    def output_jacobian(self, q: Any, xp: Any = jnp) -> Any:
        c, s = xp.cos(q[2]), xp.sin(q[2])
        return xp.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


BODY = _BodyForm("body", 6)
THESIS = _ThesisForm("thesis", 5)
FORMS: dict[str, Form] = {form.name: form for form in (BODY, THESIS)}


def normalised_output(
    form: Form,
    ts: float,
    model: PostureModel,
    state: ElmanState,
    q_prev: jnp.ndarray,
    q: jnp.ndarray,
    tau_prev: jnp.ndarray,
    tau: jnp.ndarray,
) -> tuple[jnp.ndarray, ElmanState, jnp.ndarray]:
    """The cell on the normalised inputs: normalised output O(k), next recurrent state, hidden net inputs."""
    return cell(model, state, form.raw_inputs(q_prev, q, tau_prev, tau, ts))


def cell(
    model: PostureModel, state: ElmanState, raw_inputs: jnp.ndarray
) -> tuple[jnp.ndarray, ElmanState, jnp.ndarray]:
    """`normalised_output` from the input vector G(k) before normalisation, ``(ni,)``."""
    g = (raw_inputs - model.in_mean) / model.in_std
    return elman_step(model.params, model.alpha, model.beta, g, state)


def step(
    form: Form,
    ts: float,
    model: PostureModel,
    state: ElmanState,
    q_prev: jnp.ndarray,
    q: jnp.ndarray,
    tau_prev: jnp.ndarray,
    tau: jnp.ndarray,
) -> tuple[jnp.ndarray, ElmanState, jnp.ndarray]:
    """One sample: q_m(k+1), the next recurrent state, and the hidden net inputs."""
    out, new_state, net = normalised_output(form, ts, model, state, q_prev, q, tau_prev, tau)
    return form.compose(q, out * model.out_std + model.out_mean), new_state, net


def rollout(
    form: Form,
    ts: float,
    model: PostureModel,
    state: ElmanState,
    q_prev: jnp.ndarray,
    q: jnp.ndarray,
    tau_prev: jnp.ndarray,
    taus: jnp.ndarray,
    unroll: int = 1,
) -> tuple[jnp.ndarray, ElmanState]:
    """Parallel-mode prediction (Fig. 4.6): q_m(k+1 … k+N) from torques ``taus`` (N, 2).

    The network's own poses are fed back; nothing is mutated.  Returns the
    predicted poses ``(N, 3)`` and the recurrent state after the last step.
    ``unroll`` steps are laid out in each pass of the compiled loop (`unrolled`
    gives the training windows' figure); the arithmetic is the same.
    """

    def body(carry, tau):
        st, qp, qc, tp = carry
        q_next, st, _ = step(form, ts, model, st, qp, qc, tp, tau)
        return (st, qc, q_next, tau), q_next

    (state, _, _, _), poses = jax.lax.scan(body, (state, q_prev, q, tau_prev), taus, unroll=unroll)
    return poses, state


UNROLL = 8
"""Samples of a recurrent pass laid out in each iteration of its compiled loop.

XLA's CPU backend pays a fixed cost for every iteration of a loop, which for a
cell 8 units wide is most of a sample's time.  Measured on the default
6000-sample set: a series-parallel pass 12.1 ms rolled, 6.1 unrolled by 4,
4.7 by 8, 7.5 by 16; a parallel-stage epoch of 5-sample windows 131–178 ms
with the window's loop rolled, 52 ms with it laid out whole.
"""


def unrolled(length: int) -> int:
    """How many of a ``length``-sample pass to lay out per loop iteration: all of a short one, else `UNROLL`."""
    return max(1, min(length, UNROLL))


def thesis_jacobian(
    form: Form,
    ts: float,
    model: PostureModel,
    state: ElmanState,
    q_prev: jnp.ndarray,
    q: jnp.ndarray,
    tau_prev: jnp.ndarray,
    tau: jnp.ndarray,
) -> jnp.ndarray:
    """∂q_m(k+1)/∂[τ_R(k), τ_L(k)] as the thesis writes it (5.19, 5.46–5.48, 5.81–5.86), shape (3, 2).

    ``∂O_k/∂G_b = Σ_j W_kj f′(net_j) VH_jb`` with ``f′ = (1 − h²)/2`` for the
    bipolar sigmoid, scaled by the stored normalisation; for the body form the
    position rows are rotated by R(θ(k)) into the world frame.  Torques are the
    first two inputs of both forms.
    """
    _, _, net = step(form, ts, model, state, q_prev, q, tau_prev, tau)
    h = jnp.tanh(0.5 * net)
    dout_dg = model.params.W @ (0.5 * (1.0 - h**2)[:, None] * model.params.VH[:, :2])  # (3, 2), normalised
    raw = model.out_std[:, None] * dout_dg / model.in_std[None, :2]
    return form.output_jacobian(q) @ raw


def exact_jacobian(
    form: Form,
    ts: float,
    model: PostureModel,
    state: ElmanState,
    q_prev: jnp.ndarray,
    q: jnp.ndarray,
    tau_prev: jnp.ndarray,
    tau: jnp.ndarray,
) -> jnp.ndarray:
    """∂q_m(k+1)/∂τ(k) by automatic differentiation through the one-step map, shape (3, 2)."""
    return jax.jacfwd(lambda t: step(form, ts, model, state, q_prev, q, tau_prev, t)[0])(tau)


def rollout_jacobian(
    form: Form,
    ts: float,
    model: PostureModel,
    state: ElmanState,
    q_prev: jnp.ndarray,
    q: jnp.ndarray,
    tau_prev: jnp.ndarray,
    taus: jnp.ndarray,
) -> jnp.ndarray:
    """The exact N-step sensitivity ∂q_m(k+i)/∂τ(k+j−1), shape (N, 3, N, 2), by autodiff.

    The thesis's N-step gradient (5.71–5.86) keeps only the blocks i = j (each
    prediction's derivative with respect to the torque just before it) and
    drops the paths through the context units and the fed-back poses
    (docs/thesis.md, D21); compare with `thesis_jacobian` along the rollout.
    """
    return jax.jacfwd(lambda t: rollout(form, ts, model, state, q_prev, q, tau_prev, t)[0])(taus)

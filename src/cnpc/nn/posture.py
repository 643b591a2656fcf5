"""The posture identifier's maths: its two forms, one-step map, rollout and Jacobians.

Two forms share the modified Elman cell (`cnpc.nn.elman`):

``"thesis"`` (§4.3.2, Appendix D), 5-nh-nh-3
    inputs ``G(k) = [τ_R(k), τ_L(k), x(k), y(k), θ(k)]``, output the absolute
    pose ``q_m(k+1)``.

``"body"`` (the default; DESIGN.md decision 10), 6-nh-nh-3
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

from typing import NamedTuple

from cnpc._jax import jax, jnp
from cnpc.nn.elman import ElmanParams, ElmanState, elman_step

FORMS = ("body", "thesis")
N_INPUTS = {"body": 6, "thesis": 5}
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


def _rotate(theta: jnp.ndarray, xy: jnp.ndarray) -> jnp.ndarray:
    c, s = jnp.cos(theta), jnp.sin(theta)
    return jnp.stack([c * xy[0] - s * xy[1], s * xy[0] + c * xy[1]])


def raw_inputs(
    form: str, q_prev: jnp.ndarray, q: jnp.ndarray, tau_prev: jnp.ndarray, tau: jnp.ndarray, ts: float
) -> jnp.ndarray:
    """The form's input vector G(k) before normalisation."""
    if form == "thesis":
        return jnp.concatenate([tau, q])
    d = q - q_prev
    heading = q_prev[2] + 0.5 * d[2]
    v_hat = (d[0] * jnp.cos(heading) + d[1] * jnp.sin(heading)) / ts
    return jnp.concatenate([tau, tau_prev, jnp.stack([v_hat, d[2] / ts])])


def raw_target(form: str, q: jnp.ndarray, q_next: jnp.ndarray) -> jnp.ndarray:
    """The form's training target for the pattern at k, before normalisation."""
    if form == "thesis":
        return q_next
    d = q_next - q
    return jnp.concatenate([_rotate(-q[2], d[:2]), d[2:]])


def compose(form: str, q: jnp.ndarray, raw_out: jnp.ndarray) -> jnp.ndarray:
    """The predicted pose q_m(k+1) from q(k) and the denormalised output."""
    if form == "thesis":
        return raw_out
    return jnp.concatenate([q[:2] + _rotate(q[2], raw_out[:2]), q[2:] + raw_out[2:]])


def normalised_output(
    form: str,
    ts: float,
    model: PostureModel,
    state: ElmanState,
    q_prev: jnp.ndarray,
    q: jnp.ndarray,
    tau_prev: jnp.ndarray,
    tau: jnp.ndarray,
) -> tuple[jnp.ndarray, ElmanState, jnp.ndarray]:
    """The cell on the normalised inputs: normalised output O(k), next recurrent state, hidden net inputs."""
    g = (raw_inputs(form, q_prev, q, tau_prev, tau, ts) - model.in_mean) / model.in_std
    return elman_step(model.params, model.alpha, model.beta, g, state)


def step(
    form: str,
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
    return compose(form, q, out * model.out_std + model.out_mean), new_state, net


def rollout(
    form: str,
    ts: float,
    model: PostureModel,
    state: ElmanState,
    q_prev: jnp.ndarray,
    q: jnp.ndarray,
    tau_prev: jnp.ndarray,
    taus: jnp.ndarray,
) -> tuple[jnp.ndarray, ElmanState]:
    """Parallel-mode prediction (Fig. 4.6): q_m(k+1 … k+N) from torques ``taus`` (N, 2).

    The network's own poses are fed back; nothing is mutated.  Returns the
    predicted poses ``(N, 3)`` and the recurrent state after the last step.
    """

    def body(carry, tau):
        st, qp, qc, tp = carry
        q_next, st, _ = step(form, ts, model, st, qp, qc, tp, tau)
        return (st, qc, q_next, tau), q_next

    (state, _, _, _), poses = jax.lax.scan(body, (state, q_prev, q, tau_prev), taus)
    return poses, state


def thesis_jacobian(
    form: str,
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
    if form == "thesis":
        return raw
    c, s = jnp.cos(q[2]), jnp.sin(q[2])
    rotation = jnp.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return rotation @ raw


def exact_jacobian(
    form: str,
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
    form: str,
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
    (DESIGN.md decision 5); compare with `thesis_jacobian` along the rollout.
    """
    return jax.jacfwd(lambda t: rollout(form, ts, model, state, q_prev, q, tau_prev, t)[0])(taus)

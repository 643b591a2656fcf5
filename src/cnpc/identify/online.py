"""On-line learning (§4.4, §5.3.2): one Appendix-D update per new measured sample, and the Jacobians.

`online_step` is the update in JAX (the reference); `OnlineLearner` is the
same update written out in NumPy for the closed loop's per-sample budget.
"""

from __future__ import annotations

from functools import partial

import numpy as np

from cnpc._jax import jax, jnp
from cnpc.identify.model import Identifier
from cnpc.identify.parallel import one_step_pose_loss
from cnpc.nn import posture
from cnpc.nn.elman import ElmanParams, ElmanState


@partial(jax.jit, static_argnums=(0, 1))
def online_step(
    form: posture.Form,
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

    loss = partial(one_step_pose_loss, form, ts, model)
    (_, (pred, new_state)), grads = jax.value_and_grad(loss, has_aux=True)(
        model.params, state, q_prev, q, tau_prev, tau, q_next
    )
    params = jax.tree.map(lambda p, g: p - rate * g, model.params, grads)
    model = model._replace(params=params)
    j_thesis = posture.thesis_jacobian(form, ts, model, new_state, q, q_next, tau, tau)
    j_exact = posture.exact_jacobian(form, ts, model, new_state, q, q_next, tau, tau)
    return model, new_state, pred, j_thesis, j_exact


class OnlineLearner:
    """The identifier inside a closed loop: one update per new measured sample, in NumPy.

    The same update as `online_step` (Appendix D's δ rules, with the output
    error taken through the form's pose map), written out for a network this
    small: XLA on a CPU spends about 2 µs on each of the 40 kernels the jitted
    step compiles to, NumPy about 1 µs an operation (measured: 130 µs against
    under 50).  It returns ∂q_m(k+1)/∂τ_R(k) and ∂q_m(k+1)/∂τ_L(k) by the
    thesis's formula (5.46–5.48, 5.81–5.86), which for the one-step map is the
    exact derivative (`tests/test_identify.py` checks it against autodiff and
    finite differences); the exact N-step sensitivity is `posture.rollout_jacobian`.
    The predictive controllers adapt their identifier with the JAX update
    (`cnpc.control.predictor.IdentifierPredictor.learn`) inside their
    jit-compiled step, where it costs no dispatch of its own.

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
        g = (self.form.raw_inputs(q_prev, q, tau_prev, tau, self.ts, np) - self.in_mean) / self.in_std
        return g, context, np.tanh(0.5 * (p.VH @ g + p.VC @ context - p.Vb))

    def jacobian(self, p: ElmanParams, state: ElmanState, q_prev, q, tau_prev, tau) -> np.ndarray:
        """∂q_m(k+1)/∂[τ_R(k), τ_L(k)] (5.46–5.48), shape (3, 2)."""
        h = self._hidden(p, state, q_prev, q, tau_prev, tau)[2]
        raw = self.out_std[:, None] * (p.W @ (0.5 * (1.0 - h * h)[:, None] * p.VH[:, :2])) / self.in_std[:2]
        return self.form.output_jacobian(q, np) @ raw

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
        pred = self.form.compose(q, out, np)
        # The output error pulled back through the pose map: (∂compose/∂out)ᵀ (pred − q(k+1)) / scale².
        d_raw = self.form.output_jacobian(q, np).T @ ((pred - q_next) / self.scale**2)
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

"""How far the thesis's N-step gradient (5.71–5.86) is from the exact N-step sensitivity.

For the default identifier, over free-run windows of N = 5 samples started at
every 10th test sample, compare the exact Jacobian ∂q_m(k+i)/∂τ(k+j−1) (autodiff
through the rollout) with the thesis's, which keeps only the blocks i = j.
Prints the median relative size of what the thesis drops, and the median
cosine between the two gradients of a pose error along the window.  Run::

    python benchmarks/jacobian_gap.py
"""

from __future__ import annotations

import numpy as np

from cnpc._jax import jnp, use_float64
from cnpc.identify import IdentifierSettings, train
from cnpc.nn import posture
from cnpc.robot import Disturbance, Plant, RobotParams

use_float64()  # the script calls cnpc's internals directly (`cnpc._jax`)


def main() -> None:
    plant = Plant(RobotParams(), Disturbance(), 0.5)
    ident, _, data = train(plant, IdentifierSettings(), 0)
    test = data["test"]
    n = 5
    dropped, cosines = [], []
    rng = np.random.default_rng(0)
    for s in range(1, test.q.shape[0] - n, 10):
        taus = jnp.asarray(test.tau[s : s + n])
        args = (ident.form, ident.sample_time, ident.model, ident.initial_state(), test.q_prev[s], test.q[s],
                test.tau_prev[s], taus)  # fmt: skip
        full = np.asarray(posture.rollout_jacobian(*args))  # (N, 3, N, 2)
        diag = np.zeros_like(full)
        for i in range(n):
            diag[i, :, i, :] = full[i, :, i, :]
        dropped.append(np.linalg.norm(full - diag) / np.linalg.norm(full))
        e = rng.normal(size=(n, 3))  # a pose-error direction, as ∂J/∂q_m would give
        g_full = np.einsum("ia,iajb->jb", e, full).ravel()
        g_diag = np.einsum("ia,iajb->jb", e, diag).ravel()
        cosines.append(g_full @ g_diag / (np.linalg.norm(g_full) * np.linalg.norm(g_diag)))
    print(f"windows: {len(dropped)}; N = {n}")
    print(f"relative size of the dropped terms ‖J − J_thesis‖/‖J‖: median {np.median(dropped):.3f}, "
          f"p95 {np.percentile(dropped, 95):.3f}")  # fmt: skip
    print(f"cosine between exact and thesis gradients: median {np.median(cosines):.3f}, "
          f"p5 {np.percentile(cosines, 5):.3f}")  # fmt: skip


if __name__ == "__main__":
    main()

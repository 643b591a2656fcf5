"""The peer a user would pick instead: exact-model nonlinear MPC, CasADi + IPOPT (``kind = "nmpc"``).

Formulation
-----------
Multiple shooting over N samples (``horizon``) of the plant's own equations
(3.8–3.10, 3.62, 3.63; `cnpc.robot.state_derivative`), discretised by RK4
(`cnpc.robot.rk4_substep`) with ``substeps`` steps a sample and the torques
held over a sample.  Decision variables: the state ``X_j = [x, y, θ, v, ω]`` at
nodes j = 0 … N and the torques ``U_j = [τ_R, τ_L]`` over intervals
j = 0 … N−1.  The problem solved at sample k::

    min  Σ_{j=1..N} e_jᵀ Q e_j + Σ_{j=0..N−1} U_jᵀ R U_j,    e_j = q_r(k+j) − [x_j, y_j, θ_j]
    s.t. X_0 = x̂(k),   X_{j+1} = F(X_j, U_j, t_k + j Ts),   |U_j| ≤ max_torque,
         and, with the speed bound, |v_j ± (L/2) ω_j| ≤ max_speed for j = 1 … N

in the world frame, the reference heading shifted by the multiple of 2π
nearest the robot's heading.  x̂(k) is the measured pose with the speeds
estimated from the pose history as every controller here sees them
(`cnpc.control.base.speed_estimate`).  The model knows the robot's
parameters but not the disturbance, unless ``model_disturbance`` gives it the
known τ_d(t).  IPOPT solves it through ``casadi.nlpsol``, built once per
controller (not per sample), warm-started from the previous solution shifted
by one step; the first torque pair is applied (a failed solve applies its
returned iterate, clipped).

Units: Q in 1/m², 1/m², 1/rad²; R in 1/(N m)² per wheel.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from types import SimpleNamespace
from typing import TYPE_CHECKING, Annotated, Any, Literal

import numpy as np
from pydantic import Field

from cnpc.control.base import Diagnostics, speed_estimate
from cnpc.robot import Disturbance, RobotParams, rk4_substep, state_derivative
from cnpc.settings import Settings
from cnpc.trajectory import Reference

if TYPE_CHECKING:
    import casadi as ca

Weight = Annotated[float, Field(ge=0, le=1e6)]


def _casadi() -> Any:
    """CasADi, imported where the NMPC peer builds its problem: at the module's import it cost every command 74 ms."""
    import casadi

    return casadi


NX, NU = 5, 2


class NmpcSettings(Settings):
    """Settings of the NMPC peer (``[controller]`` with ``kind = "nmpc"``).

    Attributes
    ----------
    horizon : int
        N, samples predicted (5; 1 to 50).
    substeps : int
        RK4 steps per sample in the model (1; 1 to 50).
    q : tuple of float
        Diagonal of Q for (x, y, θ), 1/m², 1/m², 1/rad² (10, 10, 0.1).
    r : tuple of float
        Diagonal of R for (τ_R, τ_L), 1/(N m)² (10, 10).  Each weight in [0, 10⁶].
    speed_bound : bool, optional
        Bound each wheel's predicted speed at max_speed; default: on exactly
        when ``robot.limit_wheel_speed`` is.
    model_disturbance : bool
        Give the model the known disturbance τ_d(t) (off: the controller does
        not know it, like every other controller here).
    max_iterations : int
        IPOPT's iteration limit per sample (100).
    tolerance : float
        IPOPT's convergence tolerance (1e-8).
    """

    kind: Literal["nmpc"] = "nmpc"
    horizon: int = Field(5, ge=1, le=50)
    substeps: int = Field(1, ge=1, le=50)
    q: tuple[Weight, ...] = Field((10.0, 10.0, 0.1), min_length=3, max_length=3)
    r: tuple[Weight, ...] = Field((10.0, 10.0), min_length=2, max_length=2)
    speed_bound: bool | None = None
    model_disturbance: bool = False
    max_iterations: int = Field(100, ge=1, le=10_000)
    tolerance: float = Field(1e-8, ge=1e-14, le=1)


def model_step(robot: RobotParams, disturbance: Disturbance, sample_time: float, substeps: int) -> ca.Function:
    """The discretised model ``F(x, u, t) -> x⁺`` over one sample, as a CasADi function.

    RK4 with ``substeps`` steps of Ts / substeps on `cnpc.robot.state_derivative`,
    the same arithmetic as the plant's (`cnpc.robot.make_step`) without the
    wheel-speed projection.
    """
    ca = _casadi()
    x, u, t = ca.SX.sym("x", NX), ca.SX.sym("u", NU), ca.SX.sym("t")
    h = sample_time / substeps
    xp = SimpleNamespace(cos=ca.cos, sin=ca.sin, stack=lambda items: ca.vertcat(*items))

    def derivative(s: Any, tau: Any, ti: Any) -> Any:
        return state_derivative(s, tau, ti, robot, disturbance, xp)

    state = x
    for i in range(substeps):
        state = rk4_substep(derivative, state, u, t + i * h, h)
    return ca.Function("F", [x, u, t], [state])


@dataclass(frozen=True)
class NmpcState:
    """Memory of the NMPC controller between samples."""

    reference: Reference
    last_pose: np.ndarray  # (3,) pose at k−1, or the initial pose
    last_torques: np.ndarray  # (2,) torques applied over [k−1, k)
    started: bool
    warm: np.ndarray | None  # the previous solution, shifted by one step (decision vector)


class NmpcController:
    """Exact-model NMPC with IPOPT; see the module docstring.

    Parameters
    ----------
    settings : NmpcSettings
    robot : RobotParams
    sample_time : float
        Ts, s.
    disturbance : Disturbance, optional
        The plant's disturbance, used by the model only with ``model_disturbance``.

    Examples
    --------
    >>> from cnpc.trajectory import circle
    >>> ctrl = NmpcController(NmpcSettings(), RobotParams(), 0.5)
    >>> ref = circle(samples=10)
    >>> state = ctrl.reset(ref, ref.pose[0])
    >>> state, tau, info = ctrl.step(state, ref.pose[0], 0)
    >>> bool(np.all(np.abs(tau) <= 0.236)), float(info.solver_success)
    (True, 1.0)
    """

    name = "nmpc"
    needs_disturbance = True  # the registry hands it the plant's disturbance (used with model_disturbance)

    def __init__(
        self, settings: NmpcSettings, robot: RobotParams, sample_time: float, disturbance: Disturbance | None = None
    ) -> None:
        self.settings = settings
        self.robot = robot
        self.sample_time = sample_time
        model_disturbance = disturbance if (settings.model_disturbance and disturbance) else Disturbance(amplitude=0.0)
        self.speed_bound = robot.limit_wheel_speed if settings.speed_bound is None else settings.speed_bound
        self._solver, self._lbx, self._ubx, self._lbg, self._ubg = self._build(model_disturbance)

    # ------------------------------------------------------------------ the problem, built once
    def _build(self, disturbance: Disturbance) -> tuple:
        s, robot, n = self.settings, self.robot, self.settings.horizon
        step = model_step(robot, disturbance, self.sample_time, s.substeps)
        ca = _casadi()
        X = ca.SX.sym("X", NX, n + 1)
        U = ca.SX.sym("U", NU, n)
        x0 = ca.SX.sym("x0", NX)
        refs = ca.SX.sym("refs", 3, n)  # q_r(k+1 … k+N), heading already shifted
        t0 = ca.SX.sym("t0")
        Q, R = ca.diag(ca.DM(s.q)), ca.diag(ca.DM(s.r))
        cost, constraints = 0, [X[:, 0] - x0]
        for j in range(n):
            constraints.append(X[:, j + 1] - step(X[:, j], U[:, j], t0 + j * self.sample_time))
            e = refs[:, j] - X[:3, j + 1]
            cost += ca.mtimes([e.T, Q, e]) + ca.mtimes([U[:, j].T, R, U[:, j]])
        lbg = [0.0] * (NX * (n + 1))
        ubg = [0.0] * (NX * (n + 1))
        if self.speed_bound:
            half = 0.5 * robot.wheel_base
            for j in range(1, n + 1):
                constraints += [X[3, j] + half * X[4, j], X[3, j] - half * X[4, j]]
                lbg += [-robot.max_speed] * 2
                ubg += [robot.max_speed] * 2
        w = ca.vertcat(ca.reshape(X, -1, 1), ca.reshape(U, -1, 1))
        nlp = {"x": w, "p": ca.vertcat(x0, ca.reshape(refs, -1, 1), t0), "f": cost, "g": ca.vertcat(*constraints)}
        options = {
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "print_time": False,
            "ipopt.max_iter": s.max_iterations,
            "ipopt.tol": s.tolerance,
            "error_on_fail": False,
        }
        solver = ca.nlpsol("nmpc", "ipopt", nlp, options)
        lbx = np.full(w.shape[0], -np.inf)
        ubx = np.full(w.shape[0], np.inf)
        lbx[NX * (n + 1) :] = -robot.max_torque
        ubx[NX * (n + 1) :] = robot.max_torque
        return solver, lbx, ubx, np.array(lbg), np.array(ubg)

    # ------------------------------------------------------------------ the contract
    def reset(self, reference: Reference, initial_pose: np.ndarray) -> NmpcState:
        """Start on ``reference``; the robot is at rest at ``initial_pose``."""
        return NmpcState(reference, np.asarray(initial_pose, dtype=float), np.zeros(2), False, None)

    def _references(self, reference: Reference, k: int, heading: float) -> np.ndarray:
        """q_r(k+1 … k+N), (3, N), the headings shifted by the multiple of 2π nearest ``heading``."""
        ahead = reference.window(k, self.settings.horizon)[1:]
        refs = reference.pose[ahead].T.copy()
        refs[2] -= 2.0 * np.pi * np.round((reference.pose[k, 2] - heading) / (2.0 * np.pi))
        return refs

    def step(self, state: NmpcState, pose: np.ndarray, k: int) -> tuple[NmpcState, np.ndarray, Diagnostics]:
        """Solve the problem at sample k from the measured pose q(k); apply the first torque pair."""
        pose = np.asarray(pose, dtype=float)
        n = self.settings.horizon
        speeds = (
            speed_estimate(state.last_pose, pose, state.last_torques, self.robot, self.sample_time)
            if state.started
            else np.zeros(2)
        )
        x0 = np.concatenate([pose, speeds])
        refs = self._references(state.reference, k, pose[2])
        if state.warm is None:
            warm = np.concatenate([np.tile(x0, n + 1), np.zeros(NU * n)])
        else:
            warm = state.warm.copy()
            warm[:NX] = x0
        start = time.perf_counter()
        solution = self._solver(
            x0=warm,
            p=np.concatenate([x0, refs.T.ravel(), [k * self.sample_time]]),
            lbx=self._lbx,
            ubx=self._ubx,
            lbg=self._lbg,
            ubg=self._ubg,
        )
        solve_s = time.perf_counter() - start
        stats = self._solver.stats()
        w = np.asarray(solution["x"]).ravel()
        torques = np.clip(w[NX * (n + 1) : NX * (n + 1) + NU], -self.robot.max_torque, self.robot.max_torque)
        info = Diagnostics.of({
            "solver_success": float(bool(stats.get("success", False))),
            "solver_iterations": float(stats.get("iter_count", 0)),
            "solve_ms": solve_s * 1e3,
            "v_estimate": speeds[0],
            "w_estimate": speeds[1],
            "predicted_x": w[NX * n],
            "predicted_y": w[NX * n + 1],
            "predicted_theta": w[NX * n + 2],
        })  # fmt: skip
        return NmpcState(state.reference, pose, torques, True, _shifted(w, n)), torques, info


def _shifted(w: np.ndarray, n: int) -> np.ndarray:
    """The solution moved one step on: X_1 … X_N, X_N and U_1 … U_{N−1}, U_{N−1}."""
    X = w[: NX * (n + 1)].reshape(n + 1, NX)
    U = w[NX * (n + 1) :].reshape(n, NU)
    X = np.vstack([X[1:], X[-1:]])
    U = np.vstack([U[1:], U[-1:]])
    return np.concatenate([X.ravel(), U.ravel()])

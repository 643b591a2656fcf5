"""The differential-drive plant of chapter 3: kinematics, dynamics, disturbance.

State and units
---------------
The plant state is a ``(5,)`` array ``[x, y, θ, v, ω]``: the pose of the
axle's midpoint *c* in the world frame (m, m, rad) and the body speeds (m/s,
rad/s).  Torques are ``(2,)`` arrays ``[τ_R, τ_L]`` in N m, right wheel first
(docs/thesis.md, D1), held constant over one sample.

Equations
---------
Kinematics (3.8–3.10, 3.23–3.26)::

    ẋ = v cos θ,   ẏ = v sin θ,   θ̇ = ω

Wheel speeds (3.6, 3.7), with ω counter-clockwise positive::

    v = (v_R + v_L) / 2,   ω = (v_R − v_L) / L

Dynamics (3.44–3.63), with the body torques of (3.48)::

    τ_I = (τ_R + τ_L) / r,   τ_a = (L / 2r)(τ_R − τ_L)
    v̇ = τ_I / M + τ_d(t),    ω̇ = τ_a / I + τ_d(t),    τ_d(t) = A sin(f t)

The thesis writes ω = (v_L − v_R)/L and τ_a = (L/2r)(τ_L − τ_R): the same
robot with its wheel labels mirrored.  We use the physical convention, in which
a larger right-wheel torque turns the robot to the left (counter-clockwise).

Because the velocity of *c* is always along the heading, the nonholonomic
constraint (3.27) ``−ẋ sin θ + ẏ cos θ = 0`` holds by construction.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal, NamedTuple

import numpy as np
from pydantic import Field

from cnpc._jax import float64, jax, jit, jnp
from cnpc.errors import PlantError
from cnpc.settings import Settings

Integrator = Literal["rk4", "euler"]


class RobotParams(Settings):
    """Physical parameters of the robot (Table 7.1, Boe-Bot defaults).

    Attributes
    ----------
    mass : float
        M, kg (Table 7.1: 0.65).
    inertia : float
        I about the vertical axis through *c*, kg m² (Table 7.1: 0.36, kept as
        printed although a robot this size has about 1e-3; docs/thesis.md, D10).
    wheel_base : float
        L, distance between the wheels, m (0.105).
    wheel_radius : float
        r, m (0.033, including the o-ring).
    length, width : float
        Footprint of the cart along and across its heading, m (0.12 × 0.14 as
        §6.3.1 uses them), centred on *c*; used for collisions and plots.
    max_torque : float
        Saturation of each wheel's torque, N m (0.236).
    max_speed : float
        Top speed of each wheel, m/s (0.165: 48 RPM of the Boe-Bot servos).
    limit_wheel_speed : bool
        Saturate each wheel's speed at ``max_speed`` as the real servos do.
        Off by default, as in the thesis's simulations.

    Bounds: each quantity lies within what a wheeled robot can be, so that a
    scenario cannot ask the integrator for meaningless magnitudes: mass
    1 g–1 t, inertia 10⁻⁶–10³ kg m², lengths 1 mm–10 m, max_torque
    10⁻⁶–10³ N m, max_speed 0.1 mm/s–100 m/s.
    """

    mass: float = Field(0.65, ge=1e-3, le=1e3, description="robot mass M, kg")
    inertia: float = Field(0.36, ge=1e-6, le=1e3, description="moment of inertia I, kg m^2")
    wheel_base: float = Field(0.105, ge=1e-3, le=10, description="distance between the wheels L, m")
    wheel_radius: float = Field(0.033, ge=1e-3, le=10, description="wheel radius r, m")
    length: float = Field(0.12, ge=1e-3, le=10, description="footprint length along the heading, m")
    width: float = Field(0.14, ge=1e-3, le=10, description="footprint width across the heading, m")
    max_torque: float = Field(0.236, ge=1e-6, le=1e3, description="torque limit of each wheel, N m")
    max_speed: float = Field(0.165, ge=1e-4, le=100, description="speed limit of each wheel, m/s")
    limit_wheel_speed: bool = Field(False, description="saturate wheel speeds at max_speed")


class Disturbance(Settings):
    """The bounded disturbance τ_d(t) = amplitude · sin(frequency · t) of §5.4.1.

    It is added to both accelerations (3.62, 3.63).  ``amplitude = 0`` turns
    it off.

    Attributes
    ----------
    amplitude : float
        A, in the units of an acceleration (m/s² and rad/s²); 0.01.
    frequency : float
        f, rad/s; 2.0.

    Bounds: 0 ≤ A ≤ 100, |f| ≤ 1000 rad/s.
    """

    amplitude: float = Field(0.01, ge=0, le=100, description="amplitude A of A sin(f t)")
    frequency: float = Field(2.0, ge=-1e3, le=1e3, description="angular frequency f of A sin(f t), rad/s")

    def __call__(self, t: float | np.ndarray) -> np.ndarray:
        """τ_d at time(s) ``t`` (s)."""
        return self.amplitude * np.sin(self.frequency * np.asarray(t, dtype=float))


def wheel_speeds(speeds: np.ndarray, wheel_base: float, xp: Any = np) -> np.ndarray:
    """Wheel speeds ``[v_R, v_L]`` (m/s) from body speeds ``[..., v, ω]`` (3.6, 3.7), NumPy or ``xp``.

    Parameters
    ----------
    speeds : array_like, shape (..., 2)
        Linear speed v (m/s) and angular speed ω (rad/s).
    wheel_base : float
        L, m.

    Returns
    -------
    numpy.ndarray, shape (..., 2)

    Examples
    --------
    >>> wheel_speeds(np.array([0.1, 1.0]), 0.1)
    array([0.15, 0.05])
    """
    s = xp.asarray(speeds, dtype=float)
    half = 0.5 * wheel_base * s[..., 1]
    return xp.stack([s[..., 0] + half, s[..., 0] - half], axis=-1)


def body_speeds(wheels: np.ndarray, wheel_base: float, xp: Any = np) -> np.ndarray:
    """Body speeds ``[v, ω]`` from wheel speeds ``[v_R, v_L]`` (3.6, 3.7); inverse of `wheel_speeds`."""
    w = xp.asarray(wheels, dtype=float)
    return xp.stack([0.5 * (w[..., 0] + w[..., 1]), (w[..., 0] - w[..., 1]) / wheel_base], axis=-1)


def _split(tau_r: Any, tau_l: Any, robot: Any) -> tuple[Any, Any]:
    """(3.48) on the two wheels' torques, any array type (NumPy, JAX, CasADi): ``(τ_I, τ_a)``."""
    r, half_l = robot.wheel_radius, 0.5 * robot.wheel_base
    return (tau_r + tau_l) / r, half_l / r * (tau_r - tau_l)


def body_torques(torques: np.ndarray, robot: RobotParams, xp: Any = np) -> np.ndarray:
    """Linear and angular torques ``[τ_I, τ_a]`` from ``[τ_R, τ_L]`` (3.48), NumPy or ``xp``.

    ``τ_I = (τ_R + τ_L)/r`` (N) and ``τ_a = (L/2r)(τ_R − τ_L)`` (N m), the
    latter with our counter-clockwise sign (see the module docstring).
    Shapes ``(..., 2) -> (..., 2)``.
    """
    t = xp.asarray(torques, dtype=float)
    return xp.stack(_split(t[..., 0], t[..., 1], robot), axis=-1)


def accelerations(tau_r: Any, tau_l: Any, robot: Any) -> tuple[Any, Any]:
    """``(v̇, ω̇)`` that held wheel torques give the robot without the disturbance (3.62, 3.63).

    ``v̇ = τ_I / M``, ``ω̇ = τ_a / I`` with (3.48)'s body torques; any array
    type (the plant's derivative reads CasADi symbols through it too).  The
    one statement of the forward dynamics: the plant (`state_derivative`),
    the controllers' speed estimate and the speed governor use it.
    """
    tau_i, tau_a = _split(tau_r, tau_l, robot)
    return tau_i / robot.mass, tau_a / robot.inertia


def inverse_dynamics(change: Any, robot: RobotParams, sample_time: float, xp: Any = np) -> Any:
    """Wheel torques that change the body speeds by ``change = [Δv, Δω]`` over one sample, unclipped.

    The inverse of `accelerations` for torques held over Ts: ``τ_I = M Δv / Ts``,
    ``τ_a = I Δω / Ts``, then (3.48) inverted (`wheel_torques`); the sampled
    form of (5.207) with τ_d unknown.  The one statement of it: the comparator's
    torque stage, the inverse-dynamic methodology, the speed governor, the
    reference's torques and the identifier's excitation use it.  Shapes
    ``(..., 2) -> (..., 2)``, NumPy or ``xp``.

    Examples
    --------
    >>> robot = RobotParams()
    >>> tau = inverse_dynamics(np.array([0.01, 0.0]), robot, 0.5)
    >>> np.allclose(tau, 0.5 * robot.wheel_radius * robot.mass * 0.01 / 0.5)
    True
    """
    c = xp.asarray(change, dtype=float)
    body = xp.stack([robot.mass * c[..., 0], robot.inertia * c[..., 1]], axis=-1) / sample_time
    return wheel_torques(body, robot, xp)


def wheel_torques(body: np.ndarray, robot: RobotParams, xp: Any = np) -> np.ndarray:
    """Wheel torques ``[τ_R, τ_L]`` from ``[τ_I, τ_a]``; the inverse of `body_torques` (NumPy or ``xp``)."""
    b = xp.asarray(body, dtype=float)
    r, half_l = robot.wheel_radius, 0.5 * robot.wheel_base
    common = 0.5 * r * b[..., 0]
    differential = 0.5 * r / half_l * b[..., 1]
    return xp.stack([common + differential, common - differential], axis=-1)


def state_derivative(
    state: jnp.ndarray,
    torques: jnp.ndarray,
    t: float,
    robot: RobotParams,
    disturbance: Disturbance,
    xp: Any = jnp,
) -> jnp.ndarray:
    """Time derivative of the plant state (3.8–3.10 with 3.62, 3.63).

    The one statement of the dynamics: the plant integrates it in JAX, and
    the NMPC peer (`cnpc.control.nmpc`) builds its model from it in CasADi by
    passing ``xp``, any namespace with ``cos``, ``sin`` and ``stack``.

    Parameters
    ----------
    state : array, shape (5,)
        ``[x, y, θ, v, ω]``.
    torques : array, shape (2,)
        ``[τ_R, τ_L]``, N m.
    t : float
        Time, s (the disturbance depends on it).
    robot, disturbance
        Parameters.

    Returns
    -------
    array, shape (5,)
        ``[ẋ, ẏ, θ̇, v̇, ω̇]``.
    """
    theta, v, w = state[2], state[3], state[4]
    accel_v, accel_w = accelerations(torques[0], torques[1], robot)
    d = disturbance.amplitude * xp.sin(disturbance.frequency * t)
    return xp.stack([v * xp.cos(theta), v * xp.sin(theta), w, accel_v + d, accel_w + d])


def rk4_substep(derivative: Callable[[Any, Any, Any], Any], state: Any, torques: Any, t: Any, h: float) -> Any:
    """One classical Runge–Kutta step of length ``h`` with the torques held (JAX, NumPy or CasADi arrays)."""
    k1 = derivative(state, torques, t)
    k2 = derivative(state + 0.5 * h * k1, torques, t + 0.5 * h)
    k3 = derivative(state + 0.5 * h * k2, torques, t + 0.5 * h)
    k4 = derivative(state + h * k3, torques, t + h)
    return state + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def _saturate_wheels(state: jnp.ndarray, robot: RobotParams) -> jnp.ndarray:
    """Clip each wheel's speed to ±max_speed (the servo limit), keeping the pose."""
    half = 0.5 * robot.wheel_base * state[4]
    v_r = jnp.clip(state[3] + half, -robot.max_speed, robot.max_speed)
    v_l = jnp.clip(state[3] - half, -robot.max_speed, robot.max_speed)
    return state.at[3].set(0.5 * (v_r + v_l)).at[4].set((v_r - v_l) / robot.wheel_base)


@functools.lru_cache(maxsize=64)
def make_step(
    robot: RobotParams,
    disturbance: Disturbance,
    sample_time: float,
    integrator: Integrator = "rk4",
    substeps: int = 20,
) -> Callable[[jnp.ndarray, jnp.ndarray, float], jnp.ndarray]:
    """Build the pure one-sample plant map ``(state, torques, t) -> state``.

    The torques are held over ``[t, t + sample_time)`` (zero-order hold).

    Parameters
    ----------
    robot, disturbance
        Parameters of the plant.
    sample_time : float
        Ts, s (0.5 in the thesis).
    integrator : {"rk4", "euler"}
        ``"rk4"``: classical Runge–Kutta sub-steps.  ``"euler"``: the thesis's
        form (3.20–3.22), speeds first, then the heading, then the position
        with the new heading and speed (semi-implicit Euler).  The thesis
        gives the kinematic update (3.20–3.22) but not how V(k) follows from
        the torques; this form takes the speeds by an Euler step of (3.62,
        3.63), our reading, not a form the thesis spells out.
    substeps : int
        Integration steps per sample.

    Returns
    -------
    callable
        A jit-compiled JAX function, pure and differentiable.  Built once per
        distinct set of arguments (all hashable settings), so repeated runs
        of one scenario compile the plant once.

    Notes
    -----
    With ``robot.limit_wheel_speed`` the wheel speeds are clipped to
    ±max_speed after every sub-step, a projection that models the servo's
    speed limit to within one sub-step.
    """
    return jit(plant_map(robot, disturbance, sample_time, integrator, substeps, robot.limit_wheel_speed))


class PlantParams(NamedTuple):
    """The plant's numbers as JAX values, for a batch of plants that differ in them (`parametric_step`).

    It reads as both the ``robot`` and the ``disturbance`` of `state_derivative` and `_saturate_wheels`
    (the same attribute names), so the batch's plant is the same code as `make_step`'s.
    """

    mass: Any
    inertia: Any
    wheel_base: Any
    wheel_radius: Any
    max_speed: Any
    amplitude: Any
    frequency: Any

    @classmethod
    def of(cls, robot: RobotParams, disturbance: Disturbance) -> PlantParams:
        """The numbers of ``robot`` and ``disturbance``."""
        return cls(robot.mass, robot.inertia, robot.wheel_base, robot.wheel_radius, robot.max_speed,
                   disturbance.amplitude, disturbance.frequency)  # fmt: skip


def plant_map(
    robot: Any, disturbance: Any, sample_time: float, integrator: Integrator, substeps: int, limit: bool
) -> Callable[[jnp.ndarray, jnp.ndarray, float], jnp.ndarray]:
    """The one-sample map of `make_step`, not compiled, for ``robot`` and ``disturbance`` given as settings
    (their numbers folded into the program) or as a `PlantParams` of traced values."""
    h = sample_time / substeps

    def rk4(state: jnp.ndarray, torques: jnp.ndarray, t: float) -> jnp.ndarray:
        return rk4_substep(lambda s, u, ti: state_derivative(s, u, ti, robot, disturbance), state, torques, t, h)

    def euler(state: jnp.ndarray, torques: jnp.ndarray, t: float) -> jnp.ndarray:
        rate = state_derivative(state, torques, t, robot, disturbance)
        v = state[3] + h * rate[3]
        w = state[4] + h * rate[4]
        theta = state[2] + h * w
        return jnp.stack([state[0] + h * v * jnp.cos(theta), state[1] + h * v * jnp.sin(theta), theta, v, w])

    substep = rk4 if integrator == "rk4" else euler

    def step(state: jnp.ndarray, torques: jnp.ndarray, t: float) -> jnp.ndarray:
        def body(i: int, s: jnp.ndarray) -> jnp.ndarray:
            s = substep(s, torques, t + i * h)
            return _saturate_wheels(s, robot) if limit else s

        return jax.lax.fori_loop(0, substeps, body, jnp.asarray(state, dtype=jnp.float64))

    return step


@functools.lru_cache(maxsize=16)
def parametric_step(
    sample_time: float, integrator: Integrator, substeps: int, limit: bool
) -> Callable[[PlantParams, jnp.ndarray, jnp.ndarray, float], jnp.ndarray]:
    """``(params, state, torques, t) -> state``: `make_step` with the plant's numbers an argument (`PlantParams`),
    so one program runs a batch of plants that differ in them (`cnpc.batch`)."""

    def step(params: PlantParams, state: jnp.ndarray, torques: jnp.ndarray, t: float) -> jnp.ndarray:
        return plant_map(params, params, sample_time, integrator, substeps, limit)(state, torques, t)

    return step


@dataclass(frozen=True)
class Plant:
    """The simulated robot: `make_step` with the settings kept beside it.

    Parameters
    ----------
    robot : RobotParams
    disturbance : Disturbance
    sample_time : float
        Ts, s.
    integrator : {"rk4", "euler"}
    substeps : int

    Examples
    --------
    >>> plant = Plant(RobotParams(), Disturbance(amplitude=0.0), 0.5)
    >>> s = plant.step(plant.initial_state([0.0, 0.0, 0.0]), [0.001, 0.001], 0.0)
    >>> round(float(s[3]), 4)   # v = Ts (τ_R + τ_L) / (r M)
    0.0466
    """

    robot: RobotParams
    disturbance: Disturbance
    sample_time: float
    integrator: Integrator = "rk4"
    substeps: int = 20
    _step: Callable = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not self.sample_time > 0 or not np.isfinite(self.sample_time):
            raise PlantError(f"sample_time must be a positive finite number, got {self.sample_time}")
        if self.substeps < 1:
            raise PlantError(f"substeps must be at least 1, got {self.substeps}")
        if self.integrator not in ("rk4", "euler"):
            raise PlantError(f"integrator must be 'rk4' or 'euler', got {self.integrator!r}")
        step = make_step(self.robot, self.disturbance, self.sample_time, self.integrator, self.substeps)
        object.__setattr__(self, "_step", step)

    @staticmethod
    def initial_state(pose: np.ndarray, speeds: np.ndarray = (0.0, 0.0)) -> np.ndarray:
        """The ``(5,)`` state of a robot at ``pose`` moving with body ``speeds`` (at rest by default)."""
        return np.concatenate([np.asarray(pose, dtype=float), np.asarray(speeds, dtype=float)])

    @float64
    def step(self, state: np.ndarray, torques: np.ndarray, t: float) -> np.ndarray:
        """Advance one sample: the state at ``t + Ts`` from the state at ``t``.

        Raises
        ------
        PlantError
            If a torque is NaN or infinite (the plant would silently carry it).
        """
        tau = np.asarray(torques, dtype=float)
        if tau.shape != (2,):
            raise PlantError(f"torques must have shape (2,) = [right, left], got {tau.shape}")
        if not np.all(np.isfinite(tau)):
            raise PlantError(f"torques must be finite, got [{tau[0]}, {tau[1]}] at t = {t:g} s")
        return np.asarray(self._step(state, tau, t))

    @property
    def jax_step(self) -> Callable[[jnp.ndarray, jnp.ndarray, float], jnp.ndarray]:
        """The pure JAX map behind `step`, for jit, grad and vmap."""
        return self._step


def nonholonomic_residual(pose: np.ndarray, pose_rate: np.ndarray) -> np.ndarray:
    """The constraint (3.27, 3.28): ``−ẋ sin θ + ẏ cos θ``, zero for rolling without slip.

    Parameters
    ----------
    pose : array_like, shape (..., 3)
    pose_rate : array_like, shape (..., 3)
        ``[ẋ, ẏ, θ̇]``.
    """
    q = np.asarray(pose, dtype=float)
    dq = np.asarray(pose_rate, dtype=float)
    return -dq[..., 0] * np.sin(q[..., 2]) + dq[..., 1] * np.cos(q[..., 2])


def controllability_matrix(theta: float, wheel_base: float) -> np.ndarray:
    """The matrix ``{f, g, [f, g]}`` of (3.35), columns f, g and their Lie bracket (3.34).

    The vector fields are those of the wheel-speed kinematics (3.31) in our
    wheel order: f drives the right wheel and g the left one (the thesis's
    f and g swapped, which changes the sign of the bracket, not the rank).
    The determinant is ``1/L²`` whatever θ, so the kinematics are
    controllable everywhere (accessibility rank condition).
    """
    c, s, inv_l = np.cos(theta), np.sin(theta), 1.0 / wheel_base
    f = np.array([0.5 * c, 0.5 * s, inv_l])
    g = np.array([0.5 * c, 0.5 * s, -inv_l])
    # [f, g] = (∂g/∂q) f − (∂f/∂q) g; only θ enters f and g.
    dg_dtheta = np.array([-0.5 * s, 0.5 * c, 0.0])
    df_dtheta = dg_dtheta
    bracket = dg_dtheta * f[2] - df_dtheta * g[2]
    return np.column_stack([f, g, bracket])


def is_controllable(theta: float, wheel_base: float) -> bool:
    """True when ``rank{f, g, [f, g]} = 3`` (§3.3); always so for a finite wheel base."""
    return bool(np.linalg.matrix_rank(controllability_matrix(theta, wheel_base)) == 3)


def tracking_controllability_det(v_r: float, w_r: float) -> float:
    """``|S|`` of (3.42) for the tracking error model linearised about the reference (3.41).

    ``|S| = (1 + w_r⁴ + (w_r v_r)²)(w_r² + v_r²)``, which vanishes — the
    linearised error model loses controllability — when the reference robot
    stops (v_r = w_r = 0).  It equals ``det(S Sᵀ)`` of the controllability
    matrix ``S = [B, AB, A²B]``; see `tracking_controllability_matrix`.
    """
    return (1.0 + w_r**4 + (w_r * v_r) ** 2) * (w_r**2 + v_r**2)


def tracking_controllability_matrix(v_r: float, w_r: float) -> np.ndarray:
    """``S = [B, AB, A²B]`` (3 × 6) of the linearised error model (3.41)."""
    a = np.array([[0.0, w_r, 0.0], [-w_r, 0.0, v_r], [0.0, 0.0, 0.0]])
    b = np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]])
    return np.hstack([b, a @ b, a @ a @ b])

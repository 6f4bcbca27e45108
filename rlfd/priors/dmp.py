"""Cartesian Dynamic Movement Primitive (position + unit quaternion), pure JAX.

Position follows Ijspeert et al. (2013), orientation Ude et al. (ICRA 2014):

    tau^2 ydd  = alpha (beta (g - y)              - tau yd) + f_pos(z)
    tau^2 wd   = alpha (beta Log(g o q^-1)        - tau w ) + f_rot(z)
    q <- Exp(h w) o q        (left multiplication: w is a world-frame rate)

with phase z = exp(-alpha_z t / tau) and forcing f = z sum_i w_i psi_i / sum_i psi_i
(no (g - y0) scaling). ``Log`` is jaxlie's SO3.log, i.e. the full rotation
vector (the "2 log" of the quaternion-log convention). Quaternions are wxyz.

Integration is semi-implicit Euler with ``round(dt / inner_dt)`` sub-steps per
``dt`` step; as in movement_primitives' Euler step functions, the forcing term
of a sub-step is evaluated at the sub-step's end time.
"""

from __future__ import annotations

import functools
import math

import flax.struct
import jax
import jax.numpy as jnp
import jaxlie

# Phase value reached at t = tau; alpha_z = -ln(0.01) ~= 4.605.
_FINAL_PHASE = 0.01
# Neighbouring basis functions overlap at this activation value.
_OVERLAP = 0.8


@flax.struct.dataclass
class CartesianDMP:
    """Learned DMP parameters (a pytree; alpha, beta, alpha_z are static)."""

    weights_pos: jax.Array  # (n, 3)
    weights_rot: jax.Array  # (n, 3)
    centers: jax.Array  # (n,) in phase space
    widths: jax.Array  # (n,)
    tau: jax.Array  # () demo duration
    alpha: float = flax.struct.field(pytree_node=False, default=25.0)
    beta: float = flax.struct.field(pytree_node=False, default=6.25)
    alpha_z: float = flax.struct.field(pytree_node=False, default=-math.log(_FINAL_PHASE))


@flax.struct.dataclass
class DMPState:
    """Integrator state; angular velocity is in the world frame."""

    position: jax.Array  # (3,)
    velocity: jax.Array  # (3,)
    quaternion: jax.Array  # (4,) wxyz
    angular_velocity: jax.Array  # (3,)
    time: jax.Array  # ()


def phase(dmp: CartesianDMP, t, tau=None) -> jax.Array:
    """Canonical system z(t) = exp(-alpha_z t / tau)."""
    tau = dmp.tau if tau is None else tau
    return jnp.exp(-dmp.alpha_z * jnp.asarray(t) / tau)


def _basis(centers, widths, z) -> jax.Array:
    """z * psi / sum(psi), shape (..., n)."""
    # softmax == psi / sum(psi), but cannot underflow to 0/0 for narrow bases
    # when z is far from every centre (many bases, or t >> tau).
    log_psi = -widths * (z[..., None] - centers) ** 2
    return z[..., None] * jax.nn.softmax(log_psi, axis=-1)


def _rotvec(q_to, q_from) -> jax.Array:
    """Rotation vector of q_to o q_from^-1 (world-frame difference, shortest way)."""
    return (jaxlie.SO3(q_to) @ jaxlie.SO3(q_from).inverse()).log()


def _basis_centers_widths(n_basis: int, alpha_z: float):
    # Centres equally spaced in time over [0, tau], mapped to phase.
    centers = jnp.exp(-alpha_z * jnp.linspace(0.0, 1.0, n_basis))
    widths = -math.log(_OVERLAP) / jnp.diff(centers) ** 2
    widths = jnp.concatenate([widths, widths[-1:]])  # last width = previous one
    return centers, widths


@functools.partial(jax.jit, static_argnames=("n_basis", "alpha", "regularization"))
def fit(
    times, positions, quaternions, n_basis: int = 10, alpha: float = 25.0, regularization: float = 1e-10
) -> CartesianDMP:
    """Fit a DMP to one demonstration.

    Args:
        times: (T,) increasing time stamps; tau = times[-1] - times[0].
        positions: (T, 3).
        quaternions: (T, 4) wxyz unit quaternions.
    The goal is the demo's last pose; the end velocity and acceleration are
    set to zero. Weights are a global ridge regression as in movement_primitives.
    n_basis, alpha and regularization are static (Python numbers).
    """
    # Floating dtype of the inputs (default float for integer inputs).
    dtype = jnp.result_type(times, positions, quaternions, 1.0)
    times, positions, quaternions = (jnp.asarray(x, dtype) for x in (times, positions, quaternions))
    n_steps = times.shape[0]
    beta = alpha / 4.0
    alpha_z = -math.log(_FINAL_PHASE)
    tau = times[-1] - times[0]

    # Central differences inside, one-sided at the ends (= np.gradient for
    # uniform steps); the same stencil serves positions and rotations.
    hi = jnp.minimum(jnp.arange(n_steps) + 1, n_steps - 1)
    lo = jnp.maximum(jnp.arange(n_steps) - 1, 0)
    span = (times[hi] - times[lo])[:, None]

    def derivative(x):
        return (x[hi] - x[lo]) / span

    vel = derivative(positions).at[-1].set(0.0)
    acc = derivative(vel).at[-1].set(0.0)
    omega = (_rotvec(quaternions[hi], quaternions[lo]) / span).at[-1].set(0.0)
    domega = derivative(omega).at[-1].set(0.0)

    err_pos = positions[-1] - positions
    err_rot = _rotvec(quaternions[-1], quaternions)
    f_pos = tau**2 * acc - alpha * (beta * err_pos - tau * vel)
    f_rot = tau**2 * domega - alpha * (beta * err_rot - tau * omega)

    centers, widths = _basis_centers_widths(n_basis, alpha_z)
    centers, widths = centers.astype(dtype), widths.astype(dtype)
    z = jnp.exp(-alpha_z * (times - times[0]) / tau)
    design = _basis(centers, widths, z)  # (T, n)
    gram = design.T @ design + regularization * jnp.eye(n_basis, dtype=dtype)
    weights = jnp.linalg.solve(gram, design.T @ jnp.concatenate([f_pos, f_rot], axis=1))

    return CartesianDMP(
        weights_pos=weights[:, :3],
        weights_rot=weights[:, 3:],
        centers=centers,
        widths=widths,
        tau=tau,
        alpha=float(alpha),
        beta=float(beta),
        alpha_z=float(alpha_z),
    )


def initial_state(position, quaternion) -> DMPState:
    """State at rest at t = 0."""
    dtype = jnp.result_type(position, quaternion, 1.0)
    position, quaternion = jnp.asarray(position, dtype), jnp.asarray(quaternion, dtype)
    zeros = jnp.zeros_like(position)
    return DMPState(
        position=position, velocity=zeros, quaternion=quaternion, angular_velocity=zeros, time=jnp.zeros((), dtype)
    )


@functools.partial(jax.jit, static_argnames=("dt", "inner_dt"))
def step(
    dmp: CartesianDMP,
    state: DMPState,
    goal_position,
    goal_quaternion,
    dt: float = 0.01,
    tau=None,
    inner_dt: float = 1e-3,
) -> DMPState:
    """Advance by dt with round(dt / inner_dt) semi-implicit Euler sub-steps.

    dt and inner_dt must be Python floats (static); tau (None: dmp.tau) may
    be traced. Integration continues past t = tau, where the forcing fades.
    """
    tau = dmp.tau if tau is None else tau
    n_sub = max(1, round(dt / inner_dt))
    h = dt / n_sub
    goal_position = jnp.asarray(goal_position, state.position.dtype)
    goal_quaternion = jnp.asarray(goal_quaternion, state.quaternion.dtype)

    def sub_step(k, s: DMPState) -> DMPState:
        # Forcing at the sub-step's end time, matching movement_primitives.
        t = state.time + (k + 1) * h
        basis = _basis(dmp.centers, dmp.widths, phase(dmp, t, tau))
        acc = (
            dmp.alpha * (dmp.beta * (goal_position - s.position) - tau * s.velocity) + basis @ dmp.weights_pos
        ) / tau**2
        err = _rotvec(goal_quaternion, s.quaternion)
        domega = (dmp.alpha * (dmp.beta * err - tau * s.angular_velocity) + basis @ dmp.weights_rot) / tau**2
        vel = s.velocity + h * acc
        omega = s.angular_velocity + h * domega
        # Left-multiply: omega is a world-frame rate. Renormalise so float32
        # round-off cannot accumulate into a drifting norm.
        q = (jaxlie.SO3.exp(h * omega) @ jaxlie.SO3(s.quaternion)).normalize().wxyz
        new = DMPState(position=s.position + h * vel, velocity=vel, quaternion=q, angular_velocity=omega, time=s.time)
        # The loop carry must keep its dtypes even if dmp and state precisions differ.
        return jax.tree.map(lambda a, b: a.astype(b.dtype), new, s)

    new = jax.lax.fori_loop(0, n_sub, sub_step, state)
    # Time is advanced once per dt step, not accumulated per sub-step.
    return new.replace(time=state.time + dt)


@functools.partial(jax.jit, static_argnames=("n_steps", "dt", "inner_dt"))
def rollout(
    dmp: CartesianDMP,
    start_position,
    start_quaternion,
    goal_position,
    goal_quaternion,
    n_steps: int,
    dt: float = 0.01,
    tau=None,
    inner_dt: float = 1e-3,
) -> DMPState:
    """Open-loop rollout from rest.

    Returns a DMPState whose leaves have leading axis n_steps + 1: index 0 is
    the initial state, index k the state at time k * dt.
    """
    init = initial_state(start_position, start_quaternion)

    def body(state, _):
        new = step(dmp, state, goal_position, goal_quaternion, dt=dt, tau=tau, inner_dt=inner_dt)
        return new, new

    _, states = jax.lax.scan(body, init, None, length=n_steps)
    return jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), init, states)

"""SE(3) chart helpers for stable vector fields (docs/methods.md §4.1, §4.5; the chart's cut at π: §5.1), on jaxlie.

Poses are `jaxlie.SE3` in one fixed frame (for the velocity tasks: the hole frame, origin at the goal
point). Tangent vectors are in jaxlie's order `[translation part (3), rotation part (3)]`.

- The chart at a goal: `x̂ = Log(H_goal⁻¹ H)`.
- Chart velocity -> body twist: `jlog(T) = d Log(T Exp(ξ)) / dξ` at ξ = 0 (jaxlie's `T.jlog()` convention),
  the inverse right Jacobian `J_r⁻¹(x̂)`. A body twist `ω_b` (`Ḣ = H ω_b^`) gives `dx̂ = jlog ω_b`
  (`H_goal` is constant, so `T = H_goal⁻¹ H` has the same body twist as H), hence `ω_b = solve(jlog, dx̂)`.
  `jlog` here is that derivative by forward-mode autodiff of jaxlie's Log: jaxlie 1.5's closed-form
  `SE3.jlog()` loses float32 accuracy just above its small-angle switch (entries off by up to 0.16 at
  3.5e-3 rad, 4e-3 at 1e-2 rad; tests/test_se3.py), where the autodiff form stays within 5e-8.
- Body twist -> world (spatial) twist: `Ad_H ω_b`, i.e. `Ḣ H⁻¹ = (Ad_H ω_b)^`.
- A spatial twist's linear part is the velocity of the point at the frame's origin, not of the body:
  the body origin moves at `ṗ = v + ω × p` (= `R v_b`). The velocity tasks take `[ṗ, ω]`.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import jaxlie

# A chart point whose rotation angle is this close to π is treated as outside the chart: there the
# rotation part of Log jumps to its antipode, so neither its value nor its velocity can be trusted.
CHART_ANGLE_MARGIN = 1e-3


def pose(p: jax.Array, rotation: jax.Array) -> jaxlie.SE3:
    """An SE(3) pose from a position (3,) and a rotation matrix (3, 3)."""
    return jaxlie.SE3.from_rotation_and_translation(jaxlie.SO3.from_matrix(rotation), p)


def chart(goal: jaxlie.SE3, current: jaxlie.SE3) -> jax.Array:
    """x̂ = Log(H_goal⁻¹ H) ∈ R⁶, [translation part, rotation part]; zero at the goal."""
    return (goal.inverse() @ current).log()


def in_chart(x_hat: jax.Array, margin: float = CHART_ANGLE_MARGIN) -> jax.Array:
    """Whether the chart point's rotation angle is below π - margin (its Log is single-valued there)."""
    return jnp.linalg.norm(x_hat[..., 3:], axis=-1) < math.pi - margin


def skew(w: jax.Array) -> jax.Array:
    return jnp.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]], dtype=w.dtype)


def jlog(t: jaxlie.SE3) -> jax.Array:
    """d Log(T Exp(ξ)) / dξ at ξ = 0 (6, 6), the inverse right Jacobian J_r⁻¹(Log T): jaxlie's `T.jlog()`,
    by autodiff of its Log (accurate in float32 at every angle inside the chart; the closed form is not).
    Outside the chart (angle within CHART_ANGLE_MARGIN of π) Log's derivative is not finite, and the
    closed form, finite there, is kept: callers mask the rotation part at the cut anyway."""
    autodiff = jax.jacfwd(lambda xi: (t @ jaxlie.SE3.exp(xi)).log())(jnp.zeros(6, t.wxyz_xyz.dtype))
    return jnp.where(in_chart(t.log()), autodiff, t.jlog())


def chart_velocity_to_body_twist(goal: jaxlie.SE3, current: jaxlie.SE3, dx_hat: jax.Array) -> jax.Array:
    """The body twist ω_b = J_r(x̂) dx̂ whose motion changes the chart at rate dx̂ (exact, any direction)."""
    return jnp.linalg.solve(jlog(goal.inverse() @ current), dx_hat)


def body_twist_to_chart_velocity(goal: jaxlie.SE3, current: jaxlie.SE3, body_twist: jax.Array) -> jax.Array:
    """dx̂ = J_r⁻¹(x̂) ω_b: the chart's rate of change under a body twist."""
    return jlog(goal.inverse() @ current) @ body_twist


def body_to_world_twist(current: jaxlie.SE3, body_twist: jax.Array) -> jax.Array:
    """The spatial twist Ad_H ω_b ([v, ω], v the velocity of the point at the frame's origin)."""
    return current.adjoint() @ body_twist


def world_twist_to_velocity(current: jaxlie.SE3, world_twist: jax.Array) -> jax.Array:
    """[ṗ, ω] of the body origin from a spatial twist: ṗ = v + ω × p."""
    v, w = world_twist[:3], world_twist[3:]
    return jnp.concatenate([v + jnp.cross(w, current.translation()), w])


def velocity_to_body_twist(current: jaxlie.SE3, velocity: jax.Array) -> jax.Array:
    """The body twist [Rᵀ ṗ, Rᵀ ω] of a body-origin velocity [ṗ, ω] (both in the fixed frame)."""
    rot_inv = current.rotation().inverse()
    return jnp.concatenate([rot_inv @ velocity[:3], rot_inv @ velocity[3:]])


def chart_velocity_to_world_twist(goal: jaxlie.SE3, current: jaxlie.SE3, dx_hat: jax.Array) -> jax.Array:
    """Exact pull-back of a chart velocity to the spatial twist Ad_H J_r(x̂) dx̂."""
    return body_to_world_twist(current, chart_velocity_to_body_twist(goal, current, dx_hat))


def chart_velocity_to_velocity(goal: jaxlie.SE3, current: jaxlie.SE3, dx_hat: jax.Array) -> jax.Array:
    """The body-origin velocity [ṗ, ω] (the velocity tasks' action) that moves the chart at rate dx̂."""
    return world_twist_to_velocity(current, chart_velocity_to_world_twist(goal, current, dx_hat))


def velocity_to_chart_velocity(goal: jaxlie.SE3, current: jaxlie.SE3, velocity: jax.Array) -> jax.Array:
    """The chart's rate of change under a body-origin velocity [ṗ, ω]: the inverse of the above."""
    return body_twist_to_chart_velocity(goal, current, velocity_to_body_twist(current, velocity))


def integrate_velocity(current: jaxlie.SE3, velocity: jax.Array, dt: float) -> jaxlie.SE3:
    """The pose after moving the body origin at [ṗ, ω] (fixed frame) for dt, first order in position."""
    rotation = jaxlie.SO3.exp(velocity[3:] * dt) @ current.rotation()
    return jaxlie.SE3.from_rotation_and_translation(rotation, current.translation() + velocity[:3] * dt)

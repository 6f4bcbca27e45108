"""Operational-space impedance control of a torque-controlled arm in MJX: the law, the physics step that
applies it, and inverse kinematics. Pure JAX on one `mjx.Data` (vmap for a batch).

The law (docs/methods.md §8), with the part's frame as the end effector, J its 6 x nv Jacobian (linear
rows first, world frame), M the joint-space inertia, Λ = (J M⁻¹ Jᵀ)⁻¹ the task-space inertia:

    e  = [p_t − p ; Log(R_t Rᵀ)]                   pose error, world frame
    F  = K e − D J q̇,   D_ii = 2 ζ √(K_ii Λ_ii)     spring (its force clipped) and damping
    τ  = Jᵀ F + N (k_n (q₀ − q) − d_n q̇) + b(q, q̇)  N = I − Jᵀ (M⁻¹ Jᵀ Λ)ᵀ, b = qfrc_bias
    τ  ← clip(τ, −τ_max, τ_max)

The spring is Jᵀ K e, not Λ-shaped: the stiffness a contact feels is K itself, whatever the posture (as
on a torque-controlled arm's Cartesian impedance), and Λ enters only the damping, which keeps each task
axis near critical damping. N is the dynamically consistent null-space projector: the posture term
cannot push the end effector. b is MuJoCo's bias force (gravity, Coriolis, centrifugal) of the model
itself, so the compensation is exact in simulation.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import jaxlie
import mujoco
import numpy as np

from envs.base import mjx


@dataclasses.dataclass(frozen=True)
class OperationalSpaceGains:
    """The law's gains (docs/methods.md §8); all are plain floats, so a config can hold them."""

    stiffness_pos: float = 400.0  # N/m, K's translational diagonal
    stiffness_rot: float = 2.0  # N m/rad, K's rotational diagonal
    damping_ratio: float = 1.0  # ζ on each task axis, against Λ's diagonal
    max_force: float = 30.0  # N, clip of the spring force's norm
    null_stiffness: float = 10.0  # N m/rad, k_n: posture spring in the null space
    null_damping: float = 2.0  # N m s/rad, d_n
    regularisation: float = 1e-4  # added to J M⁻¹ Jᵀ before inverting it: bounded Λ near a singularity


@dataclasses.dataclass(frozen=True)
class EndEffector:
    """The controlled frame: a site, its body, and which dofs move it (fixed by the model's tree: the
    Jacobian needs no tree pass to find them)."""

    site: int
    body: int
    dofs: tuple[bool, ...]

    @classmethod
    def of(cls, model: mujoco.MjModel, site: str) -> EndEffector:
        """The end effector at the named site of `model`."""
        sid = model.site(site).id
        body = int(model.site_bodyid[sid])
        ancestors, b = set(), body
        while b > 0:
            ancestors.add(b)
            b = int(model.body_parentid[b])
        return cls(sid, body, tuple(bool(int(b) in ancestors) for b in model.dof_bodyid))


def part_pose(data: mjx.Data, ee: EndEffector) -> tuple[jax.Array, jaxlie.SO3]:
    """World position and rotation of the end effector's frame (data after kinematics)."""
    return data.site_xpos[ee.site], jaxlie.SO3.from_matrix(data.site_xmat[ee.site])


def part_jacobian(model: mjx.Model, data: mjx.Data, ee: EndEffector) -> jax.Array:
    """The 6 x nv Jacobian of the end effector's frame origin: linear velocity rows, then angular, world
    frame (data after com_pos: it reads cdof and subtree_com). mjx.jac's formula, its dof mask static."""
    offset = data.site_xpos[ee.site] - data.subtree_com[model.body_rootid[ee.body]]
    mask = jnp.asarray(np.asarray(ee.dofs, np.float32))[:, None]
    jacp = (data.cdof[:, 3:] + jnp.cross(data.cdof[:, :3], offset)) * mask
    jacr = data.cdof[:, :3] * mask
    return jnp.concatenate([jacp.T, jacr.T], axis=0)


def pose_error(data: mjx.Data, ee: EndEffector, target_pos: jax.Array, target_rot: jaxlie.SO3) -> jax.Array:
    """e = [p_t − p, Log(R_t Rᵀ)] (6,), world frame: the same error the floating insertion's spring uses."""
    pos, rot = part_pose(data, ee)
    return jnp.concatenate([target_pos - pos, (target_rot @ rot.inverse()).log()])


def operational_space_torque(
    model: mjx.Model,
    data: mjx.Data,
    ee: EndEffector,
    target_pos: jax.Array,
    target_rot: jaxlie.SO3,
    posture: jax.Array,
    torque_limit: jax.Array,
    gains: OperationalSpaceGains,
    stiffness: float | jax.Array = 1.0,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The joint torques of the law above, clipped to the limits.

    Args:
      model, data: the arm; data after fwd_position and fwd_velocity (kinematics, cdof, qM, qfrc_bias).
      ee: the end effector (the held part's frame).
      target_pos, target_rot: the target pose, world frame.
      posture: q₀ (nv,), the null-space term's joint configuration.
      torque_limit: τ_max (nv,), N m.
      gains: K, ζ, the force clip and the null-space gains.
      stiffness: scales K (a domain draw; 1 is nominal).

    Returns:
      (τ (nv,) clipped to ±torque_limit, the commanded task-space wrench F (6,) with the bias forces
      left out, the Jacobian J (6 x nv) it used).
    """
    g = gains
    jac = part_jacobian(model, data, ee)
    k = stiffness * jnp.array([g.stiffness_pos] * 3 + [g.stiffness_rot] * 3)
    spring = k * pose_error(data, ee, target_pos, target_rot)
    norm = jnp.linalg.norm(spring[:3])
    spring = spring.at[:3].multiply(jnp.minimum(1.0, g.max_force / jnp.maximum(norm, 1e-9)))

    mass = mjx.full_m(model, data)
    m_inv_jt = jnp.linalg.solve(mass, jac.T)  # M⁻¹ Jᵀ, nv x 6
    lam = jnp.linalg.inv(jac @ m_inv_jt + g.regularisation * jnp.eye(6))  # Λ, 6 x 6
    damping = 2 * g.damping_ratio * jnp.sqrt(k * jnp.diagonal(lam))
    wrench = spring - damping * (jac @ data.qvel)

    posture_torque = g.null_stiffness * (posture - data.qpos) - g.null_damping * data.qvel
    null = jnp.eye(jac.shape[1]) - jac.T @ (m_inv_jt @ lam).T  # N = I − Jᵀ J̄ᵀ
    torque = jac.T @ wrench + null @ posture_torque + data.qfrc_bias
    return jnp.clip(torque, -torque_limit, torque_limit), wrench, jac


def controlled_step(model: mjx.Model, data: mjx.Data, control) -> tuple[mjx.Data, object]:
    """One physics step (mjx.step's stages, no sensors) with the torques computed from this step's own
    kinematics: `control(data) -> (ctrl, aux)` runs after fwd_position and fwd_velocity, so the law sees
    the state it acts on (no one-step delay). Returns (the stepped data, aux)."""
    data = mjx.fwd_velocity(model, mjx.fwd_position(model, data))
    ctrl, aux = control(data)
    data = mjx.fwd_acceleration(model, mjx.fwd_actuation(model, data.replace(ctrl=ctrl)))
    data = mjx.solve(model, data)
    return mjx.implicit(model, data), aux


def inverse_kinematics(
    model: mjx.Model,
    data: mjx.Data,
    ee: EndEffector,
    target_pos: jax.Array,
    target_rot: jaxlie.SO3,
    q_init: jax.Array,
    q_low: jax.Array,
    q_high: jax.Array,
    iterations: int = 20,
    damping: float = 1e-3,
) -> tuple[jax.Array, mjx.Data]:
    """Joint angles that put the end effector's frame at the target pose: damped least squares from `q_init`, each
    iterate clipped to [q_low, q_high]; a fixed number of iterations (jittable, vmappable). The solution
    is the one nearest q_init that the iteration finds; check its residual where that matters.

    Returns (the joint angles, `data` at them after kinematics and com_pos). The loop runs once more than it
    updates, its last pass computing that data: one copy of the kinematics in the program, not two (an arm
    reset's is most of its ops)."""

    def body_fn(i, carry):
        q, _ = carry
        d = mjx.com_pos(model, mjx.kinematics(model, data.replace(qpos=q)))
        jac = part_jacobian(model, d, ee)
        err = pose_error(d, ee, target_pos, target_rot)
        dq = jac.T @ jnp.linalg.solve(jac @ jac.T + damping * jnp.eye(6), err)
        return jnp.where(i < iterations, jnp.clip(q + dq, q_low, q_high), q), d

    return jax.lax.fori_loop(0, iterations + 1, body_fn, (q_init, data))

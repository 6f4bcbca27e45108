"""What the seed-002 tasks share (box_insertion_2d, cube_insertion_3d, lrot): a body under Cartesian
velocity tracking observed in the hole frame, seed 002's reward terms (funnel position term, Lie-log
rotation term, joint-velocity penalty), the nearest-symmetry goal rotation, and the waypoint-tracking
expert machinery.

The controller turns a 6-D hole-frame velocity `[v, omega]` into a wrench: `M dv/dt = D (v_des - v) +
contact`, with `D = M / tracking_time`; the `-D v` part lives in the joints' damping so `implicitfast`
integrates it implicitly, and `D v_des` plus gravity compensation goes through `xfrc_applied`.
"""

from __future__ import annotations

import abc
import itertools
import math
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import jaxlie
import mujoco
import numpy as np
from mujoco import mjx

from envs.base import (
    GRAVITY,
    MjxEnv,
    State,
    TaskConfig,
    min_jerk,
    non_negative,
    ordered,
    physics_fault,
    positive,
    require,
    rotation_log,
    validate_config,
    within,
)

# Layout of the observation's first 12 entries (seed 002's state x = [p, R]).
OBS_POS = slice(0, 3)
OBS_ROT = slice(3, 12)


# -------------------------------------------------------------------- shared reward terms
def funnel(error_norm: jax.Array, u: float, v: float, alpha: float) -> jax.Array:
    """Seed 002's funnel f(e) = u e^2 + v log(e^2 + alpha) - v log(alpha), of the error's norm e."""
    e2 = error_norm**2
    return u * e2 + v * jnp.log(e2 + alpha) - v * math.log(alpha)


def position_reward(error: jax.Array, w_pos: jax.Array, beta: float, u: float, v: float, alpha: float) -> jax.Array:
    """r_pos = -beta_pos f(||w_pos * (p_des - p_cur)||)."""
    return -beta * funnel(jnp.linalg.norm(w_pos * error), u, v, alpha)


def rotation_error_mean(omega: jax.Array, w_rot: jax.Array) -> jax.Array:
    """mean((w_rot * omega_err)^2), the rotational error of seed 002's r_rot and its progress term."""
    return jnp.mean((w_rot * omega) ** 2)


def rotation_reward(omega: jax.Array, w_rot: jax.Array, beta: float) -> jax.Array:
    """r_rot = -beta_rot mean((w_rot * omega_err)^2), omega_err = Log(R_goal R_cur^-1)."""
    return -beta * rotation_error_mean(omega, w_rot)


def joint_reward(qvel: jax.Array, beta: float) -> jax.Array:
    """r_joint = -beta_joint (1/n) sum_i qdot_i^2 over the joints that move the body."""
    return -beta * jnp.mean(qvel**2)


# -------------------------------------------------------------------- symmetries
def quarter_turns(axis: int) -> np.ndarray:
    """The four rotations by k * 90 degrees about one coordinate axis, (4, 3, 3)."""
    mats = []
    for k in range(4):
        c, s = round(math.cos(k * math.pi / 2)), round(math.sin(k * math.pi / 2))
        m = np.eye(3)
        i, j = [(1, 2), (2, 0), (0, 1)][axis]
        m[i, i], m[i, j], m[j, i], m[j, j] = c, -s, s, c
        mats.append(m)
    return np.stack(mats).astype(np.float32)


def cube_symmetries() -> np.ndarray:
    """The 24 proper rotations that map a cube onto itself (signed permutation matrices, det +1)."""
    mats = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            m = np.zeros((3, 3))
            for row, (col, sign) in enumerate(zip(perm, signs)):
                m[row, col] = sign
            if np.linalg.det(m) > 0:
                mats.append(m)
    return np.stack(mats).astype(np.float32)


def nearest_symmetry(rotation: jax.Array, symmetries: jax.Array) -> jax.Array:
    """The symmetry S_k closest to `rotation` (both in the hole frame): argmax_k trace(S_k^T R)."""
    scores = jnp.einsum("kij,ij->k", symmetries, rotation)
    return symmetries[jnp.argmax(scores)]


# -------------------------------------------------------------------- shared config rules
class VelocityTaskConfig(TaskConfig):
    """Base of the seed-002 tasks' config dataclasses: the rules on the fields they share (the velocity
    controller, the episode, the start height, success and the reward weights)."""

    def start_depth(self) -> float:
        """How far the body can reach below its origin at a start orientation: the least start height that
        starts it clear of the rim. Each task gives its body's, first checking the start ranges it reads
        (raising ValueError naming them, not start_height)."""
        return 0.0

    def validate(self) -> None:
        """Raises ValueError naming the first field a velocity task cannot run with (TaskConfig.validate)."""
        super().validate()
        positive(self, "n_substeps", "horizon", "tracking_time", "max_linear_velocity", "max_angular_velocity")
        positive(self, "success_pos_tol", "success_rot_tol", "funnel_alpha")
        within(self, "success_rot_tol", 0.0, math.pi, "no rotation is farther than pi from the goal")
        # Weights of penalties: a negative one would reward the error it weighs.
        non_negative(self, "beta_pos", "beta_rot", "beta_joint", "w_pos", "w_rot", "funnel_u", "funnel_v")
        require(
            self,
            "absorbing_reward",
            self.absorbing_reward >= 0,
            "must be >= 0: every shaped reward is <= 0, and reaching the goal must not pay less than a step short",
        )
        depth = self.start_depth()
        reach = f"the body reaches {depth:.4g} m below its origin and must start clear of the rim"
        ordered(self, "start_height", low=depth, why=reach)


# -------------------------------------------------------------------- shared controller and env plumbing
class VelocityTask(MjxEnv):
    """A body under Cartesian velocity tracking, observed and commanded in the hole frame (seed 002 tasks).

    Subclasses name the body and give its world pose and velocity from qpos/qvel (`_world_pose`,
    `_world_velocity`); this class owns the controller, the substeps and the fault guard.
    """

    action_kind = "cartesian_velocity"
    # Seed 002's MSVF base (behaviour-cloned from 10 expert demonstrations, its Table 5.1). The shaped rewards
    # are about -20 to -90 per step, so discounted returns reach -600 to -3000: a value head that Adam moves
    # by about the learning rate per step needs ~10^4 steps to get there, and until then the value loss
    # swamps the one global-norm clip both networks share; scaled by 0.01 they train (docs/performance.md).
    train_defaults: ClassVar[dict] = {"base": "msvf", "num_demos": 10, "reward_scaling": 0.01}
    # The hole-frame velocity axes [v, ω] the task moves the body along (1) or not (0): a field fit to it
    # (rlfd.priors.msvf) acts on these alone.
    active_axes: ClassVar[tuple[float, ...]] = (1.0,) * 6

    def __init__(self, mj_model: mujoco.MjModel, config: Any, body_name: str):
        validate_config(config)
        c = config
        body = mj_model.body(body_name).id
        self._body = body
        self._mass = float(mj_model.body_mass[body])
        inertia = float(np.max(mj_model.body_inertia[body]))
        # Damping D = M / tracking_time on translational dofs, I / tracking_time on rotational ones.
        lin_dofs, rot_dofs = [], []
        for j in range(mj_model.njnt):
            if mj_model.jnt_bodyid[j] != body:
                continue
            adr, kind = int(mj_model.jnt_dofadr[j]), mj_model.jnt_type[j]
            if kind == mujoco.mjtJoint.mjJNT_FREE:
                lin_dofs += [adr, adr + 1, adr + 2]
                rot_dofs += [adr + 3, adr + 4, adr + 5]
            elif kind == mujoco.mjtJoint.mjJNT_SLIDE:
                lin_dofs.append(adr)
            else:
                rot_dofs.append(adr)
        self._lin_dofs = np.array(lin_dofs)
        self._damping_lin = self._mass / c.tracking_time
        self._damping_rot = inertia / c.tracking_time
        mj_model.dof_damping[lin_dofs] = self._damping_lin
        mj_model.dof_damping[rot_dofs] = self._damping_rot
        super().__init__(mj_model, c.n_substeps)
        self.action_limit = jnp.array([c.max_linear_velocity] * 3 + [c.max_angular_velocity] * 3)

    @property
    def action_size(self) -> int:
        return 6

    @property
    def horizon(self) -> int:
        """Control steps per episode in seed 002."""
        return int(self.config.horizon)

    # Subclass hooks.
    @abc.abstractmethod
    def _world_pose(self, qpos: jax.Array) -> tuple[jax.Array, jaxlie.SO3]:
        """The body's world position and rotation from `qpos`."""

    @abc.abstractmethod
    def _world_velocity(self, qpos: jax.Array, qvel: jax.Array) -> tuple[jax.Array, jax.Array]:
        """The body's world linear and angular velocity."""

    @abc.abstractmethod
    def goal_rotation(self, rotation: jax.Array) -> jax.Array:
        """The goal rotation (hole frame) for a body at hole-frame `rotation`: what base policies aim at."""

    def clip_action(self, action: jax.Array) -> jax.Array:
        """Per-axis clip to the velocity limits (m/s, rad/s)."""
        return jnp.clip(action, -self.action_limit, self.action_limit)

    def _simulate(self, data: mjx.Data, action: jax.Array, hole_quat: jax.Array) -> tuple[mjx.Data, jax.Array]:
        """One control period under the velocity controller; a faulty env keeps its last good state."""
        hole = jaxlie.SO3(hole_quat)
        action = self.clip_action(action)
        v_des, w_des = hole.apply(action[:3]), hole.apply(action[3:])  # hole frame -> world
        wrench = jnp.concatenate(
            [self._damping_lin * v_des + jnp.array([0.0, 0.0, self._mass * GRAVITY]), self._damping_rot * w_des]
        )
        new = data.replace(xfrc_applied=data.xfrc_applied.at[self._body].set(wrench))
        new = jax.lax.fori_loop(0, self.n_substeps, lambda _, d: mjx.step(self.mjx_model, d), new)
        fault = physics_fault(new)
        new = jax.tree.map(lambda old, n: jnp.where(fault, old, n), data, new)
        return new, fault

    def hole_frame_pose(self, qpos: jax.Array, info: dict) -> tuple[jax.Array, jax.Array]:
        """(position relative to the goal, rotation matrix), both in the hole frame."""
        p, rot = self._world_pose(qpos)
        hole_inv = jaxlie.SO3(info["hole_quat"]).inverse()
        return hole_inv.apply(p - info["goal_pos"]), (hole_inv @ rot).as_matrix()

    def _obs(self, data: mjx.Data, info: dict) -> jax.Array:
        p_h, r_h = self.hole_frame_pose(data.qpos, info)
        v, w = self._world_velocity(data.qpos, data.qvel)
        hole_inv = jaxlie.SO3(info["hole_quat"]).inverse()
        return jnp.concatenate([p_h, r_h.reshape(9), hole_inv.apply(v), hole_inv.apply(w)])

    def _contact_force(self, data: mjx.Data) -> jax.Array:
        return jnp.linalg.norm(data.qfrc_constraint[self._lin_dofs])


def finite_obs(obs: jax.Array, fault: jax.Array) -> jax.Array:
    return jnp.where(fault, jnp.nan_to_num(obs, nan=0.0, posinf=0.0, neginf=0.0), obs)


class SymmetricInsertion(VelocityTask):
    """Insertion into a hole whose goal rotation is the nearest of a set of symmetries (2-D and 3-D)."""

    symmetries: np.ndarray

    def goal_rotation(self, rotation: jax.Array) -> jax.Array:
        """The symmetry nearest to `rotation`: the box looks the same in every one."""
        return nearest_symmetry(rotation, self._symmetries)

    def reward_terms(self, p_h: jax.Array, r_h: jax.Array, qvel: jax.Array) -> tuple[dict, dict]:
        """Named, scaled seed-002 terms for a hole-frame pose, and the errors they come from.

        The goal is the origin of the hole frame with the symmetry nearest to `r_h`.
        """
        c = self.config
        goal_rot = nearest_symmetry(r_h, self._symmetries)
        omega = rotation_log(goal_rot, r_h)
        terms = {
            "pos": position_reward(-p_h, jnp.array(c.w_pos), c.beta_pos, c.funnel_u, c.funnel_v, c.funnel_alpha),
            "rot": rotation_reward(omega, jnp.array(c.w_rot), c.beta_rot),
            "joint": joint_reward(qvel, c.beta_joint),
        }
        errors = {"distance": jnp.linalg.norm(p_h), "rotation_error": jnp.linalg.norm(omega), "goal_rot": goal_rot}
        return terms, errors

    def _evaluate(self, data: mjx.Data, info: dict, fault: jax.Array):
        c = self.config
        p_h, r_h = self.hole_frame_pose(data.qpos, info)
        terms, err = self.reward_terms(p_h, r_h, data.qvel)
        success = (err["distance"] <= c.success_pos_tol) & (err["rotation_error"] <= c.success_rot_tol)
        reward = jnp.where(success, c.absorbing_reward, sum(terms.values()))
        goal_quat = (jaxlie.SO3(info["hole_quat"]) @ jaxlie.SO3.from_matrix(err["goal_rot"])).wxyz
        info = {**info, "goal_quat": goal_quat}
        metrics = {
            "success": success.astype(jnp.float32),
            "distance": err["distance"],
            "rotation_error": err["rotation_error"],
            "contact_force": self._contact_force(data),
            "nan_resets": fault.astype(jnp.float32),
            **{f"reward_{k}": v for k, v in terms.items()},
        }
        # A faulty env's metrics come from its last good state; never let a NaN into the batch's means.
        metrics = {
            k: jnp.where(fault, jnp.nan_to_num(v, nan=0.0, posinf=0.0, neginf=0.0), v) for k, v in metrics.items()
        }
        done = fault | (success & c.terminate_on_success)
        obs = finite_obs(self._obs(data, info), fault)
        return State(data, obs, jnp.where(fault, 0.0, reward), done.astype(jnp.float32), metrics, info)

    def step(self, state: State, action: jax.Array) -> State:
        data, fault = self._simulate(state.data, action, state.info["hole_quat"])
        return self._evaluate(data, state.info, fault)

    def with_qpos(self, state: State, qpos: jax.Array) -> State:
        """`state` moved to the joint positions `qpos` at rest (hand-built states), same episode."""
        data = state.data.replace(qpos=qpos, qvel=jnp.zeros_like(state.data.qvel))
        return self._evaluate(data, state.info, jnp.zeros((), bool)).replace(reward=jnp.zeros(()), done=jnp.zeros(()))


def initial_info(rng, hole_pos, hole_rot: jaxlie.SO3, goal_pos, start_pos, start_rot: jaxlie.SO3) -> dict:
    return {
        "rng": rng,
        "hole_pos": hole_pos,
        "hole_quat": hole_rot.wxyz,
        "goal_pos": goal_pos,  # world; the hole frame's origin for the observation
        "goal_quat": hole_rot.wxyz,  # world; the nearest symmetric goal, updated every step
        "start_pos": start_pos,  # world
        "start_quat": start_rot.wxyz,
    }


def reset_state(env: SymmetricInsertion, data: mjx.Data, info: dict) -> State:
    """The state at reset: metrics and info from the same evaluation a step uses, reward zero, not done."""
    s = env._evaluate(data, info, jnp.zeros((), bool))
    metrics = {**s.metrics, "success": jnp.zeros(())}
    return s.replace(reward=jnp.zeros(()), done=jnp.zeros(()), metrics=metrics)


# -------------------------------------------------------------------- the expert machinery
def observed_pose(obs: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(goal-relative position, rotation matrix) in the hole frame, from the observation's x = [p, R]."""
    return obs[OBS_POS], obs[OBS_ROT].reshape(3, 3)


def start_pose_in_hole_frame(info: dict) -> tuple[jax.Array, jaxlie.SO3]:
    hole_inv = jaxlie.SO3(info["hole_quat"]).inverse()
    return hole_inv.apply(info["start_pos"] - info["goal_pos"]), hole_inv @ jaxlie.SO3(info["start_quat"])


def track_waypoints(
    expert: Any,
    es: dict,
    obs: jax.Array,
    waypoints_p: jax.Array,
    waypoints_q: jax.Array,
    tol_p: jax.Array,
    tol_r: jax.Array,
) -> tuple[dict, jax.Array]:
    """Closed-loop tracking of minimum-jerk segments between hole-frame waypoints.

    Segment k runs from waypoint k to k+1 over es["durations"][k] seconds; the first carries a smooth
    lateral wobble that vanishes at both ends. The next segment starts only once the segment's time is up
    and the body is within (tol_p[k], tol_r[k]) of its end. The command, a P-controller on the reference,
    goes through a first-order low-pass filter with a random coefficient (the seed's "smoothing").
    """
    p, rot = observed_pose(obs)
    rot = jaxlie.SO3.from_matrix(rot)
    seg, clock = es["seg"], es["clock"] + expert.control_dt
    n_seg = waypoints_p.shape[0] - 1
    u = jnp.clip(clock / es["durations"][seg], 0.0, 1.0)
    s = min_jerk(u)
    pa, pb = waypoints_p[seg], waypoints_p[seg + 1]
    qa, qb = jaxlie.SO3(waypoints_q[seg]), jaxlie.SO3(waypoints_q[seg + 1])
    p_ref = pa + s * (pb - pa) + jnp.where(seg == 0, jnp.sin(math.pi * u), 0.0) * es["wobble"]
    r_ref = qa @ jaxlie.SO3.exp(s * (qa.inverse() @ qb).log())
    command = jnp.concatenate(
        [expert.position_gain * (p_ref - p), expert.rotation_gain * (r_ref @ rot.inverse()).log()]
    )
    reached = (
        (u >= 1.0)
        & (jnp.linalg.norm(p - pb) <= tol_p[seg])
        & (jnp.linalg.norm((rot.inverse() @ qb).log()) <= tol_r[seg])
    )
    advance = reached & (seg < n_seg - 1)
    action = es["action"] + es["smoothing"] * (command - es["action"])
    limit = jnp.array([expert.max_linear_velocity] * 3 + [expert.max_angular_velocity] * 3)
    action = jnp.clip(action, -limit, limit)
    new = {**es, "seg": jnp.where(advance, seg + 1, seg), "clock": jnp.where(advance, 0.0, clock), "action": action}
    return new, action


def init_waypoint_expert(expert: Any, rng: jax.Array) -> dict:
    """Random segment durations, wobble and smoothing: each demonstration is a little different."""
    k = jax.random.split(rng, 3)
    lo, hi = np.array(expert.durations, dtype=np.float32).T
    return {
        "seg": jnp.zeros((), jnp.int32),
        "clock": jnp.zeros(()),
        "durations": jax.random.uniform(k[0], lo.shape, minval=lo, maxval=hi),
        "wobble": jax.random.uniform(k[1], (3,), minval=-1.0, maxval=1.0) * jnp.array(expert.wobble),
        "smoothing": jax.random.uniform(k[2], (), minval=expert.smoothing[0], maxval=expert.smoothing[1]),
        "action": jnp.zeros(6),
    }

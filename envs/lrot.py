"""L-shape insertion-push-rotation, "LRot" (seed 002): insert an L through an opening, push it along a
channel to the goal, rotate it 90 degrees so it locks. Three reward phases, Cartesian velocity actions.

The L is a rectangular foot with a cylindrical shaft (a capsule) on its rear end; the body frame sits on
the shaft's axis at the foot's mid-height and the foot points along body +x (envs/assets/lrot.xml draws
the hole). In the hole frame (z up, top of the plate at z = 0, insertion point at the origin) the goal is
the shaft at (0, PUSH_DISTANCE) with the foot on the base pointing +x; it is inserted pointing -y
(rotation Rz(-90 deg)). No symmetry: one goal pose. Success: within 1 cm and 0.1 rad of it.

Phases (a pure function of the pose, so they switch back as soon as progress is undone):
  0 insertion: goal = seated under the opening, pointing -y;
  1 push:      the body is in the cavity below the height threshold (foot top under layer 2);
               goal = seated at the end of the channel, pointing -y;
  2 rotation:  also within `push_y_tolerance` of the goal along y; goal = the final pose.

Reward (seed 002 eq. 4.2), with every error taken to the current phase's goal:
  r = 3 if absorbing (success), else min(r_pos + r_rot + r_joint + r_align + r_pos_prog + r_rot_prog, 0) + C_k,
where C_k is the sum of the later phases' constants. Each constant is a lower bound of the next phase's
(position + rotation) reward over the states where that switch can happen, minus the most the progress
terms can change, so a forward switch never lowers the reward (see `phase_constants`).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from typing import ClassVar

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
from mujoco import mjx

from envs.base import ASSETS, State, load_model, non_negative, positive, within
from envs.velocity_task import (
    VelocityTask,
    VelocityTaskConfig,
    finite_obs,
    funnel,
    init_waypoint_expert,
    joint_reward,
    position_reward,
    rotation_error_mean,
    rotation_log,
    start_pose_in_hole_frame,
    track_waypoints,
)

# Geometry of envs/assets/lrot.xml, hole frame (m).
PUSH_DISTANCE = 0.08  # goal y of the shaft: the end of the slot (y = 86 mm) less the shaft radius
BASE_HEIGHT = -0.035  # the base plane
FOOT_HALF_HEIGHT = 0.0075
FOOT_REACH = 0.05  # the foot's far end from the body origin, along body x
FOOT_HALF_WIDTH = 0.012
ROOF_BOTTOM = -0.015  # underside of layer 2
SEATED_HEIGHT = BASE_HEIGHT + FOOT_HALF_HEIGHT  # body origin when the foot rests on the base
# Where the body origin can be once the foot is in layer 1 (the channel and the pocket), x and y.
CAVITY_X = (-0.015, 0.054)
CAVITY_Y = (-0.053, 0.096)
INSERT_ROTATION = -math.pi / 2  # about z: the foot points -y while it goes in and is pushed
N_PHASES = 3


@dataclasses.dataclass(frozen=True)
class LRotConfig(VelocityTaskConfig):
    """Everything a run may change about the task."""

    n_substeps: int = 10  # 10 x 4 ms physics = 25 Hz control
    horizon: int = 500  # control steps per episode (seed 002)
    # Velocity tracking (L + wrist 1 kg, 0.004 kg m^2): D = M / tracking_time.
    tracking_time: float = 0.02  # s
    max_linear_velocity: float = 0.1  # m/s, per-axis clip of the action
    max_angular_velocity: float = 1.5  # rad/s, per-axis clip of the action
    # Randomisation per episode (hole frame).
    hole_xy_range: float = 0.005  # +- m
    hole_yaw_range: float = 0.1  # +- rad
    start_xy_range: float = 0.06  # +- m, around the insertion point
    start_height: tuple[float, float] = (0.03, 0.09)  # m, body origin above the plate
    start_yaw_range: float = math.pi / 4  # +- rad about the insertion rotation
    start_tilt_range: float = 0.1  # +- rad about x and y
    # Phase thresholds.
    insert_height_margin: float = 0.001  # m: inserted once the foot's top is this close to layer 2's underside
    push_y_tolerance: float = 0.005  # m: rotation phase within this of the goal along y
    # Success (seed 002: 1 cm).
    success_pos_tol: float = 0.01  # m
    success_rot_tol: float = 0.1  # rad
    terminate_on_success: bool = True  # the goal is absorbing
    # Reward, seed 002 eq. 4.2.
    absorbing_reward: float = 3.0
    beta_pos: float = 5.0
    beta_rot: float = 10.0
    beta_joint: float = 5.0
    beta_align: float = 1.0  # |r_align| <= 2, as the seed states
    progress_clip: float = 0.5  # both progress terms are clipped to +- this
    w_pos: tuple[float, float, float] = (1.0, 1.0, 1.0)  # per hole-frame axis
    w_rot: tuple[float, float, float] = (1.0, 1.0, 1.0)
    funnel_u: float = 10.0  # 1/m^2
    funnel_v: float = 1.0
    funnel_alpha: float = 1e-4  # m^2

    def start_depth(self) -> float:
        """A bound on the foot's lowest point below the body origin over the start tilts (the yaw turns about
        z, so it does not lower it): a tilt of t about x and y lowers a point by at most (|x| + |y|) sin t."""
        within(self, "start_tilt_range", 0.0, math.pi / 2, "a +- tilt range; beyond pi/2 the L starts upside down")
        return FOOT_HALF_HEIGHT + (FOOT_REACH + FOOT_HALF_WIDTH) * math.sin(self.start_tilt_range)

    def validate(self) -> None:
        """Raises ValueError naming the first bad field (VelocityTaskConfig.validate, and LRot's ranges and
        phase thresholds)."""
        super().validate()
        non_negative(self, "hole_xy_range", "start_xy_range", "beta_align", "progress_clip")
        within(self, "hole_yaw_range", 0.0, math.pi, "a +- yaw range (pi: any yaw)")
        within(self, "start_yaw_range", 0.0, math.pi, "a +- yaw range (pi: any yaw)")
        # The threshold is the foot's top at layer 2's underside plus the margin: at most the plate's top, z = 0.
        within(self, "insert_height_margin", 0.0, -ROOF_BOTTOM, "the foot's top must be in the plate to count as in")
        positive(self, "push_y_tolerance")


def default_config() -> LRotConfig:
    return LRotConfig()


def phase_goals() -> tuple[np.ndarray, np.ndarray]:
    """Goal positions (hole frame, relative to the final goal) and rotation matrices of the three phases."""
    insert_rot = np.asarray(jaxlie.SO3.from_z_radians(INSERT_ROTATION).as_matrix())
    pos = np.array([[0.0, -PUSH_DISTANCE, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]], np.float32)
    rot = np.stack([insert_rot, insert_rot, np.eye(3)]).astype(np.float32)
    return pos, rot


class LRot(VelocityTask):
    """MJX LRot. `step` takes a hole-frame Cartesian velocity `[v, omega]`; `info['phase']` is the phase."""

    # 15 demonstrations (seed 002, Table 5.1). Entropy cost 0.01 against Brax's 1e-3: 5 of 6 MSVF + additive
    # seeds solve at 3M env steps against 2 of 6, whose failures settle jammed in the opening or turning
    # short of the goal (docs/performance.md).
    train_defaults: ClassVar[dict] = {**VelocityTask.train_defaults, "num_demos": 15, "entropy_cost": 0.01}

    def __init__(self, config: LRotConfig | None = None):
        self.config = config or default_config()
        super().__init__(load_model(ASSETS / "lrot.xml"), self.config, "lpeg")
        pos, rot = phase_goals()
        self._goal_pos, self._goal_rot = jnp.asarray(pos), jnp.asarray(rot)
        self._insert_height = ROOF_BOTTOM - FOOT_HALF_HEIGHT + self.config.insert_height_margin
        constants = self.phase_constants()
        # Phase k carries the constants of all later phases.
        self.phase_offsets = jnp.array([constants[0] + constants[1], constants[1], 0.0], jnp.float32)

    def _world_pose(self, qpos):
        return qpos[:3], jaxlie.SO3(qpos[3:7] / jnp.linalg.norm(qpos[3:7]))

    def goal_rotation(self, rotation: jax.Array) -> jax.Array:
        """The final pose's rotation (the foot along +x): one goal, no symmetry."""
        return jnp.eye(3, dtype=rotation.dtype)

    def _world_velocity(self, qpos, qvel):
        _, rot = self._world_pose(qpos)
        return qvel[:3], rot.apply(qvel[3:6])

    # ---------------------------------------------------------------- phases and reward
    def phase(self, p_h: jax.Array) -> jax.Array:
        """0 insertion, 1 push, 2 rotation, from the goal-relative hole-frame position alone."""
        c = self.config
        x, y = p_h[0], p_h[1] + PUSH_DISTANCE  # relative to the insertion point
        z = p_h[2] + SEATED_HEIGHT
        inserted = (
            (z < self._insert_height)
            & (z >= BASE_HEIGHT)
            & (x >= CAVITY_X[0])
            & (x <= CAVITY_X[1])
            & (y >= CAVITY_Y[0])
            & (y <= CAVITY_Y[1])
        )
        at_goal_y = jnp.abs(p_h[1]) <= c.push_y_tolerance
        return jnp.where(inserted, jnp.where(at_goal_y, 2, 1), 0)

    def phase_constants(self) -> list[float]:
        """[C_push, C_rotation]: the constants that enter the reward with the push and rotation phases.

        At a forward switch k -> k+1 at a state s, only the phase terms B = r_pos + r_rot + r_pos_prog +
        r_rot_prog can change (r_joint and r_align do not depend on the phase: every goal has the hole's z
        axis), and of those only the ones whose goal changes: insertion -> push moves the goal position (the
        rotation terms are identical), push -> rotation turns the goal rotation (the position terms are
        identical). For a term that changes, the old phase's r_pos or r_rot is <= 0 and the new one is at
        least minus its bound over the switching region; each progress term lies in [-clip, clip]. So
        B_{k+1} - B_k >= C_{k+1}, and since min(., 0) is monotone and 1-Lipschitz,
        min(A + B_{k+1}, 0) >= min(A + B_k, 0) + C_{k+1}: a forward switch never lowers the reward.
        Position bound: the funnel at the farthest corner of the switching region (inside the cavity, below
        the height threshold; and for the rotation phase within push_y_tolerance of the goal's y).
        Rotation bound: any rotation, |omega| <= pi.
        """
        c = self.config
        w_pos, w_rot = np.array(c.w_pos), np.array(c.w_rot)
        rot_bound = c.beta_rot * float(np.max(w_rot**2)) * math.pi**2 / 3
        z_range = (BASE_HEIGHT - SEATED_HEIGHT, self._insert_height - SEATED_HEIGHT)
        y_push = (CAVITY_Y[0] - PUSH_DISTANCE, CAVITY_Y[1] - PUSH_DISTANCE)
        y_rot = (-c.push_y_tolerance, c.push_y_tolerance)
        goals_p, goals_r = phase_goals()
        out = []
        for phase, y_range in ((1, y_push), (2, y_rot)):
            bound = 0.0
            if not np.allclose(goals_p[phase], goals_p[phase - 1]):
                corners = np.array(list(itertools.product(CAVITY_X, y_range, z_range)))
                e = float(np.max(np.linalg.norm(w_pos * (goals_p[phase] - corners), axis=-1)))
                bound += c.beta_pos * float(funnel(jnp.asarray(e), c.funnel_u, c.funnel_v, c.funnel_alpha))
                bound += 2 * c.progress_clip
            if not np.allclose(goals_r[phase], goals_r[phase - 1]):
                bound += rot_bound + 2 * c.progress_clip
            out.append(-bound)
        return out

    def reward_terms(self, x: jax.Array, prev_x: jax.Array, qvel: jax.Array, phase: jax.Array) -> dict:
        """Named, scaled seed-002 terms of phase `phase` for the pose x = [p, R] (hole frame, goal-relative),
        the previous step's pose `prev_x` and the joint velocities. Errors are to the phase's goal."""
        c = self.config
        w_pos, w_rot = jnp.array(c.w_pos), jnp.array(c.w_rot)
        goal_p, goal_r = self._goal_pos[phase], self._goal_rot[phase]
        p, r = x[:3], x[3:12].reshape(3, 3)
        p0, r0 = prev_x[:3], prev_x[3:12].reshape(3, 3)
        omega, omega0 = rotation_log(goal_r, r), rotation_log(goal_r, r0)
        clip = c.progress_clip
        return {
            "pos": position_reward(goal_p - p, w_pos, c.beta_pos, c.funnel_u, c.funnel_v, c.funnel_alpha),
            "rot": -c.beta_rot * rotation_error_mean(omega, w_rot),
            "joint": joint_reward(qvel, c.beta_joint),
            "align": -c.beta_align * jnp.linalg.norm(r[:, 2] - goal_r[:, 2]),
            # Seed: -beta_pos (|e_prev| - |e_cur|); the sign is flipped so that progress is rewarded, as the
            # seed intends (and as its rotation progress term does), and it is clipped like that one.
            "pos_progress": jnp.clip(
                c.beta_pos * (jnp.linalg.norm(goal_p - p0) - jnp.linalg.norm(goal_p - p)), -clip, clip
            ),
            "rot_progress": jnp.clip(
                rotation_error_mean(omega0, w_rot) - rotation_error_mean(omega, w_rot), -clip, clip
            ),
        }

    def reward(self, x: jax.Array, prev_x: jax.Array, qvel: jax.Array) -> tuple[jax.Array, dict]:
        """(reward, everything it came from) for a hole-frame pose; the phase follows from the pose."""
        c = self.config
        phase = self.phase(x[:3])
        terms = self.reward_terms(x, prev_x, qvel, phase)
        offset = self.phase_offsets[phase]
        final_omega = rotation_log(self._goal_rot[2], x[3:12].reshape(3, 3))
        distance, rotation_error = jnp.linalg.norm(x[:3]), jnp.linalg.norm(final_omega)
        success = (phase == 2) & (distance <= c.success_pos_tol) & (rotation_error <= c.success_rot_tol)
        shaped = jnp.minimum(sum(terms.values()), 0.0) + offset
        reward = jnp.where(success, c.absorbing_reward, shaped)
        aux = {
            "phase": phase,
            "terms": terms,
            "offset": offset,
            "success": success,
            "distance": distance,
            "rotation_error": rotation_error,
        }
        return reward, aux

    # ---------------------------------------------------------------- reset and step
    def reset(self, rng: jax.Array) -> State:
        c = self.config
        rng, *k = jax.random.split(rng, 7)
        hole_xy = jax.random.uniform(k[0], (2,), minval=-c.hole_xy_range, maxval=c.hole_xy_range)
        hole_pos = jnp.concatenate([hole_xy, jnp.zeros(1)])
        hole_rot = jaxlie.SO3.from_z_radians(
            jax.random.uniform(k[1], (), minval=-c.hole_yaw_range, maxval=c.hole_yaw_range)
        )
        start_xy = jax.random.uniform(k[2], (2,), minval=-c.start_xy_range, maxval=c.start_xy_range)
        start_z = jax.random.uniform(k[3], (), minval=c.start_height[0], maxval=c.start_height[1])
        start_pos = hole_pos + hole_rot.apply(jnp.concatenate([start_xy, start_z[None]]))
        yaw = INSERT_ROTATION + jax.random.uniform(k[4], (), minval=-c.start_yaw_range, maxval=c.start_yaw_range)
        tilt = jax.random.uniform(k[5], (2,), minval=-c.start_tilt_range, maxval=c.start_tilt_range)
        start_rot = (
            hole_rot
            @ jaxlie.SO3.from_z_radians(yaw)
            @ jaxlie.SO3.from_x_radians(tilt[0])
            @ jaxlie.SO3.from_y_radians(tilt[1])
        )
        data = self._data0.replace(
            qpos=jnp.concatenate([start_pos, start_rot.wxyz]),
            qvel=jnp.zeros(6),
            mocap_pos=hole_pos[None],
            mocap_quat=hole_rot.wxyz[None],
        )
        goal_pos = hole_pos + hole_rot.apply(jnp.array([0.0, PUSH_DISTANCE, SEATED_HEIGHT]))
        info = {
            "rng": rng,
            "hole_pos": hole_pos,
            "hole_quat": hole_rot.wxyz,
            "goal_pos": goal_pos,  # world, final goal; the origin of the observation's position
            "goal_quat": hole_rot.wxyz,  # world, final goal rotation
            "start_pos": start_pos,  # world
            "start_quat": start_rot.wxyz,
            "phase": jnp.zeros((), jnp.int32),
            "prev_x": jnp.zeros(12),  # the previous step's x = [p, R]: the progress terms' reference
        }
        p_h, r_h = self.hole_frame_pose(data.qpos, info)
        info["prev_x"] = jnp.concatenate([p_h, r_h.reshape(9)])
        s = self._evaluate(data, info, jnp.zeros((), bool))
        return s.replace(reward=jnp.zeros(()), done=jnp.zeros(()), metrics={**s.metrics, "success": jnp.zeros(())})

    def step(self, state: State, action: jax.Array) -> State:
        data, fault = self._simulate(state.data, action, state.info["hole_quat"])
        return self._evaluate(data, state.info, fault)

    def with_qpos(self, state: State, qpos: jax.Array) -> State:
        """`state` moved to the joint positions `qpos` at rest (hand-built states), same episode; the
        progress terms' reference is the new pose."""
        data = state.data.replace(qpos=qpos, qvel=jnp.zeros_like(state.data.qvel))
        p_h, r_h = self.hole_frame_pose(qpos, state.info)
        info = {**state.info, "prev_x": jnp.concatenate([p_h, r_h.reshape(9)])}
        return self._evaluate(data, info, jnp.zeros((), bool)).replace(reward=jnp.zeros(()), done=jnp.zeros(()))

    def _evaluate(self, data: mjx.Data, info: dict, fault: jax.Array) -> State:
        c = self.config
        p_h, r_h = self.hole_frame_pose(data.qpos, info)
        x = jnp.concatenate([p_h, r_h.reshape(9)])
        reward, aux = self.reward(x, info["prev_x"], data.qvel)
        info = {**info, "phase": aux["phase"], "prev_x": x}
        metrics = {
            "success": aux["success"].astype(jnp.float32),
            "distance": aux["distance"],
            "rotation_error": aux["rotation_error"],
            "phase": aux["phase"].astype(jnp.float32),
            "contact_force": self._contact_force(data),
            "nan_resets": fault.astype(jnp.float32),
            "reward_phase_offset": aux["offset"],
            **{f"reward_{k}": v for k, v in aux["terms"].items()},
        }
        # A faulty env's metrics come from its last good state; never let a NaN into the batch's means.
        metrics = {
            k: jnp.where(fault, jnp.nan_to_num(v, nan=0.0, posinf=0.0, neginf=0.0), v) for k, v in metrics.items()
        }
        done = fault | (aux["success"] & c.terminate_on_success)
        obs = finite_obs(self._obs(data, info), fault)
        return State(data, obs, jnp.where(fault, 0.0, reward), done.astype(jnp.float32), metrics, info)

    def _obs(self, data: mjx.Data, info: dict) -> jax.Array:
        """x = [p, R] goal-relative in the hole frame, the hole-frame velocities, and the phase one-hot."""
        return jnp.concatenate([super()._obs(data, info), jax.nn.one_hot(info["phase"], N_PHASES)])


# -------------------------------------------------------------------- expert
@dataclasses.dataclass(frozen=True)
class LRotExpert:
    """Scripted demonstrator: start -> lift position above the opening (foot pointing -y) -> down into
    layer 1 -> push along the channel until the shaft meets the end of the slot -> rotate +90 degrees.

    Closed loop on the observation's x = [p, R]; each segment starts once the last one is reached.
    Imperfections are smooth and random: segment durations, a lateral wobble on the approach that vanishes
    at the lift position, and a low-pass filter on the command.
    """

    control_dt: float
    lift_height: float = 0.0275  # m, body origin above the plate at the lift position: foot 20 mm above it
    press_depth: float = 0.003  # m, descent target below the seated height
    push_overshoot: float = 0.002  # m, push target beyond the goal: the shaft presses on the slot's end
    durations: tuple[tuple[float, float], ...] = ((2.2, 3.2), (1.0, 1.4), (1.5, 2.0), (1.7, 2.4))  # s
    wobble: tuple[float, float, float] = (0.015, 0.015, 0.0)  # m, peak deviation on the approach
    smoothing: tuple[float, float] = (0.35, 0.7)
    lift_tolerance: tuple[float, float] = (0.001, 0.02)  # m, rad: aligned enough to go down
    inserted_tolerance: float = 0.0015  # m beyond the press depth: in layer 1, ready to push
    pushed_tolerance: float = 0.001  # m beyond the overshoot: at the slot's end, ready to rotate
    position_gain: float = 5.0  # 1/s
    rotation_gain: float = 5.0  # 1/s
    max_linear_velocity: float = 0.1
    max_angular_velocity: float = 1.5

    def init(self, rng: jax.Array) -> dict:
        return init_waypoint_expert(self, rng)

    def act(self, expert_state: dict, state: State) -> tuple[dict, jax.Array]:
        """(new expert state, hole-frame velocity action) for the next control period."""
        p0, r0 = start_pose_in_hole_frame(state.info)
        insert = jaxlie.SO3.from_z_radians(INSERT_ROTATION)
        lift = jnp.array([0.0, -PUSH_DISTANCE, self.lift_height - SEATED_HEIGHT])
        down = jnp.array([0.0, -PUSH_DISTANCE, -self.press_depth])
        pushed = jnp.array([0.0, self.push_overshoot, 0.0])
        waypoints_p = jnp.stack([p0, lift, down, pushed, pushed])
        waypoints_q = jnp.stack([r0.wxyz, insert.wxyz, insert.wxyz, insert.wxyz, jaxlie.SO3.identity().wxyz])
        tol_p = jnp.array(
            [
                self.lift_tolerance[0],
                self.press_depth + self.inserted_tolerance,
                self.push_overshoot + self.pushed_tolerance,
                1.0,
            ]
        )
        tol_r = jnp.array([self.lift_tolerance[1], 0.05, 0.05, 1.0])
        return track_waypoints(self, expert_state, state.obs, waypoints_p, waypoints_q, tol_p, tol_r)

"""Bring near, and bring near + orient (HinDRL's second and third tasks), goal-conditioned.

A floating parallel gripper over a table (envs/assets/bring_near.xml) must pick up a box that rests at a
random place and carry it to a target position above the table, drawn anew every episode (a mocap
marker, visual only): reach, grasp, lift, carry. With `orient`, the object is a bar at a random yaw, the
gripper turns about the vertical, and the bar must also match the target's yaw (up to the bar's 180°
symmetry): reach, grasp, lift, align.

The hand follows a Cartesian velocity command through a force m k_v (v_cmd − v) plus its own weight (and a
yaw torque I k_v (ω_cmd − ω)); each finger is pushed closed (grip > 0) or open (grip < 0) with a force
grip · grip_force. The goal is encoded with its progress (the paper's time-consistent representation):

    ψ(s) = [object position, progress_scale · held (, orient_scale · (cos 2θ, sin 2θ))]

with held = the object between both pads, touching them, and off the table, and θ the yaw of the bar's long
axis (2θ: a bar turned by 180° is the same bar). ψ(g) is the target as the finished state: [target
position, progress_scale (, orient_scale · (cos 2θ_g, sin 2θ_g))]. So an object at the target that is not
held (thrown there) is progress_scale from the goal, and a bar whose yaw is off by δ is 2 orient_scale
|sin δ| from it. The reward is 1[‖ψ(s') − ψ(g)‖ < goal_epsilon] (envs.goal_task); episodes end only at the
horizon (or on a physics fault), so relabelled transitions keep their discount.

goal_epsilon (0.02) is taken from the demonstrations, as the paper does: the expert's final states lie
within 2 mm of ψ(g), and three in four of its steps that move ψ move it under 0.016 (docs/tasks.md gives
the measured numbers); 0.02 admits the final states with room while still needing the object held
(progress_scale 0.1 > ε), within 2 cm of the target and, with `orient`, its yaw within about 0.1 rad
(asin(ε / (2 orient_scale)) at orient_scale 0.1).
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs.base import (
    ASSETS,
    GRAVITY,
    MjxEnv,
    State,
    TaskConfig,
    finished_state,
    mjx,
    ordered,
    physics_fault,
    positive,
    require,
    validate_config,
)
from envs.goal_task import GoalTask

# The gripper's geometry (envs/assets/bring_near.xml): the pads' inner faces lie OPEN_HALF_GAP either side
# of the grasp centre with the fingers open, and a finger joint's position is how far its pad has closed.
OPEN_HALF_GAP = 0.04
FINGER_CLOSED = 0.038  # the finger joints' upper limit
PAD_HALF = (0.012, 0.005, 0.02)  # the pads' half sizes in the hand frame
HAND_Z_MIN = 0.022  # the hand's z limit: the pads' lower edges stay 2 mm above the table


@dataclasses.dataclass(frozen=True)
class BringNearConfig(TaskConfig):
    orient: bool = False  # the bar variant: the hand turns, and the bar's yaw must match the target's
    horizon: int = 80  # control steps per episode (1.6 s at 50 Hz)
    n_substeps: int = 10  # 10 x 2 ms physics = 50 Hz control
    max_speed: float = 0.8  # m/s per axis at an action of +-1
    max_yaw_rate: float = 4.0  # rad/s at an action of +-1 (orient)
    kv: float = 40.0  # 1/s: force = mass kv (v_command - v), a velocity time constant of 25 ms
    grip_force: float = 10.0  # N per finger at a grip of +-1
    object_half_size: tuple[float, float, float] = (0.02, 0.02, 0.02)  # m: the cube
    bar_half_size: tuple[float, float, float] = (0.06, 0.015, 0.02)  # m: the bar (orient), long along x
    object_range: float = 0.1  # m: the object starts in [-r, r]^2 on the table
    target_range: float = 0.1  # m: the target's x and y in [-r, r]
    target_height: tuple[float, float] = (0.08, 0.16)  # m: the target's (the object's centre's) height
    min_separation: float = 0.08  # m between the object's start and the target, horizontally
    hand_range: float = 0.1  # m: the hand starts with x, y in [-r, r] ...
    hand_height: tuple[float, float] = (0.1, 0.18)  # m: ... and z in this range, fingers open
    lift_height: float = 0.01  # m above its resting height: the object counts as off the table
    goal_epsilon: float = 0.02  # in goal space: the reward's threshold
    progress_scale: float = 0.1  # m: how far "not held" lies from the goal in goal space
    orient_scale: float = 0.1  # m per unit of (cos 2θ, sin 2θ) in goal space (orient)

    def validate(self) -> None:
        super().validate()
        positive(self, "horizon", "n_substeps", "max_speed", "max_yaw_rate", "kv", "grip_force", "goal_epsilon")
        positive(self, "object_half_size", "bar_half_size", "lift_height", "orient_scale")
        half = self.bar_half_size if self.orient else self.object_half_size
        require(
            self,
            "bar_half_size" if self.orient else "object_half_size",
            half[1] < OPEN_HALF_GAP - 0.005 and 2 * half[1] > 2 * (OPEN_HALF_GAP - FINGER_CLOSED) + 0.004,
            f"the half width (y) must be in (0.003, {OPEN_HALF_GAP - 0.005}) m: between the open and the closed pads",
        )
        for name in ("object_range", "target_range", "hand_range"):
            require(self, name, 0 <= getattr(self, name) <= 0.2, "must be in [0, 0.2] m (inside the hand's +-0.3 m)")
        lifted, clear = 2 * half[2] + self.lift_height, 2 * half[2] + 0.03
        ordered(self, "target_height", lifted, 0.3, "above the lifted object, below the hand's reach")
        ordered(self, "hand_height", clear, 0.3, "the pads clear of the object, below the joint limit")
        span = 2 * math.hypot(self.object_range, self.target_range)
        require(self, "min_separation", 0 <= self.min_separation < span, f"must be in [0, {span:.3g}) m")
        require(
            self,
            "progress_scale",
            self.progress_scale > self.goal_epsilon,
            f"must be above goal_epsilon ({self.goal_epsilon}), or the goal would not need the object held",
        )


def default_config() -> BringNearConfig:
    return BringNearConfig()


def orient_config() -> BringNearConfig:
    """The bring near + orient variant's defaults: the bar, the yaw hinge, the yaw in ψ."""
    return BringNearConfig(orient=True)


def _wrap_half_turn(angle: jax.Array) -> jax.Array:
    """An angle modulo π, into [-π/2, π/2): the bar's yaw error (a bar turned by π is the same bar)."""
    return jnp.mod(angle + jnp.pi / 2, jnp.pi) - jnp.pi / 2


def _build_model(c: BringNearConfig) -> mujoco.MjModel:
    """The asset with the config's object size; without `orient`, the yaw hinge and its motor dropped."""
    spec = mujoco.MjSpec.from_file(str(ASSETS / "bring_near.xml"))
    half = c.bar_half_size if c.orient else c.object_half_size
    spec.geom("object").size = list(half)
    spec.geom("target").size = list(half)
    spec.body("object").pos = [0, 0, half[2]]
    if not c.orient:
        spec.delete(spec.actuator("tyaw"))
        spec.delete(spec.joint("yaw"))
    return spec.compile()


class BringNear(GoalTask, MjxEnv):
    """`step` takes [v_x, v_y, v_z, grip] in [-1, 1] (x max_speed; grip > 0 closes), with `orient` [v_x,
    v_y, v_z, ω_z, grip] (ω_z x max_yaw_rate). Observation: the hand's position and velocity (with `orient`
    also cos, sin of its yaw and its yaw rate), the two finger positions, the object's position, velocity,
    offset from the hand and quaternion, held (with `orient` the bar's (cos 2θ, sin 2θ)), then the goal ψ(g)
    (4, with `orient` 6)."""

    action_kind = "gripper_velocity"
    train_defaults: ClassVar[dict] = {"base": "none", "episode_length": 80}

    def __init__(self, config: BringNearConfig | None = None):
        self.config = c = config or default_config()
        validate_config(c)
        super().__init__(_build_model(c), c.n_substeps)
        m = self.mj_model
        self.goal_size = 6 if c.orient else 4
        self._half = jnp.asarray(c.bar_half_size if c.orient else c.object_half_size)
        self._n_hand = 4 if c.orient else 3  # the hand's dofs: x, y, z (, yaw), first in qpos and qvel
        self.finger_qpos = [int(m.jnt_qposadr[m.joint(n).id]) for n in ("finger_left", "finger_right")]
        self._obj = int(m.jnt_qposadr[m.joint("object").id])  # the free joint's qpos address
        self._obj_v = int(m.jnt_dofadr[m.joint("object").id])
        # The controller's masses: the diagonal of the mass matrix of the hand's dofs (the hand and fingers
        # for the slides, their inertia about z for the yaw), and the weight it cancels.
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        dense = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, dense)
        self._inertia = jnp.asarray(np.diag(dense)[: self._n_hand])
        self._weight = float(m.body_subtreemass[m.body("hand").id] * GRAVITY)

    @property
    def action_size(self) -> int:
        return self._n_hand + 1

    @property
    def horizon(self) -> int:
        return int(self.config.horizon)

    @property
    def goal_epsilon(self) -> float:
        return float(self.config.goal_epsilon)

    # ---------------------------------------------------------------- state features
    def _hand(self, data) -> tuple[jax.Array, jax.Array]:
        """The grasp centre's position and the hand's yaw (0 without `orient`)."""
        yaw = data.qpos[3] if self.config.orient else jnp.zeros(())
        return data.qpos[:3], yaw

    def _object(self, data) -> tuple[jax.Array, jax.Array]:
        """The object's position and the yaw of its x axis (the bar's long axis) projected on the table."""
        pos = data.qpos[self._obj : self._obj + 3]
        q = data.qpos[self._obj + 3 : self._obj + 7]
        w, x, y, z = q[0], q[1], q[2], q[3]
        axis_x, axis_y = 1 - 2 * (y * y + z * z), 2 * (x * y + w * z)
        return pos, jnp.arctan2(axis_y, axis_x)

    def grasped(self, data) -> jax.Array:
        """Whether the object lies between the pads and touches both: the gap between the pads' inner faces
        is the object's width across them (within 4 mm: contact is soft), and the object's centre lies
        between the pads' faces in the hand frame."""
        hand, yaw = self._hand(data)
        obj, theta = self._object(data)
        c, s = jnp.cos(yaw), jnp.sin(yaw)
        d = obj - hand
        local = jnp.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2]])
        rel = theta - yaw
        a, b = self._half[0], self._half[1]
        width = 2 * (jnp.abs(a * jnp.sin(rel)) + jnp.abs(b * jnp.cos(rel)))
        length = jnp.abs(a * jnp.cos(rel)) + jnp.abs(b * jnp.sin(rel))
        q = data.qpos[jnp.array(self.finger_qpos)]
        gap = 2 * OPEN_HALF_GAP - q[0] - q[1]
        touching = (jnp.abs(gap - width) < 0.004) & (q.max() < FINGER_CLOSED - 1e-3)
        centred = (
            (jnp.abs(local[0]) < length + PAD_HALF[0] - 0.004)
            & (jnp.abs(local[1] - (q[1] - q[0]) / 2) < 0.004)
            & (jnp.abs(local[2]) < self._half[2] + PAD_HALF[2])
        )
        return touching & centred

    def held(self, data) -> jax.Array:
        """Grasped and off the table (its centre `lift_height` above its resting height), as 0 or 1."""
        obj, _ = self._object(data)
        lifted = obj[2] > self._half[2] + self.config.lift_height
        return (self.grasped(data) & lifted).astype(jnp.float32)

    # ---------------------------------------------------------------- goals
    def encode(self, position: jax.Array, held: jax.Array, yaw: jax.Array | None = None) -> jax.Array:
        """ψ: the object's position, held and (with `orient`) its yaw in goal space, [goal_size]."""
        c = self.config
        parts = [position, (c.progress_scale * held)[None]]
        if c.orient:
            parts.append(c.orient_scale * jnp.stack([jnp.cos(2 * yaw), jnp.sin(2 * yaw)]))
        return jnp.concatenate(parts)

    def _achieved(self, data) -> jax.Array:
        position, yaw = self._object(data)
        return self.encode(position, self.held(data), yaw)

    def achieved_goal(self, state: State) -> jax.Array:
        return self._achieved(state.data)

    def goal(self, info: dict) -> jax.Array:
        """ψ(g): the object at the target (at its yaw), held."""
        return self.encode(info["target"], jnp.ones(()), info["target_yaw"])

    def retarget(self, state: State, target: jax.Array, target_yaw: jax.Array | float = 0.0) -> State:
        """The same physical state given another target (and yaw): its observation, reward and metrics as
        the task computes them for that goal. For checks that a relabelled goal gets the task's own reward."""
        info = {**state.info, "target": jnp.asarray(target), "target_yaw": jnp.asarray(target_yaw, jnp.float32)}
        return self._evaluate(state.data, info, jnp.zeros((), bool), None)

    def demonstrator(self) -> BringNearExpert:
        return BringNearExpert(
            control_dt=self.dt,
            max_speed=self.config.max_speed,
            max_yaw_rate=self.config.max_yaw_rate,
            orient=self.config.orient,
        )

    # ---------------------------------------------------------------- episodes
    def reset(self, rng: jax.Array) -> State:
        c = self.config
        rng, k_obj, k_yaw, k_target, k_tyaw, k_hand = jax.random.split(rng, 6)
        obj_xy = jax.random.uniform(k_obj, (2,), minval=-c.object_range, maxval=c.object_range)
        # The target: of 16 candidates, the first at least min_separation from the object.
        k_txy, k_tz = jax.random.split(k_target)
        cand = jax.random.uniform(k_txy, (16, 2), minval=-c.target_range, maxval=c.target_range)
        far = jnp.linalg.norm(cand - obj_xy, axis=-1) >= c.min_separation
        target_z = jax.random.uniform(k_tz, (1,), minval=c.target_height[0], maxval=c.target_height[1])
        target = jnp.concatenate([cand[jnp.argmax(far)], target_z])
        k_hxy, k_hz = jax.random.split(k_hand)
        hand = jnp.concatenate(
            [
                jax.random.uniform(k_hxy, (2,), minval=-c.hand_range, maxval=c.hand_range),
                jax.random.uniform(k_hz, (1,), minval=c.hand_height[0], maxval=c.hand_height[1]),
            ]
        )
        if c.orient:
            yaw = jax.random.uniform(k_yaw, (), minval=-jnp.pi / 2, maxval=jnp.pi / 2)
            target_yaw = jax.random.uniform(k_tyaw, (), minval=-jnp.pi / 2, maxval=jnp.pi / 2)
            hand = jnp.concatenate([hand, jnp.zeros(1)])
        else:
            yaw = target_yaw = jnp.zeros(())
        obj_quat = jnp.array([jnp.cos(yaw / 2), 0.0, 0.0, jnp.sin(yaw / 2)])
        obj = jnp.concatenate([obj_xy, self._half[2:3], obj_quat])
        qpos = self._data0.qpos.at[: self._n_hand].set(hand).at[self._obj : self._obj + 7].set(obj)
        target_quat = jnp.array([jnp.cos(target_yaw / 2), 0.0, 0.0, jnp.sin(target_yaw / 2)])
        data = self._data0.replace(qpos=qpos, mocap_pos=target[None], mocap_quat=target_quat[None])
        # Poses only: the first step computes the contacts and forces itself (and a full forward pass here
        # would compile the collision code a second time).
        data = mjx.kinematics(self.mjx_model, data)
        info = {"rng": rng, "target": target, "target_yaw": target_yaw}
        return self._evaluate(data, info, jnp.zeros((), bool), jnp.zeros(()))

    def step(self, state: State, action: jax.Array) -> State:
        c = self.config
        action = jnp.clip(action, -1.0, 1.0)
        scale = jnp.array([c.max_speed] * 3 + ([c.max_yaw_rate] if c.orient else []))
        command = scale * action[: self._n_hand]
        grip = c.grip_force * action[-1]
        n = self._n_hand

        def substep(_, d):
            force = self._inertia * c.kv * (command - d.qvel[:n])
            force = force.at[2].add(self._weight)
            return mjx.step(self.mjx_model, d.replace(ctrl=jnp.concatenate([force, jnp.stack([grip, grip])])))

        data = jax.lax.fori_loop(0, c.n_substeps, substep, state.data)
        fault = physics_fault(data)
        data = jax.tree.map(lambda old, new: jnp.where(fault, old, new), state.data, data)
        return self._evaluate(data, state.info, fault, None)

    def reward_terms(self, achieved: jax.Array, goal: jax.Array) -> dict[str, jax.Array]:
        """Named reward terms; the reward is their sum: the goal indicator alone (a sparse reward)."""
        return {"at_goal": self.goal_reward(achieved, goal)}

    def _evaluate(self, data, info: dict, fault: jax.Array, reward: jax.Array | None) -> State:
        c = self.config
        hand, yaw = self._hand(data)
        obj, theta = self._object(data)
        grasped, held = self.grasped(data), self.held(data)
        lift = obj[2] - self._half[2]
        # What the expert reads of the state (and nothing of the goal but the target it carries to).
        info = {
            **info,
            "hand": hand,
            "hand_yaw": yaw,
            "object": obj,
            "object_yaw": theta,
            "object_lift": lift,
            "grasped": grasped.astype(jnp.float32),
        }
        achieved, goal = self.encode(obj, held, theta), self.goal(info)
        terms = self.reward_terms(achieved, goal)
        hand_part = [hand, data.qvel[:3]]
        if c.orient:
            hand_part += [jnp.stack([jnp.cos(yaw), jnp.sin(yaw), data.qvel[3]])]
        fingers = data.qpos[jnp.array(self.finger_qpos)]
        obj_vel = data.qvel[self._obj_v : self._obj_v + 3]
        quat = data.qpos[self._obj + 3 : self._obj + 7]
        # The target enters only through ψ(g): everything else is the state's, so a relabelled goal leaves
        # nothing in the observation that still points at the old one.
        obj_part = [obj, obj_vel, obj - hand, quat, held[None]]
        if c.orient:
            obj_part += [jnp.stack([jnp.cos(2 * theta), jnp.sin(2 * theta)])]
        obs = jnp.concatenate([*hand_part, fingers, *obj_part, goal])
        obs = jnp.nan_to_num(obs)  # a faulty state (kept, ended) must not poison a batch
        metrics = {
            "success": terms["at_goal"],
            "goal_distance": jnp.linalg.norm(achieved - goal),
            "distance": jnp.linalg.norm(obj - info["target"]),  # m, the object's centre from the target
            "held": held,
            "object_height": lift,
            "nan_resets": fault.astype(jnp.float32),
        }
        return finished_state(data, obs, terms, fault, metrics, info, reward)


@dataclasses.dataclass(frozen=True)
class BringNearExpert:
    """Knows the object and the target: moves the open hand above the object (turned to the bar's yaw,
    with `orient`), descends around it, closes, lifts it clear of the table, carries it to the target
    (turning the bar to the target's yaw) and holds it there; if the grasp is lost it goes back for the
    object. Velocities are `gain` times the remaining error, saturated at the task's limits. Stateless: each
    phase is read off the state."""

    control_dt: float
    max_speed: float = 0.8  # m/s: the task's action scale
    max_yaw_rate: float = 4.0  # rad/s
    orient: bool = False
    gain: float = 15.0  # 1/s
    yaw_gain: float = 10.0  # 1/s
    hover: float = 0.05  # m above the object's centre: where the hand lines up before descending
    clear: float = 0.04  # m: the object is lifted this high above its rest before it is carried sideways

    def init(self, rng: jax.Array) -> dict:
        return {}

    def act(self, expert_state: dict, state: State) -> tuple[dict, jax.Array]:
        info = state.info
        hand, yaw, obj, theta = info["hand"], info["hand_yaw"], info["object"], info["object_yaw"]
        grasped, lift, target = info["grasped"] > 0, info["object_lift"], info["target"]
        # Carrying: lift straight up to `clear` first, then move the object to the target.
        up = jnp.array([obj[0], obj[1], obj[2] + self.clear - lift])
        carry_to = jnp.where(lift > self.clear - 0.01, target, up)
        carry_v = self.gain * (carry_to - obj)
        carry_w = self.yaw_gain * _wrap_half_turn(info["target_yaw"] - theta)
        # Reaching: line up above the object (and with the bar), then descend around it and close.
        yaw_err = _wrap_half_turn(theta - yaw)
        xy_err = obj[:2] - hand[:2]
        aligned = (jnp.linalg.norm(xy_err) < 0.006) & (jnp.abs(yaw_err) < 0.06 if self.orient else True)
        grasp_z = jnp.maximum(obj[2] + 0.004, HAND_Z_MIN + 0.002)
        reach_z = jnp.where(aligned, grasp_z, obj[2] + self.hover)
        reach_v = self.gain * jnp.concatenate([xy_err, (reach_z - hand[2])[None]])
        close = aligned & (jnp.abs(hand[2] - grasp_z) < 0.004)
        reach_w = self.yaw_gain * yaw_err
        v = jnp.where(grasped, carry_v, reach_v)
        w = jnp.where(grasped, carry_w, reach_w)
        grip = jnp.where(grasped | close, 1.0, -1.0)
        parts = [jnp.clip(v / self.max_speed, -1, 1)]
        if self.orient:
            parts.append(jnp.clip(w / self.max_yaw_rate, -1, 1)[None])
        parts.append(grip[None])
        return expert_state, jnp.concatenate(parts)

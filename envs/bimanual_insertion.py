"""Bimanual insertion (HinDRL's fourth task), goal-conditioned.

Two floating end effectors (envs/assets/bimanual_insertion.xml), free bodies with no arm and no table (the
controllers cancel their weight, so nothing needs to rest on anything): one holds a square peg (20 mm,
its front face the tip) as part of its body, the other a square socket (a 25 mm hole, 2.5 mm clearance
per side, 35 mm deep: four box walls and a bottom) as part of its. Both start apart at random positions,
each turned by a random few degrees about the vertical; they must be brought together, the peg's axis
lined up with the hole's (the pair starts up to 0.4 rad apart, and the hole admits about 0.14 rad at
full depth), and the peg inserted to the bottom. A box peg, not a capsule: a capsule's round tip slid into the
hole from 5 mm off its axis, so the mouth itself did the aiming; the box's flat face rests on the rim
beyond the clearance.

Each hand is under a Cartesian impedance about its reference point (the peg's tip; the centre of the
hole's mouth), applied as a wrench at its centre of mass:

- translation: a force m k_v (v_cmd − v), at most `force_limit` in norm, plus m g (its weight
  cancelled) tracks a commanded velocity. Velocity tracking rather than a spring to an integrated target
  position: no target hidden from the observation, and a push against a wall is bounded however long it
  lasts (a target integrated into the wall would wind up), the compliance an insertion needs. It is
  bring_near's controller, so the off-policy presets carry over.
- rotation: a critically damped spring I (ω_n² e + 2 ω_n (ω_cmd ẑ − ω)) towards a level orientation at a
  target yaw that the yaw-rate command moves (at most `max_yaw_lead` ahead of the hand's yaw; the lead is
  observed). A spring, not a damper alone: a peg pushed from behind against its tip is unstable in
  rotation (it buckles, and with yaw damping alone the pair spun about the vertical under a steady push),
  and the spring's stiffness I ω_n² (about 0.9 N m/rad) is above the push's lever, force_limit times the
  7.6 cm from the peg's tip to its hand's centre of mass (0.4 N m/rad).

Zero action holds both hands where they are.

The goal is encoded in the socket's frame (the paper's time-consistent representation: features that
move steadily from start to finish, wherever in space the hands meet):

    ψ(s) = [tip, orient_scale · (a − x̂)]

with tip the peg's tip in the socket's frame (x the depth past the mouth, negative outside; y, z off the
hole's axis) and a the peg's axis in that frame (x̂ when lined up; ‖a − x̂‖ = 2 sin(δ/2) for an angle δ
between the axes, and a peg turned around is 2 orient_scale away). ψ(g) is the finished insertion,
[DEPTH, 0, 0, 0, 0, 0], the same every episode: the tip on the hole's bottom on its axis, the peg lined
up. A goal fixed in the socket's frame, not a meeting point in the world: every relabelled goal is then a
relative configuration the hands can reach from any start, wherever they are (HER's future goals are the
pair's own relative poses), and the demonstrations' states all lie on one approach-align-insert path in
that frame, so HinDRL's goals from them lead along it to the real goal; a world meeting point would add
goal entries in which the demonstrations' states belong to other episodes. The insertion depth needs no
flag of its own: the tip's x is the depth, and the walls and the bottom make a tip within ε of the goal
reachable only inside the hole (`goal_epsilon` < DEPTH / 2: past half its depth; outside the walls the tip
is at least 27.5 mm off the axis). The reward is 1[‖ψ(s') − ψ(g)‖ < goal_epsilon] (envs.goal_task);
episodes end only at the horizon (or on a physics fault).

goal_epsilon (0.01) is taken from the demonstrations, as the paper does (docs/tasks.md gives the measured
numbers): the expert's final states lie within 0.0001 of ψ(g) (the tip pressed on the bottom, on the
axis), and of its steps that move ψ the median moves it 0.004 (the insertion at 0.2 m/s) and three in four
under 0.0125; 0.01 (their 73rd percentile) admits the final states with room while needing the tip past 25
mm of the 35 mm depth and the axes within 0.05 rad (2 arcsin(ε / (2 orient_scale))).
"""

from __future__ import annotations

import dataclasses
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
    load_model,
    mjx,
    physics_fault,
    positive,
    require,
    validate_config,
    within,
)
from envs.goal_task import GoalTask

# The socket's geometry (envs/assets/bimanual_insertion.xml), in its frame: x into the hole from its mouth.
DEPTH = 0.035  # m from the mouth to the bottom's inner face
HALF_WIDTH = 0.0125  # m: the hole's half side
PEG_HALF_WIDTH = 0.01  # m: the peg's half side
CLEARANCE = HALF_WIDTH - PEG_HALF_WIDTH  # m per side: how far the tip can sit off the axis inside
HANDS = ("peg_hand", "socket_hand")


@dataclasses.dataclass(frozen=True)
class BimanualInsertionConfig(TaskConfig):
    horizon: int = 100  # control steps per episode (2 s at 50 Hz)
    n_substeps: int = 10  # 10 x 2 ms physics = 50 Hz control
    max_speed: float = 0.5  # m/s per axis and hand at an action of +-1
    max_yaw_rate: float = 2.0  # rad/s per hand at an action of +-1
    kv: float = 40.0  # 1/s: force = mass kv (v_command - v), a velocity time constant of 25 ms ...
    force_limit: float = 5.0  # N: ... of at most this norm (besides the weight), as an arm's force limit
    rotation_frequency: float = 60.0  # rad/s: the orientation spring's natural frequency (critically damped)
    max_yaw_lead: float = 0.1  # rad: how far the yaw target may run ahead of the hand's yaw
    separation: float = 0.2  # m along x between the tip's and the mouth's nominal starts
    start_range: float = 0.04  # m: each reference point starts in a cube of this half side about its nominal start
    start_height: float = 0.3  # m: the nominal starts' height (no table: only for the camera)
    yaw_range: float = 0.2  # rad: each hand starts turned by up to this about the vertical
    goal_epsilon: float = 0.01  # in goal space: the reward's threshold
    orient_scale: float = 0.2  # m per unit of the peg's axis off the hole's, in goal space

    def validate(self) -> None:
        super().validate()
        positive(self, "horizon", "n_substeps", "max_speed", "max_yaw_rate", "kv", "force_limit")
        positive(self, "rotation_frequency", "max_yaw_lead", "goal_epsilon", "orient_scale")
        within(self, "start_range", 0.0, 0.1, "inside the camera's view")
        within(self, "yaw_range", 0.0, 0.5, "a few degrees: the peg must start pointing at the socket's side")
        gap = self.separation - 2 * self.start_range
        require(
            self,
            "separation",
            0.05 <= gap and self.separation <= 0.5,
            f"must leave the tip at least 0.05 m outside the mouth (separation - 2 start_range = {gap:.3g}), "
            "and be at most 0.5 m",
        )
        require(
            self,
            "goal_epsilon",
            self.goal_epsilon < DEPTH / 2,
            f"must be below half the hole's depth ({DEPTH / 2} m), or a tip short of it would count as inserted",
        )


def default_config() -> BimanualInsertionConfig:
    return BimanualInsertionConfig()


def _quat_to_mat(q: jax.Array) -> jax.Array:
    """Rotation matrices of unit quaternions (w, x, y, z), [..., 4] -> [..., 3, 3]."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return jnp.stack([jnp.stack(r, -1) for r in rows], -2)


def _wrap(angle: jax.Array) -> jax.Array:
    """An angle into [-π, π)."""
    return jnp.mod(angle + jnp.pi, 2 * jnp.pi) - jnp.pi


def _yaw_matrix(yaw: jax.Array) -> jax.Array:
    """Rotations about the vertical, [...] -> [..., 3, 3]."""
    c, s, z, o = jnp.cos(yaw), jnp.sin(yaw), jnp.zeros_like(yaw), jnp.ones_like(yaw)
    return jnp.stack([jnp.stack([c, -s, z], -1), jnp.stack([s, c, z], -1), jnp.stack([z, z, o], -1)], -2)


def _yaw_quat(yaw: jax.Array) -> jax.Array:
    return jnp.stack([jnp.cos(yaw / 2), jnp.zeros_like(yaw), jnp.zeros_like(yaw), jnp.sin(yaw / 2)], -1)


class BimanualInsertion(GoalTask, MjxEnv):
    """`step` takes [v_peg (3), v_socket (3), ω_peg, ω_socket] in [-1, 1]: each hand's reference point's
    velocity (x max_speed, world frame) and yaw rate (x max_yaw_rate). Observation: per hand (peg, then
    socket) its reference point's position and velocity, its quaternion (w >= 0), its angular velocity and
    its yaw target's lead over its yaw; the tip and the peg's axis in the socket's frame; then the goal ψ(g)
    (6)."""

    action_kind = "bimanual_velocity"
    train_defaults: ClassVar[dict] = {"base": "none", "episode_length": 100}
    goal_size = 6

    def __init__(self, config: BimanualInsertionConfig | None = None):
        self.config = c = config or default_config()
        validate_config(c)
        super().__init__(load_model(ASSETS / "bimanual_insertion.xml"), c.n_substeps)
        m = self.mj_model
        self._bodies = jnp.array([m.body(n).id for n in HANDS])
        # Each hand's mass and its inertia about its centre of mass in its own frame: what the controller
        # scales its gains by, and the weight it cancels.
        mass, inertia = [], []
        for name in HANDS:
            b = m.body(name).id
            rot = np.zeros(9)
            mujoco.mju_quat2Mat(rot, m.body_iquat[b])
            rot = rot.reshape(3, 3)
            mass.append(m.body_mass[b])
            inertia.append(rot @ np.diag(m.body_inertia[b]) @ rot.T)
        self._mass = jnp.asarray(mass, jnp.float32)
        self._inertia = jnp.asarray(np.stack(inertia), jnp.float32)
        self.inserted_goal = jnp.array([DEPTH, 0.0, 0.0, 0.0, 0.0, 0.0])  # ψ of the finished insertion

    @property
    def action_size(self) -> int:
        return 8

    @property
    def horizon(self) -> int:
        return int(self.config.horizon)

    @property
    def goal_epsilon(self) -> float:
        return float(self.config.goal_epsilon)

    # ---------------------------------------------------------------- state features
    def _hands(self, data) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
        """Per hand [2, ...]: its reference point's position and velocity (world), its rotation matrix and
        its angular velocity (world)."""
        q, v = data.qpos.reshape(2, 7), data.qvel.reshape(2, 6)
        rot = _quat_to_mat(q[:, 3:7] / jnp.linalg.norm(q[:, 3:7], axis=-1, keepdims=True))
        omega = jnp.einsum("hij,hj->hi", rot, v[:, 3:6])  # a free joint's angular velocity is in its body frame
        return q[:, :3], v[:, :3], rot, omega

    @staticmethod
    def _yaw(rot: jax.Array) -> jax.Array:
        """The yaw of each hand's x axis projected on the horizontal, [2]."""
        return jnp.arctan2(rot[:, 1, 0], rot[:, 0, 0])

    def relative(self, data) -> tuple[jax.Array, jax.Array]:
        """The peg's tip and its axis in the socket's frame (x into the hole from its mouth)."""
        pos, _, rot, _ = self._hands(data)
        tip = rot[1].T @ (pos[0] - pos[1])
        axis = rot[1].T @ rot[0][:, 0]
        return tip, axis

    # ---------------------------------------------------------------- goals
    def encode(self, tip: jax.Array, axis: jax.Array) -> jax.Array:
        """ψ: the tip in the socket's frame and orient_scale times the peg's axis less the hole's, [6]."""
        return jnp.concatenate([tip, self.config.orient_scale * (axis - jnp.array([1.0, 0.0, 0.0]))])

    def achieved_goal(self, state: State) -> jax.Array:
        return self.encode(*self.relative(state.data))

    def goal(self, info: dict) -> jax.Array:
        """ψ(g): the episode's goal (at reset the finished insertion, [DEPTH, 0, 0, 0, 0, 0])."""
        return info["goal"]

    def retarget(self, state: State, goal: jax.Array) -> State:
        """The same physical state given another goal ψ(g): its observation, reward and metrics as the task
        computes them for that goal. For checks that a relabelled goal gets the task's own reward."""
        info = {**state.info, "goal": jnp.asarray(goal, jnp.float32)}
        return self._evaluate(state.data, info, jnp.zeros((), bool), None)

    def demonstrator(self) -> BimanualInsertionExpert:
        c = self.config
        return BimanualInsertionExpert(control_dt=self.dt, max_speed=c.max_speed, max_yaw_rate=c.max_yaw_rate)

    # ---------------------------------------------------------------- episodes
    def reset(self, rng: jax.Array) -> State:
        c = self.config
        rng, k_pos, k_yaw = jax.random.split(rng, 3)
        nominal = jnp.array([[-c.separation / 2, 0.0, c.start_height], [c.separation / 2, 0.0, c.start_height]])
        pos = nominal + jax.random.uniform(k_pos, (2, 3), minval=-c.start_range, maxval=c.start_range)
        yaw = jax.random.uniform(k_yaw, (2,), minval=-c.yaw_range, maxval=c.yaw_range)
        qpos = jnp.concatenate([pos, _yaw_quat(yaw)], -1).reshape(-1)
        data = self._data0.replace(qpos=qpos)
        # Poses only: the first step computes the contacts and forces itself (and a full forward pass here
        # would compile the collision code a second time).
        data = mjx.kinematics(self.mjx_model, data)
        info = {"rng": rng, "goal": self.inserted_goal, "yaw_target": yaw}
        return self._evaluate(data, info, jnp.zeros((), bool), jnp.zeros(()))

    def step(self, state: State, action: jax.Array) -> State:
        c = self.config
        action = jnp.clip(action, -1.0, 1.0)
        v_cmd = c.max_speed * action[:6].reshape(2, 3)
        yaw_rate = c.max_yaw_rate * action[6:8]
        # The yaw targets move at the commanded rate, within max_yaw_lead of the hands' yaws (no wind-up
        # against a wall), sampled along the control period so the springs see a ramp, not a step.
        yaw = self._yaw(self._hands(state.data)[2])
        lead = jnp.clip(_wrap(state.info["yaw_target"] - yaw), -c.max_yaw_lead, c.max_yaw_lead)
        start = yaw + lead
        end = yaw + jnp.clip(lead + yaw_rate * self.dt, -c.max_yaw_lead, c.max_yaw_lead)
        m = self._mass[:, None]
        weight = jnp.array([0.0, 0.0, GRAVITY]) * m
        k_p, k_d = c.rotation_frequency**2, 2 * c.rotation_frequency

        def substep(i, d):
            _, v, rot, omega = self._hands(d)
            push = m * c.kv * (v_cmd - v)
            norm = jnp.linalg.norm(push, axis=-1, keepdims=True)
            push = push * jnp.minimum(1.0, c.force_limit / jnp.maximum(norm, 1e-9))
            target = _yaw_matrix(start + (end - start) * (i + 1) / self.n_substeps)
            # The rotation from the hand to its target (level, at the target yaw), as sin(angle) x axis.
            r = jnp.einsum("hij,hkj->hik", target, rot)
            error = 0.5 * jnp.stack([r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0], r[:, 1, 0] - r[:, 0, 1]], -1)
            omega_des = jnp.zeros((2, 3)).at[:, 2].set(yaw_rate)
            inertia = jnp.einsum("hij,hjk,hlk->hil", rot, self._inertia, rot)  # about the centre of mass, world
            torque = jnp.einsum("hij,hj->hi", inertia, k_p * error + k_d * (omega_des - omega))
            wrench = d.xfrc_applied.at[self._bodies].set(jnp.concatenate([push + weight, torque], -1))
            return mjx.step(self.mjx_model, d.replace(xfrc_applied=wrench))

        data = jax.lax.fori_loop(0, c.n_substeps, substep, state.data)
        fault = physics_fault(data)
        data = jax.tree.map(lambda old, new: jnp.where(fault, old, new), state.data, data)
        info = {**state.info, "yaw_target": jnp.where(fault, state.info["yaw_target"], _wrap(end))}
        return self._evaluate(data, info, fault, None)

    def reward_terms(self, achieved: jax.Array, goal: jax.Array) -> dict[str, jax.Array]:
        """Named reward terms; the reward is their sum: the goal indicator alone (a sparse reward)."""
        return {"at_goal": self.goal_reward(achieved, goal)}

    def _evaluate(self, data, info: dict, fault: jax.Array, reward: jax.Array | None) -> State:
        pos, vel, rot, omega = self._hands(data)
        tip, axis = self.relative(data)
        yaw = self._yaw(rot)
        lead = _wrap(info["yaw_target"] - yaw)
        # What the expert reads of the state (the goal is fixed in the socket's frame: it needs no more).
        info = {
            **info,
            "positions": pos,
            "yaw": yaw,
            "socket_rotation": rot[1],
            "tip": tip,
            "axis": axis,
        }
        achieved, goal = self.encode(tip, axis), self.goal(info)
        terms = self.reward_terms(achieved, goal)
        quat = data.qpos.reshape(2, 7)[:, 3:7]
        quat = jnp.where(quat[:, :1] < 0, -quat, quat)  # q and -q are one rotation: one sign in the observation
        # The goal enters only through ψ(g): everything else is the state's, so a relabelled goal leaves
        # nothing in the observation that still points at the old one.
        hands = jnp.concatenate([pos, vel, quat, omega, lead[:, None]], -1).reshape(-1)
        obs = jnp.nan_to_num(jnp.concatenate([hands, tip, axis, goal]))  # a faulty state must not poison a batch
        lateral = jnp.linalg.norm(tip[1:])
        metrics = {
            "success": terms["at_goal"],
            "goal_distance": jnp.linalg.norm(achieved - goal),
            "depth": tip[0],  # m past the mouth (negative: outside)
            "lateral": lateral,  # m, the tip off the hole's axis
            "misalignment": jnp.arccos(jnp.clip(axis[0], -1.0, 1.0)),  # rad between the peg's axis and the hole's
            "inserted": ((tip[0] > DEPTH / 2) & (lateral < HALF_WIDTH)).astype(jnp.float32),
            "nan_resets": fault.astype(jnp.float32),
        }
        return finished_state(data, obs, terms, fault, metrics, info, reward)


@dataclasses.dataclass(frozen=True)
class BimanualInsertionExpert:
    """Knows the relative pose: turns both hands to yaw 0 (so the peg's axis lines up with the hole's),
    brings the tip to a pre-insertion point `pre` outside the mouth on the hole's axis, and once the tip is
    on the axis (within `line_tolerance`, the axes within `axis_tolerance`) or already in the mouth, pushes
    it in along the axis to `press` past the bottom (at most `insert_speed`), centring it as it goes. The
    relative motion is split evenly between the hands, the peg's half towards the socket and the socket's
    towards the peg, so they meet midway. Velocities are `gain` times the remaining error (yaw
    `yaw_gain`), saturated at the task's limits. Stateless: each phase is read off the state."""

    control_dt: float
    max_speed: float = 0.5  # m/s: the task's action scale
    max_yaw_rate: float = 2.0  # rad/s
    gain: float = 10.0  # 1/s
    yaw_gain: float = 10.0  # 1/s
    pre: float = 0.02  # m outside the mouth: where the tip lines up
    press: float = 0.004  # m past the bottom: the insertion's target, so the tip rests pressed on the bottom
    insert_speed: float = 0.2  # m/s: the relative speed along the axis while inserting
    line_tolerance: float = 0.0015  # m off the axis
    axis_tolerance: float = 0.03  # the axis's sine off the hole's

    def init(self, rng: jax.Array) -> dict:
        return {}

    def act(self, expert_state: dict, state: State) -> tuple[dict, jax.Array]:
        info = state.info
        tip, axis = info["tip"], info["axis"]
        lateral = jnp.linalg.norm(tip[1:])
        in_line = (lateral < self.line_tolerance) & (jnp.linalg.norm(axis[1:]) < self.axis_tolerance)
        in_mouth = (tip[0] > -0.002) & (lateral < CLEARANCE)
        insert = in_line | in_mouth
        target = jnp.where(insert, jnp.array([DEPTH + self.press, 0.0, 0.0]), jnp.array([-self.pre, 0.0, 0.0]))
        v = self.gain * (target - tip)  # the tip's velocity relative to the socket, in its frame
        along = jnp.where(insert, jnp.clip(v[0], -self.insert_speed, self.insert_speed), v[0])
        v_world = info["socket_rotation"] @ v.at[0].set(along)
        w = -self.yaw_gain * info["yaw"]
        parts = [
            jnp.clip(v_world / 2 / self.max_speed, -1, 1),
            jnp.clip(-v_world / 2 / self.max_speed, -1, 1),
            jnp.clip(w / self.max_yaw_rate, -1, 1),
        ]
        return expert_state, jnp.concatenate(parts)

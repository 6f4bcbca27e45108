"""Variable-friction two-finger within-hand manipulation, "friction_finger" (seed 001; docs/methods.md §7).

The Yale OpenHand Model VF: two fingers on revolute joints 62 mm apart hold a 25 mm, 60 g square
object. Each finger's surface is switched between high friction (the object sticks to it) and low
friction (the object slides along it). One finger leads in position control and holds the object with
high friction; the other, with low friction, is in torque control and keeps the object squeezed with a
constant closing torque. Turning the leader carries the object about the leader's joint while it slides
along the follower (docs/methods.md §7: `(x', y') = (-y, x) theta_L'` about the left joint).

The plane is horizontal (gravity along -z, normal to the finger plane): the thesis's model and figures
are a top view of the hand with an overhead camera, the kinematics have no gravity term, and with
gravity in the plane a 60 g object held by a 4 N grip would also need the grip to carry its weight, a
regime the hardware experiments do not use. With planar joints gravity then does no work.

Geometry (envs/assets/friction_finger.xml): left joint at (0, 0), right at (W_PALM, 0); a finger at
angle theta points along u = (cos theta, sin theta); the left finger's contact face is FINGER_OFFSET
from its axis along n_L = (sin theta, -cos theta), the right's along n_R = (-sin theta, cos theta). The
object touches through four corner spheres. A "flat" configuration has one face flat on one finger
(the flat finger) at contact distance d (the object's near edge, along the finger) and a corner on the
other finger: its pose follows from (flat finger, theta_flat, d), and the other finger's angle is where
it first touches a corner when it closes (`flat_configuration`). Starts and goals are such
configurations, sampled over the thesis's workspace (flat finger at 60-120 deg, near edge 40-85 mm) and
kept only where every contact lies on its finger, both joints are in range and the fingers converge by
6-20 deg: every sample is a grip the hand can hold. The goal is drawn with the start's flat finger.

What the simulated hand does (and the expert plans around): while a leader turns, the object moves
rigidly with it (tests check docs/methods.md §7 to 0.25 mm a step). When a leader turns *away* from the object
(opening), the follower's push re-seats the object flat onto the leader within a step or two, a turn
by the convergence angle (6-20 deg) that moves its centre a few mm; so every switch of the holding
finger jolts the object a little. Soft contacts also let a held object creep toward the palm by about
1-5 mm over 60 steps (MJX has no noslip), more where the fingers open wide, hence the workspace limits.

Actions (config `discrete`):
  discrete:   a one-hot float vector of 4 (argmax taken in `step`), the thesis's a1..a4:
              0 slide up on the left finger (right leads, turns clockwise), 1 slide down on the left,
              2 slide up on the right finger (left leads, turns counter-clockwise), 3 slide down on the right.
  continuous: (dtheta_left, dtheta_right) in [-1, 1], times `step_angle`: the finger with the larger
              |dtheta| leads (high friction, position control) and turns by its dtheta; the other follows
              (low friction, closing torque). The thesis's rule "the sign of dtheta picks the holding
              finger" is stated for one angle; the magnitude rule generalises it to both and contains the
              four discrete actions ((0, -1) is action 0, and so on).

Observation (config `observation`): "default" (theta_L, theta_R, object x, y, sin 4a, cos 4a, goal x, y,
[goal sin 4a, cos 4a,] goal - object (2), friction state (left high, right high), distance, on_goal); the
square looks the same every 90 deg, hence 4a. Goal config `goal`: "position" (x, y) or "pose" (x, y and
the angle). "goal_conditioned": (theta_L, theta_R, object x, y, sin 4a, cos 4a, friction state (2), goal
x, y), nothing else derived from the goal, so the task is an envs.goal_task.GoalTask (position goals,
the sparse reward, episodes that do not end on the goal): achieved goal ψ(s) = the object's (x, y),
goal_epsilon = success_pos_tol (10 mm), the goal term 0 on the goal and -1 elsewhere, weighted 0 at an
infeasible end (whose failure_reward does not depend on the goal), so hindsight relabelling recomputes
every stored reward exactly.

Reward: sparse 0 on the goal (within 10 mm, and 5 deg in pose mode), -1 otherwise; dense
-distance / dense_distance_scale (- |angle error| / dense_angle_scale in pose mode). An infeasible state
(contact lost, the object off a finger's end or at the palm, a joint out of range, near-parallel fingers,
NaN) ends the episode with `failure_reward`, lower than any episode that keeps the grip, so the policy
cannot escape the per-step cost by dropping the object.
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from envs.base import (
    ASSETS,
    MjxEnv,
    State,
    TaskConfig,
    choice,
    load_model,
    non_negative,
    ordered,
    physics_fault,
    positive,
    require,
    validate_config,
    within,
)
from envs.goal_task import GoalTask

# Geometry of envs/assets/friction_finger.xml (m).
W_PALM = 0.062  # distance between the finger joints
FINGER_LENGTH = 0.115
FINGER_OFFSET = 0.009  # joint axis to contact face
OBJECT_SIZE = 0.025
CORNER_RADIUS = 0.002
CORNER_INSET = OBJECT_SIZE / 2 - CORNER_RADIUS  # corner sphere centre, per axis, in the object frame
CORNERS = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], np.float32) * CORNER_INSET
JOINTS = np.array([[0.0, 0.0], [W_PALM, 0.0]], np.float32)
N_PAIRS_PER_FINGER = 4  # pair rows 0-3 touch the left finger, 4-7 the right
LEFT, RIGHT = 0, 1
# Discrete actions: which finger leads, and the sign of its turn.
ACTION_LEADER = np.array([RIGHT, RIGHT, LEFT, LEFT])
ACTION_SIGN = np.array([-1.0, 1.0, 1.0, -1.0], np.float32)
GOAL_MODES = ("position", "pose")
OBSERVATIONS = ("default", "goal_conditioned")
OBS_SIZE = {"position": 14, "pose": 16, "goal_conditioned": 10}  # see FrictionFinger._obs
XML_JOINT_RANGE = (math.radians(10.0), math.radians(170.0))  # the hinges' limits in the XML


@dataclasses.dataclass(frozen=True)
class FrictionFingerConfig(TaskConfig):
    """Everything a run may change about the task."""

    discrete: bool = True  # 4 one-hot slide actions; False: (dtheta_left, dtheta_right) in [-1, 1]
    goal: str = "position"  # "position" (x, y) or "pose" (x, y, angle)
    # "default", or "goal_conditioned": the goal only at the observation's end (a GoalTask, for relabelling)
    observation: str = "default"
    dense_reward: bool = False
    horizon: int = 100  # control steps per episode: 4 s
    n_substeps: int = 20  # 20 x 2 ms physics = 25 Hz control
    step_angle: float = math.radians(2.0)  # leader turn per control step (the continuous action's full scale)
    # Controllers: PD on the leader (the servo in position mode), a constant torque on the follower.
    kp: float = 50.0  # N m / rad
    kd: float = 1.0  # N m s / rad: about critical with the 5e-3 kg m^2 reflected inertia
    closing_torque: float = 0.3  # N m (hardware: 0.15 to 0.5)
    max_target_lead: float = math.radians(6.0)  # the leader's target stays this close to its angle
    # Friction, drawn per episode (not published; docs/methods.md §7).
    mu_high: tuple[float, float] = (1.0, 1.5)
    mu_low: tuple[float, float] = (0.05, 0.1)
    # Workspace: joint range and where contacts may lie along a finger (from its joint).
    joint_range: tuple[float, float] = (math.radians(20.0), math.radians(160.0))
    # Starts and goals (sampling): the thesis's workspace, theta_L 70-110 deg and d 35-110 mm, a little wider.
    flat_angle_range: tuple[float, float] = (math.radians(60.0), math.radians(120.0))  # the flat finger
    flat_contact_range: tuple[float, float] = (0.04, 0.085)  # near edge on the flat finger
    corner_contact_range: tuple[float, float] = (0.02, 0.11)  # corner on the other finger
    # Wide-open wedges near the palm squeeze the object out toward it (the normal force's component
    # along the fingers is tan(convergence) of it, against mu_high): not sampled.
    max_convergence: float = math.radians(20.0)
    min_convergence: float = math.radians(3.0)  # theta_R - theta_L below this: near-parallel, infeasible
    # Run-time feasibility (looser than the sampling ranges, so that a sampled state is well inside).
    max_contact_gap: float = 0.003  # m: a finger farther than this from every corner has lost the object
    contact_limits: tuple[float, float] = (0.005, FINGER_LENGTH)  # nearest corner's position along a finger
    min_goal_distance: float = 0.015  # m: goals start off the goal
    sample_candidates: int = 32  # rejection sampling of starts and goals, vectorised
    # Success and reward.
    success_pos_tol: float = 0.01  # m
    success_angle_tol: float = math.radians(5.0)  # pose mode
    dense_distance_scale: float = 0.1  # m: the dense distance term is -distance / this
    dense_angle_scale: float = math.pi / 4  # rad: the largest angle error of a square
    failure_reward: float = -100.0  # at an infeasible end: below -horizon x the worst step cost
    terminate_on_success: bool = False  # the policy must stay on the goal until the episode ends

    def validate(self) -> None:
        """Raises ValueError naming the first field the hand cannot run with (TaskConfig.validate)."""
        super().validate()
        choice(self, "goal", GOAL_MODES)
        choice(self, "observation", OBSERVATIONS)
        if self.observation == "goal_conditioned":
            why = "the goal-conditioned observation (hindsight relabelling) takes position goals"
            require(self, "goal", self.goal == "position", why)
            why = "relabelling recomputes the sparse goal term only: the goal-conditioned observation's reward"
            require(self, "dense_reward", not self.dense_reward, why)
            why = "an episode that ends on the goal would end differently under another goal: relabelling needs False"
            require(self, "terminate_on_success", not self.terminate_on_success, why)
        positive(self, "horizon", "n_substeps", "kp", "closing_torque", "max_target_lead", "max_contact_gap")
        non_negative(self, "kd", "min_goal_distance")
        lead = f"the leader's target stays within max_target_lead ({self.max_target_lead:.4g}) of the finger"
        positive(self, "step_angle")
        within(self, "step_angle", 0.0, self.max_target_lead, lead)
        positive(self, "mu_high")  # a holding finger that cannot stick holds nothing
        ordered(self, "mu_high")
        ordered(self, "mu_low", 0.0, self.mu_high[0], why="the low friction must stay below mu_high's low end")
        ordered(self, "joint_range", *XML_JOINT_RANGE, why="the hinges' limits in the XML, 10 to 170 deg")
        ordered(self, "flat_angle_range", *self.joint_range, why="a flat finger outside joint_range never holds")
        ordered(self, "contact_limits", 0.0, FINGER_LENGTH, why="along a finger, from its joint to its end")
        near, far = self.contact_limits
        edges = "the object's near and far edges must lie within contact_limits"
        ordered(self, "flat_contact_range", near, far - OBJECT_SIZE, why=edges)
        ordered(self, "corner_contact_range", near, far, why="a corner contact must lie within contact_limits")
        positive(self, "min_convergence")
        wedge = "sampled grips converge by 2 x min_convergence to max_convergence"
        within(self, "max_convergence", 2 * self.min_convergence, math.pi / 2, wedge)
        positive(self, "sample_candidates", "success_pos_tol", "success_angle_tol")
        within(self, "success_angle_tol", 0.0, math.pi / 4, "a square's angle error is at most pi/4")
        positive(self, "dense_distance_scale", "dense_angle_scale")
        worst = f"must be at most -horizon ({-self.horizon}), the sparse reward's worst episode: a drop must never pay"
        require(self, "failure_reward", self.failure_reward <= -self.horizon, worst)


def default_config() -> FrictionFingerConfig:
    return FrictionFingerConfig()


# -------------------------------------------------------------------- kinematics
def _unit(theta):
    return jnp.stack([jnp.cos(theta), jnp.sin(theta)], -1)


def face_normal(theta, finger):
    """Unit normal of a finger's contact face, pointing toward the object (toward the other finger)."""
    sign = jnp.where(finger == LEFT, 1.0, -1.0)
    return sign * jnp.stack([jnp.sin(theta), -jnp.cos(theta)], -1)


def rotation(angle):
    c, s = jnp.cos(angle), jnp.sin(angle)
    return jnp.array([[c, -s], [s, c]])


def corner_positions(center, angle):
    """World positions of the four corner-sphere centres, (4, 2)."""
    return center + jnp.asarray(CORNERS) @ rotation(angle).T


def flat_configuration(flat, theta_flat, d):
    """The grip with the object flat on finger `flat` at angle theta_flat, near edge at distance d along it.

    Returns (object centre, object angle, the other finger's angle, where along the other finger its corner
    contact lies). The centre is docs/methods.md §7's `(d + w_o/2) u + (w_o/2 + f_w) n` from the flat finger's
    joint; the other finger closes (left: theta decreasing, right: increasing) until it first touches a
    corner sphere: for a corner at (rho, phi) from its joint, n . (c - J) = f_w + r at
    theta = phi -+ asin((f_w + r) / rho).
    """
    joints = jnp.asarray(JOINTS)
    center = (
        joints[flat]
        + (d + OBJECT_SIZE / 2) * _unit(theta_flat)
        + (FINGER_OFFSET + OBJECT_SIZE / 2) * face_normal(theta_flat, flat)
    )
    angle = theta_flat - math.pi / 2
    other = 1 - flat
    rel = corner_positions(center, angle) - joints[other]
    rho = jnp.linalg.norm(rel, axis=-1)
    phi = jnp.arctan2(rel[:, 1], rel[:, 0])
    offset = jnp.arcsin(jnp.clip((FINGER_OFFSET + CORNER_RADIUS) / rho, -1.0, 1.0))
    # Right closes from below (first touch: the smallest angle), left from above (the largest).
    candidates = jnp.where(other == RIGHT, phi - offset, phi + offset)
    k = jnp.where(other == RIGHT, jnp.argmin(candidates), jnp.argmax(candidates))
    theta_other = candidates[k]
    contact = rel[k] @ _unit(theta_other)
    return center, angle, theta_other, contact


def contact_geometry(theta, center, angle):
    """Per finger: the gap from its face to the nearest corner sphere (0 in contact) and where along the
    finger that corner lies. Both (2,)."""
    corners = corner_positions(center, angle)
    gaps, along = [], []
    for finger in (LEFT, RIGHT):
        rel = corners - jnp.asarray(JOINTS[finger])
        normal_dist = rel @ face_normal(theta[finger], finger) - (FINGER_OFFSET + CORNER_RADIUS)
        k = jnp.argmin(normal_dist)
        gaps.append(normal_dist[k])
        along.append(rel[k] @ _unit(theta[finger]))
    return jnp.stack(gaps), jnp.stack(along)


def wrap_quarter(angle):
    """An angle difference to (-pi/4, pi/4]: the square is the same every quarter turn."""
    return angle - (math.pi / 2) * jnp.round(angle / (math.pi / 2))


# -------------------------------------------------------------------- the env
class FrictionFinger(GoalTask, MjxEnv):
    """MJX variable-friction hand. `step` takes a one-hot (4) or a (dtheta_L, dtheta_R) action. A GoalTask
    with `observation="goal_conditioned"` only (`goal_conditioned`)."""

    goal_size = 2  # the object's (x, y)

    # A new kind: the training code feeds the policy's action straight to the env (no base policy).
    action_kind = "joint_delta"
    train_defaults: ClassVar[dict] = {"base": "none"}  # the policy acts on the joints directly

    def __init__(self, config: FrictionFingerConfig | None = None):
        self.config = c = config or default_config()
        validate_config(c)
        super().__init__(load_model(ASSETS / "friction_finger.xml"), c.n_substeps)
        self._pair_friction = jnp.asarray(self.mj_model.pair_friction)
        self._pair_is_left = jnp.arange(self.mj_model.npair) < N_PAIRS_PER_FINGER
        self._goal_mocap = self.mj_model.body("goal").mocapid[0]

    @property
    def action_size(self) -> int:
        return 4 if self.config.discrete else 2

    @property
    def horizon(self) -> int:
        return int(self.config.horizon)

    @property
    def pose_goal(self) -> bool:
        return self.config.goal == "pose"

    # ---------------------------------------------------------------- the goal-conditioned task
    @classmethod
    def goal_conditioned(cls, config) -> bool:
        return getattr(config, "observation", "default") == "goal_conditioned"

    @property
    def goal_epsilon(self) -> float:
        return float(self.config.success_pos_tol)

    def achieved_goal(self, state: State) -> jax.Array:
        """ψ(s): the object's centre (x, y)."""
        return jnp.nan_to_num(state.data.qpos)[2:4]

    def goal_reward(self, achieved: jax.Array, goal: jax.Array) -> jax.Array:
        """The sparse reward's goal term: 0 within success_pos_tol of the goal (inclusive, as `is_success`),
        -1 elsewhere."""
        distance = jnp.linalg.norm(goal - achieved, axis=-1)
        return jnp.where(distance <= self.goal_epsilon, 0.0, -1.0)

    def goal_reward_weight(self, state: State) -> jax.Array:
        """0 at a failed state (its reward is failure_reward at the failing step, 0 after: neither depends on
        the goal), else 1."""
        return 1.0 - state.info["failed"].astype(jnp.float32)

    def demonstrator(self) -> FrictionFingerExpert:
        return FrictionFingerExpert(control_dt=self.dt, step_angle=self.config.step_angle)

    # ---------------------------------------------------------------- sampling
    def sample_configurations(self, rng: jax.Array, flat: jax.Array | None = None):
        """`sample_candidates` random flat grips and which of them are valid (dict of (K, ...) arrays)."""
        c = self.config
        k_flat, k_theta, k_d = jax.random.split(rng, 3)
        n = c.sample_candidates
        if flat is None:
            flat = jax.random.bernoulli(k_flat, 0.5, (n,)).astype(jnp.int32)
        else:
            flat = jnp.full((n,), flat, jnp.int32)
        theta_flat = jax.random.uniform(k_theta, (n,), minval=c.flat_angle_range[0], maxval=c.flat_angle_range[1])
        d = jax.random.uniform(k_d, (n,), minval=c.flat_contact_range[0], maxval=c.flat_contact_range[1])
        center, angle, theta_other, contact = jax.vmap(flat_configuration)(flat, theta_flat, d)
        theta = jnp.where(
            (flat == LEFT)[:, None], jnp.stack([theta_flat, theta_other], -1), jnp.stack([theta_other, theta_flat], -1)
        )
        valid = (
            (theta_other >= c.joint_range[0])
            & (theta_other <= c.joint_range[1])
            & (contact >= c.corner_contact_range[0])
            & (contact <= c.corner_contact_range[1])
            & (theta[:, RIGHT] - theta[:, LEFT] >= 2 * c.min_convergence)
            & (theta[:, RIGHT] - theta[:, LEFT] <= c.max_convergence)
            & jnp.isfinite(theta_other)
        )
        return {"flat": flat, "theta": theta, "center": center, "angle": angle, "valid": valid}

    def reset(self, rng: jax.Array) -> State:
        c = self.config
        rng, k_start, k_goal, k_hi, k_lo = jax.random.split(rng, 5)
        starts = self.sample_configurations(k_start)
        i = jnp.argmax(starts["valid"])  # the first valid one (all invalid: vanishingly rare, index 0)
        start = jax.tree.map(lambda x: x[i], starts)
        goals = self.sample_configurations(k_goal, start["flat"])
        far = jnp.linalg.norm(goals["center"] - start["center"], axis=-1) >= c.min_goal_distance
        j = jnp.argmax(goals["valid"] & far)
        goal = jax.tree.map(lambda x: x[j], goals)
        mu_high = jax.random.uniform(k_hi, (), minval=c.mu_high[0], maxval=c.mu_high[1])
        mu_low = jax.random.uniform(k_lo, (), minval=c.mu_low[0], maxval=c.mu_low[1])
        info = {
            "rng": rng,
            "goal_pos": goal["center"],
            "goal_angle": goal["angle"],
            "flat_finger": start["flat"],
            "mu": jnp.stack([mu_high, mu_low]),
            "friction_high": jnp.ones(2),  # both high at rest (the hardware's gripping state)
            "leader": jnp.asarray(-1, jnp.int32),  # none yet: the first action's leader starts from its angle
            "target": jnp.zeros(()),
            "failed": jnp.zeros((), bool),
            "last_action": jnp.zeros(self.action_size),  # its shape also tells the expert the action mode
        }
        return self.state_at(start["theta"], start["center"], start["angle"], info)

    def state_at(self, theta: jax.Array, center: jax.Array, angle: jax.Array, info: dict) -> State:
        """The state at rest at finger angles `theta` and object pose (center, angle), for `info`'s episode:
        what reset returns, and how tests build states by hand."""
        qpos = jnp.concatenate([theta, center, angle[None]])
        data = self._data0.replace(
            qpos=qpos,
            qvel=jnp.zeros(self.mj_model.nv),
            mocap_pos=self._data0.mocap_pos.at[self._goal_mocap, :2].set(info["goal_pos"]),
        )
        s = self._evaluate(data, info, jnp.zeros((), bool))
        # No reward yet; done only where the state is infeasible already (never for a sampled start).
        return s.replace(reward=jnp.zeros(()))

    # ---------------------------------------------------------------- actions and physics
    def decode_action(self, action: jax.Array) -> tuple[jax.Array, jax.Array]:
        """(leading finger, its turn in rad) of an action."""
        c = self.config
        if c.discrete:
            k = jnp.argmax(action)
            return jnp.asarray(ACTION_LEADER)[k], jnp.asarray(ACTION_SIGN)[k] * c.step_angle
        a = jnp.clip(jnp.nan_to_num(action), -1.0, 1.0)
        leader = jnp.where(jnp.abs(a[RIGHT]) > jnp.abs(a[LEFT]), RIGHT, LEFT)
        return leader, a[leader] * c.step_angle

    def _simulate(self, data: mjx.Data, info: dict, leader: jax.Array, turn: jax.Array):
        c = self.config
        theta = data.qpos[:2]
        # The leader's target carries over while it keeps leading (no lag builds up); a new leader starts
        # from where it is. Kept inside the joint range and near the finger, so a blocked finger cannot wind up.
        base = jnp.where(leader == info["leader"], info["target"], theta[leader])
        target = jnp.clip(base + turn, c.joint_range[0], c.joint_range[1])
        target = jnp.clip(target, theta[leader] - c.max_target_lead, theta[leader] + c.max_target_lead)
        friction_high = jnp.where(jnp.arange(2) == leader, 1.0, 0.0)
        mu_finger = jnp.where(friction_high > 0, info["mu"][0], info["mu"][1])
        mu_pair = jnp.where(self._pair_is_left, mu_finger[LEFT], mu_finger[RIGHT])
        model = self.mjx_model.replace(pair_friction=self._pair_friction.at[:, :2].set(mu_pair[:, None]))
        is_leader = jnp.arange(2) == leader
        closing = jnp.array([-1.0, 1.0]) * c.closing_torque  # left closes clockwise, right counter-clockwise

        def substep(i, d):
            ref = base + (target - base) * jnp.minimum((i + 1.0) / c.n_substeps, 1.0)
            pd = c.kp * (ref - d.qpos[leader]) - c.kd * d.qvel[leader]
            torque = jnp.where(is_leader, pd, closing)
            return mjx.step(model, d.replace(ctrl=torque))

        new = jax.lax.fori_loop(0, c.n_substeps, substep, data)
        fault = physics_fault(new)
        new = jax.tree.map(lambda old, n: jnp.where(fault, old, n), data, new)
        info = {**info, "leader": leader, "target": target, "friction_high": friction_high}
        return new, info, fault

    def step(self, state: State, action: jax.Array) -> State:
        leader, turn = self.decode_action(action)
        data, info, fault = self._simulate(state.data, state.info, leader, turn)
        info = {**info, "last_action": action.astype(jnp.float32)}
        failed_before = state.info["failed"]
        # A failed episode is frozen (an evaluation rollout keeps stepping it): same state, done, no success.
        data = jax.tree.map(lambda old, n: jnp.where(failed_before, old, n), state.data, data)
        info = jax.tree.map(lambda old, n: jnp.where(failed_before, old, n), state.info, info)
        return self._evaluate(data, info, fault & ~failed_before)

    # ---------------------------------------------------------------- evaluation
    def goal_errors(self, center, angle, info):
        distance = jnp.linalg.norm(info["goal_pos"] - center)
        angle_error = jnp.abs(wrap_quarter(angle - info["goal_angle"]))
        return distance, angle_error

    def is_success(self, distance, angle_error):
        c = self.config
        ok = distance <= c.success_pos_tol
        if self.pose_goal:
            ok &= angle_error <= c.success_angle_tol
        return ok

    def reward_terms(self, distance, angle_error, success) -> dict:
        """Named, scaled reward terms; the reward is their sum (before a failure replaces it)."""
        c = self.config
        if not c.dense_reward:
            return {"sparse": jnp.where(success, 0.0, -1.0)}
        terms = {"distance": -distance / c.dense_distance_scale}
        if self.pose_goal:
            terms["angle"] = -angle_error / c.dense_angle_scale
        return terms

    def infeasible(self, theta, center, angle) -> dict:
        """Why a state cannot continue, each a bool: the grip and workspace limits."""
        c = self.config
        gaps, along = contact_geometry(theta, center, angle)
        return {
            "contact_lost": jnp.any(gaps > c.max_contact_gap),
            "off_finger": jnp.any((along < c.contact_limits[0]) | (along > c.contact_limits[1])),
            "joint_limit": jnp.any((theta < c.joint_range[0] - 1e-3) | (theta > c.joint_range[1] + 1e-3)),
            "parallel": theta[RIGHT] - theta[LEFT] < c.min_convergence,
        }

    def _obs(self, theta, center, angle, info, distance, success):
        if self.config.observation == "goal_conditioned":
            orientation = jnp.stack([jnp.sin(4 * angle), jnp.cos(4 * angle)])
            return jnp.concatenate([theta, center, orientation, info["friction_high"], info["goal_pos"]])
        goal_angle = [jnp.sin(4 * info["goal_angle"]), jnp.cos(4 * info["goal_angle"])] if self.pose_goal else []
        return jnp.concatenate(
            [
                theta,
                center,
                jnp.stack([jnp.sin(4 * angle), jnp.cos(4 * angle)]),
                info["goal_pos"],
                jnp.stack(goal_angle) if goal_angle else jnp.zeros(0),
                info["goal_pos"] - center,
                info["friction_high"],
                jnp.stack([distance, success.astype(jnp.float32)]),
            ]
        )

    def _evaluate(self, data: mjx.Data, info: dict, fault: jax.Array) -> State:
        c = self.config
        qpos = jnp.nan_to_num(data.qpos)
        theta, center, angle = qpos[:2], qpos[2:4], qpos[4]
        distance, angle_error = self.goal_errors(center, angle, info)
        reasons = self.infeasible(theta, center, angle)
        failed = (
            info["failed"]
            | fault
            | reasons["contact_lost"]
            | reasons["off_finger"]
            | reasons["joint_limit"]
            | reasons["parallel"]
        )
        newly_failed = failed & ~info["failed"]
        success = self.is_success(distance, angle_error) & ~failed
        terms = self.reward_terms(distance, angle_error, success)
        reward = jnp.where(newly_failed, c.failure_reward, sum(terms.values()))
        reward = jnp.where(info["failed"], 0.0, reward)  # a frozen failed episode adds nothing more
        info = {**info, "failed": failed}
        metrics = {
            "success": success.astype(jnp.float32),
            "distance": distance,
            "angle_error": angle_error,
            "nan_resets": fault.astype(jnp.float32),
            "infeasible": newly_failed.astype(jnp.float32),
            **{f"infeasible_{k}": (v & newly_failed).astype(jnp.float32) for k, v in reasons.items()},
            **{f"reward_{k}": v for k, v in terms.items()},
        }
        done = failed | (success & c.terminate_on_success)
        obs = jnp.nan_to_num(self._obs(theta, center, angle, info, distance, success))
        return State(data, obs, reward, done.astype(jnp.float32), metrics, info)


# -------------------------------------------------------------------- the expert
@dataclasses.dataclass(frozen=True)
class FrictionFingerExpert:
    """Planner-style scripted expert: slide primitives in bipolar coordinates, few holding-finger switches.

    Turning the left finger carries the object about the left joint, which keeps its distance rho_L to
    that joint and changes rho_R only; turning the right finger changes rho_L only. (rho_L, rho_R) fix the
    position (y > 0), so the plan is: correct one coordinate with the finger that moves it, then the other,
    switching the holding finger only when the current leader's coordinate is done (each switch re-seats
    the object on the new leader, a small jolt, so alternating every step would pump it off course), in a
    staircase that halves the errors in turn.
    d rho_R / d theta_L = W y / rho_R > 0 and d rho_L / d theta_R = -W y / rho_L < 0 give the directions.
    Closed loop on the observation and the goal. Within `hold_radius` of the goal it never switches (a
    switch jolts the object): continuous actions are proportional and stop on the goal, discrete ones
    dither by one step with the same leader.
    Pose mode: the object lies flat on the leader, so its angle is the leader's angle - 90 deg; the goal's
    angle is that of its flat finger F at the goal. On the goal F therefore leads (one last switch) and
    turns until the angle matches; the position is then off by what that switch's re-seat did to where
    the object sits along F (several mm), so the pose expert succeeds less often than the position one.
    """

    control_dt: float
    step_angle: float = math.radians(2.0)  # the env's (continuous actions are in units of it)
    switch_tolerance: float = 0.0015  # m: the leader's coordinate is done within this
    switch_ratio: float = 0.5  # switch once the leader's error is below this times the other's
    hold_radius: float = 0.008  # m: this close to the goal the leader is kept (a switch jolts the object)
    deadband: float = 0.001  # m: continuous actions leave a coordinate error below this alone
    angle_deadband: float = math.radians(0.5)  # pose mode, on the goal: an angle error below this is left alone

    def init(self, rng: jax.Array) -> dict:
        del rng
        return {}

    def act(self, expert_state: dict, state: State) -> tuple[dict, jax.Array]:
        obs, info = state.obs, state.info
        p, goal = obs[2:4], info["goal_pos"]
        joints = jnp.asarray(JOINTS)
        rho = jnp.linalg.norm(p - joints, axis=-1)
        error = jnp.linalg.norm(goal - joints, axis=-1) - rho  # (rho_L, rho_R) errors
        # The left finger moves rho_R, the right finger rho_L: the error each finger would correct.
        finger_error = jnp.stack([error[RIGHT], error[LEFT]])
        y = jnp.maximum(p[1], 1e-3)
        gain = jnp.array([W_PALM * y / rho[RIGHT], -W_PALM * y / rho[LEFT]])  # d rho / d theta, per finger
        leader = info["leader"]  # -1 before the first action
        current = jnp.maximum(leader, 0)
        own, other = jnp.abs(finger_error[current]), jnp.abs(finger_error[1 - current])
        # A staircase near the bipolar diagonal: switch once the leader's error is below half the other's
        # (an L-shaped path would swing the object out to the near-parallel edges), never on the goal.
        pose = obs.shape[-1] == OBS_SIZE["pose"]  # a static shape
        on_goal = jnp.linalg.norm(goal - p) <= self.hold_radius
        keep = (leader >= 0) & (
            ((own > self.switch_tolerance) & (own >= self.switch_ratio * other))
            | (other <= self.switch_tolerance)
            | on_goal
        )
        leader = jnp.where(keep, leader, jnp.argmax(jnp.abs(finger_error)))
        turn = finger_error[leader] / gain[leader]  # rad
        settled = jnp.abs(finger_error[leader]) < self.deadband
        if pose:
            # The object lies flat on the leader, so on the goal the goal's flat finger F leads and turns
            # until the angle matches. (Tried and worse: latching F for the episode, or first sliding the
            # object along F to the goal's place: the switch's re-seat moves it by as much again.)
            flat = info["flat_finger"]
            leader = jnp.where(on_goal, flat, leader)
            angle_error = wrap_quarter(info["goal_angle"] - jnp.arctan2(obs[4], obs[5]) / 4)  # obs: sin, cos 4a
            rotate = on_goal & (leader == flat)
            turn = jnp.where(rotate, angle_error, finger_error[leader] / gain[leader])
            settled = jnp.where(
                rotate, jnp.abs(angle_error) < self.angle_deadband, jnp.abs(finger_error[leader]) < self.deadband
            )
        discrete = info["last_action"].shape[-1] == 4  # a static shape
        if discrete:
            up = turn > 0  # counter-clockwise
            action = jnp.where(leader == LEFT, jnp.where(up, 2, 3), jnp.where(up, 1, 0))
            return expert_state, jax.nn.one_hot(action, 4)
        turn = jnp.where(settled, 0.0, turn / self.step_angle)
        # Magnitude picks the leader: the other finger gets a smaller value of the same kind (here 0, and
        # a tie goes to the left, so a zero turn of the right finger is sent as a tiny one).
        action = jnp.where(
            leader == LEFT,
            jnp.stack([jnp.clip(turn, -1, 1), 0.0]),
            jnp.stack([0.0, jnp.clip(turn, -1, 1) + jnp.where(turn == 0, 1e-4, 0.0)]),
        )
        return expert_state, action

"""Placing (seed 000, MBIRL's object-placement task): carry a held object to a placement and lower it onto
the table.

A floating end effector (envs/assets/placing.xml) holds a capsule rigidly: the object is a child body of
the hand, without a joint. So the place is a transport-and-lower motion that ends in one contact, the
capsule on the table; holding it rigidly rather than pushing it keeps the contact set to that one pair and
the state to the hand's four dofs, which keeps a rollout cheap to differentiate and its keypoints a nearly
Markov state (what a learned keypoint model needs). The hand follows a Cartesian velocity command through
a force m k_v (v_cmd − v) plus the weight of hand and object (and a yaw torque I k_v (ω_cmd − ω)), as an
arm's gravity-compensated velocity controller would; its joints have no limits, so the only constraint
rows are the capsule's two contacts with the table. One Newton iteration: MJX differentiates its solver in
reverse mode only with one (more run in a while loop). The solver runs only where a contact row is active
(`_physics_step`): clear of the table its second derivative is NaN, though its result is the unconstrained
step.

What a learned cost sees are keypoints, world coordinates `keypoints(state) -> [K, 3]`: the capsule's two
ends and the palm's centre. The goal keypoints are the same points with the capsule resting at the
placement (`goal_keypoints()`). Success: the capsule within `place_tolerance` of the placement, its yaw
within `yaw_tolerance`, and resting on the table (its lowest point within `contact_tolerance` of it).

`reset(rng)` draws the start in a box (for learners that need fresh episodes); `start(index)` gives the
two deterministic starts the cost learning uses: 0 is the demonstration's, 1 an unseen one.

The reward is the task's (`reward="task"`: the placement's indicator minus the mean keypoint distance) or
a learned keypoint cost's (`reward="learned_cost"`): minus the cost's own term for the step, Σ_{k,x}
W_{t,k,x} (z_{t,k,x} − z_goal,k,x)², with W [T, K, 3] the weights of a cost `python train.py irl` learnt
(rlfd/irl/costs.py: every cost there is Σ W ⊙ (ẑ − z_goal)²), read from its results.json (`cost_from`) or
given (`cost_weights`). Summed over an episode it is minus C_ψ of the episode's keypoints. Success stays the
placement either way.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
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
    choice,
    finished_state,
    load_model,
    mjx,
    ordered,
    physics_fault,
    positive,
    require,
    validate_config,
)

RADIUS = 0.02  # m: the capsule's radius (envs/assets/placing.xml); its centre rests this high
HALF_LENGTH = 0.05  # m: half the distance between its end caps' centres
PALM = 0.035  # m: the palm's centre above the hand's origin (the capsule's centre)
# The keypoints in the hand frame: the capsule's two ends, then the palm's centre.
KEYPOINTS = np.array([[HALF_LENGTH, 0.0, 0.0], [-HALF_LENGTH, 0.0, 0.0], [0.0, 0.0, PALM]])


@dataclasses.dataclass(frozen=True)
class PlacingConfig(TaskConfig):
    horizon: int = 30  # control steps per episode (1.2 s at 25 Hz)
    n_substeps: int = 4  # 4 x 10 ms physics = 25 Hz control
    max_speed: float = 0.4  # m/s per axis at an action of +-1
    max_yaw_rate: float = 2.0  # rad/s at an action of +-1
    kv: float = 40.0  # 1/s: force = mass kv (v_command - v), a velocity time constant of 25 ms
    target: tuple[float, float] = (0.1, 0.08)  # m: the placement's x, y on the table
    target_yaw: float = 0.6  # rad: the placement's yaw
    # The two deterministic starts (x, y, z, yaw): the demonstration's and an unseen one.
    demo_start: tuple[float, float, float, float] = (-0.12, -0.1, 0.14, 0.0)
    test_start: tuple[float, float, float, float] = (0.16, -0.12, 0.1, -0.3)
    start_range: float = 0.15  # m: reset draws the start's x, y in [-r, r] ...
    start_height: tuple[float, float] = (0.08, 0.16)  # m: ... its centre's height in this range ...
    start_yaw: float = 0.5  # rad: ... and its yaw in [-r, r]
    place_tolerance: float = 0.01  # m: the capsule's centre from the placement, horizontally
    yaw_tolerance: float = 0.1  # rad
    contact_tolerance: float = 0.004  # m: the capsule's lowest point above the table, at most
    distance_weight: float = 1.0  # the dense term's weight: -weight x mean keypoint distance to the goal (m)
    # "task": the terms above; "learned_cost": minus a learned keypoint cost's term for the step (`cost_weights_of`).
    reward: str = "task"
    cost_from: str = ""  # reward=learned_cost: a `train.py irl` run's results.json (or its directory) ...
    cost_seed: int = 0  # ... and which of its seeds' costs
    cost_weights: tuple | None = None  # or the weights W [T][K][3] themselves, nested tuples (cost_from empty)

    def validate(self) -> None:
        super().validate()
        positive(self, "horizon", "n_substeps", "max_speed", "max_yaw_rate", "kv", "start_range")
        positive(self, "place_tolerance", "yaw_tolerance", "contact_tolerance")
        require(self, "distance_weight", self.distance_weight >= 0, "must be >= 0")
        ordered(self, "start_height", RADIUS + 0.01, 0.4, "the capsule starts clear of the table")
        for name in ("demo_start", "test_start"):
            z = getattr(self, name)[2]
            require(self, name, z >= RADIUS + 0.01, f"its height {z} must be >= {RADIUS + 0.01} (clear of the table)")
        require(self, "target", all(abs(v) <= 0.3 for v in self.target), "must lie on the table, |x|, |y| <= 0.3")
        require(self, "start_yaw", 0 <= self.start_yaw <= np.pi, "must be in [0, π]")
        require(
            self,
            "kv",
            self.kv * self.dt_physics < 1.0,
            f"kv x timestep ({self.dt_physics} s) must be < 1 for a stable explicit velocity loop",
        )
        choice(self, "reward", REWARDS)
        require(self, "cost_seed", self.cost_seed >= 0, "must be >= 0")
        if self.reward == "learned_cost":
            given = bool(self.cost_from) + (self.cost_weights is not None)
            require(self, "cost_from", given == 1, "reward=learned_cost takes one of cost_from and cost_weights")
            if self.cost_weights is not None and not _hashable(self.cost_weights):
                kind = type(self.cost_weights).__name__
                raise ValueError(f"cost_weights: a {kind}; must be nested tuples [horizon][3][3] (a config must hash)")
            cost_weights_of(self)  # raises naming a missing file or weights of the wrong shape
        else:
            require(self, "cost_from", not self.cost_from, "is read only with reward=learned_cost")
            if self.cost_weights is not None:  # not shown: 9 x horizon numbers
                raise ValueError(f"cost_weights: given with reward {self.reward!r}; read only with reward=learned_cost")

    @property
    def dt_physics(self) -> float:
        return 0.01  # envs/assets/placing.xml's timestep


REWARDS = ("task", "learned_cost")


def _hashable(value) -> bool:
    """Whether `value` is a tuple that hashes (nested tuples, not lists): a frozen config must."""
    try:
        hash(value)
    except TypeError:
        return False
    return isinstance(value, tuple)


def default_config() -> PlacingConfig:
    return PlacingConfig()


def _irl_results(path: str) -> pathlib.Path:
    """The results.json `path` names (the file, or a run directory holding it)."""
    p = pathlib.Path(path)
    return p / "results.json" if p.is_dir() else p


def cost_weights_of(config: PlacingConfig) -> np.ndarray:
    """The learned cost's weights W [T, K, 3] (T = config.horizon, K = 3) for reward=learned_cost: those
    given (`cost_weights`), or seed `cost_seed`'s of the `train.py irl` run `cost_from` (its results.json's
    "weights" [seeds, T, K, 3], the cost's W_ψ = rlfd.irl.costs.weights_of).

    Raises:
      ValueError: naming the bad field: a missing or unreadable file, one without weights, a seed it does
        not hold, or weights that are not [horizon, 3, 3] of finite numbers >= 0.
    """
    shape = (config.horizon, len(KEYPOINTS), 3)
    if config.cost_weights is not None:
        name, source = "cost_weights", "given"
        try:
            weights = np.asarray(config.cost_weights, np.float64)
        except (TypeError, ValueError):
            weights = np.zeros(0)
    else:
        name, path = "cost_from", _irl_results(config.cost_from)
        try:
            record = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise ValueError(
                f"cost_from {config.cost_from!r}: not a readable JSON file ({type(e).__name__}); give a "
                f"`train.py irl` run's results.json or its directory"
            ) from None
        stacked = record.get("weights") if isinstance(record, dict) else None
        if stacked is None:
            raise ValueError(
                f"cost_from {config.cost_from!r}: {path} holds no cost weights; "
                "give a `train.py irl` run's results.json"
            )
        stacked = np.asarray(stacked, np.float64)
        if not 0 <= config.cost_seed < len(stacked):
            raise ValueError(f"cost_seed {config.cost_seed}: {path} holds the costs of seeds 0 to {len(stacked) - 1}")
        weights, source = stacked[config.cost_seed], f"in {path}"
    if weights.shape != shape:
        raise ValueError(
            f"{name}: the weights {source} have shape {weights.shape}; this task needs [horizon, keypoints, 3] = "
            f"{shape} (horizon={config.horizon})"
        )
    if not (np.isfinite(weights).all() and (weights >= 0).all()):
        raise ValueError(f"{name}: the weights {source} must be finite numbers >= 0")
    return weights


def _rotation_z(yaw: jax.Array) -> jax.Array:
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    zero, one = jnp.zeros_like(c), jnp.ones_like(c)
    return jnp.array([[c, -s, zero], [s, c, zero], [zero, zero, one]])


def _wrap(angle: jax.Array) -> jax.Array:
    """An angle into [-π, π)."""
    return jnp.mod(angle + jnp.pi, 2 * jnp.pi) - jnp.pi


class Placing(MjxEnv):
    """`step` takes [v_x, v_y, v_z, ω_z] in [-1, 1] (x max_speed, max_yaw_rate). Observation (27): the hand's
    position, (cos, sin) of its yaw, its four velocities, the keypoints (9) and the goal keypoints minus
    the keypoints (9)."""

    action_kind = "cartesian_yaw_velocity"
    train_defaults: ClassVar[dict] = {"base": "none", "episode_length": 30}
    # The video shows the whole workspace: the starts and the placement lie within 0.2 m of its centre.
    render_distance: ClassVar[float] = 0.65
    render_lookat: ClassVar[tuple[float, float, float]] = (0.02, -0.02, 0.04)

    def __init__(self, config: PlacingConfig | None = None):
        self.config = c = config or default_config()
        validate_config(c)
        super().__init__(load_model(ASSETS / "placing.xml"), c.n_substeps)
        m = self.mj_model
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        dense = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, dense)
        # The controller's masses: the mass matrix's diagonal (the hand with its object for the slides,
        # their inertia about z for the yaw), and the weight it cancels.
        self._inertia = jnp.asarray(np.diag(dense))
        self._weight = float(m.body_subtreemass[m.body("hand").id] * GRAVITY)
        self._keypoints = jnp.asarray(KEYPOINTS, jnp.float32)
        self._cost_weights = jnp.asarray(cost_weights_of(c), jnp.float32) if c.reward == "learned_cost" else None

    @property
    def action_size(self) -> int:
        return 4

    @property
    def horizon(self) -> int:
        return int(self.config.horizon)

    @property
    def num_keypoints(self) -> int:
        return len(KEYPOINTS)

    # ---------------------------------------------------------------- keypoints
    def keypoints_of(self, qpos: jax.Array) -> jax.Array:
        """The keypoints [K, 3] in world coordinates of a hand pose qpos (x, y, z, yaw)."""
        return qpos[:3] + self._keypoints @ _rotation_z(qpos[3]).T

    def keypoints(self, state: State) -> jax.Array:
        """The capsule's two ends and the palm's centre in world coordinates, [K, 3] (K = 3)."""
        return self.keypoints_of(state.data.qpos)

    def goal_pose(self) -> jax.Array:
        """The hand pose (x, y, z, yaw) that rests the capsule at the placement."""
        c = self.config
        return jnp.array([c.target[0], c.target[1], RADIUS, c.target_yaw], jnp.float32)

    def goal_keypoints(self) -> jax.Array:
        """The keypoints with the capsule resting at the placement, [K, 3]."""
        return self.keypoints_of(self.goal_pose())

    def commanded_keypoints(self, pose: jax.Array, actions: jax.Array) -> jax.Array:
        """The keypoints [T, K, 3] of the motion the actions [T, A] command from hand pose `pose` (x, y, z,
        yaw): each control period adds dt times the commanded velocity, with the table as a floor. A cheap
        analytic model of the task (exact but for the velocity loop's lag and the contact's give), for
        checks of the cost learning that need no MJX compile."""
        c = self.config
        scale = self.dt * jnp.array([c.max_speed] * 3 + [c.max_yaw_rate])

        def body(p, a):
            n = p + scale * jnp.clip(a, -1.0, 1.0)
            n = n.at[2].set(jnp.maximum(n[2], RADIUS))
            return n, self.keypoints_of(n)

        return jax.lax.scan(body, pose, actions)[1]

    def demonstrator(self) -> PlacingExpert:
        c = self.config
        return PlacingExpert(
            control_dt=self.dt,
            max_speed=c.max_speed,
            max_yaw_rate=c.max_yaw_rate,
            target=c.target,
            target_yaw=c.target_yaw,
        )

    # ---------------------------------------------------------------- episodes
    def reset_to(self, pose: jax.Array, rng: jax.Array | None = None) -> State:
        """The state with the hand at rest at `pose` (x, y, z, yaw); `rng` becomes info["rng"]."""
        rng = jax.random.PRNGKey(0) if rng is None else rng
        data = self._data0.replace(qpos=pose, mocap_pos=self.goal_pose()[None, :3])
        quat = jnp.array([jnp.cos(self.config.target_yaw / 2), 0.0, 0.0, jnp.sin(self.config.target_yaw / 2)])
        data = data.replace(mocap_quat=quat[None].astype(data.mocap_quat.dtype))
        # Poses only: the first step computes the contacts and forces itself.
        data = mjx.kinematics(self.mjx_model, data)
        return self._evaluate(data, {"rng": rng, "step": jnp.zeros((), jnp.int32)}, jnp.zeros((), bool), jnp.zeros(()))

    def start(self, index: int) -> State:
        """Deterministic start `index`: 0 the demonstration's (config.demo_start), 1 an unseen one
        (config.test_start), the hand at rest.

        Raises:
          ValueError: index is neither 0 nor 1.
        """
        if index not in (0, 1):
            raise ValueError(f"start index {index!r}: valid are 0 (the demonstration's) and 1 (unseen)")
        pose = self.config.demo_start if index == 0 else self.config.test_start
        return self.reset_to(jnp.asarray(pose, jnp.float32), jax.random.PRNGKey(index))

    def reset(self, rng: jax.Array) -> State:
        c = self.config
        rng, k_xy, k_z, k_yaw = jax.random.split(rng, 4)
        xy = jax.random.uniform(k_xy, (2,), minval=-c.start_range, maxval=c.start_range)
        z = jax.random.uniform(k_z, (1,), minval=c.start_height[0], maxval=c.start_height[1])
        yaw = jax.random.uniform(k_yaw, (1,), minval=-c.start_yaw, maxval=c.start_yaw)
        return self.reset_to(jnp.concatenate([xy, z, yaw]), rng)

    def step(self, state: State, action: jax.Array) -> State:
        c = self.config
        scale = jnp.array([c.max_speed] * 3 + [c.max_yaw_rate])
        command = scale * jnp.clip(action, -1.0, 1.0)

        def substep(_, d):
            force = (self._inertia * c.kv * (command - d.qvel)).at[2].add(self._weight)
            return self._physics_step(d.replace(ctrl=force))

        data = jax.lax.fori_loop(0, c.n_substeps, substep, state.data)
        fault = physics_fault(data)
        data = jax.tree.map(lambda old, new: jnp.where(fault, old, new), state.data, data)
        return self._evaluate(data, {**state.info, "step": state.info["step"] + 1}, fault, None)

    def _physics_step(self, d):
        """One mjx.step, through MJX's constraint solver only where a constraint row is active.

        The only rows are the capsule's contacts with the table, active while its lowest point is below the
        table (qpos z < RADIUS: it stays horizontal, so both end caps are at that height). Clear of the table
        the solver returns the unconstrained acceleration qacc_smooth, so `_free_step` gives the same
        state. But there its search direction is zero and its line search divides by a curvature that MJX
        floors at mjMINVAL (1e-15) (solver._linesearch's Newton steps -deriv_0 / deriv_1): its first
        derivative multiplies 1e15 by exact zeros and stays finite, its second overflows float32 to inf and
        0 · inf = NaN, which is what a gradient through an unrolled optimiser of actions differentiates.
        So the solver runs on a pose pushed 1 mm into the table where the capsule is clear (a double where:
        the value is discarded, and its derivatives are then finite, so the discarded branch's zero
        cotangents stay zero)."""
        touching = d.qpos[2] < RADIUS
        pushed = d.qpos.at[2].set(jnp.where(touching, d.qpos[2], RADIUS - 1e-3))
        contact = mjx.step(self.mjx_model, d.replace(qpos=pushed))
        free = self._free_step(d)
        return jax.tree.map(lambda a, b: jnp.where(touching, a, b), contact, free)

    def _free_step(self, d):
        """mjx.step with the constraint solver left out: qacc = qacc_smooth, no constraint force (what
        mjx.step gives when no constraint row is active)."""
        m = self.mjx_model
        for stage in (mjx.fwd_position, mjx.fwd_velocity, mjx.fwd_actuation, mjx.fwd_acceleration):
            d = stage(m, d)
        d = d.tree_replace(
            {
                "qacc": d.qacc_smooth,
                "qfrc_constraint": jnp.zeros_like(d.qfrc_constraint),
                "_impl.efc_force": jnp.zeros_like(d._impl.efc_force),
            }
        )
        return mjx.euler(m, d)

    def placed(self, qpos: jax.Array) -> jax.Array:
        """1 where the capsule rests at the placement within the tolerances, else 0."""
        c = self.config
        goal = self.goal_pose()
        near = jnp.linalg.norm(qpos[:2] - goal[:2]) < c.place_tolerance
        turned = jnp.abs(_wrap(qpos[3] - goal[3])) < c.yaw_tolerance
        resting = qpos[2] - RADIUS < c.contact_tolerance
        return (near & turned & resting).astype(jnp.float32)

    def reward_terms(self, keypoints: jax.Array, placed: jax.Array, step: jax.Array) -> dict[str, jax.Array]:
        """Named reward terms; the reward is their sum.

        Args:
          keypoints: the keypoints [K, 3] of the state the step reached.
          placed: its placement indicator.
          step: the control steps taken to reach it (1 after the first).

        Returns:
          reward="task": the placement's indicator and minus `distance_weight` times the keypoints' mean
          distance to the goal keypoints (m). reward="learned_cost": {"learned_cost": −Σ_{k,x} W_{t,k,x}
          (z_{k,x} − z_goal,k,x)²}, t = step − 1 (the cost's index of the state reached by the t-th action,
          rlfd.irl.bilevel's rollouts), held at T − 1 beyond the horizon.
        """
        goal = self.goal_keypoints()
        if self._cost_weights is not None:
            t = jnp.clip(step - 1, 0, self._cost_weights.shape[0] - 1)
            return {"learned_cost": -jnp.sum(self._cost_weights[t] * jnp.square(keypoints - goal))}
        distance = jnp.linalg.norm(keypoints - goal, axis=-1).mean()
        return {"placed": placed, "keypoint_distance": -self.config.distance_weight * distance}

    def _evaluate(self, data, info: dict, fault: jax.Array, reward: jax.Array | None) -> State:
        qpos = data.qpos
        keypoints = self.keypoints_of(qpos)
        placed = self.placed(qpos)
        terms = self.reward_terms(keypoints, placed, info["step"])
        goal = self.goal_pose()
        info = {**info, "pose": qpos, "keypoints": keypoints}
        obs = jnp.concatenate(
            [
                qpos[:3],
                jnp.stack([jnp.cos(qpos[3]), jnp.sin(qpos[3])]),
                data.qvel,
                keypoints.ravel(),
                (self.goal_keypoints() - keypoints).ravel(),
            ]
        )
        obs = jnp.nan_to_num(obs)  # a faulty state (kept, ended) must not poison a batch
        metrics = {
            "success": placed,
            "distance": jnp.linalg.norm(qpos[:2] - goal[:2]),  # m, the capsule's centre from the placement
            "height": qpos[2] - RADIUS,  # m, the capsule's lowest point above the table
            "keypoint_distance": jnp.linalg.norm(keypoints - self.goal_keypoints(), axis=-1).mean(),
            "nan_resets": fault.astype(jnp.float32),
        }
        return finished_state(data, obs, terms, fault, metrics, info, reward)


@dataclasses.dataclass(frozen=True)
class PlacingExpert:
    """Knows the placement: carries the capsule toward it at `carry` above its resting height, turning it to
    the placement's yaw, and lowers it as the horizontal error shrinks below `approach` and the yaw error
    below `yaw_approach` (a smooth blend),
    aiming `press` below the resting height so that it ends on the table. Velocities are `gain` times the
    remaining error, saturated at the task's limits. Stateless."""

    control_dt: float
    max_speed: float = 0.4  # m/s: the task's action scale
    max_yaw_rate: float = 2.0  # rad/s
    target: tuple[float, float] = (0.1, 0.08)
    target_yaw: float = 0.6
    gain: float = 8.0  # 1/s
    yaw_gain: float = 8.0  # 1/s
    carry: float = 0.06  # m above the resting height while far from the placement
    approach: float = 0.06  # m: horizontally closer than this, the capsule is lowered ...
    yaw_approach: float = 0.3  # rad: ... and turned closer than this (friction on the table resists turning)
    press: float = 0.002  # m below the resting height: the lowering ends in contact

    def init(self, rng: jax.Array) -> dict:
        return {}

    def act(self, expert_state: dict, state: State) -> tuple[dict, jax.Array]:
        pose = state.info["pose"]
        error_xy = jnp.asarray(self.target) - pose[:2]
        error_yaw = _wrap(self.target_yaw - pose[3])
        far = jnp.maximum(jnp.linalg.norm(error_xy) / self.approach, jnp.abs(error_yaw) / self.yaw_approach)
        far = jnp.clip(far, 0.0, 1.0)
        height = RADIUS - self.press + self.carry * far * far * (3 - 2 * far)  # smoothstep of the distance
        v = self.gain * jnp.concatenate([error_xy, (height - pose[2])[None]])
        w = self.yaw_gain * error_yaw
        action = jnp.concatenate([v / self.max_speed, (w / self.max_yaw_rate)[None]])
        return expert_state, jnp.clip(action, -1.0, 1.0)

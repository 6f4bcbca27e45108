"""What every insertion task shares: a part under task-space impedance control, a receptacle whose pose
is randomised and seen only through a camera-like noisy estimate, and a scripted waypoint expert.

Peg, gear and RJ-45 insertion differ only in geometry (their XML), yaw symmetry, success tolerance and
expert timing; a task is a small subclass of `InsertionEnv` with its own config defaults and expert.

Conventions, shared by every task:
- The action is the impedance controller's target pose `[position (3), quaternion wxyz (4)]`, world frame.
- The part is the model's first body with a free joint (qpos[:7], qvel[:6]); the receptacle is a mocap
  body (its pose is per-env data). "Hole" in config names is the receptacle's frame: z up, its reference
  plane (rim, shaft end) at z = 0.
- Observations are in the frame of the *estimated* receptacle; the true pose only enters the reward.
- `info` holds start_pos/quat, goal_pos/quat (true inserted pose), goal_estimate_pos/quat (what a prior
  aims at), frame_quat (the estimated frame) and wrench (mean contact wrench on the part).
- Domain randomisation (off by default): per-episode scales of friction, part mass, controller stiffness
  and clearance (one of `physics_variants` models, envs/randomise.py) and of the estimate's error; `info`
  then holds them under "domain" (never in the observation).
- Metrics: success, distance, contact_force (the contact force on the part, N, averaged over the control
  period), commanded_force / commanded_torque (the impedance controller's, gravity compensation left out,
  N and N m, averaged over the control period), nan_resets.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import pathlib
from typing import ClassVar

import jax
import jax.numpy as jnp
import jaxlie
import mujoco
from mujoco import mjx

from envs.base import (
    ASSETS,
    GRAVITY,
    AssetError,
    MjxEnv,
    State,
    TaskConfig,
    choice,
    load_model,
    min_jerk,
    non_negative,
    ordered,
    physics_fault,
    positive,
    validate_config,
    within,
)
from envs.randomise import PHYSICS_SCALES, draw_scales, make_variant, varying_fields

PHYSICS = ("mjx", "c")  # the `physics` backends
# The observation's fields in the order `InsertionEnv._obs` concatenates them, with their sizes; force and
# torque are the contact wrench in the estimated hole frame, divided by force_scale (and torque_lever).
OBS_FIELDS = (
    ("position", 3),
    ("orientation", 4),
    ("velocity", 3),
    ("angular_velocity", 3),
    ("force", 3),
    ("torque", 3),
    ("estimate", 5),
)


def obs_slice(name: str) -> slice:
    """Where field `name` of OBS_FIELDS lies in an insertion task's observation (and a residual env's, which
    appends its features after the task's)."""
    start = 0
    for field, size in OBS_FIELDS:
        if field == name:
            return slice(start, start + size)
        start += size
    raise KeyError(f"observation field {name!r}; valid: {', '.join(f for f, _ in OBS_FIELDS)}")


ESTIMATE_SHAPES = ("radius", "disc", "edge")  # the estimate error's shapes
DOMAIN_STREAM = 0x0D0  # folded into the reset key for the domain's draws: the episode's other draws stay as they are


@dataclasses.dataclass(frozen=True)
class InsertionConfig(TaskConfig):
    """Everything a run may change about an insertion task (tasks subclass it to change defaults)."""

    # How far the part reaches below its origin (a start is upright, only yawed): the least start height
    # that starts it clear of the rim. Each task states its part's.
    part_depth: ClassVar[float] = 0.0

    n_substeps: int = 20  # 20 x 2.5 ms physics = 20 Hz control
    # Impedance controller (part + wrist mass 1 kg, inertia 0.004 kg m^2).
    stiffness_pos: float = 400.0  # N/m
    stiffness_rot: float = 2.0  # N m/rad
    damping_ratio: float = 1.0
    max_force: float = 30.0  # N, clip of the commanded force
    # Randomisation per episode (hole frame: z up, rim at z = 0).
    hole_xy_range: float = 0.005  # +- m
    hole_yaw_range: float = math.pi / 4  # +- rad
    start_xy_range: float = 0.02  # +- m, part start around the hole
    start_height: tuple[float, float] = (0.07, 0.11)  # m, part origin above the rim
    start_yaw_range: float = 0.15  # +- rad, part start yaw about the hole's
    # The camera-like estimate of the hole: off by up to these, never exact.
    estimate_xy_error: float = 0.0025  # m, radius
    estimate_yaw_error: float = math.radians(3.0)  # +- rad
    # A systematic part of the estimate's error (m, x and y in the hole's frame), the same in every episode
    # (a camera's calibration offset), added to the random part above.
    estimate_bias_xy: tuple[float, float] = (0.0, 0.0)
    # The goal a prior is given lies this far below the estimated inserted pose: a target at the seat
    # pushes with no force, so tasks that must be pressed home aim lower (press force ~ stiffness_pos x this).
    press_depth: float = 0.0  # m
    # Success and reward.
    success_tolerance: float = 0.005  # kappa, m: L2 distance to the inserted pose
    dense_reward: bool = False
    distance_reward_scale: float = 0.1  # per cm of distance, dense only
    force_scale: float = 10.0  # N, divides the force/torque observation
    # Physics backend: "mjx" (default), or "c": MuJoCo's C engine on all CPU cores through a host
    # callback (envs/c_physics.py; CPU only, ~10x MJX's speed there; float64 inside each physics step).
    physics: str = "mjx"
    # Domain randomisation: per-episode scales, each drawn uniformly from its (low, high); (1, 1) is off,
    # and with every range (1, 1) and shape "radius" the task is exactly the unrandomised one.
    # The physics scales (envs/randomise.py) pick one of `physics_variants` models drawn once, at
    # construction, from `physics_variant_seed`: both backends step the same K models.
    friction_scale: tuple[float, float] = (1.0, 1.0)  # x the friction of the part's contact pairs
    mass_scale: tuple[float, float] = (1.0, 1.0)  # x the part's mass and inertia (gravity compensation: nominal)
    stiffness_scale: tuple[float, float] = (1.0, 1.0)  # x stiffness_pos and stiffness_rot (damping ~ sqrt)
    clearance_scale: tuple[float, float] = (1.0, 1.0)  # x the fit's clearance per side (0: line-to-line)
    physics_variants: int = 64  # K, the number of model variants the physics scales pick from
    physics_variant_seed: int = 0  # the variants' draw: another seed gives K other models
    # The estimate's error: estimate_xy_error and estimate_yaw_error both x one per-episode scale, and the
    # error's shape: "radius" (radius uniform in [0, max], yaw uniform in +-max), "disc" (uniform over the
    # disc of radius max, yaw uniform in +-max) or "edge" (radius and |yaw| exactly max: the worst case).
    estimate_error_scale: tuple[float, float] = (1.0, 1.0)
    estimate_error_shape: str = "radius"

    @property
    def randomises_physics(self) -> bool:
        """Whether any physics scale range is other than (1, 1): the env then steps model variants."""
        return any(getattr(self, f"{name}_scale") != (1.0, 1.0) for name in PHYSICS_SCALES)

    @property
    def randomises(self) -> bool:
        """Whether any domain randomisation is on (physics or the estimate's error)."""
        estimate = self.estimate_error_scale != (1.0, 1.0) or self.estimate_error_shape != "radius"
        return self.randomises_physics or estimate

    def validate(self) -> None:
        """Raises ValueError naming the first field an insertion task cannot run with (TaskConfig.validate)."""
        super().validate()
        positive(self, "n_substeps", "stiffness_pos", "stiffness_rot", "max_force", "success_tolerance")
        positive(self, "force_scale")  # it divides the observed wrench
        non_negative(self, "damping_ratio", "hole_xy_range", "start_xy_range", "estimate_xy_error")
        non_negative(self, "press_depth", "distance_reward_scale")
        within(self, "estimate_bias_xy", -0.05, 0.05, "a calibration offset of the hole's estimate (m)")
        for name in ("hole_yaw_range", "start_yaw_range", "estimate_yaw_error"):
            within(self, name, 0.0, math.pi, "a +- yaw range (pi: any yaw)")
        reach = f"the part reaches {self.part_depth:g} m below its origin and must start clear of the rim"
        ordered(self, "start_height", low=self.part_depth, why=reach)
        choice(self, "physics", PHYSICS)
        for name in (*(f"{n}_scale" for n in PHYSICS_SCALES), "estimate_error_scale"):
            ordered(self, name, low=0.0, why="a scale of the nominal value")
        positive(self, "mass_scale", "stiffness_scale", "physics_variants")
        non_negative(self, "physics_variant_seed")  # numpy's generator takes no negative seed
        choice(self, "estimate_error_shape", ESTIMATE_SHAPES)


def canonical(quat: jax.Array) -> jax.Array:
    """Quaternion with w >= 0 (q and -q are the same rotation)."""
    return jnp.where(quat[..., :1] < 0, -quat, quat)


def nearest_symmetric_yaw(yaw: jax.Array, reference: jax.Array, symmetry: int) -> jax.Array:
    """The yaw + k * 360/symmetry degrees closest to `reference`: the receptacle looks the same under those turns."""
    period = 2 * math.pi / symmetry
    return yaw + period * jnp.round((reference - yaw) / period)


class InsertionEnv(MjxEnv):
    """MJX insertion under impedance control. `step` takes an absolute target pose for the controller.

    Subclasses set the class attributes below and pass their config to `__init__`.
    """

    # A DMP fit to one expert demonstration; 50 control steps at 20 Hz, rLfD's episode.
    train_defaults: ClassVar[dict] = {"base": "dmp", "episode_length": 50}
    # The `physics` backends the task runs on (rlfd.config.with_default_physics picks among them).
    physics_backends: ClassVar[tuple[str, ...]] = PHYSICS

    xml: ClassVar[str]  # the MJCF file's name in `assets`
    assets: ClassVar[pathlib.Path] = ASSETS  # its directory: a task outside this package sets its own
    part: ClassVar[str]  # the free body the controller drives
    goal_height: ClassVar[float]  # m, part origin above the hole frame when inserted
    yaw_symmetry: ClassVar[int]  # n: the receptacle admits the part every 360/n degrees about z
    torque_lever: ClassVar[float] = 0.02  # m: torque observation scaled as force_scale at this lever
    # The fit that clearance_scale varies: a box geom whose x/y half-widths are the inserted side of the
    # fit (None: the task's clearance cannot vary), and the nominal clearance per side, m.
    clearance_geom: ClassVar[str | None] = None
    clearance: ClassVar[float] = 0.0

    def __init__(self, config: InsertionConfig):
        validate_config(config)
        self.config = config
        mj_model = load_model(self.assets / self.xml)
        c = self.config
        part = mj_model.body(self.part).id
        if mj_model.nq != 7 or mj_model.jnt_type[0] != mujoco.mjtJoint.mjJNT_FREE or mj_model.jnt_bodyid[0] != part:
            raise AssetError(f"{self.xml}: the part {self.part!r} must be the only jointed body, on a free joint")
        # Damping of the impedance controller goes into the joint so the integrator treats it implicitly.
        mass = float(mj_model.body_mass[part])
        inertia = float(mj_model.body_inertia[part].max())
        mj_model.dof_damping[:3] = 2 * c.damping_ratio * math.sqrt(c.stiffness_pos * mass)
        mj_model.dof_damping[3:6] = 2 * c.damping_ratio * math.sqrt(c.stiffness_rot * inertia)
        self._mass = mass
        super().__init__(mj_model, c.n_substeps)
        self._part_body = mj_model.body(self.part).id
        self._physics_step = functools.partial(mjx.step, self.mjx_model)
        self._variant_scales = self._variant_fields = None
        if c.randomises_physics:
            self._variant_scales = draw_scales(
                {n: getattr(c, f"{n}_scale") for n in PHYSICS_SCALES}, c.physics_variants, c.physics_variant_seed
            )
            self._check_clearance()
        if c.physics == "c":
            self._c_physics = self._make_c_physics()
            self._physics_step = self._c_physics.step
            self.host_callback_key = self._c_physics.key
        elif c.randomises_physics:
            # MJX: the fields the variants change, one row per variant; step swaps in its env's row.
            fields = varying_fields(mj_model, self._variants(mj_model))
            self._variant_fields = {
                k: jnp.asarray(v, getattr(self.mjx_model, k).dtype)
                for k, v in fields.items()
                if isinstance(getattr(self.mjx_model, k, None), jax.Array)
            }
        if self._variant_scales is not None:
            self._variant_scales = {k: jnp.asarray(v, jnp.float32) for k, v in self._variant_scales.items()}

    def _check_clearance(self) -> None:
        """Raises ValueError where clearance_scale cannot be applied to this task's geometry."""
        c = self.config
        if c.clearance_scale == (1.0, 1.0):
            return
        if self.clearance_geom is None:
            raise ValueError(f"clearance_scale {c.clearance_scale}: {type(self).__name__} names no clearance_geom")
        geom = self.mj_model.geom(self.clearance_geom)
        if geom.type[0] != mujoco.mjtGeom.mjGEOM_BOX:
            raise AssetError(f"{self.xml}: clearance_geom {self.clearance_geom!r} must be a box")
        high = 1.0 + float(geom.size[:2].min()) / self.clearance
        if c.clearance_scale[1] >= high:
            raise ValueError(
                f"clearance_scale {c.clearance_scale}: the high end must be below {high:.6g}, where "
                f"{self.clearance_geom!r} ({self.clearance * 1e3:g} mm clearance per side) would vanish"
            )

    def _variants(self, base: mujoco.MjModel) -> list[mujoco.MjModel]:
        """The K physics variants of `base` (the task's MjModel, or C physics' with its sensor: the same scales)."""
        s = self._variant_scales
        geom = None if self.clearance_geom is None else base.geom(self.clearance_geom).id
        return [
            make_variant(base, {k: float(v[i]) for k, v in s.items()}, self._part_body, geom, self.clearance)
            for i in range(self.config.physics_variants)
        ]

    def _make_c_physics(self):
        from envs.c_physics import shared, with_part_contact_sensor

        c_model = with_part_contact_sensor(self.assets / self.xml, self.part)
        c_model.dof_damping[:] = self.mj_model.dof_damping  # the controller's damping, set above
        variants = self._variants(c_model) if self.config.randomises_physics else None
        return shared(c_model, variants=variants)

    def _variant_physics(self, variant: jax.Array):
        """The physics step of model variant `variant` (an int32 per env): MJX with the variant's fields
        swapped into the model, C physics with its MjModel."""
        if self.config.physics == "c":
            return functools.partial(self._c_physics.step, variant=variant)
        model = self.mjx_model.replace(**{k: v[variant] for k, v in self._variant_fields.items()})
        return functools.partial(mjx.step, model)

    @property
    def action_size(self) -> int:
        return 7

    # ---------------------------------------------------------------- reset
    def reset(self, rng: jax.Array) -> State:
        c = self.config
        rng, *k = jax.random.split(rng, 9)
        hole_xy = jax.random.uniform(k[0], (2,), minval=-c.hole_xy_range, maxval=c.hole_xy_range)
        hole_pos = jnp.concatenate([hole_xy, jnp.zeros(1)])
        hole_yaw = jax.random.uniform(k[1], (), minval=-c.hole_yaw_range, maxval=c.hole_yaw_range)
        hole_rot = jaxlie.SO3.from_z_radians(hole_yaw)

        domain = self._draw_domain(rng)
        # Estimate error: radius in [0, max] by estimate_error_shape ("radius": uniform), direction uniform.
        u = jax.random.uniform(k[2], ())
        err_r = c.estimate_xy_error * {"radius": u, "disc": jnp.sqrt(u), "edge": 1.0}[c.estimate_error_shape]
        err_a = jax.random.uniform(k[3], (), maxval=2 * math.pi)
        err_yaw = jax.random.uniform(k[4], (), minval=-c.estimate_yaw_error, maxval=c.estimate_yaw_error)
        if c.estimate_error_shape == "edge":
            err_yaw = jnp.where(err_yaw < 0, -c.estimate_yaw_error, c.estimate_yaw_error)
        if domain is not None:
            err_r, err_yaw = err_r * domain["estimate_error"], err_yaw * domain["estimate_error"]
        bias = hole_rot.apply(jnp.array([*c.estimate_bias_xy, 0.0]))
        est_pos = hole_pos + bias + jnp.array([err_r * jnp.cos(err_a), err_r * jnp.sin(err_a), 0.0])
        est_yaw = hole_yaw + err_yaw

        start_xy = jax.random.uniform(k[5], (2,), minval=-c.start_xy_range, maxval=c.start_xy_range)
        start_z = jax.random.uniform(k[6], (), minval=c.start_height[0], maxval=c.start_height[1])
        start_pos = hole_pos + hole_rot.apply(jnp.concatenate([start_xy, jnp.zeros(1)])) + jnp.array([0, 0, start_z])
        start_yaw = hole_yaw + jax.random.uniform(k[7], (), minval=-c.start_yaw_range, maxval=c.start_yaw_range)
        start_quat = jaxlie.SO3.from_z_radians(start_yaw).wxyz

        up = jnp.array([0.0, 0.0, self.goal_height])
        up_estimate = jnp.array([0.0, 0.0, self.goal_height - c.press_depth])  # == up when nothing is pressed
        goal_quat = jaxlie.SO3.from_z_radians(nearest_symmetric_yaw(hole_yaw, start_yaw, self.yaw_symmetry)).wxyz
        goal_est_quat = jaxlie.SO3.from_z_radians(nearest_symmetric_yaw(est_yaw, start_yaw, self.yaw_symmetry)).wxyz

        data = self._start_data(start_pos, start_quat, hole_pos, hole_rot.wxyz)
        info = {
            "rng": rng,
            "start_pos": start_pos,
            "start_quat": start_quat,
            "goal_pos": hole_pos + up,  # true inserted pose: hidden from the policy
            "goal_quat": goal_quat,
            "goal_estimate_pos": est_pos + up_estimate,  # what a prior aims at
            "goal_estimate_quat": goal_est_quat,
            "frame_quat": jaxlie.SO3.from_z_radians(est_yaw).wxyz,  # the estimated hole frame
            "wrench": jnp.zeros(6),
        }
        if domain is not None:
            info["domain"] = domain
        distance = jnp.linalg.norm(start_pos - info["goal_pos"])
        metrics = {
            "success": jnp.zeros(()),
            "distance": distance,
            "contact_force": jnp.zeros(()),
            "commanded_force": jnp.zeros(()),
            "commanded_torque": jnp.zeros(()),
            "nan_resets": jnp.zeros(()),
        }
        return State(data, self._obs(data, info), jnp.zeros(()), jnp.zeros(()), metrics, info)

    # ---------------------------------------------------------------- step
    def step(self, state: State, action: jax.Array) -> State:
        target_pos = action[:3]
        target_rot = jaxlie.SO3(action[3:7] / jnp.linalg.norm(action[3:7]))
        variant, stiffness = None, 1.0
        if self._variant_scales is not None:
            variant, stiffness = state.info["domain"]["variant"], state.info["domain"]["stiffness"]
        data, qfrc, command = self._control_period(state.data, target_pos, target_rot, stiffness, variant)
        qfrc = qfrc[:, :6]

        # A faulty env keeps its last good state and ends its episode; the batch is never poisoned.
        fault = physics_fault(data)
        data = jax.tree.map(lambda old, new: jnp.where(fault, old, new), state.data, data)
        qfrc = jnp.where(fault, 0.0, qfrc)
        # The controller's own effort, gravity compensation left out: what a gentler correction lowers.
        command = jnp.where(fault, 0.0, command.at[:, 2].add(-self._mass * GRAVITY))

        # Force/torque-like signal: mean constraint wrench on the part over the control period, world frame
        # (the free joint's rotational dofs are in the body frame, hence the rotation).
        part_rot = jaxlie.SO3(data.qpos[3:7])
        mean_qfrc = qfrc.mean(axis=0)
        wrench = jnp.concatenate([mean_qfrc[:3], part_rot.apply(mean_qfrc[3:6])])
        return self._finish(state, data, wrench, command, fault)

    def _control_period(
        self, data: mjx.Data, target_pos: jax.Array, target_rot: jaxlie.SO3, stiffness, variant
    ) -> tuple[mjx.Data, jax.Array, jax.Array]:
        """The control period's n_substeps physics steps under the impedance law: (the data after them, the
        constraint force on the part after each [n_substeps, nv], the commanded wrench of each [n_substeps,
        6]). C physics runs the whole period in one host call (`CPhysics.control_period`, its law
        `c_physics.impedance_wrench`); MJX scans `_scan_control_period`."""
        if self.config.physics != "c":
            return self._scan_control_period(data, target_pos, target_rot, stiffness, variant)
        c = self.config
        gains = jnp.stack(
            [c.stiffness_pos * stiffness, c.stiffness_rot * stiffness, c.max_force, self._mass * GRAVITY]
        ).astype(jnp.float32)
        target = jnp.concatenate([target_pos, target_rot.wxyz])
        return self._c_physics.control_period(data, target, gains, self.n_substeps, variant)

    def _scan_control_period(self, data, target_pos, target_rot, stiffness, variant):
        """`_control_period` as a scan of `_physics_step` (or the variant's step), the law in JAX."""
        physics_step = self._physics_step if variant is None else self._variant_physics(variant)

        def substep(data, _):
            command = self._impedance_wrench(data, target_pos, target_rot, stiffness)
            data = physics_step(data.replace(xfrc_applied=data.xfrc_applied.at[self._part_body].set(command)))
            return data, (data.qfrc_constraint, command)

        data, (qfrc, command) = jax.lax.scan(substep, data, None, length=self.n_substeps)
        return data, qfrc, command

    def _finish(
        self, state: State, data: mjx.Data, wrench: jax.Array, command: jax.Array, fault: jax.Array, **metrics
    ) -> State:
        """The state a step reached: `data` (kept at the last good state where `fault`), the mean contact
        wrench on the part over the control period (world frame), the controller's commanded wrench per
        substep [n_substeps, 6], and task-specific `metrics` beside the shared ones."""
        info = {**state.info, "wrench": wrench}
        distance = jnp.linalg.norm(self.part_pose(data)[0] - info["goal_pos"])
        success = self.success(data, info, distance)
        reward = sum(self.reward_terms(distance, success, metrics).values())
        metrics = {
            "success": success,
            "distance": distance,
            "contact_force": jnp.linalg.norm(wrench[:3]),
            "commanded_force": jnp.linalg.norm(command[:, :3], axis=-1).mean(),
            "commanded_torque": jnp.linalg.norm(command[:, 3:], axis=-1).mean(),
            **metrics,
            "nan_resets": fault.astype(jnp.float32),
        }
        obs = self._obs(data, info)
        return state.replace(
            data=data,
            obs=jnp.where(fault, jnp.nan_to_num(obs, nan=0.0, posinf=0.0, neginf=0.0), obs),
            reward=jnp.where(fault, 0.0, reward),
            done=fault.astype(jnp.float32),
            metrics=metrics,
            info=info,
        )

    def success(self, data: mjx.Data, info: dict, distance: jax.Array) -> jax.Array:
        """The rLfD success indicator 1[L2 <= kappa] on the part's position (float32)."""
        return (distance <= self.config.success_tolerance).astype(jnp.float32)

    def reward_terms(
        self, distance: jax.Array, success: jax.Array, metrics: dict[str, jax.Array] | None = None
    ) -> dict[str, jax.Array]:
        """Named, scaled reward terms: the rLfD indicator 1[L2 <= kappa], plus a distance term when dense.

        Args:
          distance: the part's distance to its goal, m.
          success: the success indicator (float).
          metrics: the task's own metrics of the step (`_finish`'s), which a subclass's terms may read.
        """
        c = self.config
        terms = {"success": success}
        if c.dense_reward:
            terms["distance"] = -c.distance_reward_scale * distance / 0.01
        return terms

    # ---------------------------------------------------------------- helpers
    def _start_data(self, start_pos, start_quat, hole_pos, hole_quat) -> mjx.Data:
        """An episode's first physics state: the part at rest at the start pose, the receptacle's mocap
        body at the hole's pose."""
        return self._data0.replace(
            qpos=jnp.concatenate([start_pos, start_quat]),
            qvel=jnp.zeros(6),
            mocap_pos=hole_pos[None],
            mocap_quat=hole_quat[None],
        )

    def part_pose(self, data: mjx.Data) -> tuple[jax.Array, jax.Array]:
        """The part's world position (3,) and orientation (quaternion wxyz, 4) in `data`: what the
        controller drives, the observation reports and a demonstration records."""
        return data.qpos[:3], data.qpos[3:7]

    def part_velocity(self, data: mjx.Data) -> tuple[jax.Array, jax.Array]:
        """The part's linear velocity (its frame's origin) and angular velocity, both world frame."""
        return data.qvel[:3], jaxlie.SO3(data.qpos[3:7]).apply(data.qvel[3:6])

    def _impedance_wrench(
        self, data: mjx.Data, target_pos: jax.Array, target_rot: jaxlie.SO3, stiffness: float | jax.Array = 1.0
    ) -> jax.Array:
        """Cartesian spring toward the target plus gravity compensation (the nominal mass); damping lives in
        dof_damping. `stiffness` scales both stiffnesses (an episode's stiffness_scale draw). C physics runs
        the same law on the host (envs/c_physics.impedance_wrench; tests/test_c_physics.py holds them equal)."""
        c = self.config
        force = c.stiffness_pos * stiffness * (target_pos - data.qpos[:3]) + jnp.array([0.0, 0.0, self._mass * GRAVITY])
        norm = jnp.linalg.norm(force)
        force = force * jnp.minimum(1.0, c.max_force / jnp.maximum(norm, 1e-9))
        rot_error = (target_rot @ jaxlie.SO3(data.qpos[3:7]).inverse()).log()  # world-frame rotation vector
        return jnp.concatenate([force, c.stiffness_rot * stiffness * rot_error])

    def _draw_domain(self, rng: jax.Array) -> dict[str, jax.Array] | None:
        """An episode's domain scales from its reset key (None where nothing is randomised): the estimate
        error's scale, and the physics variant with its four scales (1 where the physics is nominal). The
        draws come from a key of their own, so the episode's other draws are those of the unrandomised task."""
        c = self.config
        if not c.randomises:
            return None
        k_variant, k_estimate = jax.random.split(jax.random.fold_in(rng, DOMAIN_STREAM))
        low, high = c.estimate_error_scale
        domain = {"estimate_error": jax.random.uniform(k_estimate, (), minval=low, maxval=high)}
        if self._variant_scales is None:
            return {**domain, **{name: jnp.ones(()) for name in PHYSICS_SCALES}}
        variant = jax.random.randint(k_variant, (), 0, c.physics_variants)
        return {**domain, "variant": variant, **{k: v[variant] for k, v in self._variant_scales.items()}}

    def _obs(self, data: mjx.Data, info: dict) -> jax.Array:
        """Part pose, velocity and contact wrench in the estimated hole frame, plus the estimate itself
        (its yaw as cos/sin of yaw_symmetry x yaw: the same for every admissible yaw); OBS_FIELDS's order."""
        c = self.config
        frame = jaxlie.SO3(info["frame_quat"]).inverse()
        part_pos, part_quat = self.part_pose(data)
        linear, angular = self.part_velocity(data)
        position = frame.apply(part_pos - info["goal_estimate_pos"])
        orientation = canonical((frame @ jaxlie.SO3(part_quat)).wxyz)
        velocity = frame.apply(linear)
        angular_velocity = frame.apply(angular)
        force = frame.apply(info["wrench"][:3]) / c.force_scale
        torque = frame.apply(info["wrench"][3:]) / (c.force_scale * self.torque_lever)
        est_yaw = 2 * jnp.arctan2(info["frame_quat"][3], info["frame_quat"][0])
        n = self.yaw_symmetry
        estimate = jnp.concatenate([info["goal_estimate_pos"], jnp.array([jnp.cos(n * est_yaw), jnp.sin(n * est_yaw)])])
        return jnp.concatenate([position, orientation, velocity, angular_velocity, force, torque, estimate])


# -------------------------------------------------------------------- expert
@dataclasses.dataclass(frozen=True)
class WaypointExpert:
    """Scripted demonstrator that knows the true pose: above the receptacle, then down, with smooth imperfections.

    Minimum-jerk segments start -> lift position (above the goal) -> `press_depth` below the seated pose;
    the approach carries a random lateral wobble that vanishes at the lift position, and segment durations
    are random. Tasks subclass it to change the defaults (it is built as `Expert(control_dt=env.dt)`).
    """

    control_dt: float
    lift_height: float = 0.045  # m above the inserted pose
    approach_time: tuple[float, float] = (0.8, 1.1)  # s
    descent_time: tuple[float, float] = (0.6, 0.8)  # s
    wobble: float = 0.004  # m, peak lateral deviation on the approach
    press_depth: float = 0.002  # m, target below the seated pose: a firm seat

    def init(self, rng: jax.Array) -> jax.Array:
        k = jax.random.split(rng, 4)
        t1 = jax.random.uniform(k[0], (), minval=self.approach_time[0], maxval=self.approach_time[1])
        t2 = jax.random.uniform(k[1], (), minval=self.descent_time[0], maxval=self.descent_time[1])
        wobble = jax.random.uniform(k[2], (2,), minval=-self.wobble, maxval=self.wobble)
        return jnp.concatenate([jnp.stack([t1, t2]), wobble, jnp.zeros(1)])  # last: elapsed time

    def act(self, expert_state: jax.Array, state: State) -> tuple[jax.Array, jax.Array]:
        """(new expert state, target pose action) for the next control period."""
        t1, t2, wx, wy, elapsed = expert_state
        t = elapsed + self.control_dt
        info = state.info
        start_pos, start_rot = info["start_pos"], jaxlie.SO3(info["start_quat"])
        goal_rot = jaxlie.SO3(info["goal_quat"])
        lift = info["goal_pos"] + jnp.array([0.0, 0.0, self.lift_height])
        seat = info["goal_pos"] - jnp.array([0.0, 0.0, self.press_depth])

        u1 = jnp.clip(t / t1, 0.0, 1.0)
        s1, s2 = min_jerk(u1), min_jerk((t - t1) / t2)
        wobble = jnp.array([wx, wy, 0.0]) * jnp.sin(math.pi * u1)
        approach = start_pos + s1 * (lift - start_pos) + wobble
        position = jnp.where(t <= t1, approach, lift + s2 * (seat - lift))
        rotation = start_rot @ jaxlie.SO3.exp(s1 * (start_rot.inverse() @ goal_rot).log())
        new_state = expert_state.at[4].set(t)
        return new_state, jnp.concatenate([position, rotation.wxyz])

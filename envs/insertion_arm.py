"""An insertion task's part held by a 7-DoF arm (a Franka Emika Panda model) under operational-space
impedance control through its joint torques: what peg, gear and RJ-45 insertion on the arm share.

A task on the arm is its floating task in every way a policy sees: the same receptacle, part,
randomisation, observation, reward, action (the controller's target pose for the part's frame, world frame)
and scripted expert, so a DMP prior and a residual run on it unchanged. What differs is below the action:
the part is geoms of the arm's fixed hand (the model is the floating task's XML with the arm of
envs/assets/panda_arm.xml: `arm_task_model`), the target pose becomes joint torques by the law of
envs/arm.py at every physics step, the torques are clipped to the arm's limits and the joints
are limited. An episode starts from the joint angles that put the part at its start pose (inverse
kinematics from the nominal `posture`).

A task is `class XArm(ArmInsertion, X)`, X's XML and part as they are, with the geom that carries the
held part's mass (`held_geom`), and a config `class XArmConfig(ArmConfig, XConfig)`.

Extra metrics: joint_torque_mean (mean |τ_j| over the control period and joints, N m), joint_torque_peak
(the period's largest |τ_j|, N m) and torque_saturation (the period's largest |τ_j| / τ_max_j: 1 is a limit),
all of the motors' torques, which carry the arm's own weight; joint_external_torque_mean / _peak: the same of
qfrc_constraint, the torque the contacts (and a joint at its limit) put on the joints, what a joint torque
sensor reads beyond the arm's dynamics: how hard the task's contacts load the arm.
The reward is the floating task's, plus a "joint_load" term, -joint_load_cost x joint_external_torque_mean,
where the config's joint_load_cost > 0 (default 0).
The contact wrench (observation and contact_force) is the constraint force mapped to the part's frame,
(J Jᵀ)⁻¹ J qfrc_constraint: the contacts' wrench on the part, plus whatever a joint at its limit adds.
"""

from __future__ import annotations

import contextlib
import dataclasses
import pathlib
import warnings
from typing import ClassVar

import jax
import jax.numpy as jnp
import jaxlie
import mujoco

from envs.arm import (
    EndEffector,
    OperationalSpaceGains,
    controlled_step,
    inverse_kinematics,
    operational_space_torque,
    part_jacobian,
    part_pose,
)
from envs.base import (
    ASSETS,
    AssetError,
    MjxEnv,
    State,
    load_spec,
    mjx,
    non_negative,
    physics_fault,
    positive,
    require,
    validate_config,
)
from envs.insertion import InsertionEnv

__all__ = ["ARM_XML", "POSTURE", "ArmConfig", "ArmInsertion", "arm_task_model"]

ARM_XML = ASSETS / "panda_arm.xml"

# The nominal posture: the joint angles that put the part's frame upright, yaw 0, 90 mm above the
# receptacle's frame (inverse kinematics from the Panda's "ready" pose (0, -pi/4, 0, -3pi/4, 0, pi/2, pi/4)),
# rad. Every task's part frame sits at the same place on the hand, so one posture serves them all.
# The metrics the arm adds to its floating task's (the module's docstring).
ARM_METRICS = (
    "joint_torque_mean",
    "joint_torque_peak",
    "torque_saturation",
    "joint_external_torque_mean",
    "joint_external_torque_peak",
)
POSTURE = (0.0, 0.1929, 0.0, -2.4008, 0.0, 2.5937, 0.7854)


# What a copy of a geom takes from its original: every field but the spec's own bookkeeping, its name (set
# once the original is gone) and `alt`, its orientation as written (a struct, copied field by field).
_GEOM_NOT_COPIED = {"alt", "classname", "compiler", "frame", "id", "info", "name", "parent", "plugin", "signature"}
_EMPTY_PREFIX = "Attaching a spec with an empty prefix"


@contextlib.contextmanager
def _empty_prefix_warning_muted():
    """Drops MuJoCo's warning that a spec attached with an empty prefix may not save to XML (from its warning
    callback and from Python's warnings; any other MuJoCo warning becomes a Python warning): the arm's
    models are compiled, never saved, and the empty prefix keeps the arm's names those of its file."""

    def forward(message: str) -> None:
        if _EMPTY_PREFIX not in message:
            warnings.warn(f"MuJoCo: {message}", stacklevel=2)

    handler = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(forward)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", _EMPTY_PREFIX)
            yield
    finally:
        mujoco.set_mju_user_warning(handler)


def arm_task_model(
    task_xml: pathlib.Path, part: str, held_geom: str, held_mass: float, arm_xml: pathlib.Path = ARM_XML
) -> mujoco.MjModel:
    """An insertion task's model on the arm: the floating task's file with its part in the arm's hand.

    The model is `task_xml` (the floating task: option, defaults, assets, receptacle, contact pairs) with
    - its part's body (the free body `part`) gone, its geoms on the arm's hand instead: geoms of the hand
      (held rigidly; no body of their own, which would deepen the tree that MJX unrolls), in the frame of
      the arm's site "mount", which takes the name `part` (the part's frame, as the floating body's);
      `held_mass` kg on the geom `held_geom`, nothing on the others (the floating body's mass is part plus
      wrist: here the arm's links are the wrist);
    - its visual floor (the geom "floor") and its lights replaced by the arm's table and light;
    - the arm of `arm_xml` after the task's bodies (world, receptacle, then link1 ... hand): its bodies,
      joints, geoms, sites and motors under their own names. The arm's textures and materials that the
      task defines by name are the task's.
    Every element keeps the units (angles) and defaults of its own file.

    Returns:
      The compiled MjModel: the arm's joints are all its dofs (nq = nv = 7) and its motors all its controls.

    Raises:
      AssetError: naming the file that is missing, malformed or lacks what is named above (the part's
        body or `held_geom` in `task_xml`, the hand's site "mount" in `arm_xml`), or both files where
        the model does not compile.
    """
    task, arm = load_spec(task_xml), load_spec(arm_xml)
    body = task.body(part)
    if body is None or not any(g.name == held_geom for g in body.geoms):
        raise AssetError(f"{task_xml}: the part must be a body {part!r} with a geom {held_geom!r} (its mass)")
    mount = arm.site("mount")
    if mount is None or mount.parent.name != "hand":
        raise AssetError(f"{arm_xml}: the arm must have a site 'mount' on its body 'hand' (where the part is held)")
    for assets, own in ((arm.textures, task.textures), (arm.materials, task.materials)):
        names = {a.name for a in own}
        for asset in [a for a in assets if a.name in names]:
            arm.delete(asset)
    for element in [*task.lights, *(g for g in task.worldbody.geoms if g.name == "floor")]:
        task.delete(element)

    task.modelname = f"{task.modelname}_arm"
    try:
        with _empty_prefix_warning_muted():
            task.attach(arm, prefix="", frame=task.worldbody.add_frame())
    except ValueError as e:  # a name of the arm's that the task uses too
        raise AssetError(f"{task_xml} with the arm of {arm_xml}: {e}") from None
    hand, mount = task.body("hand"), task.site("mount")
    mount.name = part
    frame = hand.add_frame(pos=mount.pos, quat=mount.quat)
    copies = []
    for geom in body.geoms:
        held = hand.add_geom()
        for field in dir(geom):
            if not field.startswith("_") and field not in _GEOM_NOT_COPIED and not callable(getattr(geom, field)):
                setattr(held, field, getattr(geom, field))
        # The orientation as written (an euler or axis-angle form), read in the task file's units.
        held.alt.type, held.alt.euler, held.alt.axisangle = geom.alt.type, geom.alt.euler, geom.alt.axisangle
        held.alt.xyaxes, held.alt.zaxis = geom.alt.xyaxes, geom.alt.zaxis
        held.mass = held_mass if geom.name == held_geom else 0.0
        held.set_frame(frame)
        copies.append((held, geom.name))
    # The floating body goes before its geoms' copies take their names (names are unique), its geoms first:
    # deleting a body deletes its geoms' contact pairs, deleting a geom does not.
    for geom in list(body.geoms):
        task.delete(geom)
    task.delete(body)
    for held, name in copies:
        held.name = name
    try:
        with _empty_prefix_warning_muted():
            return task.compile()
    except ValueError as e:
        raise AssetError(f"{task_xml} with the arm of {arm_xml}: {e}") from None


@dataclasses.dataclass(frozen=True)
class ArmConfig:
    """The arm's config fields, mixed in before a floating task's config (`class XArmConfig(ArmConfig,
    XConfig)`): its controller fields (stiffness_pos/rot, damping_ratio, max_force) read as the
    operational-space law's, plus the arm's own."""

    # Stiffer than the floating part's 400 N/m and 2 N m/rad: the arm's inertia and joint damping make a
    # softer spring lag its target during the descent. At 1000 N/m the gear and the plug (0.3 mm clearance)
    # stopped on the shaft's end or the socket's face in 64 of 64 expert episodes, 16 and 12 of 64 at 2000;
    # the peg (0.5 mm) came down 1.0-1.5 mm off the hole's axis at the rim, where even a residual told the
    # true hole seated 21% of pegs, at 10 N m/rad. At these gains it seats all of them (docs/performance.md
    # §2.4) and the experts seat 64 of 64 of each part.
    stiffness_pos: float = 3000.0  # N/m
    stiffness_rot: float = 30.0  # N m/rad
    posture: tuple[float, ...] = POSTURE  # q0, rad: the null-space term's target and the IK's start
    null_stiffness: float = 10.0  # N m/rad, the null-space posture spring
    null_damping: float = 2.0  # N m s/rad
    ik_iterations: int = 20  # damped least-squares iterations of the start configuration
    # m/s: the held part faster than this at any physics step is a diverged solve, a fault. A flung arm threw
    # the part at up to 30 m/s; the experts, priors and random targets move it at most 0.25 m/s (a fast
    # turn of the wrist alone spins joint 7 past 10 rad/s, which is why the part's speed is the test).
    max_part_speed: float = 1.0
    # Reward per N m of joint_external_torque_mean, the torque the contacts put on the joints (a "joint_load"
    # term, minus this times it): 0 keeps the document's sparse success reward alone.
    joint_load_cost: float = 0.0

    def validate(self) -> None:
        """Raises ValueError naming the first field the arm task cannot run with."""
        super().validate()
        positive(self, "ik_iterations", "max_part_speed")
        non_negative(self, "null_stiffness", "null_damping", "joint_load_cost")
        require(
            self,
            "physics",
            self.physics in ArmInsertion.physics_backends,
            f"the arm's controller runs inside MJX's step: one of {ArmInsertion.physics_backends}",
        )
        require(
            self,
            "stiffness_scale",
            not self.randomises_physics,
            "the arm task randomises no physics (friction, mass, stiffness, clearance scales must be (1, 1))",
        )


class ArmInsertion:
    """The arm's part of an insertion task, mixed in before an `InsertionEnv` subclass: `__init__`, `step`,
    the part's pose and velocity and the start state. `step` takes an absolute target pose for the part's
    frame. The model is `arm_task_model` of the floating task's `xml` and `part` (the part's body there,
    the site of its frame on the hand here); the subclass sets `held_geom`."""

    # The floating task's presets with 60 control steps (3 s): the arm's part follows the DMP's 2.2 s
    # demonstration with a lag, and at 50 steps residual PPO on peg peaked at 69% and then fell back
    # (docs/performance.md §2.4).
    train_defaults: ClassVar[dict] = {**InsertionEnv.train_defaults, "episode_length": 60}
    arm_joints: ClassVar[int] = 7
    arm_xml: ClassVar[pathlib.Path] = ARM_XML
    held_geom: ClassVar[str]  # the part's geom that carries its mass on the hand
    held_mass: ClassVar[float] = 0.1  # kg, the part alone (the floating body's 1 kg is part plus wrist)
    physics_backends: ClassVar[tuple[str, ...]] = ("mjx",)  # the controller runs inside MJX's step
    # The video shows the whole arm, from its base (x = -0.5 m) to the hole at the origin.
    render_distance: ClassVar[float] = 1.25
    render_lookat: ClassVar[tuple[float, float, float]] = (-0.25, 0.0, 0.25)
    # Newton iterations of the constraint solver where the floating task's are too few on the arm (None: the
    # task's own). The hand's small effective inertia makes a part jammed askew stiffer to solve than the
    # floating part: see the gear's and the plug's.
    solver_iterations: ClassVar[int | None] = None
    # XLA's CPU fusion emitters (its default code path) run MJX's kinematics on this 7-link chain hundreds of
    # times slower than its other path: a vmapped env step at 8 envs, 1.6 against 613 env steps/s
    # (docs/performance.md §3.6).
    cpu_compiler_options: ClassVar[dict] = {"xla_cpu_use_fusion_emitters": False}

    def __init__(self, config):
        """Builds the task from `config` (an ArmConfig mixed into the floating task's config).

        Raises:
          ValueError: a config field the task cannot run with, or a posture outside the joint ranges.
          AssetError: an XML that `arm_task_model` cannot build the model from, or a model that is not n
            hinge joints with n motors and no sensors.
        """
        c = config
        validate_config(c)
        self.config = c
        mj_model = arm_task_model(self.assets / self.xml, self.part, self.held_geom, self.held_mass, self.arm_xml)
        if self.solver_iterations is not None:
            mj_model.opt.iterations = max(mj_model.opt.iterations, self.solver_iterations)
        n = self.arm_joints
        hinges = all(t == mujoco.mjtJoint.mjJNT_HINGE for t in mj_model.jnt_type)
        if mj_model.nv != n or mj_model.nu != n or not hinges or mj_model.nsensor:
            raise AssetError(
                f"{self.arm_xml.name} with {self.xml}: {n} hinge joints, {n} motors, no sensors "
                "(the controller sets every ctrl)"
            )
        low, high = mj_model.jnt_range[:, 0], mj_model.jnt_range[:, 1]
        if len(c.posture) != n or not all(lo <= q <= hi for q, lo, hi in zip(c.posture, low, high)):
            ranges = ", ".join(f"[{lo:.4g}, {hi:.4g}]" for lo, hi in zip(low, high))
            raise ValueError(f"posture {c.posture}: {n} joint angles inside the joint ranges {ranges}")
        MjxEnv.__init__(self, mj_model, c.n_substeps)
        self._ee = EndEffector.of(mj_model, self.part)
        self._variant_scales = self._variant_fields = None
        self._gains = OperationalSpaceGains(
            stiffness_pos=c.stiffness_pos,
            stiffness_rot=c.stiffness_rot,
            damping_ratio=c.damping_ratio,
            max_force=c.max_force,
            null_stiffness=c.null_stiffness,
            null_damping=c.null_damping,
        )
        self._posture = jnp.asarray(c.posture, jnp.float32)
        self._q_low, self._q_high = jnp.asarray(low, jnp.float32), jnp.asarray(high, jnp.float32)
        self._torque_limit = jnp.asarray(mj_model.actuator_ctrlrange[:, 1], jnp.float32)

    @property
    def torque_limit(self) -> jax.Array:
        """τ_max per joint, N m (the motors' ctrlrange)."""
        return self._torque_limit

    def _kinematics(self, data: mjx.Data) -> mjx.Data:
        """Positions, orientations and cdof of `data`'s qpos: what part_pose and part_velocity read."""
        return mjx.com_pos(self.mjx_model, mjx.kinematics(self.mjx_model, data))

    def _start_data(self, start_pos, start_quat, hole_pos, hole_quat) -> mjx.Data:
        """The arm at rest in the joint angles (IK from the posture) that put the part at the start pose."""
        data = self._data0.replace(mocap_pos=hole_pos[None], mocap_quat=hole_quat[None])
        _, at_start = inverse_kinematics(
            self.mjx_model,
            data,
            self._ee,
            start_pos,
            jaxlie.SO3(start_quat),
            self._posture,
            self._q_low,
            self._q_high,
            self.config.ik_iterations,
        )
        return at_start.replace(qvel=jnp.zeros(self.arm_joints))

    def part_pose(self, data: mjx.Data) -> tuple[jax.Array, jax.Array]:
        """The part's frame (the site `part`): world position and quaternion wxyz (data after kinematics)."""
        pos, rot = part_pose(data, self._ee)
        return pos, rot.wxyz

    def part_velocity(self, data: mjx.Data) -> tuple[jax.Array, jax.Array]:
        """J q̇ at the part's frame: linear and angular velocity, world frame."""
        twist = part_jacobian(self.mjx_model, data, self._ee) @ data.qvel
        return twist[:3], twist[3:]

    def step(self, state: State, action: jax.Array) -> State:
        model, ee = self.mjx_model, self._ee
        target_pos = action[:3]
        target_rot = jaxlie.SO3(action[3:7] / jnp.linalg.norm(action[3:7]))

        def control(d):
            torque, wrench, jac = operational_space_torque(
                model, d, ee, target_pos, target_rot, self._posture, self._torque_limit, self._gains
            )
            return torque, (wrench, jac)

        def substep(data, _):
            data, (command, jac) = controlled_step(model, data, control)
            # The constraint force as a wrench on the part: J^T w = qfrc_constraint, least squares.
            contact = jnp.linalg.solve(jac @ jac.T + 1e-9 * jnp.eye(6), jac @ data.qfrc_constraint)
            return data, (contact, command, data.ctrl, data.qfrc_constraint, jnp.linalg.norm(jac[:3] @ data.qvel))

        scanned = jax.lax.scan(substep, state.data, None, length=self.n_substeps)
        data, (contact, command, torque, external, speed) = scanned
        data = self._kinematics(data)

        # A faulty env keeps its last good state and ends its episode; the batch is never poisoned. A solve
        # that diverges within the period and settles again by its end is a fault too: its contact wrench and
        # the arm's new configuration (a flipped elbow) would reach the observation.
        fault = physics_fault(data) | (speed.max() > self.config.max_part_speed)
        data = jax.tree.map(lambda old, new: jnp.where(fault, old, new), state.data, data)
        contact, command, torque, external = (jnp.where(fault, 0.0, x) for x in (contact, command, torque, external))
        return self._finish(
            state,
            data,
            contact.mean(axis=0),
            command,
            fault,
            joint_torque_mean=jnp.abs(torque).mean(),
            joint_torque_peak=jnp.abs(torque).max(),
            torque_saturation=(jnp.abs(torque) / self._torque_limit).max(),
            joint_external_torque_mean=jnp.abs(external).mean(),
            joint_external_torque_peak=jnp.abs(external).max(),
        )

    def reward_terms(
        self, distance: jax.Array, success: jax.Array, metrics: dict[str, jax.Array] | None = None
    ) -> dict[str, jax.Array]:
        """The floating task's terms, plus "joint_load" (minus joint_load_cost times the step's
        joint_external_torque_mean, read from `metrics`) when joint_load_cost > 0."""
        terms = super().reward_terms(distance, success, metrics)
        cost = self.config.joint_load_cost
        if cost > 0:
            if metrics is None or "joint_external_torque_mean" not in metrics:
                raise ValueError(f"joint_load_cost={cost} reads the step's joint_external_torque_mean metric")
            terms["joint_load"] = -cost * metrics["joint_external_torque_mean"]
        return terms

    def reset(self, rng: jax.Array) -> State:
        state = super().reset(rng)
        zero = jnp.zeros(())
        metrics = {**state.metrics, **{k: zero for k in ARM_METRICS}}
        return state.replace(metrics=metrics)

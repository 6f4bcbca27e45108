"""2-D box insertion (seed 002): a square box into a square hole with y locked, Cartesian velocity actions.

The box moves in the x-z plane only (slides x, z and a hinge about y: the y-lock is exact). The action
is a 6-D Cartesian velocity `[v (3), omega (3)]` of the box in the hole frame (m/s, rad/s); the y, x-
and z-rotation components have no effect here, so the action is the same 6-D one as in 3-D. A
velocity-tracking controller turns it into a wrench: `M dv/dt = D (v_des - v) + contact`, with
`D = M / tracking_time`; the `-D v` part lives in the joints' damping so `implicitfast` integrates it
implicitly, and `D v_des` plus gravity compensation goes through `xfrc_applied`.

Observations are seed 002's state `x = [p, R]`, goal-relative: the box position relative to the goal in
the hole frame and its rotation matrix in the hole frame, flattened row-major (12), then the linear and
angular velocity in the hole frame (6). The goal rotation is the nearest of the hole's four quarter turns
about y (the box looks the same every 90 degrees).

What the three seed-002 tasks share (controller, reward terms, symmetries, expert machinery) lives in
envs/velocity_task.py.
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

import jax
import jax.numpy as jnp
import jaxlie

from envs.base import ASSETS, State, load_model, non_negative, within
from envs.velocity_task import (
    SymmetricInsertion,
    VelocityTaskConfig,
    cube_symmetries,
    init_waypoint_expert,
    initial_info,
    nearest_symmetry,
    quarter_turns,
    reset_state,
    start_pose_in_hole_frame,
    track_waypoints,
)

# Box centre above the hole frame when the box rests on the hole's bottom
# (bottom at z = -30 mm, box half-size 20 mm).
GOAL_HEIGHT = -0.01
HALF_SIZE = 0.02  # the box's half side, m


# -------------------------------------------------------------------- the 2-D task
@dataclasses.dataclass(frozen=True)
class BoxInsertion2DConfig(VelocityTaskConfig):
    """Everything a run may change about the task."""

    n_substeps: int = 10  # 10 x 4 ms physics = 25 Hz control
    horizon: int = 200  # control steps per episode (seed 002)
    # Velocity tracking (box + wrist 1 kg, 0.004 kg m^2): D = M / tracking_time.
    tracking_time: float = 0.02  # s
    max_linear_velocity: float = 0.1  # m/s, per-axis clip of the action
    max_angular_velocity: float = 1.5  # rad/s, per-axis clip of the action
    # Randomisation per episode (hole frame: rim at z = 0).
    hole_x_range: float = 0.005  # +- m
    start_x_range: float = 0.1  # +- m, box start around the hole
    start_height: tuple[float, float] = (0.04, 0.12)  # m, box centre above the rim
    start_angle_range: float = math.pi / 4  # +- rad about y
    # Success: at the seated pose, to the nearest quarter turn.
    success_pos_tol: float = 0.005  # m
    success_rot_tol: float = 0.1  # rad
    terminate_on_success: bool = True  # the goal is absorbing
    # Reward, seed 002 eq. 4.1: 3 if absorbing, else r_pos + r_rot + r_joint.
    absorbing_reward: float = 3.0
    beta_pos: float = 5.0
    beta_rot: float = 10.0
    beta_joint: float = 5.0
    w_pos: tuple[float, float, float] = (1.0, 1.0, 1.0)  # per hole-frame axis
    w_rot: tuple[float, float, float] = (1.0, 1.0, 1.0)
    funnel_u: float = 10.0  # 1/m^2
    funnel_v: float = 1.0
    funnel_alpha: float = 1e-4  # m^2: the funnel's log part bends at about 1 cm

    def start_depth(self) -> float:
        """The box's lowest corner below its centre over the start angles: a square turned by a reaches
        HALF_SIZE (cos a + sin a) down, most at 45 degrees."""
        within(self, "start_angle_range", 0.0, math.pi, "a +- angle range (pi: any angle)")
        a = min(self.start_angle_range, math.pi / 4)
        return HALF_SIZE * (math.cos(a) + math.sin(a))

    def validate(self) -> None:
        """Raises ValueError naming the first bad field (VelocityTaskConfig.validate, and the box's ranges)."""
        super().validate()
        non_negative(self, "hole_x_range", "start_x_range")


def default_config() -> BoxInsertion2DConfig:
    return BoxInsertion2DConfig()


class BoxInsertion2D(SymmetricInsertion):
    """MJX 2-D box insertion. `step` takes a hole-frame Cartesian velocity `[v, omega]`."""

    active_axes: ClassVar[tuple[float, ...]] = (1.0, 0.0, 1.0, 0.0, 1.0, 0.0)  # slides x, z; hinge about y

    def __init__(self, config: BoxInsertion2DConfig | None = None):
        self.config = config or default_config()
        super().__init__(load_model(ASSETS / "box_insertion_2d.xml"), self.config, "box")
        self._symmetries = jnp.asarray(quarter_turns(axis=1))

    def _world_pose(self, qpos):
        return jnp.array([qpos[0], 0.0, qpos[1]]), jaxlie.SO3.from_y_radians(qpos[2])

    def _world_velocity(self, qpos, qvel):
        return jnp.array([qvel[0], 0.0, qvel[1]]), jnp.array([0.0, qvel[2], 0.0])

    def reset(self, rng: jax.Array) -> State:
        c = self.config
        rng, k0, k1, k2, k3 = jax.random.split(rng, 5)
        hole_pos = jnp.array([jax.random.uniform(k0, (), minval=-c.hole_x_range, maxval=c.hole_x_range), 0.0, 0.0])
        x = hole_pos[0] + jax.random.uniform(k1, (), minval=-c.start_x_range, maxval=c.start_x_range)
        z = jax.random.uniform(k2, (), minval=c.start_height[0], maxval=c.start_height[1])
        angle = jax.random.uniform(k3, (), minval=-c.start_angle_range, maxval=c.start_angle_range)
        data = self._data0.replace(
            qpos=jnp.stack([x, z, angle]),
            qvel=jnp.zeros(3),
            mocap_pos=hole_pos[None],
            mocap_quat=jnp.array([[1.0, 0.0, 0.0, 0.0]]),
        )
        start_pos, start_rot = self._world_pose(data.qpos)
        info = initial_info(
            rng, hole_pos, jaxlie.SO3.identity(), hole_pos + jnp.array([0.0, 0.0, GOAL_HEIGHT]), start_pos, start_rot
        )
        return reset_state(self, data, info)


@dataclasses.dataclass(frozen=True)
class BoxInsertion2DExpert:
    """Scripted demonstrator: start -> lift position above the hole (goal rotation) -> seated, pressed down.

    Closed loop on the observation (it reads x = [p, R] as a policy would) and the start pose in `info`.
    Imperfections are smooth and random: segment durations, a lateral wobble on the approach that vanishes
    at the lift position, and a low-pass filter on the command.
    """

    control_dt: float
    lift_height: float = 0.06  # m above the seated pose: box bottom 20 mm over the rim
    press_depth: float = 0.005  # m, target below the seated pose: a firm seat
    durations: tuple[tuple[float, float], ...] = ((2.0, 3.0), (1.0, 1.5))  # s: approach, descent
    wobble: tuple[float, float, float] = (0.015, 0.015, 0.0)  # m, peak deviation on the approach (x, y, z)
    smoothing: tuple[float, float] = (0.35, 0.7)  # low-pass coefficient per control step
    lift_tolerance: tuple[float, float] = (0.001, 0.02)  # m, rad: aligned enough to descend
    position_gain: float = 5.0  # 1/s
    rotation_gain: float = 5.0  # 1/s
    max_linear_velocity: float = 0.1
    max_angular_velocity: float = 1.5
    symmetry_axis: int | None = 1  # quarter turns about y; None: the 24 cube symmetries

    def init(self, rng: jax.Array) -> dict:
        return init_waypoint_expert(self, rng)

    def act(self, expert_state: dict, state: State) -> tuple[dict, jax.Array]:
        """(new expert state, hole-frame velocity action) for the next control period."""
        p0, r0 = start_pose_in_hole_frame(state.info)
        sym = quarter_turns(self.symmetry_axis) if self.symmetry_axis is not None else cube_symmetries()
        goal = jaxlie.SO3.from_matrix(nearest_symmetry(r0.as_matrix(), jnp.asarray(sym)))
        lift = jnp.array([0.0, 0.0, self.lift_height])
        seat = jnp.array([0.0, 0.0, -self.press_depth])
        waypoints_p = jnp.stack([p0, lift, seat])
        waypoints_q = jnp.stack([r0.wxyz, goal.wxyz, goal.wxyz])
        tol_p = jnp.array([self.lift_tolerance[0], 1.0])
        tol_r = jnp.array([self.lift_tolerance[1], 1.0])
        return track_waypoints(self, expert_state, state.obs, waypoints_p, waypoints_q, tol_p, tol_r)

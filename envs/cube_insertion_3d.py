"""3-D cube insertion (seed 002): a cube into a cubic hole, Cartesian velocity actions, 24-fold symmetric goal.

The cube is a free body under the same velocity-tracking controller as the 2-D task (envs/box_insertion_2d.py):
the action is a 6-D Cartesian velocity `[v, omega]` in the hole frame. A cube looks the same after any
90-degree turn about any axis, so the goal rotation is the nearest of the 24 cube symmetries (the proper
signed permutation matrices) to the cube's current rotation. Observations as in 2-D: x = [p, R] goal-relative
in the hole frame, then the hole-frame linear and angular velocity.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import jaxlie

from envs.base import ASSETS, State, load_model, non_negative, within
from envs.box_insertion_2d import HALF_SIZE, BoxInsertion2DExpert
from envs.velocity_task import SymmetricInsertion, VelocityTaskConfig, cube_symmetries, initial_info, reset_state

# Cube centre above the hole frame when the cube rests on the hole's bottom
# (bottom at z = -30 mm, cube half-size 20 mm).
GOAL_HEIGHT = -0.01


@dataclasses.dataclass(frozen=True)
class CubeInsertion3DConfig(VelocityTaskConfig):
    """Everything a run may change about the task."""

    n_substeps: int = 10  # 10 x 4 ms physics = 25 Hz control
    horizon: int = 300  # control steps per episode (seed 002)
    # Velocity tracking (cube + wrist 1 kg, 0.004 kg m^2): D = M / tracking_time.
    tracking_time: float = 0.02  # s
    max_linear_velocity: float = 0.1  # m/s, per-axis clip of the action
    max_angular_velocity: float = 1.5  # rad/s, per-axis clip of the action
    # Randomisation per episode (hole frame: rim at z = 0).
    hole_xy_range: float = 0.005  # +- m
    hole_yaw_range: float = 0.1  # +- rad
    start_xy_range: float = 0.1  # +- m, cube start around the hole
    start_height: tuple[float, float] = (0.05, 0.12)  # m, cube centre above the rim
    # Start rotation: uniform over SO(3) (any face may end up down).
    # Success: at the seated pose, to the nearest cube symmetry.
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
    funnel_alpha: float = 1e-4  # m^2

    def start_depth(self) -> float:
        """Half the cube's diagonal: a start rotation is any, so a corner may point straight down."""
        return HALF_SIZE * math.sqrt(3)

    def validate(self) -> None:
        """Raises ValueError naming the first bad field (VelocityTaskConfig.validate, and the cube's ranges)."""
        super().validate()
        non_negative(self, "hole_xy_range", "start_xy_range")
        within(self, "hole_yaw_range", 0.0, math.pi, "a +- yaw range (pi: any yaw)")


def default_config() -> CubeInsertion3DConfig:
    return CubeInsertion3DConfig()


class CubeInsertion3D(SymmetricInsertion):
    """MJX 3-D cube insertion. `step` takes a hole-frame Cartesian velocity `[v, omega]`."""

    def __init__(self, config: CubeInsertion3DConfig | None = None):
        self.config = config or default_config()
        super().__init__(load_model(ASSETS / "cube_insertion_3d.xml"), self.config, "cube")
        self._symmetries = jnp.asarray(cube_symmetries())

    def _world_pose(self, qpos):
        return qpos[:3], jaxlie.SO3(qpos[3:7] / jnp.linalg.norm(qpos[3:7]))

    def _world_velocity(self, qpos, qvel):
        _, rot = self._world_pose(qpos)
        return qvel[:3], rot.apply(qvel[3:6])  # the free joint's angular velocity is in the body frame

    def reset(self, rng: jax.Array) -> State:
        c = self.config
        rng, *k = jax.random.split(rng, 6)
        hole_xy = jax.random.uniform(k[0], (2,), minval=-c.hole_xy_range, maxval=c.hole_xy_range)
        hole_pos = jnp.concatenate([hole_xy, jnp.zeros(1)])
        hole_rot = jaxlie.SO3.from_z_radians(
            jax.random.uniform(k[1], (), minval=-c.hole_yaw_range, maxval=c.hole_yaw_range)
        )
        start_xy = jax.random.uniform(k[2], (2,), minval=-c.start_xy_range, maxval=c.start_xy_range)
        start_z = jax.random.uniform(k[3], (), minval=c.start_height[0], maxval=c.start_height[1])
        start_pos = hole_pos + hole_rot.apply(jnp.concatenate([start_xy, start_z[None]]))
        start_rot = hole_rot @ jaxlie.SO3.sample_uniform(k[4])
        data = self._data0.replace(
            qpos=jnp.concatenate([start_pos, start_rot.wxyz]),
            qvel=jnp.zeros(6),
            mocap_pos=hole_pos[None],
            mocap_quat=hole_rot.wxyz[None],
        )
        goal_pos = hole_pos + hole_rot.apply(jnp.array([0.0, 0.0, GOAL_HEIGHT]))
        info = initial_info(rng, hole_pos, hole_rot, goal_pos, start_pos, start_rot)
        return reset_state(self, data, info)


@dataclasses.dataclass(frozen=True)
class CubeInsertion3DExpert(BoxInsertion2DExpert):
    """The 2-D expert's waypoints (start -> lift position -> seated) with the 24 cube symmetries and a
    longer approach: the cube may have to turn by up to 63 degrees on the way."""

    durations: tuple[tuple[float, float], ...] = ((2.5, 3.5), (1.0, 1.5))
    symmetry_axis: int | None = None

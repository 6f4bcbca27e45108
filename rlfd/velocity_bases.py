"""Base policies of the velocity tasks (seed 002: box_insertion_2d, cube_insertion_3d, lrot).

Each maps the observation's hole-frame pose `x = [p, R]` (p relative to the goal) to a hole-frame velocity
`[v, omega]`, clipped to the task's action limits:
- `LinearBase`: the clipped error to the goal, `clip(K [-p, Log(R_goal R^T)])` (seed 002's linear base);
- `DMPVelocityBase`: a Cartesian DMP fit to one expert demonstration in the hole frame, tracked with
  feed-forward velocity plus a P-term on the DMP's pose;
- `MSVFBase`: the manifold stable vector field on SE(3) fit to expert demonstrations (rlfd/msvf.py).

Interface: `init(obs) -> state`, `act(state, obs) -> (state, action)`, `phase(state) -> scalar` or None
(the strategy's clock is used then).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np

from envs.velocity_task import OBS_POS, OBS_ROT
from rlfd import dmp as dmp_lib
from rlfd.msvf import linear_velocity


def observed_pose(obs: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(position relative to the goal, rotation matrix), both in the hole frame."""
    return obs[OBS_POS], obs[OBS_ROT].reshape(3, 3)


def pose_error(p: jax.Array, rot: jax.Array, p_goal: jax.Array, rot_goal: jax.Array) -> jax.Array:
    """[p_goal - p, Log(R_goal R^T)]: the hole-frame velocity direction that closes the error."""
    omega = jaxlie.SO3.from_matrix(rot_goal @ rot.T).log()
    return jnp.concatenate([p_goal - p, omega])


@dataclasses.dataclass(frozen=True)
class LinearBase:
    """Seed 002's linear base policy: the clipped error to the goal."""

    limit: jax.Array  # (6,) per-axis velocity limits
    goal_rotation: Callable[[jax.Array], jax.Array]  # R_h -> the goal rotation (nearest symmetry)
    gain: float = 2.0  # 1/s

    def init(self, obs: jax.Array) -> jax.Array:
        return jnp.zeros(())

    def act(self, state: Any, obs: jax.Array) -> tuple[Any, jax.Array]:
        p, rot = observed_pose(obs)
        return state, linear_velocity(p, rot, jnp.zeros(3), self.goal_rotation(rot), self.gain, self.limit)

    def phase(self, state: Any) -> None:
        return None


@dataclasses.dataclass(frozen=True)
class DMPVelocityBase:
    """A DMP in the hole frame from the episode's start pose to the goal; its velocity, plus `gain` times
    the error to its pose, is the command (a DMP alone would drift off when contacts stop the body)."""

    dmp: dmp_lib.CartesianDMP
    limit: jax.Array
    goal_rotation: Callable[[jax.Array], jax.Array]
    control_dt: float
    gain: float = 5.0  # 1/s, as the experts track their references

    def init(self, obs: jax.Array) -> dict:
        p, rot = observed_pose(obs)
        quat = jaxlie.SO3.from_matrix(rot).wxyz
        goal = jaxlie.SO3.from_matrix(self.goal_rotation(rot)).wxyz
        return {"dmp": dmp_lib.initial_state(p, quat), "goal_quat": goal}

    def act(self, state: dict, obs: jax.Array) -> tuple[dict, jax.Array]:
        s = dmp_lib.step(self.dmp, state["dmp"], jnp.zeros(3), state["goal_quat"], dt=self.control_dt)
        p, rot = observed_pose(obs)
        error = pose_error(p, rot, s.position, jaxlie.SO3(s.quaternion).as_matrix())
        command = jnp.concatenate([s.velocity, s.angular_velocity]) + self.gain * error
        return {**state, "dmp": s}, jnp.clip(command, -self.limit, self.limit)

    def phase(self, state: dict) -> jax.Array:
        return dmp_lib.phase(self.dmp, state["dmp"].time)


@dataclasses.dataclass(frozen=True)
class MSVFBase:
    """The MSVF policy (rlfd/msvf.py) with fitted parameters, toward the goal pose of the task."""

    params: Any
    limit: jax.Array
    goal_rotation: Callable[[jax.Array], jax.Array]
    velocity_fn: Callable[..., jax.Array]  # (params, p, R, p_goal, R_goal) -> (6,) hole-frame velocity

    def init(self, obs: jax.Array) -> jax.Array:
        return jnp.zeros(())

    def act(self, state: Any, obs: jax.Array) -> tuple[Any, jax.Array]:
        p, rot = observed_pose(obs)
        v = self.velocity_fn(self.params, p, rot, jnp.zeros(3), self.goal_rotation(rot))
        return state, jnp.clip(v, -self.limit, self.limit)

    def phase(self, state: Any) -> None:
        return None


# -------------------------------------------------------------------- demonstrations in the hole frame
def record_hole_frame_demo(env, expert, rng: jax.Array, max_steps: int) -> dict[str, np.ndarray]:
    """One expert episode of a velocity task as a pose demonstration in the hole frame (times, positions
    relative to the goal, quaternions wxyz), cut at the first success: what a DMP base is fit to."""
    k_env, k_expert = jax.random.split(rng)

    @jax.jit
    def run(k_env, k_expert):
        state = env.reset(k_env)

        def body(carry, _):
            s, es = carry
            es, action = expert.act(es, s)
            s = env.step(s, action)
            return (s, es), (s.obs[:12], s.metrics["success"])

        _, (x, success) = jax.lax.scan(body, (state, expert.init(k_expert)), None, length=max_steps)
        return jnp.concatenate([state.obs[None, :12], x]), success

    x, success = jax.device_get(run(k_env, k_expert))
    hits = np.flatnonzero(success > 0)
    n = int(hits[0]) + 2 if len(hits) else len(x)  # states 0 .. first success
    x = np.asarray(x[:n], np.float64)
    quats = np.stack([np.asarray(jaxlie.SO3.from_matrix(r.reshape(3, 3)).wxyz) for r in x[:, 3:12]])
    for t in range(1, n):  # one hemisphere: q and -q are the same rotation, the DMP's log must not jump
        if quats[t] @ quats[t - 1] < 0:
            quats[t] = -quats[t]
    return {"times": np.arange(n) * env.dt, "positions": x[:, :3], "quaternions": quats,
            "success": float(len(hits) > 0)}

"""Base policies behind one protocol: the deterministic, frozen behaviour a residual corrects.

Every base, whatever the task's action, is a `BasePolicy`:
- `init(obs, info) -> state`: its per-episode state, from the task's first state;
- `act(state, obs, info) -> (state, action)`: its action in the task's own action space (a target pose
  `[p, q wxyz]` for the insertion family, a hole-frame velocity `[v, ω]` for the velocity tasks);
- `phase(state) -> scalar or None`: the clock the residual observes (None: the episode's time left).

The bases (docs/methods.md §1, §3, §4):
- pose tasks: `DMPPrior` (a Cartesian DMP toward the *estimated* goal, run at 100 Hz) and `HoldPrior`
  (`--base none`: the target rests at the start pose);
- velocity tasks: `ZeroBase` (`--base none`, and refined RL, whose policy is the cloned MLP itself),
  `LinearBase` (the clipped error to the goal), `DMPVelocityBase` (a DMP fit in the hole frame, tracked) and
  `MSVFBase` (the stable vector field on SE(3) of rlfd.priors.msvf).
"""

from __future__ import annotations

import contextlib
import dataclasses
from collections.abc import Callable
from typing import Any, Protocol

import flax.struct
import jax
import jax.numpy as jnp
import jaxlie
import numpy as np

from envs.base import part_pose_of, rotation_log
from envs.velocity_task import observed_pose
from rlfd import compile_cache
from rlfd.priors import dmp as dmp_lib


class BasePolicy(Protocol):
    def init(self, obs: jax.Array, info: dict[str, Any]) -> Any: ...

    def act(self, state: Any, obs: jax.Array, info: dict[str, Any]) -> tuple[Any, jax.Array]: ...

    def phase(self, state: Any) -> jax.Array | None: ...


def pose_error(p: jax.Array, rot: jax.Array, p_goal: jax.Array, rot_goal: jax.Array) -> jax.Array:
    """[p_goal - p, Log(R_goal R^T)]: the velocity direction that closes a pose error (rotation matrices)."""
    return jnp.concatenate([p_goal - p, rotation_log(rot_goal, rot)])


# -------------------------------------------------------------------- pose tasks (target_pose actions)
@flax.struct.dataclass
class DMPPriorState:
    dmp: dmp_lib.DMPState
    goal_position: jax.Array
    goal_quaternion: jax.Array


@dataclasses.dataclass(frozen=True)
class DMPPrior:
    """A Cartesian DMP started at the part's start pose toward the *estimated* goal, run at 100 Hz."""

    dmp: dmp_lib.CartesianDMP
    control_dt: float
    dmp_dt: float = 0.01  # 100 Hz, as the rLfD robot ran its DMP

    def init(self, obs: jax.Array, info: dict[str, Any]) -> DMPPriorState:
        return DMPPriorState(
            dmp_lib.initial_state(info["start_pos"], info["start_quat"]),
            info["goal_estimate_pos"],
            info["goal_estimate_quat"],
        )

    def act(self, state: DMPPriorState, obs: jax.Array, info: dict[str, Any]) -> tuple[DMPPriorState, jax.Array]:
        n = max(1, round(self.control_dt / self.dmp_dt))

        def body(s, _):
            return dmp_lib.step(self.dmp, s, state.goal_position, state.goal_quaternion, dt=self.control_dt / n), None

        s, _ = jax.lax.scan(body, state.dmp, None, length=n)
        return state.replace(dmp=s), jnp.concatenate([s.position, s.quaternion])

    def phase(self, state: DMPPriorState) -> jax.Array:
        return dmp_lib.phase(self.dmp, state.dmp.time)


@flax.struct.dataclass
class HoldPriorState:
    position: jax.Array
    quaternion: jax.Array
    time: jax.Array


@dataclasses.dataclass(frozen=True)
class HoldPrior:
    """No behaviour: the target rests at the start pose; the policy must do everything."""

    control_dt: float
    horizon: float  # seconds, for the phase clock

    def init(self, obs: jax.Array, info: dict[str, Any]) -> HoldPriorState:
        return HoldPriorState(info["start_pos"], info["start_quat"], jnp.zeros(()))

    def act(self, state: HoldPriorState, obs: jax.Array, info: dict[str, Any]) -> tuple[HoldPriorState, jax.Array]:
        return state.replace(time=state.time + self.control_dt), jnp.concatenate([state.position, state.quaternion])

    def phase(self, state: HoldPriorState) -> jax.Array:
        return 1.0 - jnp.clip(state.time / self.horizon, 0.0, 1.0)


# -------------------------------------------------------------------- velocity tasks (cartesian_velocity)
@dataclasses.dataclass(frozen=True)
class ZeroBase:
    """No base velocity: `--base none`, and refined RL (its policy starts as the cloned MLP)."""

    action_size: int = 6

    def init(self, obs: jax.Array, info: dict[str, Any]) -> jax.Array:
        return jnp.zeros(())

    def act(self, state: Any, obs: jax.Array, info: dict[str, Any]) -> tuple[Any, jax.Array]:
        return state, jnp.zeros(self.action_size)

    def phase(self, state: Any) -> None:
        return None


@dataclasses.dataclass(frozen=True)
class LinearBase:
    """Seed 002's linear base policy: the clipped error to the goal, `clip(K [-p, Log(R_goal R^T)])`."""

    limit: jax.Array  # (6,) per-axis velocity limits
    goal_rotation: Callable[[jax.Array], jax.Array]  # R_h -> the goal rotation (nearest symmetry)
    gain: float = 2.0  # 1/s

    def init(self, obs: jax.Array, info: dict[str, Any]) -> jax.Array:
        return jnp.zeros(())

    def act(self, state: Any, obs: jax.Array, info: dict[str, Any]) -> tuple[Any, jax.Array]:
        p, rot = observed_pose(obs)
        error = pose_error(p, rot, jnp.zeros(3), self.goal_rotation(rot))
        return state, jnp.clip(self.gain * error, -self.limit, self.limit)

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

    def init(self, obs: jax.Array, info: dict[str, Any]) -> dict:
        p, rot = observed_pose(obs)
        quat = jaxlie.SO3.from_matrix(rot).wxyz
        goal = jaxlie.SO3.from_matrix(self.goal_rotation(rot)).wxyz
        return {"dmp": dmp_lib.initial_state(p, quat), "goal_quat": goal}

    def act(self, state: dict, obs: jax.Array, info: dict[str, Any]) -> tuple[dict, jax.Array]:
        s = dmp_lib.step(self.dmp, state["dmp"], jnp.zeros(3), state["goal_quat"], dt=self.control_dt)
        p, rot = observed_pose(obs)
        error = pose_error(p, rot, s.position, jaxlie.SO3(s.quaternion).as_matrix())
        command = jnp.concatenate([s.velocity, s.angular_velocity]) + self.gain * error
        return {**state, "dmp": s}, jnp.clip(command, -self.limit, self.limit)

    def phase(self, state: dict) -> jax.Array:
        return dmp_lib.phase(self.dmp, state["dmp"].time)


@dataclasses.dataclass(frozen=True)
class MSVFBase:
    """The MSVF policy (rlfd.priors.msvf) with fitted parameters, toward the goal pose of the task."""

    params: Any
    limit: jax.Array
    goal_rotation: Callable[[jax.Array], jax.Array]
    velocity_fn: Callable[..., jax.Array]  # (params, p, R, p_goal, R_goal) -> (6,) hole-frame velocity

    def init(self, obs: jax.Array, info: dict[str, Any]) -> jax.Array:
        return jnp.zeros(())

    def act(self, state: Any, obs: jax.Array, info: dict[str, Any]) -> tuple[Any, jax.Array]:
        p, rot = observed_pose(obs)
        v = self.velocity_fn(self.params, p, rot, jnp.zeros(3), self.goal_rotation(rot))
        return state, jnp.clip(v, -self.limit, self.limit)

    def phase(self, state: Any) -> None:
        return None


# -------------------------------------------------------------------- demonstrations and DMP fits
def expert_rollout(env, expert, rng: jax.Array, n_steps: int, pick: Callable[[Any], Any]) -> tuple[Any, Any]:
    """`pick(state)` of the reset state and of each of `n_steps` expert steps (stacked, reset first), and
    the per-step successes: one jitted scan."""
    k_env, k_expert = jax.random.split(rng)

    def run(k_env, k_expert):
        state = env.reset(k_env)

        def body(carry, _):
            s, es = carry
            es, action = expert.act(es, s)
            s = env.step(s, action)
            return (s, es), (pick(s), s.metrics["success"])

        _, (picked, success) = jax.lax.scan(body, (state, expert.init(k_expert)), None, length=n_steps)
        return jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), pick(state), picked), success

    return jax.device_get(compile_cache.jit_for(env, run)(k_env, k_expert))


def record_demo(env, expert, rng: jax.Array, n_steps: int) -> dict[str, np.ndarray]:
    """One expert episode of a pose task: times, part positions (T, 3) and quaternions (T, 4), its success."""
    part_pose = part_pose_of(env)
    (pos, quat), success = expert_rollout(env, expert, rng, n_steps, lambda s: part_pose(s.data))
    return {
        "times": np.arange(n_steps + 1) * env.dt,
        "positions": np.asarray(pos, np.float64),
        "quaternions": np.asarray(quat, np.float64),
        "success": float(success[-1]),
    }


def record_hole_frame_demo(env, expert, rng: jax.Array, max_steps: int) -> dict[str, np.ndarray]:
    """One expert episode of a velocity task as a pose demonstration in the hole frame (times, positions
    relative to the goal, quaternions wxyz), cut at the first success: what a DMP base is fit to."""
    x, success = expert_rollout(env, expert, rng, max_steps, lambda s: s.obs[:12])
    hits = np.flatnonzero(success > 0)
    n = int(hits[0]) + 2 if len(hits) else len(x)  # states 0 .. first success
    x = np.asarray(x[:n], np.float64)
    quats = np.stack([np.asarray(jaxlie.SO3.from_matrix(r.reshape(3, 3)).wxyz) for r in x[:, 3:12]])
    for t in range(1, n):  # one hemisphere: q and -q are the same rotation, the DMP's log must not jump
        if quats[t] @ quats[t - 1] < 0:
            quats[t] = -quats[t]
    return {
        "times": np.arange(n) * env.dt,
        "positions": x[:, :3],
        "quaternions": quats,
        "success": float(len(hits) > 0),
    }


def fit_dmp(demo: dict, n_basis: int = 10) -> dmp_lib.CartesianDMP:
    """The Cartesian DMP fit to a demonstration (`times`, `positions`, `quaternions`), in float32."""
    fitted = dmp_lib.fit(demo["times"], demo["positions"], demo["quaternions"], n_basis=n_basis)
    return jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), fitted)


def recording_physics(env) -> str:
    """The engine one expert demonstration of `env` is recorded on: MuJoCo C ("c") for an MJX task that also
    runs on it, else the task's own. One episode needs no batched program: MuJoCo C steps it as it is, where
    MJX compiles an episode's scan first (an MJX run's build on a 2-core CPU: 11 s against 3 s,
    docs/performance.md §2.2); the two engines' expert episodes agree within 1e-6 m, in contact too
    (tests/test_c_physics.py)."""
    physics = getattr(env.config, "physics", "mjx")
    return "c" if physics == "mjx" and "c" in getattr(type(env), "physics_backends", ()) else physics


def recording_env(env):
    """`env`, or its twin on `recording_physics(env)`: the same model and config on another engine."""
    physics = recording_physics(env)
    if physics == getattr(env.config, "physics", "mjx"):
        return env
    return type(env)(dataclasses.replace(env.config, physics=physics))


def fit_dmp_prior(env, expert, rng: jax.Array, demo_duration: float, n_basis: int = 10) -> tuple[DMPPrior, dict]:
    """Records one expert demonstration of a pose task on `recording_env(env)` (on the host CPU where that is
    another engine) and fits the DMP prior to it."""
    recorder = recording_env(env)
    n_steps = int(round(demo_duration / env.dt))
    with jax.default_device(jax.devices("cpu")[0]) if recorder is not env else contextlib.nullcontext():
        demo = record_demo(recorder, expert, rng, n_steps)
    if demo["success"] < 1:
        raise RuntimeError("the expert demonstration failed; cannot fit a DMP prior to it")
    return DMPPrior(fit_dmp(demo, n_basis), control_dt=env.dt), demo

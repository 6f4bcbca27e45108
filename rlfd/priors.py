"""Base policies (behavioural priors) behind one small interface.

A prior is deterministic and frozen. `init(info)` starts it for an episode from the env's
`start_*` and `goal_estimate_*` entries; `step(state)` advances one control period and returns
the base target pose; `phase(state)` is the clock the residual observes.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Protocol

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from rlfd import dmp as dmp_lib


class Prior(Protocol):
    def init(self, info: dict[str, Any]) -> Any: ...

    def step(self, state: Any) -> tuple[Any, jax.Array, jax.Array]: ...

    def phase(self, state: Any) -> jax.Array: ...


@flax.struct.dataclass
class DMPPriorState:
    dmp: dmp_lib.DMPState
    goal_position: jax.Array
    goal_quaternion: jax.Array


@dataclasses.dataclass(frozen=True)
class DMPPrior:
    """A Cartesian DMP started at the peg's start pose toward the *estimated* goal, run at 100 Hz."""

    dmp: dmp_lib.CartesianDMP
    control_dt: float
    dmp_dt: float = 0.01  # 100 Hz, as the rLfD robot ran its DMP

    def init(self, info: dict[str, Any]) -> DMPPriorState:
        return DMPPriorState(dmp_lib.initial_state(info["start_pos"], info["start_quat"]),
                             info["goal_estimate_pos"], info["goal_estimate_quat"])

    def step(self, state: DMPPriorState) -> tuple[DMPPriorState, jax.Array, jax.Array]:
        n = max(1, round(self.control_dt / self.dmp_dt))

        def body(s, _):
            return dmp_lib.step(self.dmp, s, state.goal_position, state.goal_quaternion, dt=self.control_dt / n), None

        s, _ = jax.lax.scan(body, state.dmp, None, length=n)
        return state.replace(dmp=s), s.position, s.quaternion

    def phase(self, state: DMPPriorState) -> jax.Array:
        return dmp_lib.phase(self.dmp, state.dmp.time)


@flax.struct.dataclass
class HoldPriorState:
    position: jax.Array
    quaternion: jax.Array
    time: jax.Array


@dataclasses.dataclass(frozen=True)
class HoldPrior:
    """`--base none`: no behaviour, the target rests at the start pose; the policy must do everything."""

    control_dt: float
    horizon: float  # seconds, for the phase clock

    def init(self, info: dict[str, Any]) -> HoldPriorState:
        return HoldPriorState(info["start_pos"], info["start_quat"], jnp.zeros(()))

    def step(self, state: HoldPriorState) -> tuple[HoldPriorState, jax.Array, jax.Array]:
        return state.replace(time=state.time + self.control_dt), state.position, state.quaternion

    def phase(self, state: HoldPriorState) -> jax.Array:
        return 1.0 - jnp.clip(state.time / self.horizon, 0.0, 1.0)


def record_demo(env, expert, rng: jax.Array, n_steps: int) -> dict[str, np.ndarray]:
    """One expert episode in `env`: times, peg positions (T, 3) and quaternions (T, 4), plus its success."""
    k_env, k_expert = jax.random.split(rng)

    @jax.jit
    def run(k_env, k_expert):
        state = env.reset(k_env)

        def body(carry, _):
            s, es = carry
            es, action = expert.act(es, s)
            s = env.step(s, action)
            return (s, es), (s.data.qpos[:3], s.data.qpos[3:7], s.metrics["success"])

        first = (state.data.qpos[:3], state.data.qpos[3:7])
        _, (pos, quat, success) = jax.lax.scan(body, (state, expert.init(k_expert)), None, length=n_steps)
        return (jnp.concatenate([first[0][None], pos]), jnp.concatenate([first[1][None], quat]), success[-1])

    pos, quat, success = jax.device_get(run(k_env, k_expert))
    times = np.arange(n_steps + 1) * env.dt
    return {"times": times, "positions": np.asarray(pos, np.float64), "quaternions": np.asarray(quat, np.float64),
            "success": float(success)}


def dmp_prior_from_demo(demo: dict, control_dt: float, n_basis: int = 10) -> DMPPrior:
    """The DMP prior fit to a demonstration (`times`, `positions`, `quaternions`); deterministic."""
    fitted = dmp_lib.fit(demo["times"], demo["positions"], demo["quaternions"], n_basis=n_basis)
    fitted = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), fitted)
    return DMPPrior(fitted, control_dt=control_dt)


def fit_dmp_prior(env, expert, rng: jax.Array, demo_duration: float, n_basis: int = 10) -> tuple[DMPPrior, dict]:
    """Records one expert demonstration and fits the DMP prior to it."""
    n_steps = int(round(demo_duration / env.dt))
    demo = record_demo(env, expert, rng, n_steps)
    if demo["success"] < 1:
        raise RuntimeError("the expert demonstration failed; cannot fit a DMP prior to it")
    return dmp_prior_from_demo(demo, env.dt, n_basis), demo

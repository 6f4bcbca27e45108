"""PointReach: a task with real dynamics and nothing to simulate, for tests of the PPO loop and its sharding
that must not spend minutes compiling physics."""

import dataclasses

import jax
import jax.numpy as jnp

from envs.base import State


@dataclasses.dataclass(frozen=True)
class PointReach:
    """A tiny task with real dynamics and nothing to simulate: steer a 2-D point to a goal it observes.
    Small enough that PPO must learn it in seconds; success is ending within 0.1 of the goal."""

    observation_size: int = 4
    action_size: int = 2

    def reset(self, rng):
        rng, k1, k2 = jax.random.split(rng, 3)
        pos = jax.random.uniform(k1, (2,), minval=-0.5, maxval=0.5)
        goal = jax.random.uniform(k2, (2,), minval=-0.5, maxval=0.5)
        return self._state(pos, goal, rng, jnp.zeros(()))

    def step(self, state, action):
        pos = state.data["pos"] + 0.1 * jnp.clip(action, -1, 1)
        new = self._state(pos, state.data["goal"], state.info["rng"], state.reward)
        return new.replace(info=state.info)  # wrappers keep their entries in info

    def _state(self, pos, goal, rng, _):
        distance = jnp.linalg.norm(pos - goal)
        success = (distance < 0.1).astype(jnp.float32)
        return State(
            data={"pos": pos, "goal": goal},
            obs=jnp.concatenate([pos, goal - pos]),
            reward=-distance,
            done=jnp.zeros(()),
            metrics={"success": success, "distance": distance},
            info={"rng": rng},
        )


def sac_config(updates: int = 20, **overrides):
    """A resolved SAC config for the point tasks: 64 envs, `updates` updates of 10 steps (a ring that keeps
    them all), small networks, 8 gradient steps per env step: what learns these tasks in seconds."""
    from rlfd.config import TrainConfig, resolve

    fields = dict(
        algo="sac",
        num_envs=64,
        unroll_length=10,
        num_timesteps=64 * 10 * updates,
        num_evals=1,
        episode_length=20,
        eval_episodes=64,
        learning_rate=1e-3,
        policy_hidden=(32, 32),
        value_hidden=(32, 32),
        discounting=0.9,
        batch_size=256,
        grad_updates_per_step=8,
        replay_size=64 * 10 * updates,
    )
    return resolve(TrainConfig(**{**fields, **overrides}))

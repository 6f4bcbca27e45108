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

"""PointGoal: a goal-conditioned task with real dynamics and nothing to simulate, for the relabelling tests:
steer a 2-D point to a goal it observes, rewarded only within 0.1 of it (a sparse reward)."""

import dataclasses

import jax
import jax.numpy as jnp

from envs.base import State
from envs.goal_task import GoalTask


@dataclasses.dataclass(frozen=True)
class PointGoal(GoalTask):
    """ψ(s) is the point's position; the observation is [position, goal]; episodes never end on the goal
    (a relabelled transition keeps its discount)."""

    observation_size: int = 4
    action_size: int = 2
    goal_size: int = 2
    goal_epsilon: float = 0.1

    @property
    def unwrapped(self):
        return self

    def reset(self, rng):
        rng, k1, k2 = jax.random.split(rng, 3)
        pos = jax.random.uniform(k1, (2,), minval=-0.5, maxval=0.5)
        goal = jax.random.uniform(k2, (2,), minval=-0.5, maxval=0.5)
        return self._state(pos, goal, rng, jnp.zeros(()))

    def step(self, state, action):
        pos = state.data["pos"] + 0.1 * jnp.clip(action, -1, 1)
        reward = self.goal_reward(pos, state.data["goal"])
        return self._state(pos, state.data["goal"], state.info["rng"], reward).replace(info=state.info)

    def achieved_goal(self, state):
        return state.data["pos"]

    def demonstration_goals(self, rng, episodes):
        """Positions along straight lines to the goals of `episodes` fresh episodes (the expert's path)."""

        def episode(key):
            start = self.reset(key)
            step = lambda s, _: (self.step(s, 10 * (s.data["goal"] - s.data["pos"])), s.data["pos"])  # noqa: E731
            return jax.lax.scan(step, start, None, length=20)[1]

        return jax.vmap(episode)(jax.random.split(rng, episodes)).reshape(-1, 2)

    def _state(self, pos, goal, rng, reward):
        success = self.goal_reward(pos, goal)
        return State(
            data={"pos": pos, "goal": goal},
            obs=jnp.concatenate([pos, goal]),
            reward=reward,
            done=jnp.zeros(()),
            metrics={"success": success, "distance": jnp.linalg.norm(pos - goal)},
            info={"rng": rng},
        )

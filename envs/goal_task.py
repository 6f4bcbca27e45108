"""The goal-conditioned task protocol that hindsight relabelling (rlfd.agents.relabel) relies on.

A goal-conditioned task's observation ends with its goal, encoded: the last `goal_size` entries are ψ(g).
`achieved_goal(state)` is ψ(s), the same encoding of where the task is (an encoder of engineered features
that tells progress through the task, not only a position), and the reward of every step is
`goal_reward(achieved_goal(next state), goal)`, the indicator 1[‖ψ(s') − ψ(g)‖ < ε] (docs/methods.md §12).
So a stored transition can be given any other goal g' and its reward recomputed exactly as the task itself
would have rewarded the step had g' been its goal. The auto-reset wrapper keeps ψ(s') of each step in
`info["achieved_goal"]` (the step's own, before an episode end resets the state).
"""

from __future__ import annotations

import abc

import jax
import jax.numpy as jnp


class GoalTask(abc.ABC):
    """Mixin of a goal-conditioned task: set `goal_size` and `goal_epsilon`, implement `achieved_goal`, and
    end the observation with the encoded goal."""

    goal_size: int
    goal_epsilon: float

    @abc.abstractmethod
    def achieved_goal(self, state) -> jax.Array:
        """ψ(s): the state's encoding in goal space, [goal_size]."""

    @abc.abstractmethod
    def demonstration_goals(self, rng: jax.Array, episodes: int) -> jax.Array:
        """ψ of every state of `episodes` scripted demonstrations, [M, goal_size]: the goals HinDRL relabels
        with (a task-constrained goal distribution)."""

    def goal_reward(self, achieved: jax.Array, goal: jax.Array) -> jax.Array:
        """1[‖achieved − goal‖ < goal_epsilon], over the last axis."""
        return (jnp.linalg.norm(achieved - goal, axis=-1) < self.goal_epsilon).astype(jnp.float32)


def is_goal_task(env) -> bool:
    """Whether `env`'s task (`env.unwrapped`, or `env` itself) is goal-conditioned."""
    return isinstance(getattr(env, "unwrapped", env), GoalTask)

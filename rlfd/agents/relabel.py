"""Hindsight goal relabelling of replayed transitions, as strategies of one mechanism (docs/methods.md §12).

A sampled transition (s, a, s', g, r) of a goal-conditioned task (envs.goal_task) gets, with probability
`ratio`, another goal g' and the reward the task gives that step for g': only the goal's term is
recomputed, r' = r + w · (goal_reward(ψ(s'), g') − goal_reward(ψ(s'), g)), with w the step's stored
`goal_reward_weight` (0 where the reward does not depend on the goal, e.g. an infeasible end's failure
reward), so the goal-independent rest of r is kept as the task gave it. For a two-valued goal term and
w in {0, 1} this is the task's reward exactly. New goals:
- none: no relabelling;
- final: g' = ψ of the last state of the transition's episode (within its stored row);
- future: g' = ψ of a state reached at this step or later in the same episode (HER's "future");
- hindrl: g' = ψ of a state of the demonstrations (HinDRL's task-constrained goal distribution) for a share
  `demo_share` of the relabelled transitions, a future goal for the rest (HER's goals are kept: on a
  parameterised task the demonstrations' states belong to other episodes' parameters, seldom reached).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

RELABELS = ("none", "final", "future", "hindrl")


def episode_last_step(episode_end: jax.Array) -> jax.Array:
    """Per step of a row [steps], the index of the last step of its episode within the row: the next step
    (at or after it) that ends an episode, else the row's last step."""
    steps = episode_end.shape[-1]

    def back(nxt, t):
        last = jnp.where(episode_end[..., t] > 0, t, nxt)
        return last, last

    _, last = jax.lax.scan(back, jnp.full(episode_end.shape[:-1], steps - 1), jnp.arange(steps)[::-1])
    return jnp.moveaxis(last[::-1], 0, -1).astype(jnp.int32)


class Relabeller:
    """Samples a batch from a trajectory ring (rlfd.agents.replay.RingBuffer) and relabels its goals.

    Args:
      strategy: one of RELABELS.
      task: the goal-conditioned task (goal_size, goal_reward); None with strategy none. The ring's
        transitions hold `achieved_goal` and `goal_reward_weight` in extras["state_extras"].
      goal_start: where the goal's `goal_size` entries start in the policy's observation.
      ratio: the share of each batch given a new goal (HER's k = 4 future goals per transition: 0.8).
      demo_goals: ψ of the demonstrations' states [M, goal_size], for hindrl.
      demo_share: hindrl: the share of the relabelled transitions whose goal is a demonstration's state (the
        rest get future goals); 1: the demonstrations' alone.

    Raises:
      ValueError: an unknown strategy, or hindrl without demo_goals.
    """

    def __init__(
        self,
        strategy: str = "none",
        task: Any = None,
        goal_start: int = 0,
        ratio: float = 0.8,
        demo_goals=None,
        demo_share: float = 1.0,
    ):
        if strategy not in RELABELS:
            raise ValueError(f"relabel strategy {strategy!r} is not valid; valid: {', '.join(RELABELS)}")
        if strategy == "hindrl" and demo_goals is None:
            raise ValueError("hindrl relabelling draws its goals from the demonstrations: give demo_goals")
        self.strategy, self.task, self.goal_start, self.ratio = strategy, task, goal_start, ratio
        self.demo_share = demo_share
        self.demo_goals = None if demo_goals is None else jnp.asarray(demo_goals, jnp.float32)

    def reward_for(self, reward, achieved, weight, old, goal) -> jax.Array:
        """The task's reward of steps for `goal` instead of `old`, the goal they were rewarded for:
        r + w (goal_reward(ψ(s'), goal) − goal_reward(ψ(s'), old)), from the steps' reward r, ψ(s')
        `achieved` and goal weight w (any leading axes, the goal's last)."""
        return reward + weight * (self.task.goal_reward(achieved, goal) - self.task.goal_reward(achieved, old))

    def draw(self, buffer, replay, key: jax.Array, size: int):
        """`size` transitions, drawn uniformly from `replay`, relabelled; returns (transitions, relabelled
        mask [size], their (row, step) in the ring, the transitions as stored)."""
        k_index, k_relabel = jax.random.split(key)
        row, step = buffer.sample_index(replay, k_index, size)
        shown = buffer.at(replay, row, step)
        batch, relabelled = self.relabel(buffer, replay, shown, row, step, k_relabel)
        return batch, relabelled, (row, step), shown

    def sample(self, buffer, replay, key: jax.Array, size: int):
        """`size` transitions, drawn uniformly from `replay`, relabelled; returns (transitions, relabelled
        mask [size])."""
        batch, relabelled, _, _ = self.draw(buffer, replay, key, size)
        return batch, relabelled

    def relabel(self, buffer, replay, batch, row: jax.Array, step: jax.Array, key: jax.Array):
        """`batch`, the transitions stored at (row, step) of `replay`, relabelled; returns (transitions,
        relabelled mask)."""
        size = row.shape[0]
        k_goal, k_mask = jax.random.split(key)
        if self.strategy == "none":
            return batch, jnp.zeros(size, bool)
        extras = batch.extras["state_extras"]
        last = extras["episode_last"]
        at = last if self.strategy == "final" else jax.random.randint(k_goal, (size,), step, last + 1)
        goal = buffer.at(replay, row, at).extras["state_extras"]["achieved_goal"]
        if self.strategy == "hindrl":
            k_demo, k_share = jax.random.split(jax.random.fold_in(key, 1))
            demo = self.demo_goals[jax.random.randint(k_demo, (size,), 0, self.demo_goals.shape[0])]
            from_demo = jax.random.uniform(k_share, (size,)) < self.demo_share
            goal = jnp.where(from_demo[:, None], demo, goal)
        relabel = jax.random.uniform(k_mask, (size,)) < self.ratio
        a, b = self.goal_start, self.goal_start + self.task.goal_size
        old = batch.observation[:, a:b]
        goal = jnp.where(relabel[:, None], goal, old)
        reward = self.reward_for(batch.reward, extras["achieved_goal"], extras["goal_reward_weight"], old, goal)
        reward = jnp.where(relabel, reward, batch.reward)
        batch = batch._replace(
            observation=batch.observation.at[:, a:b].set(goal),
            next_observation=batch.next_observation.at[:, a:b].set(goal),
            reward=reward,
        )
        return batch, relabel

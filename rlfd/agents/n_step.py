"""n-step returns of replayed transitions, read along the trajectory rows of the replay ring
(rlfd.agents.replay) after relabelling (rlfd.agents.relabel), on the device (docs/methods.md §11).

A transition sampled at (row, t) of a ring has its episode's next steps t+1, t+2, ... in the same row, so
its n-step target needs no other bookkeeping:

    y = S Σ_{k<m} γ^k r_{t+k} + γ^m (1 − d_{t+m−1}) Q̄(s_{t+m}),

with m ≤ n the steps actually taken: the window stops after a step that ends the episode (a termination,
d = 1, whose reward is kept and whose bootstrap is zero), before a step the horizon truncates at k ≥ 1
(its s' is the next episode's start: the target bootstraps from the s_{t+k} before it), and at the row's
end (the episode goes on in a row not kept beside it). A relabelled transition's goal g' holds for all its
m steps, and each step's reward is recomputed for it from that step's stored ψ(s') and w, as relabelling
does for the first. The result is a one-step transition that the learners' losses read unchanged:
reward Σ_{k<m} γ^k r'_{t+k}, discount γ^{m−1} (1 − d_{t+m−1}) (so their S r + γ d Q̄(s') is the target
above), next_observation s_{t+m} (with the goal g'); observation, action and truncation stay step t's.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def window_rewards(
    buffer, replay, row: jax.Array, step: jax.Array, n: int, relabeller=None, goal=None, relabelled=None
):
    """Each sampled transition's rewards over its next `n` steps and which of them its window takes.

    Args:
      buffer: the RingBuffer of `replay` (its rows of `buffer.steps` steps).
      replay: the ring's ReplayState; its transitions' `discount` is 1 − done (0 at a termination and at a
        truncation) and extras["state_extras"]["truncation"] marks the steps the horizon cut.
      row, step: the transitions' indices, [size] each.
      n: the window's length, >= 1.
      relabeller: the Relabeller that gave `goal` (its task, goal_start and reward recomputation); None or
        of strategy none: the stored rewards.
      goal: the transitions' goals after relabelling, [size, goal_size].
      relabelled: [size] bool, the transitions given a new goal: their steps' rewards are recomputed for
        `goal` from each step's stored ψ(s') and w; the others keep the stored rewards.

    Returns:
      (rewards [size, n]: r'_{t+k}, the task's reward of step t+k for the transition's goal; taken [size, n]:
      1.0 for the m steps the window takes, a prefix that always holds k = 0, else 0.0; index [size, n]: the
      steps t+k read, clipped to the row).
    """
    offsets = jnp.arange(n)
    index = jnp.minimum(step[:, None] + offsets, buffer.steps - 1)
    rows = row[:, None]
    data = replay.data
    extras = data.extras["state_extras"]
    reward = data.reward[rows, index]
    truncated = extras["truncation"][rows, index] > 0
    ended = (data.discount[rows, index] == 0) | truncated
    # Step t+k (k >= 1) is taken when it is in the row, the step before it did not end the episode, and the
    # horizon did not cut it (its s' is the next episode's start, so the window bootstraps before it).
    carry_on = (step[:, None] + offsets < buffer.steps) & ~truncated
    carry_on = carry_on.at[:, 1:].set(carry_on[:, 1:] & ~ended[:, :-1]).at[:, 0].set(True)
    taken = jnp.cumprod(carry_on.astype(jnp.int32), axis=1).astype(jnp.float32)
    if relabeller is not None and relabeller.strategy != "none":
        a, b = relabeller.goal_start, relabeller.goal_start + relabeller.task.goal_size
        old = data.observation[rows, index, a:b]  # the goal each step was rewarded for
        achieved, weight = extras["achieved_goal"][rows, index], extras["goal_reward_weight"][rows, index]
        recomputed = relabeller.reward_for(reward, achieved, weight, old, jnp.broadcast_to(goal[:, None], old.shape))
        reward = jnp.where(relabelled[:, None], recomputed, reward)
    return reward, taken, index


def n_step_transitions(
    buffer,
    replay,
    batch,
    row: jax.Array,
    step: jax.Array,
    relabelled: jax.Array,
    n: int,
    discounting: float,
    relabeller,
):
    """`batch`, the transitions at (row, step) of `replay` after relabelling, as n-step transitions (the
    module's docstring): reward Σ_{k<m} γ^k r'_{t+k}, discount γ^{m−1} (1 − d_{t+m−1}), next_observation
    s_{t+m} with the batch's goal. n = 1 returns `batch`'s values exactly.

    Args:
      buffer, replay, row, step: as window_rewards.
      batch, relabelled: the transitions at (row, step) and which were given a new goal (Relabeller.relabel's).
      n: the steps of each return, >= 1.
      discounting: γ.
      relabeller: the Relabeller that relabelled `batch`: the goal written into its observations holds for
        every step of the window, and a relabelled transition's later rewards are recomputed for it.
    """
    goal = None
    if relabeller.strategy != "none":
        a, b = relabeller.goal_start, relabeller.goal_start + relabeller.task.goal_size
        goal = batch.observation[:, a:b]
    reward, taken, index = window_rewards(buffer, replay, row, step, n, relabeller, goal, relabelled)
    reward = reward.at[:, 0].set(batch.reward)  # step t's, as relabelled
    powers = jnp.asarray(np.float32(discounting) ** np.arange(n, dtype=np.float32))
    m = jnp.sum(taken, axis=1).astype(jnp.int32)  # >= 1
    last = step + m - 1  # the window's last step, in the row
    data = replay.data
    next_observation = data.next_observation[row, last]
    if goal is not None:
        next_observation = next_observation.at[:, a:b].set(goal)
    return batch._replace(
        reward=jnp.sum(taken * powers * reward, axis=1),
        discount=data.discount[row, last] * powers[m - 1],
        next_observation=next_observation,
    )

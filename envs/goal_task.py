"""The goal-conditioned task protocol that hindsight relabelling (rlfd.agents.relabel) relies on.

A goal-conditioned task's observation ends with its goal, encoded: the last `goal_size` entries are ψ(g).
`achieved_goal(state)` is ψ(s), the same encoding of where the task is (an encoder of engineered features
that tells progress through the task, not only a position), and the reward of every step is

    r = b + w · goal_reward(achieved_goal(s'), g),

with `goal_reward` the goal's sparse term (by default the indicator 1[‖ψ(s') − ψ(g)‖ < ε]; a task may
give another two-valued form, as friction_finger's 0 on the goal and −1 elsewhere), `w =
goal_reward_weight(s')` (1 by default; 0 at a step whose reward does not depend on the goal, as an
infeasible end's fixed failure reward) and `b` the goal-independent rest (0 by default). Neither `b` nor
`w` depends on the goal, and nor does the episode's end, so a stored transition can be given any other goal
g' and its reward recomputed exactly as the task itself would have rewarded the step had g' been its goal:
r' = r + w · (goal_reward(ψ(s'), g') − goal_reward(ψ(s'), g)) (docs/methods.md §12). The auto-reset
wrapper keeps ψ(s') and w of each step in `info["achieved_goal"]` and `info["goal_reward_weight"]` (the
step's own, before an episode end resets the state). `demonstrations` rolls the task's scripted expert:
the transitions DPGfD keeps in the replay buffer, and the states HinDRL draws its goals from.
"""

from __future__ import annotations

import abc
from typing import Any

import jax
import jax.numpy as jnp

from envs.base import scan_rows


class GoalTask(abc.ABC):
    """Mixin of a goal-conditioned task: set `goal_size`, `goal_epsilon` and `horizon`, implement
    `achieved_goal` and `demonstrator`, and end the observation with the encoded goal. A task that is
    goal-conditioned only in some of its configs (friction_finger's `observation`) overrides
    `goal_conditioned`."""

    goal_size: int
    goal_epsilon: float
    horizon: int

    @classmethod
    def goal_conditioned(cls, config: Any) -> bool:
        """Whether the task built from `config` follows this protocol (its observation ends with the goal,
        its reward is as above): known from the config alone, before the task is built."""
        del config
        return True

    def goal_reward_weight(self, state) -> jax.Array:
        """w of the step that reached `state`: 1 where its reward holds the goal's term, 0 where it does not
        (a scalar float)."""
        del state
        return jnp.ones(())

    @abc.abstractmethod
    def achieved_goal(self, state) -> jax.Array:
        """ψ(s): the state's encoding in goal space, [goal_size]."""

    @abc.abstractmethod
    def demonstrator(self) -> Any:
        """The task's scripted expert: `init(rng) -> expert_state`, `act(expert_state, state) -> (expert_state,
        action)`."""

    def goal_reward(self, achieved: jax.Array, goal: jax.Array) -> jax.Array:
        """The goal's term of a step's reward, over the last axis: 1[‖achieved − goal‖ < goal_epsilon]."""
        return (jnp.linalg.norm(achieved - goal, axis=-1) < self.goal_epsilon).astype(jnp.float32)

    def demonstrations(self, rng: jax.Array, episodes: int) -> dict[str, jax.Array]:
        """`episodes` expert episodes of `horizon` steps, [episodes, horizon, ...]: `observation`, `action`,
        `reward`, `next_observation`, `achieved_goal` (ψ(s') of each step), `goal_reward_weight` (w of each
        step) and `done`: what a replay buffer keeps beside the agent's own transitions (DPGfD), and whose
        states give HinDRL its goals."""
        # One compiled program per task instance: run eagerly, the reset's hundreds of small ops would each
        # be dispatched (and the scan recompiled) on every call.
        run = self.__dict__.get("_demonstrations_program")
        if run is None:
            run = self.__dict__["_demonstrations_program"] = jax.jit(self._demonstrations, static_argnums=1)
        return run(rng, episodes)

    def _demonstrations(self, rng: jax.Array, episodes: int) -> dict[str, jax.Array]:
        expert = self.demonstrator()

        def start(key):
            k_reset, k_expert = jax.random.split(key)
            return self.reset(k_reset), expert.init(k_expert)

        def step(carry, _):
            s, e = carry
            e, action = expert.act(e, s)
            n = self.step(s, action)
            out = {
                "observation": s.obs,
                "action": action,
                "reward": n.reward,
                "next_observation": n.obs,
                "achieved_goal": self.achieved_goal(n),
                "goal_reward_weight": self.goal_reward_weight(n),
                "done": n.done,
            }
            return (n, e), out

        return scan_rows(step, jax.vmap(start)(jax.random.split(rng, episodes)), length=self.horizon)[1]

    def demonstration_goals(self, rng: jax.Array, episodes: int) -> jax.Array:
        """ψ of every state the demonstrations reach, [episodes x horizon, goal_size]: the goals HinDRL
        relabels with (a task-constrained goal distribution)."""
        return self.demonstrations(rng, episodes)["achieved_goal"].reshape(-1, self.goal_size)


def is_goal_task(env) -> bool:
    """Whether `env`'s task (`env.unwrapped`, or `env` itself) is goal-conditioned."""
    task = getattr(env, "unwrapped", env)
    return isinstance(task, GoalTask) and task.goal_conditioned(getattr(task, "config", None))


def is_goal_config(task_class: type, config: Any) -> bool:
    """Whether the task `task_class(config)` would be goal-conditioned, without building it."""
    return issubclass(task_class, GoalTask) and task_class.goal_conditioned(config)

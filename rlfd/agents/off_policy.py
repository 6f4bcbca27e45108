"""What the off-policy learners (SAC, DQN, DPGfD) share: collecting an unroll into the device replay ring
(rlfd.agents.replay), the observation statistics it updates, and sampling a batch from the ring (and the
task's demonstrations), relabelled with other goals on a goal-conditioned task (rlfd.agents.relabel) and,
with `n_step` > 1, made n-step transitions (rlfd.agents.n_step) that every learner's one-step loss reads.

A subclass builds its networks and losses, and in its `update` calls `collect` with its behaviour policy,
then takes gradient steps on `sample`'s batches. Its state has `normalizer`, `env_state` and `replay`.
"""

from __future__ import annotations

import abc
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import optax
from brax.training import acting
from brax.training.acme import running_statistics
from brax.training.types import Transition

from envs.goal_task import is_goal_task
from rlfd import sharding
from rlfd.agents.learner import Learner
from rlfd.agents.n_step import n_step_transitions
from rlfd.agents.relabel import Relabeller, episode_last_step
from rlfd.agents.replay import ReplayState, RingBuffer
from rlfd.config import ResolvedConfig

EXTRA_FIELDS = ("truncation", "episode_end", "episode_success")
GOAL_FIELDS = ("achieved_goal", "goal_reward_weight")  # what relabelling reads of each step (envs.goal_task)


def replay_rows(config: ResolvedConfig) -> int:
    """The replay ring's rows (one env's unroll each): `replay_size` transitions rounded up to whole updates
    (an update writes `num_envs` rows of `unroll_length` steps)."""
    per_update = config.num_envs * config.unroll_length
    return -(-config.replay_size // per_update) * config.num_envs


def demonstration_ring(demos: dict, example: Transition) -> tuple[RingBuffer, ReplayState]:
    """The task's expert episodes ([episodes, horizon, ...], envs.goal_task.GoalTask.demonstrations) as a
    full, fixed ring of one row per episode, shaped like the agent's (so one relabeller draws from both)."""
    episodes, steps = demos["reward"].shape
    done = jnp.asarray(demos["done"], jnp.float32)
    extras = {
        "truncation": jnp.zeros_like(done).at[:, -1].set(1.0 - done[:, -1]),  # the horizon, as AutoReset
        "achieved_goal": jnp.asarray(demos["achieved_goal"], jnp.float32),
        "goal_reward_weight": jnp.asarray(demos["goal_reward_weight"], jnp.float32),
        "episode_last": episode_last_step(done.at[:, -1].set(1.0)),
    }
    rows = Transition(
        observation=jnp.asarray(demos["observation"], jnp.float32),
        action=jnp.asarray(demos["action"], jnp.float32),
        reward=jnp.asarray(demos["reward"], jnp.float32),
        discount=1.0 - done,
        next_observation=jnp.asarray(demos["next_observation"], jnp.float32),
        extras={"state_extras": extras, "policy_extras": {}},
    )
    ring = RingBuffer(episodes, episodes, steps, example)
    return ring, ring.insert(ring.init(), rows)


class OffPolicy(Learner):
    """The replay ring, relabeller and demonstration ring of an off-policy learner on `env` (a ResidualEnv,
    or a task itself: a goal-conditioned one, with `demonstrations` its expert episodes for --demo-ratio and
    hindrl's goals).

    Raises:
      ValueError: relabelling on a task that is not goal-conditioned, or hindrl / --demo-ratio without
        demonstrations.
    """

    # XLA's CPU path without its fusion emitters (the arm's option) miscompiles SAC's gradient step: NaN
    # parameters after two steps that run finite op by op (docs/performance.md §3.6). So the fusion emitters,
    # whatever the task or XLA_FLAGS ask for.
    cpu_compiler_options: ClassVar[dict] = {"xla_cpu_use_fusion_emitters": True}

    def __init__(self, *args, **kwargs):  # Learner's
        super().__init__(*args, **kwargs)
        c, env, demonstrations = self.config, self.env, self.demonstrations
        # Adam for the critics (and SAC's temperature) and for the actor, at --actor-learning-rate where given.
        self.optimizer = optax.adam(c.learning_rate)
        self.actor_optimizer = optax.adam(c.learning_rate if c.actor_learning_rate is None else c.actor_learning_rate)
        task = getattr(env, "unwrapped", env)
        self.goal_task = is_goal_task(env)
        stored = {"truncation": jnp.zeros(())}
        if self.goal_task:  # what relabelling reads: each step's ψ(s'), w and where its episode ends in the row
            stored.update(
                achieved_goal=jnp.zeros(task.goal_size),
                goal_reward_weight=jnp.zeros(()),
                episode_last=jnp.zeros((), jnp.int32),
            )
        obs, act = jnp.zeros(env.observation_size), jnp.zeros(env.action_size)
        example = Transition(
            observation=obs,
            action=act,
            reward=jnp.zeros(()),
            discount=jnp.zeros(()),
            next_observation=obs,
            extras={"state_extras": stored, "policy_extras": {}},
        )
        self.buffer = RingBuffer(replay_rows(c), c.num_envs, c.unroll_length, example)
        if c.relabel != "none" and not self.goal_task:
            raise ValueError(f"--relabel {c.relabel} needs a goal-conditioned task (envs.goal_task.GoalTask)")
        goal_start = task.observation_size - task.goal_size if self.goal_task else 0
        demo_goals = None
        self.demo_buffer = self.demo_replay = None
        if demonstrations is not None:
            demo_goals = jnp.asarray(demonstrations["achieved_goal"]).reshape(-1, task.goal_size)
            self.demo_buffer, self.demo_replay = demonstration_ring(demonstrations, example)
        if (c.relabel == "hindrl" or c.demo_ratio > 0) and demonstrations is None:
            raise ValueError(f"--relabel {c.relabel} / --demo-ratio {c.demo_ratio}: give the task's demonstrations")
        self.relabeller = Relabeller(
            c.relabel, task if self.goal_task else None, goal_start, c.relabel_ratio, demo_goals, c.hindrl_demo_share
        )
        # Of each batch, the transitions drawn from the demonstrations (the rest from the agent's ring).
        self.demo_batch = round(c.batch_size * c.demo_ratio) if demonstrations is not None else 0

    def _draw(self, buffer: RingBuffer, replay: ReplayState, key: jax.Array, size: int):
        """`size` transitions drawn uniformly from a ring, relabelled, and with `n_step` > 1 made n-step
        transitions along their rows (rlfd.agents.n_step); returns (them, the transitions as stored)."""
        batch, relabelled, (row, step), shown = self.relabeller.draw(buffer, replay, key, size)
        if self.config.n_step > 1:
            c = self.config
            batch = n_step_transitions(
                buffer, replay, batch, row, step, relabelled, c.n_step, c.discounting, self.relabeller
            )
        return batch, shown

    def _sample(self, replay: ReplayState, key: jax.Array):
        """A batch: `batch_size - demo_batch` transitions of the agent's ring and `demo_batch` of the
        demonstrations (their ring's rows are whole episodes, so they get n-step returns too), each relabelled
        alike; and (which of them are demonstrations, their observations before relabelling)."""
        c = self.config
        k_agent, k_demo = jax.random.split(key)
        batch, _ = self._draw(self.buffer, replay, k_agent, c.batch_size - self.demo_batch)
        if not self.demo_batch:
            return batch, (jnp.zeros(c.batch_size), batch.observation)
        demo, shown = self._draw(self.demo_buffer, self.demo_replay, k_demo, self.demo_batch)
        batch = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), batch, demo)
        # Behaviour cloning reads each demonstration under the goal it was shown for, not a relabelled one.
        cloned = jnp.concatenate(
            [jnp.zeros_like(batch.observation[: c.batch_size - self.demo_batch]), shown.observation]
        )
        is_demo = (jnp.arange(c.batch_size) >= c.batch_size - self.demo_batch).astype(jnp.float32)
        return batch, (is_demo, cloned)

    def start_fields(self, k_env: jax.Array, k_eval: jax.Array, key: jax.Array) -> dict[str, Any]:
        """What every off-policy state starts with beside its parameters and optimisers: an empty normaliser
        and ring, the envs reset from `k_env`, the evaluation key and the state's own key."""
        return dict(
            normalizer=running_statistics.init_state(jax.ShapeDtypeStruct((self.env.observation_size,), jnp.float32)),
            env_state=self.train_env.reset(jax.random.split(k_env, self.config.num_envs)),
            replay=self.buffer.init(),
            key=key,
            eval_key=k_eval,
            env_steps=jnp.zeros((), jnp.int32),
        )

    def polyak(self, target: Any, online: Any) -> Any:
        """The target networks' step towards the online ones: (1 − tau) target + tau online."""
        tau = self.config.tau
        return jax.tree.map(lambda t, s: (1 - tau) * t + tau * s, target, online)

    def once_ready(self, replay: ReplayState, learned: Any, kept: Any, also: jax.Array | bool = True) -> Any:
        """`learned` where the ring holds a batch (and `also` holds), else `kept` (a gradient step before then
        changes nothing)."""
        ready = jnp.logical_and(self.ready(replay), also)
        return jax.tree.map(lambda n, o: jnp.where(ready, n, o), learned, kept)

    def burnt_in(self, state: Any) -> jax.Array:
        """Whether the seed's env steps before this update reach `burn_in_steps` (until then an actor is held
        and only the critics learn)."""
        return state.env_steps >= self.config.burn_in_steps

    @abc.abstractmethod
    def behaviour_policy(self, state: Any) -> tuple[Any, dict[str, jax.Array]]:
        """The policy that collects `update`'s unroll from `state`, and metrics of it (e.g. DQN's ε)."""

    @abc.abstractmethod
    def _gradient_step(self, state: Any, key: jax.Array) -> tuple[Any, dict[str, jax.Array]]:
        """One gradient step on a batch sampled from the rings (`_sample`): the new state and its losses."""

    def update(self, state: Any) -> tuple[Any, dict[str, jax.Array]]:
        """`unroll_length` steps of every env under `behaviour_policy`, written to the ring as one row per env,
        then `unroll_length x grad_updates_per_step` gradient steps (`_gradient_step`: Brax's ratio of
        gradient to env steps)."""
        c = self.config
        key, k_unroll, k_grad = jax.random.split(state.key, 3)
        policy, policy_metrics = self.behaviour_policy(state)
        state, collected = self.collect(state, policy, k_unroll)
        state = state.replace(key=key)
        keys = jax.random.split(k_grad, c.unroll_length * c.grad_updates_per_step)
        state, losses = jax.lax.scan(self._gradient_step, state, keys)
        metrics = {k: jnp.mean(v) for k, v in losses.items()}
        metrics.update(collected, **policy_metrics)
        return state.replace(env_steps=state.env_steps + c.env_steps_per_update), metrics

    def ready(self, replay: ReplayState) -> jax.Array:
        """Whether the ring holds a batch of transitions (before that, a gradient step changes nothing)."""
        return replay.count * self.buffer.steps >= self.config.batch_size

    def collect(self, state: Any, policy: Any, key: jax.Array) -> tuple[Any, dict[str, jax.Array]]:
        """`unroll_length` steps of every env under `policy`, written to the ring as one row per env, and the
        observations added to the normaliser's statistics. Returns (state, the unroll's metrics: episodes,
        episode_successes, reward, replay_fill)."""
        c = self.config
        fields = EXTRA_FIELDS + (GOAL_FIELDS if self.goal_task else ())
        env_state, data = acting.generate_unroll(
            self.train_env, state.env_state, policy, key, c.unroll_length, extra_fields=fields
        )
        env_state = sharding.constrain_envs(env_state, self.mesh)
        data = jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), data)  # [T, envs] -> [envs, T]: a row per env
        extras = data.extras["state_extras"]
        kept = {"truncation": extras["truncation"]}
        if self.goal_task:
            kept.update({k: extras[k] for k in GOAL_FIELDS})
            kept["episode_last"] = episode_last_step(extras["episode_end"])
        rows = data._replace(extras={"state_extras": kept, "policy_extras": {}})
        observed = data.observation
        if self.relabeller.strategy != "none":
            # The critics see relabelled goals too: the statistics include the steps' own achieved goals in
            # the goal's place, else a goal entry that is constant in the task's goals (a progress flag) has
            # a zero std and every relabelled value in it normalises to the clip.
            a, b = self.relabeller.goal_start, self.relabeller.goal_start + self.relabeller.task.goal_size
            achieved = data.observation.at[..., a:b].set(extras["achieved_goal"])
            observed = jnp.concatenate([observed, achieved])
        replay = self.buffer.insert(state.replay, rows)
        state = state.replace(
            env_state=env_state,
            normalizer=running_statistics.update(state.normalizer, observed),
            replay=replay,
        )
        metrics = {
            "episodes": jnp.sum(extras["episode_end"]),
            "episode_successes": jnp.sum(extras["episode_success"]),
            "reward": jnp.mean(data.reward),
            "replay_fill": replay.count / self.buffer.capacity,
        }
        return state, metrics

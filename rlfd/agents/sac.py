"""SAC from Brax's parts (networks, the alpha / critic / actor losses, gradient updates, observation
normaliser, actor step), with the replay buffer on the device (rlfd.agents.replay), as pure functions.

`SAC(config, env)` gives `init(key) -> SACState` and `update(state)`: `unroll_length` steps of the
`num_envs` envs, written to the seed's replay ring as one row per env, then `unroll_length x
grad_updates_per_step` gradient steps on `batch_size` transitions drawn from it (relabelled with other
goals on a goal-conditioned task, rlfd.agents.relabel). The buffer is part of
the state, so it is checkpointed with it and a resumed run draws the same batches; a seed sweep is one
`vmap`, as for PPO. The losses and their order: docs/methods.md §11.
"""

from __future__ import annotations

from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import optax
from brax.training import acting, gradients
from brax.training.acme import running_statistics
from brax.training.agents.sac import losses as sac_losses
from brax.training.agents.sac import networks as sac_networks
from brax.training.types import Transition

from envs.goal_task import is_goal_task
from rlfd import sharding
from rlfd.agents.learner import Learner
from rlfd.agents.networks import make_sac_networks
from rlfd.agents.relabel import Relabeller, episode_last_step
from rlfd.agents.replay import ReplayState, RingBuffer
from rlfd.config import ResolvedConfig

EXTRA_FIELDS = ("truncation", "episode_end", "episode_success")


@flax.struct.dataclass
class SACParams:
    policy: Any
    q: Any
    target_q: Any
    log_alpha: jax.Array


@flax.struct.dataclass
class SACState:
    params: SACParams
    policy_opt: Any
    q_opt: Any
    alpha_opt: Any
    normalizer: running_statistics.RunningStatisticsState
    env_state: Any
    replay: ReplayState
    key: jax.Array
    eval_key: jax.Array  # fixed: every evaluation of a seed sees the same episodes
    env_steps: jax.Array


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


class SAC(Learner):
    """SAC on `env`: a ResidualEnv, whose base acts and whose tanh-Gaussian policy outputs the residual only,
    or a task itself (a goal-conditioned one, with `demonstrations` its expert episodes for --demo-ratio and
    hindrl's goals)."""

    def __init__(
        self,
        config: ResolvedConfig,
        env: Any,
        mesh: jax.sharding.Mesh | None = None,
        initial_policy: tuple[Any, Any] | None = None,
        demonstrations: dict | None = None,
    ):
        super().__init__(config, env, mesh, initial_policy)
        c = config
        self.networks = make_sac_networks(c, env.observation_size, env.action_size)
        self.make_policy = sac_networks.make_inference_fn(self.networks)
        alpha_loss, critic_loss, actor_loss = sac_losses.make_losses(
            self.networks, reward_scaling=c.reward_scaling, discounting=c.discounting, action_size=env.action_size
        )
        self.optimizer = optax.adam(c.learning_rate)
        self._alpha_update = gradients.gradient_update_fn(alpha_loss, self.optimizer, pmap_axis_name=None)
        self._critic_update = gradients.gradient_update_fn(critic_loss, self.optimizer, pmap_axis_name=None)
        self._actor_update = gradients.gradient_update_fn(
            self._with_cloning(actor_loss), self.optimizer, pmap_axis_name=None
        )
        task = getattr(env, "unwrapped", env)
        self.goal_task = is_goal_task(env)
        stored = {"truncation": jnp.zeros(())}
        if self.goal_task:  # what relabelling reads: each step's ψ(s') and where its episode ends in the row
            stored.update(achieved_goal=jnp.zeros(task.goal_size), episode_last=jnp.zeros((), jnp.int32))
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
            c.relabel, task if self.goal_task else None, goal_start, c.relabel_ratio, demo_goals
        )
        # Of each batch, the transitions drawn from the demonstrations (the rest from the agent's ring).
        self.demo_batch = round(c.batch_size * c.demo_ratio) if demonstrations is not None else 0

    def _with_cloning(self, actor_loss):
        """Brax's actor loss, plus `bc_weight` times the mean squared distance between the policy's mode and
        the demonstrated action over the batch's demonstration transitions (`is_demo`), each observed with
        the goal it was demonstrated for."""
        weight, networks = self.config.bc_weight, self.networks

        def loss(policy_params, normalizer, q_params, alpha, transitions, key, demos):
            value = actor_loss(policy_params, normalizer, q_params, alpha, transitions, key)
            if weight == 0:
                return value
            is_demo, shown = demos  # the demonstrations' observations as shown (their own goals)
            logits = networks.policy_network.apply(normalizer, policy_params, shown)
            mode = networks.parametric_action_distribution.mode(logits)
            error = jnp.sum(jnp.square(mode - transitions.action), axis=-1)
            return value + weight * jnp.sum(is_demo * error) / jnp.maximum(jnp.sum(is_demo), 1.0)

        return loss

    def _sample(self, replay: ReplayState, key: jax.Array):
        """A batch: `batch_size - demo_batch` transitions of the agent's ring and `demo_batch` of the
        demonstrations, each relabelled alike; and (which of them are demonstrations, their observations
        before relabelling)."""
        c = self.config
        k_agent, k_demo = jax.random.split(key)
        batch, _ = self.relabeller.sample(self.buffer, replay, k_agent, c.batch_size - self.demo_batch)
        if not self.demo_batch:
            return batch, (jnp.zeros(c.batch_size), batch.observation)
        k_index, k_relabel = jax.random.split(k_demo)
        row, step = self.demo_buffer.sample_index(self.demo_replay, k_index, self.demo_batch)
        shown = self.demo_buffer.at(self.demo_replay, row, step)
        demo, _ = self.relabeller.relabel(self.demo_buffer, self.demo_replay, shown, row, step, k_relabel)
        batch = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), batch, demo)
        # Behaviour cloning reads each demonstration under the goal it was shown for, not a relabelled one.
        cloned = jnp.concatenate(
            [jnp.zeros_like(batch.observation[: c.batch_size - self.demo_batch]), shown.observation]
        )
        is_demo = (jnp.arange(c.batch_size) >= c.batch_size - self.demo_batch).astype(jnp.float32)
        return batch, (is_demo, cloned)

    # ------------------------------------------------------------------ init
    def init(self, key: jax.Array) -> SACState:
        c = self.config
        k_policy, k_q, k_env, k_eval, key = jax.random.split(key, 5)
        q = self.networks.q_network.init(k_q)
        params = SACParams(policy=self.networks.policy_network.init(k_policy), q=q, target_q=q, log_alpha=jnp.zeros(()))
        return SACState(
            params=params,
            policy_opt=self.optimizer.init(params.policy),
            q_opt=self.optimizer.init(params.q),
            alpha_opt=self.optimizer.init(params.log_alpha),
            normalizer=running_statistics.init_state(jax.ShapeDtypeStruct((self.env.observation_size,), jnp.float32)),
            env_state=self.train_env.reset(jax.random.split(k_env, c.num_envs)),
            replay=self.buffer.init(),
            key=key,
            eval_key=k_eval,
            env_steps=jnp.zeros((), jnp.int32),
        )

    # ------------------------------------------------------------------ one gradient step
    def _gradient_step(self, state: SACState, key: jax.Array) -> tuple[SACState, dict[str, jax.Array]]:
        """Brax's order: the temperature, the critics (at the old temperature), the actor (at the new
        critics), then the targets' Polyak step. Before the buffer holds a batch the step changes nothing."""
        c, p = self.config, state.params
        k_sample, k_alpha, k_critic, k_actor = jax.random.split(key, 4)
        batch, demos = self._sample(state.replay, k_sample)
        alpha_loss, log_alpha, alpha_opt = self._alpha_update(
            p.log_alpha, p.policy, state.normalizer, batch, k_alpha, optimizer_state=state.alpha_opt
        )
        alpha = jnp.exp(p.log_alpha)
        critic_loss, q, q_opt = self._critic_update(
            p.q, p.policy, state.normalizer, p.target_q, alpha, batch, k_critic, optimizer_state=state.q_opt
        )
        actor_loss, policy, policy_opt = self._actor_update(
            p.policy, state.normalizer, q, alpha, batch, k_actor, demos, optimizer_state=state.policy_opt
        )
        target_q = jax.tree.map(lambda t, s: (1 - c.tau) * t + c.tau * s, p.target_q, q)
        learned = (
            SACParams(policy=policy, q=q, target_q=target_q, log_alpha=log_alpha),
            policy_opt,
            q_opt,
            alpha_opt,
        )
        ready = state.replay.count * self.buffer.steps >= c.batch_size  # transitions stored
        kept = (p, state.policy_opt, state.q_opt, state.alpha_opt)
        params, policy_opt, q_opt, alpha_opt = jax.tree.map(lambda n, o: jnp.where(ready, n, o), learned, kept)
        metrics = {
            "critic_loss": critic_loss,
            "actor_loss": actor_loss,
            "alpha_loss": alpha_loss,
            "alpha": alpha,
            "total_loss": critic_loss + actor_loss + alpha_loss,
            "batch_reward": jnp.mean(batch.reward),  # after relabelling: the signal the critics learn from
        }
        new = state.replace(params=params, policy_opt=policy_opt, q_opt=q_opt, alpha_opt=alpha_opt)
        return new, metrics

    # ------------------------------------------------------------------ one update
    def update(self, state: SACState) -> tuple[SACState, dict[str, jax.Array]]:
        """`unroll_length` steps of every env, written to the ring as one row per env, then
        `unroll_length x grad_updates_per_step` gradient steps (Brax's ratio of gradient to env steps)."""
        c = self.config
        key, k_unroll, k_grad = jax.random.split(state.key, 3)
        policy = self.make_policy((state.normalizer, state.params.policy))
        fields = EXTRA_FIELDS + (("achieved_goal",) if self.goal_task else ())
        env_state, data = acting.generate_unroll(
            self.train_env, state.env_state, policy, k_unroll, c.unroll_length, extra_fields=fields
        )
        env_state = sharding.constrain_envs(env_state, self.mesh)
        data = jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), data)  # [T, envs] -> [envs, T]: a row per env
        extras = data.extras["state_extras"]
        kept = {"truncation": extras["truncation"]}
        if self.goal_task:
            kept.update(achieved_goal=extras["achieved_goal"], episode_last=episode_last_step(extras["episode_end"]))
        rows = data._replace(extras={"state_extras": kept, "policy_extras": {}})
        observed = data.observation
        if self.relabeller.strategy != "none":
            # The critics see relabelled goals too: the statistics include the steps' own achieved goals in
            # the goal's place, else a goal entry that is constant in the task's goals (a progress flag) has
            # a zero std and every relabelled value in it normalises to the clip.
            a, b = self.relabeller.goal_start, self.relabeller.goal_start + self.relabeller.task.goal_size
            achieved = data.observation.at[..., a:b].set(extras["achieved_goal"])
            observed = jnp.concatenate([observed, achieved])
        state = state.replace(
            env_state=env_state,
            normalizer=running_statistics.update(state.normalizer, observed),
            replay=self.buffer.insert(state.replay, rows),
            key=key,
        )
        keys = jax.random.split(k_grad, c.unroll_length * c.grad_updates_per_step)
        state, losses = jax.lax.scan(self._gradient_step, state, keys)
        metrics = {k: jnp.mean(v) for k, v in losses.items()}
        metrics.update(
            episodes=jnp.sum(extras["episode_end"]),
            episode_successes=jnp.sum(extras["episode_success"]),
            reward=jnp.mean(data.reward),
            replay_fill=state.replay.count / self.buffer.capacity,
        )
        return state.replace(env_steps=state.env_steps + c.env_steps_per_update), metrics

"""DQN for tasks of discrete actions (one-hot float vectors given to `env.step`), from Brax's parts (an MLP,
the observation normaliser, gradient updates) and optax, with the replay ring on the device and hindsight
relabelling shared with SAC (rlfd.agents.off_policy), as pure functions.

`DQN(config, env)` gives `init(key) -> DQNState` and `update(state)`: `unroll_length` steps of the
`num_envs` envs under the ε-greedy policy (ε decays linearly over the seed's env steps), written to the
replay ring as one row per env, then `unroll_length x grad_updates_per_step` gradient steps on `batch_size`
transitions drawn from it (relabelled with other goals on a goal-conditioned task): the Huber loss of
Q(s, a) against the double-DQN target r + γ d Q_target(s', argmax_a' Q(s', a')), the target network a
Polyak average of the online one (`tau`). Evaluation is greedy. The buffer is part of the state, so it is
checkpointed with it; a seed sweep is one `vmap`. docs/methods.md §11.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import optax
from brax.training import gradients
from brax.training import networks as brax_networks
from brax.training.acme import running_statistics

from rlfd.agents.off_policy import OffPolicy
from rlfd.agents.replay import ReplayState
from rlfd.config import ResolvedConfig


@dataclasses.dataclass(frozen=True)
class DQNNetworks:
    """The Q-network, Q(s) -> [action_size] (named policy_network too: its greedy action is the policy)."""

    q_network: brax_networks.FeedForwardNetwork
    action_size: int

    @property
    def policy_network(self) -> brax_networks.FeedForwardNetwork:
        return self.q_network


def make_dqn_networks(config: Any, observation_size: int, action_size: int) -> DQNNetworks:
    """Brax's MLP over the normalised (clipped) observation with one output per action; hidden layers
    `policy_layers` (the Q-network is the exported policy)."""
    preprocess = functools.partial(running_statistics.normalize, max_abs_value=10.0)
    q = brax_networks.make_policy_network(
        action_size, observation_size, preprocess_observations_fn=preprocess, hidden_layer_sizes=config.policy_layers
    )
    return DQNNetworks(q_network=q, action_size=action_size)


def make_inference_fn(networks: DQNNetworks):
    """`make_policy((normaliser, q params), deterministic=False, epsilon=0.0) -> policy(obs, key) ->
    (one-hot action, {})`: greedy where deterministic, else ε-greedy (a uniformly random action with
    probability `epsilon`, which may be traced)."""

    def make_policy(params, deterministic: bool = False, epsilon: float | jax.Array = 0.0):
        normalizer, q_params = params

        def policy(obs, key):
            greedy = jnp.argmax(networks.q_network.apply(normalizer, q_params, obs), axis=-1)
            if deterministic:
                return jax.nn.one_hot(greedy, networks.action_size), {}
            k_action, k_explore = jax.random.split(key)
            random = jax.random.randint(k_action, greedy.shape, 0, networks.action_size)
            explore = jax.random.uniform(k_explore, greedy.shape) < epsilon
            return jax.nn.one_hot(jnp.where(explore, random, greedy), networks.action_size), {}

        return policy

    return make_policy


def epsilon_at(config: ResolvedConfig, env_steps: jax.Array) -> jax.Array:
    """ε after `env_steps` env steps of a seed: `epsilon_start`, linearly to `epsilon_end` over
    `epsilon_decay_steps`, then constant."""
    c = config
    done = jnp.minimum(env_steps / max(c.epsilon_decay_steps, 1), 1.0) if c.epsilon_decay_steps else 1.0
    return c.epsilon_start + (c.epsilon_end - c.epsilon_start) * done


@flax.struct.dataclass
class DQNParams:
    policy: Any  # the online Q-network's
    target: Any  # the target Q-network's


@flax.struct.dataclass
class DQNState:
    params: DQNParams
    opt: Any
    normalizer: running_statistics.RunningStatisticsState
    env_state: Any
    replay: ReplayState
    key: jax.Array
    eval_key: jax.Array  # fixed: every evaluation of a seed sees the same episodes
    env_steps: jax.Array


class DQN(OffPolicy):
    """DQN on `env`, a task of discrete actions (its config's `discrete`), acted on directly (no base); a
    goal-conditioned one relabels (--relabel), and `demonstrations` are replayed beside the agent's
    transitions (--demo-ratio) and give hindrl its goals.

    Raises:
      ValueError: `env`'s task does not take discrete actions; or as OffPolicy.
    """

    @classmethod
    def policy_networks(cls, config, observation_size: int, action_size: int):
        networks = make_dqn_networks(config, observation_size, action_size)
        return networks, make_inference_fn(networks)

    def __init__(self, *args, **kwargs):  # Learner's
        super().__init__(*args, **kwargs)
        task = getattr(self.env, "unwrapped", self.env)
        if not getattr(getattr(task, "config", None), "discrete", getattr(task, "discrete", False)):
            raise ValueError(f"DQN needs a task of discrete actions (a config with discrete=True); got {task!r:.80}")
        if self.initial_policy is not None:
            raise ValueError("DQN starts from its own Q-network: refined RL's cloned policy is PPO's")
        self._q_update = gradients.gradient_update_fn(self._loss, self.optimizer, pmap_axis_name=None)

    def _loss(self, q_params, target_params, normalizer, transitions):
        """The Huber loss of Q(s, a) against the double-DQN target: the online network picks a' in s', the
        target network values it. Truncated steps (an episode cut by the horizon, whose next observation
        is the next episode's start) are left out, as Brax's SAC critic loss does."""
        c, q = self.config, self.networks.q_network
        value = jnp.sum(q.apply(normalizer, q_params, transitions.observation) * transitions.action, axis=-1)
        next_online = q.apply(normalizer, q_params, transitions.next_observation)
        next_target = q.apply(normalizer, target_params, transitions.next_observation)
        best = jax.nn.one_hot(jnp.argmax(next_online, axis=-1), self.networks.action_size)
        bootstrap = jnp.sum(next_target * best, axis=-1)
        target = c.reward_scaling * transitions.reward + c.discounting * transitions.discount * bootstrap
        error = optax.huber_loss(value, jax.lax.stop_gradient(target))
        keep = 1.0 - transitions.extras["state_extras"]["truncation"]
        return jnp.sum(error * keep) / jnp.maximum(jnp.sum(keep), 1.0)

    # ------------------------------------------------------------------ init
    def init(self, key: jax.Array) -> DQNState:
        k_q, k_env, k_eval, key = jax.random.split(key, 4)
        q = self.networks.q_network.init(k_q)
        return DQNState(
            params=DQNParams(policy=q, target=q),
            opt=self.optimizer.init(q),
            **self.start_fields(k_env, k_eval, key),
        )

    # ------------------------------------------------------------------ one gradient step
    def _gradient_step(self, state: DQNState, key: jax.Array) -> tuple[DQNState, dict[str, jax.Array]]:
        """A Q step on a relabelled batch, then the target's Polyak step; before the ring holds a batch, none."""
        p = state.params
        batch, _ = self._sample(state.replay, key)
        loss, q, opt = self._q_update(p.policy, p.target, state.normalizer, batch, optimizer_state=state.opt)
        learned = (DQNParams(policy=q, target=self.polyak(p.target, q)), opt)
        params, opt = self.once_ready(state.replay, learned, (p, state.opt))
        metrics = {"q_loss": loss, "total_loss": loss, "batch_reward": jnp.mean(batch.reward)}
        return state.replace(params=params, opt=opt), metrics

    # ------------------------------------------------------------------ one update
    def behaviour_policy(self, state: DQNState) -> tuple[Any, dict[str, jax.Array]]:
        """ε-greedy, ε decayed over the seed's env steps."""
        epsilon = epsilon_at(self.config, state.env_steps)
        policy = self.make_policy((state.normalizer, state.params.policy), epsilon=epsilon)
        return policy, {"epsilon": jnp.asarray(epsilon, jnp.float32)}

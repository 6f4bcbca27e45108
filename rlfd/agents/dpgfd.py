"""DPGfD (DDPG from demonstrations) from Brax's parts (an MLP actor, twin Q critics, the observation
normaliser, gradient updates) and optax, with the replay ring, the demonstration ring and relabelling shared
with SAC and DQN (rlfd.agents.off_policy), as pure functions.

`DPGfD(config, env)` gives `init(key) -> DPGfDState` and `update(state)`: `unroll_length` steps of the
`num_envs` envs under the deterministic tanh actor plus Gaussian noise (`action_noise`, clipped to
[-1, 1]), written to the replay ring, then `unroll_length x grad_updates_per_step` gradient steps on
batches of the agent's transitions and a share `demo_ratio` of the task's demonstrations: the critics
towards r + γ d min_i Q̄_i(s', π̄(s')) (target actor and critics Polyak-averaged with `tau`), the actor up
the first critic, plus `bc_weight` times the squared distance to the demonstrated actions. With `n_step`
N > 1 (DPGfD's n-step returns) the critics' target is Σ_{k<m} γ^k r_{t+k} + γ^m (1 − d) min_i Q̄_i(s_{t+m},
π̄(s_{t+m})) along the stored rows, m <= N (rlfd.agents.n_step), for the agent's transitions and the
demonstrations' alike. docs/methods.md §11.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
from brax.training import gradients
from brax.training import networks as brax_networks
from brax.training.acme import running_statistics

from rlfd.agents.off_policy import OffPolicy
from rlfd.agents.replay import ReplayState


@dataclasses.dataclass(frozen=True)
class DPGfDNetworks:
    policy_network: brax_networks.FeedForwardNetwork  # the actor's pre-tanh output, [action_size]
    q_network: brax_networks.FeedForwardNetwork  # twin critics, [2]


def make_dpgfd_networks(config: Any, observation_size: int, action_size: int) -> DPGfDNetworks:
    """Brax's MLP actor (hidden layers `policy_layers`) whose last layer starts at zero, so the first action
    is exactly zero (on a residual env the stack reproduces the prior), and Brax's twin Q critics
    (`value_hidden`), both over the normalised (clipped) observation."""
    preprocess = functools.partial(running_statistics.normalize, max_abs_value=10.0)
    actor = brax_networks.make_policy_network(
        action_size, observation_size, preprocess_observations_fn=preprocess, hidden_layer_sizes=config.policy_layers
    )
    last = f"hidden_{len(config.policy_layers)}"

    def init_actor(key):
        params = actor.init(key)
        layer = jax.tree.map(jnp.zeros_like, params["params"][last])
        return {**params, "params": {**params["params"], last: layer}}

    q = brax_networks.make_q_network(
        observation_size, action_size, preprocess_observations_fn=preprocess, hidden_layer_sizes=config.value_hidden
    )
    zero_start = brax_networks.FeedForwardNetwork(init=init_actor, apply=actor.apply)
    return DPGfDNetworks(policy_network=zero_start, q_network=q)


def make_inference_fn(networks: DPGfDNetworks, noise: float = 0.0):
    """`make_policy((normaliser, actor params), deterministic=False) -> policy(obs, key) -> (action, {})`:
    tanh of the actor, plus N(0, noise²) clipped to [-1, 1] unless deterministic."""

    def make_policy(params, deterministic: bool = False):
        normalizer, actor_params = params

        def policy(obs, key):
            action = jnp.tanh(networks.policy_network.apply(normalizer, actor_params, obs))
            if deterministic or noise == 0:
                return action, {}
            return jnp.clip(action + noise * jax.random.normal(key, action.shape), -1.0, 1.0), {}

        return policy

    return make_policy


@flax.struct.dataclass
class DPGfDParams:
    policy: Any
    q: Any
    target_policy: Any
    target_q: Any


@flax.struct.dataclass
class DPGfDState:
    params: DPGfDParams
    policy_opt: Any
    q_opt: Any
    normalizer: running_statistics.RunningStatisticsState
    env_state: Any
    replay: ReplayState
    key: jax.Array
    eval_key: jax.Array  # fixed: every evaluation of a seed sees the same episodes
    env_steps: jax.Array


class DPGfD(OffPolicy):
    """DPGfD on `env` (a ResidualEnv, whose base acts and whose actor outputs the residual, or a task
    itself), with `demonstrations` (a goal-conditioned task's expert episodes) replayed beside the agent's
    transitions (--demo-ratio) and cloned (--bc-weight)."""

    @classmethod
    def policy_networks(cls, config, observation_size: int, action_size: int):
        networks = make_dpgfd_networks(config, observation_size, action_size)
        return networks, make_inference_fn(networks)

    def __init__(self, *args, **kwargs):  # Learner's
        super().__init__(*args, **kwargs)
        if self.initial_policy is not None:
            raise ValueError("DPGfD starts from its own actor: refined RL's cloned policy is PPO's")
        c = self.config
        self._explore = make_inference_fn(self.networks, c.action_noise)
        self._critic_update = gradients.gradient_update_fn(self._critic_loss, self.optimizer, pmap_axis_name=None)
        self._actor_update = gradients.gradient_update_fn(self._actor_loss, self.actor_optimizer, pmap_axis_name=None)

    def _act(self, normalizer, actor_params, obs):
        return jnp.tanh(self.networks.policy_network.apply(normalizer, actor_params, obs))

    def _critic_loss(self, q_params, normalizer, target_policy, target_q, transitions):
        """½ Σ_i mean((Q_i(s, a) − y)²) over the untruncated steps, y = S r + γ d min_i Q̄_i(s', π̄(s')):
        with n-step transitions (rlfd.agents.n_step: r their discounted sum, d = γ^{m−1} (1 − d_{t+m−1}),
        s' = s_{t+m}) the n-step target."""
        c, q = self.config, self.networks.q_network
        value = q.apply(normalizer, q_params, transitions.observation, transitions.action)
        next_action = self._act(normalizer, target_policy, transitions.next_observation)
        next_q = jnp.min(q.apply(normalizer, target_q, transitions.next_observation, next_action), axis=-1)
        target = c.reward_scaling * transitions.reward + c.discounting * transitions.discount * next_q
        error = value - jax.lax.stop_gradient(target)[:, None]
        keep = 1.0 - transitions.extras["state_extras"]["truncation"]
        return 0.5 * jnp.mean(jnp.square(error) * keep[:, None]) * error.shape[-1]

    def _actor_loss(self, policy_params, normalizer, q_params, transitions, demos):
        """−mean Q_1(s, π(s)), plus `bc_weight` times the mean ‖π(s, g_d) − a‖² over the batch's
        demonstration transitions, each read with the goal it was demonstrated for."""
        action = self._act(normalizer, policy_params, transitions.observation)
        value = -jnp.mean(self.networks.q_network.apply(normalizer, q_params, transitions.observation, action)[:, 0])
        if self.config.bc_weight == 0:
            return value
        is_demo, shown = demos
        error = jnp.sum(jnp.square(self._act(normalizer, policy_params, shown) - transitions.action), axis=-1)
        return value + self.config.bc_weight * jnp.sum(is_demo * error) / jnp.maximum(jnp.sum(is_demo), 1.0)

    # ------------------------------------------------------------------ init
    def init(self, key: jax.Array) -> DPGfDState:
        k_policy, k_q, k_env, k_eval, key = jax.random.split(key, 5)
        policy, q = self.networks.policy_network.init(k_policy), self.networks.q_network.init(k_q)
        return DPGfDState(
            params=DPGfDParams(policy=policy, q=q, target_policy=policy, target_q=q),
            policy_opt=self.actor_optimizer.init(policy),
            q_opt=self.optimizer.init(q),
            **self.start_fields(k_env, k_eval, key),
        )

    # ------------------------------------------------------------------ one gradient step
    def _gradient_step(self, state: DPGfDState, key: jax.Array) -> tuple[DPGfDState, dict[str, jax.Array]]:
        """The critics, the actor (at the new critics), then the targets' Polyak step; none before the ring
        holds a batch."""
        p = state.params
        batch, demos = self._sample(state.replay, key)
        critic_loss, q, q_opt = self._critic_update(
            p.q, state.normalizer, p.target_policy, p.target_q, batch, optimizer_state=state.q_opt
        )
        actor_loss, policy, policy_opt = self._actor_update(
            p.policy, state.normalizer, q, batch, demos, optimizer_state=state.policy_opt
        )
        # During the burn-in the actor (and its target) is held; the critics learn.
        policy, policy_opt = self.once_ready(
            state.replay, (policy, policy_opt), (p.policy, state.policy_opt), also=self.burnt_in(state)
        )
        learned = (
            DPGfDParams(
                policy=policy,
                q=q,
                target_policy=self.polyak(p.target_policy, policy),
                target_q=self.polyak(p.target_q, q),
            ),
            policy_opt,
            q_opt,
        )
        kept = (p, state.policy_opt, state.q_opt)
        params, policy_opt, q_opt = self.once_ready(state.replay, learned, kept)
        metrics = {
            "critic_loss": critic_loss,
            "actor_loss": actor_loss,
            "total_loss": critic_loss + actor_loss,
            "batch_reward": jnp.mean(batch.reward),
        }
        return state.replace(params=params, policy_opt=policy_opt, q_opt=q_opt), metrics

    # ------------------------------------------------------------------ one update
    def behaviour_policy(self, state: DPGfDState) -> tuple[Any, dict[str, jax.Array]]:
        """The deterministic actor plus its Gaussian noise."""
        return self._explore((state.normalizer, state.params.policy)), {}

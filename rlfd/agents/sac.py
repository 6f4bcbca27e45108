"""SAC from Brax's parts (networks, the alpha / critic / actor losses, gradient updates, observation
normaliser, actor step), with the replay buffer on the device (rlfd.agents.replay, rlfd.agents.off_policy),
as pure functions.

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
from brax.training import gradients
from brax.training.acme import running_statistics
from brax.training.agents.sac import losses as sac_losses
from brax.training.agents.sac import networks as sac_networks

from rlfd.agents.networks import make_sac_networks
from rlfd.agents.off_policy import OffPolicy
from rlfd.agents.replay import ReplayState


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


class SAC(OffPolicy):
    """SAC on `env`: a ResidualEnv, whose base acts and whose tanh-Gaussian policy outputs the residual only,
    or a task itself (a goal-conditioned one, with `demonstrations` its expert episodes for --demo-ratio and
    hindrl's goals)."""

    @classmethod
    def policy_networks(cls, config, observation_size: int, action_size: int):
        networks = make_sac_networks(config, observation_size, action_size)
        return networks, sac_networks.make_inference_fn(networks)

    def __init__(self, *args, **kwargs):  # Learner's
        super().__init__(*args, **kwargs)
        c = self.config
        # Brax's losses read the action size only for their target entropy, H̄ = −½ size: a given H̄ is the
        # size −2 H̄ (the three losses stay Brax's own).
        size = self.env.action_size if c.target_entropy is None else -2.0 * c.target_entropy
        alpha_loss, critic_loss, actor_loss = sac_losses.make_losses(
            self.networks, reward_scaling=c.reward_scaling, discounting=c.discounting, action_size=size
        )
        self._alpha_update = gradients.gradient_update_fn(alpha_loss, self.optimizer, pmap_axis_name=None)
        self._critic_update = gradients.gradient_update_fn(critic_loss, self.optimizer, pmap_axis_name=None)
        self._actor_update = gradients.gradient_update_fn(
            self._with_cloning(actor_loss), self.actor_optimizer, pmap_axis_name=None
        )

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

    # ------------------------------------------------------------------ init
    def init(self, key: jax.Array) -> SACState:
        c = self.config
        k_policy, k_q, k_env, k_eval, key = jax.random.split(key, 5)
        q = self.networks.q_network.init(k_q)
        params = SACParams(
            policy=self.networks.policy_network.init(k_policy),
            q=q,
            target_q=q,
            log_alpha=jnp.log(jnp.float32(c.init_alpha)),
        )
        return SACState(
            params=params,
            policy_opt=self.actor_optimizer.init(params.policy),
            q_opt=self.optimizer.init(params.q),
            alpha_opt=self.optimizer.init(params.log_alpha),
            **self.start_fields(k_env, k_eval, key),
        )

    # ------------------------------------------------------------------ one gradient step
    def _gradient_step(self, state: SACState, key: jax.Array) -> tuple[SACState, dict[str, jax.Array]]:
        """Brax's order: the temperature, the critics (at the old temperature), the actor (at the new
        critics), then the targets' Polyak step. Before the buffer holds a batch the step changes nothing."""
        p = state.params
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
        target_q = self.polyak(p.target_q, q)
        # During the burn-in the actor and the temperature are held; the critics learn.
        actor = self.once_ready(
            state.replay,
            (policy, log_alpha, policy_opt, alpha_opt),
            (p.policy, p.log_alpha, state.policy_opt, state.alpha_opt),
            also=self.burnt_in(state),
        )
        policy, log_alpha, policy_opt, alpha_opt = actor
        learned = (SACParams(policy=policy, q=q, target_q=target_q, log_alpha=log_alpha), policy_opt, q_opt, alpha_opt)
        kept = (p, state.policy_opt, state.q_opt, state.alpha_opt)
        params, policy_opt, q_opt, alpha_opt = self.once_ready(state.replay, learned, kept)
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
    def behaviour_policy(self, state: SACState) -> tuple[Any, dict[str, jax.Array]]:
        """The stochastic policy."""
        return self.make_policy((state.normalizer, state.params.policy)), {}

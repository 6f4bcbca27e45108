"""PPO from Brax's parts (networks, loss, GAE, observation normaliser, unroll), as pure functions.

`PPO(config, env)` gives `init(key) -> TrainState` and `update(state)` (one rollout and its SGD epochs);
the learner's base (rlfd.agents.learner) adds `train_updates` and the evaluation. Each is pure in its
state, so `jax.vmap` over a leading seed axis trains a seed sweep in one compile; rlfd.training compiles
and runs them. Brax's own `ppo.train` driver cannot
run on jax >= 0.10 (it calls the removed `jax.device_put_replicated`), so the loop is ours.
"""

from __future__ import annotations

import functools
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import optax
from brax.training import acting
from brax.training.acme import running_statistics
from brax.training.agents.ppo import losses as ppo_losses
from brax.training.agents.ppo import networks as ppo_networks

from rlfd import sharding
from rlfd.agents.learner import Learner
from rlfd.agents.networks import make_networks
from rlfd.config import discrete_actions


@flax.struct.dataclass
class TrainState:
    params: ppo_losses.PPONetworkParams
    opt_state: Any
    normalizer: running_statistics.RunningStatisticsState
    env_state: Any
    key: jax.Array
    eval_key: jax.Array  # fixed: every evaluation of a seed sees the same episodes
    env_steps: jax.Array


class PPO(Learner):
    """Residual PPO on `env` (a ResidualEnv): the policy outputs the residual only. With a `mesh`
    (rlfd.sharding), each seed's env batch stays split over the mesh's env axis inside the update."""

    @classmethod
    def policy_networks(cls, config, observation_size: int, action_size: int):
        networks = make_networks(config, observation_size, action_size, discrete_actions(config))
        return networks, ppo_networks.make_inference_fn(networks)

    def __init__(self, *args, **kwargs):  # Learner's
        super().__init__(*args, **kwargs)
        c = self.config
        self.optimizer = optax.chain(optax.clip_by_global_norm(c.max_grad_norm), optax.adam(c.learning_rate))
        self._loss = functools.partial(
            ppo_losses.compute_ppo_loss,
            ppo_network=self.networks,
            entropy_cost=c.entropy_cost,
            discounting=c.discounting,
            reward_scaling=c.reward_scaling,
            gae_lambda=c.gae_lambda,
            clipping_epsilon=c.clipping_epsilon,
            normalize_advantage=True,
        )

    # ------------------------------------------------------------------ init
    def init(self, key: jax.Array) -> TrainState:
        c = self.config
        k_policy, k_value, k_env, k_eval, key = jax.random.split(key, 5)
        params = ppo_losses.PPONetworkParams(
            policy=self.networks.policy_network.init(k_policy),
            value=self.networks.value_network.init(k_value),
        )
        normalizer = running_statistics.init_state(jax.ShapeDtypeStruct((self.env.observation_size,), jnp.float32))
        env_state = self.train_env.reset(jax.random.split(k_env, c.num_envs))
        if (
            self.initial_policy is not None
        ):  # the cloned MLP's own input statistics: it stays the policy it was fit to be
            normalizer, policy_params = self.initial_policy
            params = params.replace(policy=policy_params)
        return TrainState(
            params=params,
            opt_state=self.optimizer.init(params),
            normalizer=normalizer,
            env_state=env_state,
            key=key,
            eval_key=k_eval,
            env_steps=jnp.zeros((), jnp.int32),
        )

    # ------------------------------------------------------------------ one update
    def update(self, state: TrainState) -> tuple[TrainState, dict[str, jax.Array]]:
        c = self.config
        key, k_unroll, k_sgd = jax.random.split(state.key, 3)
        policy = self.make_policy((state.normalizer, state.params.policy))
        env_state, data = acting.generate_unroll(
            self.train_env,
            state.env_state,
            policy,
            k_unroll,
            c.unroll_length,
            extra_fields=("truncation", "episode_end", "episode_success"),
        )
        # [T, B] -> [B, T]: minibatches take whole envs, the loss puts time first again.
        data = jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), data)
        # Sharding (nothing on one device): the rollout stays split over the env devices, so XLA gathers
        # no whole batch onto one device; the normaliser and gradient means become cross-device sums.
        data = sharding.constrain_envs(data, self.mesh)
        env_state = sharding.constrain_envs(env_state, self.mesh)
        normalizer = running_statistics.update(state.normalizer, data.observation)

        def minibatch_step(carry, minibatch):
            params, opt_state, k = carry
            k, k_loss = jax.random.split(k)
            (_, metrics), grads = jax.value_and_grad(self._loss, has_aux=True)(params, normalizer, minibatch, k_loss)
            # Before clipping: one global norm clips both networks, so a value gradient far above the
            # policy's shrinks the policy's step by the same factor (what --reward-scaling is for).
            metrics = {
                **metrics,
                "policy_grad_norm": optax.global_norm(grads.policy),
                "value_grad_norm": optax.global_norm(grads.value),
            }
            updates, opt_state = self.optimizer.update(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state, k), metrics

        def epoch(carry, _):
            params, opt_state, k = carry
            k, k_perm = jax.random.split(k)
            perm = jax.random.permutation(k_perm, c.num_envs)
            minibatches = jax.tree.map(lambda x: x[perm].reshape((c.num_minibatches, -1) + x.shape[1:]), data)
            # Each minibatch [minibatch, envs, ...] split over the env devices too (validated to divide).
            minibatches = sharding.constrain_envs(minibatches, self.mesh, axis=1)
            (params, opt_state, k), metrics = jax.lax.scan(minibatch_step, (params, opt_state, k), minibatches)
            return (params, opt_state, k), metrics

        (params, opt_state, _), loss_metrics = jax.lax.scan(
            epoch, (state.params, state.opt_state, k_sgd), None, length=c.num_updates_per_batch
        )

        extras = data.extras["state_extras"]
        metrics = {k: jnp.mean(v) for k, v in loss_metrics.items()}
        metrics.update(
            episodes=jnp.sum(extras["episode_end"]),
            episode_successes=jnp.sum(extras["episode_success"]),
            reward=jnp.mean(data.reward),
        )
        new_state = state.replace(
            params=params,
            opt_state=opt_state,
            normalizer=normalizer,
            env_state=env_state,
            key=key,
            env_steps=state.env_steps + c.env_steps_per_update,
        )
        return new_state, metrics

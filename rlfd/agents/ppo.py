"""PPO from Brax's parts (networks, loss, GAE, observation normaliser, unroll), as pure functions.

`PPO(config, env)` gives `init(key) -> TrainState`, `train_updates(state) -> (state, metrics)` (a
`lax.scan` over `updates_per_checkpoint` updates) and `evaluate_and_observe(state, zero_residual)`
(deterministic episodes). Each is pure in its state, so `jax.vmap` over a leading seed axis trains a
seed sweep in one compile; rlfd.training compiles and runs them. Brax's own `ppo.train` driver cannot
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

from envs.wrappers import AutoResetEnv, VmapEnv
from rlfd import evaluation, sharding
from rlfd.agents.networks import make_networks
from rlfd.config import ResolvedConfig, discrete_actions, require_resolved


@flax.struct.dataclass
class TrainState:
    params: ppo_losses.PPONetworkParams
    opt_state: Any
    normalizer: running_statistics.RunningStatisticsState
    env_state: Any
    key: jax.Array
    eval_key: jax.Array  # fixed: every evaluation of a seed sees the same episodes
    env_steps: jax.Array


class PPO:
    """Residual PPO on `env` (a ResidualEnv): the policy outputs the residual only. With a `mesh`
    (rlfd.sharding), each seed's env batch stays split over the mesh's env axis inside the update."""

    def __init__(
        self,
        config: ResolvedConfig,
        env: Any,
        mesh: jax.sharding.Mesh | None = None,
        initial_policy: tuple[Any, Any] | None = None,
    ):
        require_resolved(config)
        self.config = c = config
        self.env = env
        self.mesh = mesh
        # Refined RL: (normaliser state, policy params) of the behaviour-cloned MLP to start from.
        self.initial_policy = initial_policy
        self.train_env = VmapEnv(AutoResetEnv(env, c.episode_length, c.fixed_starts))
        self.networks = make_networks(c, env.observation_size, env.action_size, discrete_actions(c))
        self.make_policy = ppo_networks.make_inference_fn(self.networks)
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

    def start(self, key: jax.Array) -> TrainState:
        """`init`, then the normaliser seeded from the prior's evaluation, as one pure function: the state
        training begins from (rlfd.training.Trainer runs the two as separate programs, so that no physics
        is compiled into init)."""
        state = self.init(key)
        _, statistics = self.evaluate_and_observe(state, zero_residual=True)
        return self.with_prior_statistics(state, statistics)

    @property
    def seeds_normalizer(self) -> bool:
        """Whether training's normaliser starts from the prior's evaluation (`with_prior_statistics`):
        with `normalizer_start` prior, for every strategy but refined RL, which keeps the cloned MLP's."""
        return self.initial_policy is None and self.config.normalizer_start == "prior"

    def with_prior_statistics(self, state: TrainState, statistics) -> TrainState:
        """`state` with its observation normaliser seeded from `statistics`, the second output of
        `evaluate_and_observe(state, zero_residual=True)`: the prior alone on the evaluation episodes.
        Without such a start, signals that are exactly zero before the first contact (wrench, tilt)
        begin with a std at the floor. The evaluation runs anyway (the prior's row), so the statistics
        cost no physics program of their own. `normalizer_start="empty"` (Brax's start) skips the seeding
        (docs/performance.md compares the two)."""
        if not self.seeds_normalizer:
            return state
        return state.replace(normalizer=statistics)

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

    # ------------------------------------------------------------------ evaluation
    def evaluate(self, state: TrainState, zero_residual: bool | jax.Array = False) -> dict[str, jax.Array]:
        """Deterministic policy (or the prior alone) on the seed's fixed evaluation episodes. `zero_residual`
        may be traced: one compiled program then evaluates both."""
        return self._evaluate(state, zero_residual, observe=False)

    def evaluate_and_observe(self, state: TrainState, zero_residual: bool | jax.Array = False):
        """`evaluate`, and the observation statistics of its episodes (up to each one's end): a fresh
        normaliser state, for `with_prior_statistics`. The run's one evaluation program is this."""
        metrics, (obs, weights) = self._evaluate(state, zero_residual, observe=True)
        # Sharding: gathered (once per evaluation), the statistics are summed in the same order whatever
        # the device count.
        obs, weights = sharding.gather_envs((obs, weights), self.mesh)
        fresh = running_statistics.init_state(jax.ShapeDtypeStruct((self.env.observation_size,), jnp.float32))
        # Brax's batch Welford step from mean 0 sums x * (x - mean): for a signal far from 0 with a small
        # spread (a quaternion's w near 1) that is mostly rounding, and one std came out 26% apart between
        # two compiles of the same sum. Started at the batch's own mean (count 0, so it carries no weight),
        # it sums centred products instead.
        mean = jnp.einsum("et,etd->d", weights, obs) / jnp.sum(weights)
        return metrics, running_statistics.update(fresh.replace(mean=mean), obs, weights=weights)

    def _evaluate(self, state, zero_residual, observe: bool):
        c = self.config
        policy = self.make_policy((state.normalizer, state.params.policy), deterministic=True)
        act = lambda obs: policy(obs, state.eval_key)[0]  # noqa: E731 (deterministic: the key is unused)
        keys = jax.random.split(state.eval_key, c.eval_episodes)
        if sharding.env_axis_divides(self.mesh, c.eval_episodes):  # else every env device runs them all
            keys = sharding.constrain_envs(keys, self.mesh)
        run = evaluation.evaluate_and_observe if observe else evaluation.evaluate
        return run(self.env, act, keys, c.episode_length, zero_residual)

    # ------------------------------------------------------------------ chunks and the whole run
    def train_updates(self, state: TrainState) -> tuple[TrainState, dict[str, jax.Array]]:
        """`updates_per_checkpoint` updates: the unit between checkpoints (a chunk runs `checkpoints_per_eval`
        of them, then its evaluation). Compiled apart from `evaluate_and_observe`, so one evaluation program
        serves the prior's row and every chunk: the physics is compiled into two programs (the unroll, the
        evaluation) rather than three."""
        length = self.config.updates_per_checkpoint
        state, metrics = jax.lax.scan(lambda s, _: self.update(s), state, None, length=length)
        # Which update of the part first had a non-finite loss (-1: none), for the host to name it.
        bad = ~jnp.isfinite(metrics["total_loss"])
        first_bad = jnp.where(jnp.any(bad), jnp.argmax(bad), -1)
        episodes = metrics.pop("episodes").sum()
        successes = metrics.pop("episode_successes").sum()
        out = {k: v.mean() for k, v in metrics.items()}
        out["train_success"] = successes / jnp.maximum(episodes, 1.0)
        out["env_steps"] = state.env_steps
        out["first_nonfinite_update"] = first_bad
        return state, out

"""What every learner shares: the train envs, the evaluation on the seed's fixed episodes, the normaliser
seeded from the prior's, and `train_updates`, the compiled part of a chunk (a scan over `update`).

A learner subclass gives `policy_networks(config, observation_size, action_size) -> (networks,
make_policy)` (what its policy is, and what an exported policy is rebuilt from), `init(key) -> state` and
`update(state) -> (state, metrics)`; every learner takes the constructor arguments below. Its state has `params.policy`,
`normalizer`, `env_state`, `eval_key` and `env_steps`; `update`'s metrics have `total_loss`, `episodes`
and `episode_successes`.
"""

from __future__ import annotations

import abc
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
from brax.training.acme import running_statistics

from envs.wrappers import AutoResetEnv, VmapEnv
from rlfd import evaluation, sharding
from rlfd.config import ResolvedConfig, require_resolved


class Learner(abc.ABC):
    """Args:
    config: the resolved run config.
    env: the residual env (rlfd.residual.ResidualEnv) or any env of the Brax protocol.
    mesh: the run's ('seed', 'env') mesh (rlfd.sharding); None: one device.
    initial_policy: (normaliser state, policy params) to start the policy from (refined RL's cloned MLP,
      --init-from's exported policy); PPO only.
    demonstrations: a goal-conditioned task's expert episodes (envs.goal_task.GoalTask.demonstrations),
      replayed beside the agent's transitions and hindrl's goals; the off-policy learners only.
    """

    # XLA options the learner's own programs need on a CPU, over the task's (MjxEnv.cpu_compiler_options) and
    # XLA_FLAGS.
    cpu_compiler_options: ClassVar[dict] = {}

    def __init__(
        self,
        config: ResolvedConfig,
        env: Any,
        mesh: jax.sharding.Mesh | None = None,
        initial_policy: tuple[Any, Any] | None = None,
        demonstrations: dict | None = None,
    ):
        require_resolved(config)
        self.config = c = config
        self.env = env
        self.mesh = mesh
        self.initial_policy = initial_policy
        self.demonstrations = demonstrations
        self.train_env = VmapEnv(AutoResetEnv(env, c.episode_length, c.fixed_starts))
        self.networks, self.make_policy = self.policy_networks(c, env.observation_size, env.action_size)

    @classmethod
    @abc.abstractmethod
    def policy_networks(cls, config: ResolvedConfig, observation_size: int, action_size: int) -> tuple[Any, Any]:
        """(networks, make_policy): the learner's networks, and ((normaliser, policy params), deterministic)
        -> policy."""

    @abc.abstractmethod
    def init(self, key: jax.Array) -> Any:
        """A seed's train state (no physics but the envs' reset)."""

    @abc.abstractmethod
    def update(self, state: Any) -> tuple[Any, dict[str, jax.Array]]:
        """One update: collect `unroll_length` steps of `num_envs` envs and learn from them."""

    def start(self, key: jax.Array) -> Any:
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

    def with_prior_statistics(self, state: Any, statistics) -> Any:
        """`state` with its observation normaliser seeded from `statistics`, the second output of
        `evaluate_and_observe(state, zero_residual=True)`: the prior alone on the evaluation episodes.
        Without such a start, signals that are exactly zero before the first contact (wrench, tilt)
        begin with a std at the floor. The evaluation runs anyway (the prior's row), so the statistics
        cost no physics program of their own. `normalizer_start="empty"` (Brax's start) skips the seeding
        (docs/performance.md compares the two)."""
        if not self.seeds_normalizer:
            return state
        return state.replace(normalizer=statistics)

    # ------------------------------------------------------------------ evaluation
    def evaluate(self, state: Any, zero_residual: bool | jax.Array = False) -> dict[str, jax.Array]:
        """Deterministic policy (or the prior alone) on the seed's fixed evaluation episodes. `zero_residual`
        may be traced: one compiled program then evaluates both."""
        return self._evaluate(state, zero_residual, observe=False)

    def evaluate_and_observe(self, state: Any, zero_residual: bool | jax.Array = False):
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

    # ------------------------------------------------------------------ a chunk's part
    def train_updates(self, state: Any) -> tuple[Any, dict[str, jax.Array]]:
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
        out["train_episodes"] = episodes
        out["env_steps"] = state.env_steps
        out["first_nonfinite_update"] = first_bad
        return state, out

"""A categorical action distribution over one-hot actions, in Brax's ParametricDistribution interface.

Brax 0.14 ships only (tanh-)normal distributions. Brax's PPO pieces (`make_inference_fn`,
`compute_ppo_loss`, `acting.generate_unroll`) only call `sample_no_postprocessing`, `postprocess`,
`mode`, `log_prob` and `entropy`, so a distribution whose events are one-hot float vectors drops in:
every array in the rollout stays float and of a fixed size, and an env takes the argmax.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.training import distribution


class Categorical:
    """The distribution `create_dist` returns: what Brax's PPO loss reads of it (`kl_divergence`, and
    `scale` and `loc`, which it logs as the policy's std and mean)."""

    def __init__(self, logits: jax.Array):
        self.log_probs = jax.nn.log_softmax(logits, axis=-1)

    @property
    def probs(self) -> jax.Array:
        return jnp.exp(self.log_probs)

    @property
    def scale(self) -> jax.Array:
        """Per-action std of the one-hot vector, sqrt(p (1 - p))."""
        return jnp.sqrt(self.probs * (1.0 - self.probs))

    @property
    def loc(self) -> jax.Array:
        """Per-action mean of the one-hot vector: the probabilities."""
        return self.probs

    def kl_divergence(self, other: Categorical) -> jax.Array:
        """KL(self || other), exact."""
        return jnp.sum(self.probs * (self.log_probs - other.log_probs), axis=-1)

    def entropy(self) -> jax.Array:
        return -jnp.sum(self.probs * self.log_probs, axis=-1)


class CategoricalDistribution(distribution.ParametricDistribution):
    """`num_actions` logits in, one-hot float actions out. No postprocessing (identity), exact entropy."""

    def __init__(self, num_actions: int):
        super().__init__(
            param_size=num_actions,
            postprocessor=distribution.IdentityPostprocessor(),
            event_ndims=1,
            reparametrizable=False,
        )
        self.num_actions = int(num_actions)

    def create_dist(self, parameters: jax.Array) -> Categorical:
        return Categorical(parameters)

    def sample_no_postprocessing(self, parameters: jax.Array, seed: jax.Array) -> jax.Array:
        index = jax.random.categorical(seed, parameters, axis=-1)
        return jax.nn.one_hot(index, self.num_actions, dtype=parameters.dtype)

    def sample(self, parameters: jax.Array, seed: jax.Array) -> jax.Array:
        return self.sample_no_postprocessing(parameters, seed)

    def mode(self, parameters: jax.Array) -> jax.Array:
        return jax.nn.one_hot(jnp.argmax(parameters, axis=-1), self.num_actions, dtype=parameters.dtype)

    def log_prob(self, parameters: jax.Array, actions: jax.Array) -> jax.Array:
        """sum(onehot * log_softmax(logits)): the log-probability of the action's index."""
        return jnp.sum(actions * jax.nn.log_softmax(parameters, axis=-1), axis=-1)

    def entropy(self, parameters: jax.Array, seed: jax.Array | None = None) -> jax.Array:
        """-sum p log p, exact (no sample: `seed` is unused)."""
        del seed
        return Categorical(parameters).entropy()

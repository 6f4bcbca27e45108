"""Brax's PPO policy and value networks for a residual (also rebuilt by rlfd.policy.load_policy)."""

from __future__ import annotations

import functools

import flax.linen
import jax
from brax.training import networks as brax_networks
from brax.training.acme import running_statistics
from brax.training.agents.ppo import networks as ppo_networks

from rlfd.agents.distributions import CategoricalDistribution
from rlfd.config import TrainConfig


def _zeros_init():
    return jax.nn.initializers.zeros


def make_networks(
    config: TrainConfig, observation_size: int, action_size: int, discrete: bool = False
) -> ppo_networks.PPONetworks:
    """Brax's PPO networks: a Gaussian residual (zero mean at init), or with `discrete` a categorical policy.

    `discrete`: a categorical policy over `action_size` one-hot actions (rlfd.distributions) whose MLP
    outputs the logits, with Brax's default kernel init (not zeros) and the logits layer scaled by 0.01,
    so the first policy is near uniform.
    """
    # Clipped: some observations (the contact wrench, tilt) are exactly zero in the first batches, so
    # their running std starts at the floor and would blow the first contacts up to ~1e5.
    preprocess = functools.partial(running_statistics.normalize, max_abs_value=10.0)
    if discrete:
        categorical = CategoricalDistribution(action_size)
        logits_net = brax_networks.make_policy_network(
            categorical.param_size,
            observation_size,
            preprocess_observations_fn=preprocess,
            hidden_layer_sizes=config.policy_layers,
            activation=flax.linen.swish,
        )
        last = f"hidden_{len(config.policy_layers)}"

        def init_policy(key):
            # Default (lecun) init, the logits layer scaled down: a near-uniform first policy that still
            # depends on the observation (a zero layer would not).
            params = logits_net.init(key)
            layer = params["params"][last]
            scaled = {**layer, "kernel": layer["kernel"] * 0.01}
            return {**params, "params": {**params["params"], last: scaled}}

        return ppo_networks.PPONetworks(
            policy_network=brax_networks.FeedForwardNetwork(init=init_policy, apply=logits_net.apply),
            value_network=brax_networks.make_value_network(
                observation_size,
                preprocess_observations_fn=preprocess,
                hidden_layer_sizes=config.value_hidden,
                activation=flax.linen.swish,
            ),
            parametric_action_distribution=categorical,
        )
    return ppo_networks.make_ppo_networks(
        observation_size,
        action_size,
        preprocess_observations_fn=preprocess,
        policy_hidden_layer_sizes=config.policy_layers,
        value_hidden_layer_sizes=config.value_hidden,
        distribution_type="normal",  # bounded by the composition's clip, not a tanh
        noise_std_type="log",
        init_noise_std=config.init_noise_std,
        mean_kernel_init_fn=_zeros_init,  # zero residual at init: the stack reproduces the prior
    )

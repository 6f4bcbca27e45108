"""Brax's PPO and SAC networks for a residual (also rebuilt by rlfd.policy.load_policy)."""

from __future__ import annotations

import functools

import flax.linen
import jax
import jax.numpy as jnp
import numpy as np
from brax.training import networks as brax_networks
from brax.training.acme import running_statistics
from brax.training.agents.ppo import networks as ppo_networks
from brax.training.agents.sac import networks as sac_networks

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


def make_sac_networks(config: TrainConfig, observation_size: int, action_size: int) -> sac_networks.SACNetworks:
    """Brax's SAC networks for a residual: a tanh-Gaussian policy whose mean starts at exactly zero (the last
    layer's loc half zeroed, so the deterministic residual is zero and the stack reproduces the prior) with
    its std at `init_noise_std`, and Brax's two Q critics. Hidden layers: `policy_layers` for the policy,
    `value_hidden` for the critics, as PPO's value network."""
    preprocess = functools.partial(running_statistics.normalize, max_abs_value=10.0)
    networks = sac_networks.make_sac_networks(
        observation_size, action_size, preprocess_observations_fn=preprocess, hidden_layer_sizes=config.policy_layers
    )
    q_network = brax_networks.make_q_network(
        observation_size, action_size, preprocess_observations_fn=preprocess, hidden_layer_sizes=config.value_hidden
    )
    policy, last = networks.policy_network, f"hidden_{len(config.policy_layers)}"
    # Brax's tanh-Gaussian takes std = softplus(raw) + 0.001: this bias makes it init_noise_std at a zero input.
    raw_std = float(np.log(np.expm1(max(config.init_noise_std - 1e-3, 1e-6))))

    def init_policy(key):
        params = policy.init(key)
        layer = params["params"][last]
        bias = np.zeros(layer["bias"].shape, np.float32)
        bias[action_size:] = raw_std
        start = {"kernel": jnp.zeros_like(layer["kernel"]), "bias": jnp.asarray(bias)}
        return {**params, "params": {**params["params"], last: start}}

    return sac_networks.SACNetworks(
        policy_network=brax_networks.FeedForwardNetwork(init=init_policy, apply=policy.apply),
        q_network=q_network,
        parametric_action_distribution=networks.parametric_action_distribution,
    )

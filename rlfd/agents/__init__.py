"""Learners: each builds its networks and losses from Brax's parts and exposes init / train_updates /
evaluate as pure functions of a train state (rlfd.agents.learner), so `rlfd.training` compiles and runs
any of them alike."""

from __future__ import annotations

from typing import Any


def make_learner(config, env, mesh=None, initial_policy=None, demonstrations=None) -> Any:
    """The learner `config.algo` names on `env` (ppo: rlfd.agents.ppo.PPO, sac: rlfd.agents.sac.SAC, dqn:
    rlfd.agents.dqn.DQN, dpgfd: rlfd.agents.dpgfd.DPGfD); `demonstrations`: a goal-conditioned task's expert
    episodes (replayed, and hindrl's goals)."""
    if config.algo == "dqn":
        from rlfd.agents.dqn import DQN

        return DQN(config, env, mesh, initial_policy, demonstrations)
    if config.algo == "dpgfd":
        from rlfd.agents.dpgfd import DPGfD

        return DPGfD(config, env, mesh, initial_policy, demonstrations)
    if config.algo == "sac":
        from rlfd.agents.sac import SAC

        return SAC(config, env, mesh, initial_policy, demonstrations)
    from rlfd.agents.ppo import PPO

    return PPO(config, env, mesh, initial_policy)


def policy_networks(config, observation_size: int, action_size: int) -> tuple[Any, Any]:
    """(networks, make_policy) of the policy `config.algo` trains: what an exported policy is rebuilt from."""
    from rlfd.config import discrete_actions

    if config.algo == "dqn":
        from rlfd.agents.dqn import make_dqn_networks, make_inference_fn

        networks = make_dqn_networks(config, observation_size, action_size)
        return networks, make_inference_fn(networks)
    if config.algo == "dpgfd":
        from rlfd.agents.dpgfd import make_dpgfd_networks
        from rlfd.agents.dpgfd import make_inference_fn as make_dpgfd_inference

        networks = make_dpgfd_networks(config, observation_size, action_size)
        return networks, make_dpgfd_inference(networks)
    if config.algo == "sac":
        from brax.training.agents.sac import networks as sac_networks

        from rlfd.agents.networks import make_sac_networks

        networks = make_sac_networks(config, observation_size, action_size)
        return networks, sac_networks.make_inference_fn(networks)
    from brax.training.agents.ppo import networks as ppo_networks

    from rlfd.agents.networks import make_networks

    networks = make_networks(config, observation_size, action_size, discrete_actions(config))
    return networks, ppo_networks.make_inference_fn(networks)

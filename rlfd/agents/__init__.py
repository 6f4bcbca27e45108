"""Learners: each builds its networks and losses from Brax's parts and exposes init / train_updates /
evaluate as pure functions of a train state (rlfd.agents.learner), so `rlfd.training` compiles and runs
any of them alike."""

from __future__ import annotations

import importlib
from typing import Any

# --algo -> the learner's class (imported when asked for: each pulls in its own Brax parts).
LEARNERS = {
    "ppo": "rlfd.agents.ppo:PPO",
    "sac": "rlfd.agents.sac:SAC",
    "dqn": "rlfd.agents.dqn:DQN",
    "dpgfd": "rlfd.agents.dpgfd:DPGfD",
}


def learner_class(algo: str) -> type:
    """The class of the learner `algo` names (rlfd.agents.learner.Learner's subclasses)."""
    module, name = LEARNERS[algo].split(":")
    return getattr(importlib.import_module(module), name)


def make_learner(config, env, mesh=None, initial_policy=None, demonstrations=None) -> Any:
    """The learner `config.algo` names on `env`, with Learner's arguments."""
    return learner_class(config.algo)(config, env, mesh, initial_policy, demonstrations)


def policy_networks(config, observation_size: int, action_size: int) -> tuple[Any, Any]:
    """(networks, make_policy) of the policy `config.algo` trains: what an exported policy is rebuilt from."""
    return learner_class(config.algo).policy_networks(config, observation_size, action_size)

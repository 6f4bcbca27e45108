"""Builds what a run trains on from its config: task -> prior (fit to an expert demo) -> residual env."""

from __future__ import annotations

import jax

import envs
from rlfd import priors
from rlfd.config import TrainConfig
from rlfd.residual import ResidualEnv


def build_env(config: TrainConfig) -> tuple[ResidualEnv, dict]:
    """The residual env of a run and a record of how its prior was made."""
    env = envs.make(config.env, dense_reward=config.dense_reward)
    if config.base == "dmp":
        expert = envs.make_expert(config.env, env)
        # The demo comes from a fixed key: every seed's residual sits on the same prior.
        prior, demo = priors.fit_dmp_prior(env, expert, jax.random.PRNGKey(12345), config.demo_duration)
        record = {"base": "dmp", "demo_steps": int(len(demo["times"])), "demo_duration_s": config.demo_duration}
    else:
        prior = priors.HoldPrior(control_dt=env.dt, horizon=config.episode_length * env.dt)
        record = {"base": "none"}
    residual_env = ResidualEnv(env, prior, config.corrections, config.max_translation, config.max_rotation)
    return residual_env, record

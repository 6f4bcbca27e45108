"""Builds what a run trains on from its config: task -> prior (fit to a demonstration) -> residual env."""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

import envs
from rlfd import priors
from rlfd.config import TrainConfig
from rlfd.demos import load_demo
from rlfd.residual import ResidualEnv

DEMO_KEY = 12345  # every seed's residual sits on the same prior, from the same demonstration


@dataclasses.dataclass(frozen=True)
class Experiment:
    env: ResidualEnv
    prior_record: dict  # how the prior was made (goes into results.json)
    demo: dict[str, np.ndarray] | None  # the demonstration the DMP was fit to (None without a DMP)


def build(config: TrainConfig) -> Experiment:
    env = envs.make(config.env, dense_reward=config.dense_reward)
    demo = None
    if config.base == "dmp":
        if config.demo:
            demo = load_demo(config.demo)
            prior = priors.dmp_prior_from_demo(demo, env.dt)
            source = str(config.demo)
        else:
            expert = envs.make_expert(config.env, env)
            prior, demo = priors.fit_dmp_prior(env, expert, jax.random.PRNGKey(DEMO_KEY), config.demo_duration)
            source = f"scripted expert, key {DEMO_KEY}"
        record = {"base": "dmp", "demo": source, "demo_steps": int(len(demo["times"])),
                  "demo_duration_s": float(demo["times"][-1] - demo["times"][0])}
    else:
        prior = priors.HoldPrior(control_dt=env.dt, horizon=config.episode_length * env.dt)
        record = {"base": "none"}
    residual_env = ResidualEnv(env, prior, config.corrections, config.max_translation, config.max_rotation)
    return Experiment(residual_env, record, demo)


def build_env(config: TrainConfig) -> tuple[ResidualEnv, dict]:
    """The residual env of a run and a record of how its prior was made."""
    experiment = build(config)
    return experiment.env, experiment.prior_record

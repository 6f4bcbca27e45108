"""Shared by tests/test_reach_waypoints.py and tests/test_envs.py: one compiled batch of episodes of the
goal-conditioned reach.

Its rows: expert episodes, random actions, an expert that skips waypoint 1 ("direct"), an env whose
velocities start as NaN (a fault) and the first expert episode again (its key repeated). `batch()` is
cached per process: the modules that read it share its xdist group, so one worker compiles it once.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from mode_batch import run_mode_episodes

import envs

NAME = "reach_waypoints"
EXPERT, RANDOM, DIRECT, FAULT = 0, 1, 2, 3
MODES = [EXPERT] * 6 + [RANDOM] * 4 + [DIRECT, FAULT, EXPERT]  # the last: the first expert episode again
ROWS = {"expert": np.arange(6), "random": 6 + np.arange(4), "direct": 10, "fault": 11, "repeat": 12}


@functools.cache
def batch() -> dict:
    """ "first" and "last" states, per-step "obs", "reward", "done", "metrics" and "achieved" (ψ(s') from
    the task) [rows, steps, ...], and the "keys" of the rows' episodes."""
    env = envs.make(NAME)
    expert = envs.make_expert(NAME, env)
    keys = np.asarray(jax.random.split(jax.random.PRNGKey(0), len(MODES))).copy()
    keys[ROWS["repeat"]] = keys[ROWS["expert"][0]]

    def start(key, mode):
        s = env.reset(key)
        return s.replace(data=s.data.replace(qvel=jnp.where(mode == FAULT, jnp.nan, s.data.qvel)))

    def body(carry, k):
        s, mode = carry
        _, action = expert.act({}, s)
        straight = jnp.clip(expert.gain * (s.info["waypoints"][1] - s.data.qpos) / expert.max_speed, -1, 1)
        action = jnp.where(mode == DIRECT, straight, action)
        action = jnp.where(mode == RANDOM, jax.random.uniform(k, (3,), minval=-1, maxval=1), action)
        s = env.step(s, action)
        return (s, mode), (s.obs, s.reward, s.done, s.metrics, env.achieved_goal(s))

    first, last, trace = run_mode_episodes(env, NAME, start, body, env.horizon, keys, MODES)
    obs, reward, done, metrics, achieved = trace
    return {
        "first": first,
        "last": last,
        "obs": obs,
        "reward": reward,
        "done": done,
        "metrics": metrics,
        "achieved": achieved,
        "keys": keys,
    }

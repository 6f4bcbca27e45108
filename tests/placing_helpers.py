"""Shared by tests/test_placing.py, tests/test_envs.py and tests/test_irl.py: one compiled batch of episodes
of the placing task.

Its rows: expert episodes from random resets, random actions, an env whose velocities start as NaN (a
fault), the first expert episode again (its key repeated), then the expert from the two deterministic
starts (`env.start(0)`, the demonstration's, and `env.start(1)`, the unseen one). `batch()` is cached per
process: the modules that read it share the task's xdist group, so one worker compiles it once.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from mode_batch import run_mode_episodes

import envs

NAME = "placing"
EXPERT, RANDOM, FAULT, START0, START1 = 0, 1, 2, 3, 4
MODES = [EXPERT] * 6 + [RANDOM] * 4 + [FAULT, EXPERT, START0, START1]
ROWS = {"expert": np.arange(6), "random": 6 + np.arange(4), "fault": 10, "repeat": 11, "starts": np.array([12, 13])}


@functools.cache
def env():
    return envs.make(NAME)


@functools.cache
def batch() -> dict:
    """ "first" and "last" states; per step [rows, steps, ...] "obs", "reward", "done", "metrics",
    "keypoints" (env.keypoints of each state reached), "pose" (qpos) and "action"; and the "keys" of the
    rows' episodes."""
    e = env()
    expert = envs.make_expert(NAME, e)
    keys = np.asarray(jax.random.split(jax.random.PRNGKey(0), len(MODES))).copy()
    keys[ROWS["repeat"]] = keys[ROWS["expert"][0]]
    start0, start1 = e.start(0), e.start(1)

    def start(key, mode):
        s = e.reset(key)
        pick = lambda a, b, c: jnp.where(mode == START0, b, jnp.where(mode == START1, c, a))
        s = jax.tree.map(pick, s, start0, start1)
        return s.replace(data=s.data.replace(qvel=jnp.where(mode == FAULT, jnp.nan, s.data.qvel)))

    def body(carry, k):
        s, mode = carry
        _, action = expert.act({}, s)
        action = jnp.where(mode == RANDOM, jax.random.uniform(k, (e.action_size,), minval=-1, maxval=1), action)
        s = e.step(s, action)
        return (s, mode), (s.obs, s.reward, s.done, s.metrics, e.keypoints(s), s.data.qpos, action)

    first, last, trace = run_mode_episodes(e, NAME, start, body, e.horizon, keys, MODES)
    obs, reward, done, metrics, keypoints, pose, action = trace
    return {
        "first": first,
        "last": last,
        "obs": obs,
        "reward": reward,
        "done": done,
        "metrics": metrics,
        "keypoints": keypoints,
        "pose": pose,
        "action": action,
        "keys": keys,
    }

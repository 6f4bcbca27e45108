"""Shared by tests/test_bring_near.py and tests/test_envs.py: one compiled batch of episodes per variant
of the bring-near task (bring_near, bring_near_orient).

Its rows: expert episodes, random actions, an open hand that stays still above the object (the object
must rest where it lies), an env whose velocities start as NaN (a fault) and the first expert episode
again (its key repeated). `batch(name)` is cached per process: the modules that read it share the task's
xdist group, so one worker compiles it once.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from mode_batch import run_mode_episodes

import envs

TASKS = ("bring_near", "bring_near_orient")
EXPERT, RANDOM, STILL, FAULT = 0, 1, 2, 3
MODES = [EXPERT] * 6 + [RANDOM] * 4 + [STILL, FAULT, EXPERT]  # the last: the first expert episode again
ROWS = {"expert": np.arange(6), "random": 6 + np.arange(4), "still": 10, "fault": 11, "repeat": 12}


@functools.cache
def batch(name: str) -> dict:
    """ "first" and "last" states; per step [rows, steps, ...] "obs", "reward", "done", "metrics", "achieved"
    (ψ(s') from the task), the "hand" position and "yaw", the "fingers" joints and the "object" position;
    and the "keys" of the rows' episodes."""
    env = envs.make(name)
    expert = envs.make_expert(name, env)
    keys = np.asarray(jax.random.split(jax.random.PRNGKey(0), len(MODES))).copy()
    keys[ROWS["repeat"]] = keys[ROWS["expert"][0]]
    still = jnp.zeros(env.action_size).at[-1].set(-1.0)  # no motion, fingers open

    def start(key, mode):
        s = env.reset(key)
        return s.replace(data=s.data.replace(qvel=jnp.where(mode == FAULT, jnp.nan, s.data.qvel)))

    def body(carry, k):
        s, mode = carry
        _, action = expert.act({}, s)
        action = jnp.where(mode == RANDOM, jax.random.uniform(k, (env.action_size,), minval=-1, maxval=1), action)
        action = jnp.where(mode == STILL, still, action)
        s = env.step(s, action)
        fingers = s.data.qpos[jnp.array(env.finger_qpos)]
        extra = (s.info["hand"], s.info["hand_yaw"], fingers, s.info["object"])
        return (s, mode), (s.obs, s.reward, s.done, s.metrics, env.achieved_goal(s), *extra)

    first, last, trace = run_mode_episodes(env, name, start, body, env.horizon, keys, MODES)
    obs, reward, done, metrics, achieved, hand, yaw, fingers, obj = trace
    return {
        "first": first,
        "last": last,
        "obs": obs,
        "reward": reward,
        "done": done,
        "metrics": metrics,
        "achieved": achieved,
        "hand": hand,
        "yaw": yaw,
        "fingers": fingers,
        "object": obj,
        "keys": keys,
    }

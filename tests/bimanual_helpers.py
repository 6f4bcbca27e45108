"""Shared by tests/test_bimanual_insertion.py and tests/test_envs.py: one compiled batch of episodes of the
bimanual insertion.

Its rows: expert episodes, random actions, zero actions (both hands must hold still), a straight push along
the hole's axis with the hands turned 0.4 rad apart ("misaligned": the walls must jam the peg), a straight
push 5 mm off the axis with the hands lined up ("offset": the rim must stop it), an env whose velocities
start as NaN (a fault) and the first expert episode again (its key repeated). `batch()` is cached per
process: the modules that read it share the task's xdist group, so one worker compiles it once.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from mode_batch import run_mode_episodes

import envs
from envs.bimanual_insertion import DEPTH

NAME = "bimanual_insertion"
EXPERT, RANDOM, ZERO, MISALIGNED, OFFSET, FAULT = range(6)
N_EXPERT = 32
STEPS = 60  # of the 100-step horizon: the expert's episodes first reach the goal by step 47 (256 measured)
MODES = [EXPERT] * N_EXPERT + [RANDOM] * 4 + [ZERO, MISALIGNED, OFFSET, FAULT, EXPERT]  # the last: a repeat
ROWS = {
    "expert": np.arange(N_EXPERT),
    "random": N_EXPERT + np.arange(4),
    "zero": N_EXPERT + 4,
    "misaligned": N_EXPERT + 5,
    "offset": N_EXPERT + 6,
    "fault": N_EXPERT + 7,
    "repeat": N_EXPERT + 8,
}
MISALIGNED_YAW = 0.2  # rad: each hand's yaw in the misaligned row, opposite ways
OFFSET_Y = 0.005  # m off the hole's axis in the offset row: twice the clearance


def _push(env, state, offset_y: float) -> jax.Array:
    """The expert's straight push, without its line-up: the tip driven along the hole's axis to the bottom
    (offset_y off it), split between the hands as the expert does."""
    expert = env.demonstrator()
    target = jnp.array([DEPTH + expert.press, offset_y, 0.0])
    v = expert.gain * (target - state.info["tip"])
    v = v.at[0].set(jnp.clip(v[0], -expert.insert_speed, expert.insert_speed))
    v = state.info["socket_rotation"] @ v / 2 / expert.max_speed
    return jnp.concatenate([jnp.clip(v, -1, 1), jnp.clip(-v, -1, 1)])


@functools.cache
def batch() -> dict:
    """ "first" and "last" states; per step [rows, STEPS, ...] "obs", "reward", "done", "metrics",
    "achieved" (ψ(s') from the task), the hands' reference "positions" and "yaw"; and the rows' "keys"."""
    env = envs.make(NAME)
    expert = envs.make_expert(NAME, env)
    c = env.config
    keys = np.asarray(jax.random.split(jax.random.PRNGKey(0), len(MODES))).copy()
    keys[ROWS["repeat"]] = keys[ROWS["expert"][0]]

    def start(key, mode):
        s = env.reset(key)
        return s.replace(data=s.data.replace(qvel=jnp.where(mode == FAULT, jnp.nan, s.data.qvel)))

    def body(carry, k):
        s, mode = carry
        _, action = expert.act({}, s)
        # The misaligned row turns the hands to ±MISALIGNED_YAW; the offset row lines them up (yaw 0).
        apart = jnp.array([MISALIGNED_YAW, -MISALIGNED_YAW])
        turn = jnp.clip(expert.yaw_gain * (apart - s.info["yaw"]) / c.max_yaw_rate, -1, 1)
        misaligned = jnp.concatenate([_push(env, s, 0.0), turn])
        offset = jnp.concatenate([_push(env, s, OFFSET_Y), action[6:]])
        action = jnp.where(mode == RANDOM, jax.random.uniform(k, (8,), minval=-1, maxval=1), action)
        action = jnp.where(mode == ZERO, jnp.zeros(8), action)
        action = jnp.where(mode == MISALIGNED, misaligned, action)
        action = jnp.where(mode == OFFSET, offset, action)
        s = env.step(s, action)
        return (s, mode), (s.obs, s.reward, s.done, s.metrics, env.achieved_goal(s), s.info["positions"], s.info["yaw"])

    first, last, trace = run_mode_episodes(env, NAME, start, body, STEPS, keys, MODES)
    obs, reward, done, metrics, achieved, positions, yaw = trace
    return {
        "first": first,
        "last": last,
        "obs": obs,
        "reward": reward,
        "done": done,
        "metrics": metrics,
        "achieved": achieved,
        "positions": positions,
        "yaw": yaw,
        "keys": keys,
    }

"""Shared by tests/test_friction_finger.py and tests/test_envs.py: one compiled batch of episodes of the
variable-friction hand.

MJX compiles slowly on CPU, so every physics test reads the rows of one jitted batched rollout: expert
and random episodes, hand-built constant-action slides, an infeasible start, a NaN-injected env and the
first expert episode again (its key repeated). `batch()` is cached per process: the modules that read it
share its xdist group, so one worker compiles it once.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from xla_options import batch_options

import envs
from envs.base import scan_rows
from envs.friction_finger import LEFT, RIGHT, flat_configuration
from rlfd import compile_cache

NAME = "friction_finger"
N_STEPS = 100
EXPERT, RANDOM, CONSTANT, NAN_FAULT, INFEASIBLE = 0, 1, 2, 3, 4
# (mode, action index, flat finger, theta_flat deg, near-edge distance m)
ROWS = (
    [(EXPERT, 0, 0, 0.0, 0.0)] * 6
    + [(RANDOM, 0, 0, 0.0, 0.0)] * 3
    + [
        (CONSTANT, 2, LEFT, 85.0, 0.055),  # left leads, turns up: slides up the right finger
        (CONSTANT, 3, LEFT, 85.0, 0.055),  # left leads, turns down
        (CONSTANT, 0, RIGHT, 95.0, 0.055),  # right leads, turns clockwise: slides up the left finger
        (NAN_FAULT, 2, LEFT, 85.0, 0.055),
        (INFEASIBLE, 2, LEFT, 85.0, 0.055),  # the right finger opened 10 deg: no contact
        (EXPERT, 0, 0, 0.0, 0.0),
    ]
)  # the first expert episode again
SLIDE_UP_RIGHT, SLIDE_DOWN_RIGHT, SLIDE_UP_LEFT, NAN_ROW, INFEASIBLE_ROW, REPEAT_ROW = range(9, 15)


def hand_built(env, key, flat, theta_flat_deg, d, right_offset=0.0):
    """A reset's episode (goal, friction) moved to the flat grip (flat, theta_flat, d), at rest."""
    s = env.reset(key)
    center, angle, theta_other, _ = flat_configuration(flat, jnp.deg2rad(theta_flat_deg), d)
    theta = jnp.where(
        flat == LEFT,
        jnp.stack([jnp.deg2rad(theta_flat_deg), theta_other]),
        jnp.stack([theta_other, jnp.deg2rad(theta_flat_deg)]),
    )
    theta = theta + jnp.array([0.0, right_offset])
    return env.state_at(theta, center, angle, {**s.info, "flat_finger": flat})


def task_fixtures():
    """The test module's module-scoped `env` and `rollout` fixtures: bind them to those names. The rollout
    is (first states, per-step (qpos, obs, reward, done, metrics)) of the batch's rows."""
    return (
        pytest.fixture(scope="module", name="env")(lambda: envs.make(NAME)),
        pytest.fixture(scope="module", name="rollout")(lambda: (batch()["first"], batch()["trace"])),
    )


@functools.cache
def batch() -> dict:
    """ "first" and "last" states of every row, "trace": per-step (qpos, obs, reward, done, metrics), "keys"."""
    env = envs.make(NAME)
    expert = envs.make_expert(NAME, env)
    mode, index, flat, theta_flat, d = (jnp.asarray(np.array(col)) for col in zip(*ROWS))

    def start(key, mode, flat, theta_flat, d):
        offset = jnp.where(mode == INFEASIBLE, -math.radians(10.0), 0.0)
        built = hand_built(env, key, flat, theta_flat, d, offset)
        s = jax.tree.map(lambda a, b: jnp.where(mode >= CONSTANT, a, b), built, env.reset(key))
        return s.replace(data=s.data.replace(qvel=jnp.where(mode == NAN_FAULT, jnp.nan, s.data.qvel)))

    def body(carry, k):
        s, mode, index = carry
        _, expert_action = expert.act({}, s)
        random_action = jax.nn.one_hot(jax.random.randint(k, (), 0, 4), 4)
        action = jnp.select([mode == EXPERT, mode == RANDOM], [expert_action, random_action], jax.nn.one_hot(index, 4))
        s = env.step(s, action)
        return (s, mode, index), (s.data.qpos, s.obs, s.reward, s.done, s.metrics)

    def episodes(keys, mode, index, flat, theta_flat, d):
        first = jax.vmap(start)(keys, mode, flat, theta_flat, d)
        step_keys = jax.vmap(lambda k: jax.random.split(jax.random.fold_in(k, 1), N_STEPS))(keys)
        (last, _, _), trace = scan_rows(body, (first, mode, index), step_keys)
        return first, last, trace

    keys = np.asarray(jax.random.split(jax.random.PRNGKey(3), len(ROWS) - 1))
    keys = np.concatenate([keys, keys[:1]])  # the repeat row's key is the first expert episode's
    run = compile_cache.jit_for(env, episodes, options=batch_options(NAME))
    first, last, trace = jax.device_get(run(jnp.asarray(keys), mode, index, flat, theta_flat, d))
    return {"first": first, "last": last, "trace": trace, "keys": keys}

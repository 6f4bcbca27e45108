"""A task's test batch: one compiled program of episodes, each row driven in its own mode (an expert, random
actions, standing still, a fault, ...), shared by the task helpers (bring, goal, bimanual, placing)."""

import jax
import jax.numpy as jnp
from xla_options import batch_options

from envs.base import scan_rows
from rlfd import compile_cache


def run_mode_episodes(env, name: str, start, body, steps: int, keys, modes):
    """Row i starts at `start(keys[i], modes[i])` and takes `steps` steps of `body((state, mode), step_key)
    -> ((state, mode), outputs)`, its step keys split from `fold_in(keys[i], 1)`; all rows as one scan of
    the vmapped step (envs.base.scan_rows), compiled with task `name`'s batch options.

    Returns (first, last, trace) on the host: the start states, the last states and the outputs
    [rows, steps, ...]."""

    def episodes(keys, modes):
        first = jax.vmap(start)(keys, modes)
        step_keys = jax.vmap(lambda k: jax.random.split(jax.random.fold_in(k, 1), steps))(keys)
        (last, _), trace = scan_rows(body, (first, modes), step_keys)
        return first, last, trace

    run = compile_cache.jit_for(env, episodes, options=batch_options(name))
    return jax.device_get(run(jnp.asarray(keys), jnp.asarray(modes)))

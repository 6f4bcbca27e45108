"""Steps per second against num_envs: raw `mjx.step` of the task's scene, the full env step
(prior + residual + impedance substeps + auto-reset), and the whole PPO training loop.

    python benchmarks/throughput.py --num-envs 256 1024 --out throughput.json

Several of these may share one GPU (one process per env) with `--lock PATH`: each compiles on its own,
then runs and times only while it holds the lock on PATH, so compiles overlap and timings do not.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import json
import time
from pathlib import Path

import common
import jax
import jax.numpy as jnp

from envs.base import mjx
from envs.wrappers import AutoResetEnv, VmapEnv
from rlfd.agents.ppo import PPO
from rlfd.config import TrainConfig, resolve
from rlfd.experiment import build_env


@dataclasses.dataclass(frozen=True)
class Args:
    env: str = "peg_insertion"
    base: str = ""
    """Base policy ("": the task's default; linear is the cheapest for the velocity tasks)."""
    num_envs: tuple[int, ...] = (256, 1024)
    control_steps: int = 20
    """Control steps per timed call (each is n_substeps physics steps)."""
    repeats: int = 2
    training: bool = True
    """Also time PPO updates (rollout + SGD) at each batch size."""
    lock: str = ""
    """A file to hold (flock) while running on the device, so processes sharing it time one at a time."""
    out: str = "throughput.json"


@contextlib.contextmanager
def _device_lock(path: str):
    if not path:
        yield
        return
    with open(path, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _time(f, *args, repeats: int, lock: str = "") -> tuple[float, float]:
    """(compile seconds, best of `repeats` timed calls) of a jitted `f`; compiled outside the lock."""
    t = time.time()
    compiled = f.lower(*args).compile()
    compile_s = time.time() - t
    with _device_lock(lock):
        jax.block_until_ready(compiled(*args))  # warm-up
        best = float("inf")
        for _ in range(repeats):
            t = time.time()
            jax.block_until_ready(compiled(*args))
            best = min(best, time.time() - t)
    return compile_s, best


def measure(args: Args, num_envs: int) -> dict:
    config = resolve(TrainConfig(env=args.env, base=args.base, num_envs=num_envs, unroll_length=args.control_steps))
    env, _ = build_env(config)
    raw = getattr(env, "env", env)
    n_sub = raw.n_substeps
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), num_envs))
    row = {"num_envs": num_envs, "n_substeps": n_sub}

    model = raw.mjx_model
    physics = jax.jit(
        lambda d: jax.lax.scan(
            lambda d, _: (jax.vmap(mjx.step, in_axes=(None, 0))(model, d), None),
            d,
            None,
            length=args.control_steps * n_sub,
        )[0]
    )
    _, t = _time(physics, states.data, repeats=args.repeats, lock=args.lock)
    row["physics_steps_per_s"] = num_envs * args.control_steps * n_sub / t

    train_env = VmapEnv(AutoResetEnv(env, config.episode_length))
    tstate = jax.jit(train_env.reset)(jax.random.split(jax.random.PRNGKey(1), num_envs))
    zeros = jnp.zeros((num_envs, env.action_size))
    env_steps = jax.jit(
        lambda s: jax.lax.scan(lambda s, _: (train_env.step(s, zeros), None), s, None, length=args.control_steps)[0]
    )
    _, t = _time(env_steps, tstate, repeats=args.repeats, lock=args.lock)
    row["env_steps_per_s"] = num_envs * args.control_steps / t
    row["env_physics_steps_per_s"] = row["env_steps_per_s"] * n_sub

    if args.training:
        ppo = PPO(config, env)
        state = jax.jit(ppo.init)(jax.random.PRNGKey(2))
        compile_s, t = _time(jax.jit(ppo.update), state, repeats=args.repeats, lock=args.lock)
        row["train_compile_s"] = compile_s
        row["train_env_steps_per_s"] = config.env_steps_per_update / t
        row["train_physics_steps_per_s"] = row["train_env_steps_per_s"] * n_sub
        row["train_over_raw_physics"] = row["train_physics_steps_per_s"] / row["physics_steps_per_s"]
    return row


def main(args: Args) -> None:
    device = jax.devices()[0]
    out = {
        "env": args.env,
        "device": f"{device.platform}:{device.device_kind}",
        "jax_version": jax.__version__,
        "rows": [],
    }
    for n in args.num_envs:
        row = measure(args, n)
        out["rows"].append(row)
        print(json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in row.items()}), flush=True)
        # Written after every row: a run cut short by a time limit keeps the rows it measured.
        Path(args.out).write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main(common.cli(Args))

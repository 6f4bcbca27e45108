"""Steps per second against num_envs: raw `mjx.step` of the task's scene, the full env step
(prior + residual + impedance substeps + auto-reset), and the whole PPO training loop.

    python benchmarks/throughput.py --num-envs 256 1024 --out throughput.json
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax
import jax.numpy as jnp
import tyro

from envs.base import mjx
from envs.wrappers import AutoResetEnv, VmapEnv
from rlfd.config import TrainConfig, resolve
from rlfd.experiment import build_env
from rlfd.ppo import PPO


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
    out: str = "throughput.json"


def _time(f, *args, repeats: int) -> tuple[float, float]:
    """(compile + first call seconds, best of `repeats` timed calls)."""
    t = time.time()
    jax.block_until_ready(f(*args))
    first = time.time() - t
    best = float("inf")
    for _ in range(repeats):
        t = time.time()
        jax.block_until_ready(f(*args))
        best = min(best, time.time() - t)
    return first, best


def measure(args: Args, num_envs: int) -> dict:
    config = resolve(TrainConfig(env=args.env, base=args.base, num_envs=num_envs, unroll_length=args.control_steps))
    env, _ = build_env(config)
    raw = getattr(env, "env", env)
    n_sub = raw.n_substeps
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), num_envs))
    row = {"num_envs": num_envs, "n_substeps": n_sub}

    model = raw.mjx_model
    physics = jax.jit(lambda d: jax.lax.scan(
        lambda d, _: (jax.vmap(mjx.step, in_axes=(None, 0))(model, d), None), d, None,
        length=args.control_steps * n_sub)[0])
    _, t = _time(physics, states.data, repeats=args.repeats)
    row["physics_steps_per_s"] = num_envs * args.control_steps * n_sub / t

    train_env = VmapEnv(AutoResetEnv(env, config.episode_length))
    tstate = jax.jit(train_env.reset)(jax.random.split(jax.random.PRNGKey(1), num_envs))
    zeros = jnp.zeros((num_envs, env.action_size))
    env_steps = jax.jit(lambda s: jax.lax.scan(lambda s, _: (train_env.step(s, zeros), None), s, None,
                                               length=args.control_steps)[0])
    _, t = _time(env_steps, tstate, repeats=args.repeats)
    row["env_steps_per_s"] = num_envs * args.control_steps / t
    row["env_physics_steps_per_s"] = row["env_steps_per_s"] * n_sub

    if args.training:
        ppo = PPO(config, env)
        state = jax.jit(ppo.init)(jax.random.PRNGKey(2))
        update = jax.jit(ppo.update)
        first, t = _time(lambda s: update(s)[0].env_steps, state, repeats=args.repeats)
        row["train_compile_s"] = first - t
        row["train_env_steps_per_s"] = config.env_steps_per_update / t
        row["train_physics_steps_per_s"] = row["train_env_steps_per_s"] * n_sub
        row["train_over_raw_physics"] = row["train_physics_steps_per_s"] / row["physics_steps_per_s"]
    return row


def main(args: Args) -> None:
    device = jax.devices()[0]
    rows = []
    for n in args.num_envs:
        row = measure(args, n)
        rows.append(row)
        print(json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in row.items()}), flush=True)
    out = {"env": args.env, "device": f"{device.platform}:{device.device_kind}", "jax_version": jax.__version__,
           "rows": rows}
    Path(args.out).write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main(tyro.cli(Args))

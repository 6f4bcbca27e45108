"""Throughput of PPO updates (rollout + SGD, no evaluation) on 1, 2, 4, ... devices, sharded as train.py
shards them (rlfd/sharding.py): one seed's env batch split over the devices, or a sweep's seeds.

Strong scaling by default (the same batch on every device count); `--per-device` scales the batch
with the devices instead (weak scaling). On a CPU, simulate devices to test it:

    python benchmarks/device_scaling.py --num-envs 2048 --num-minibatches 16 --out device_scaling.json
    XLA_FLAGS=--xla_force_host_platform_device_count=4 python benchmarks/device_scaling.py --num-envs 64 \\
        --num-minibatches 4 --episode-length 10
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import common
import jax
import numpy as np

from rlfd import sharding
from rlfd.agents.ppo import PPO
from rlfd.config import TrainConfig, resolve
from rlfd.experiment import build_env
from rlfd.training import over_seeds


@dataclasses.dataclass(frozen=True)
class Args:
    env: str = "peg_insertion"
    num_envs: int = 2048
    """Envs per seed (with --per-device: per seed and device)."""
    seeds: int = 1
    devices: tuple[int, ...] = ()
    """Device counts to measure (default: 1, 2, 4, ... up to all of them)."""
    per_device: bool = False
    """Scale the batch with the device count (weak scaling) instead of keeping it (strong scaling)."""
    updates: int = 4
    """PPO updates per timed call."""
    repeats: int = 2
    """Timed calls after the warm-up one; the fastest counts."""
    num_minibatches: int = 16
    unroll_length: int = 20
    episode_length: int = 50
    out: str = "device_scaling.json"


def measure(args: Args, n_devices: int) -> dict:
    num_envs = args.num_envs * (n_devices if args.per_device else 1)
    config = resolve(
        TrainConfig(
            env=args.env,
            num_envs=num_envs,
            seeds=args.seeds,
            devices=n_devices,
            num_minibatches=args.num_minibatches,
            unroll_length=args.unroll_length,
            episode_length=args.episode_length,
            num_timesteps=num_envs * args.unroll_length,
        )
    )
    sharding.validate_devices(config, jax.device_count(), jax.process_count())
    env, _ = build_env(config)
    mesh = sharding.make_mesh(n_devices, args.seeds)
    ppo = PPO(config, env, mesh)
    keys = sharding.put(
        np.stack([np.asarray(jax.random.PRNGKey(s)) for s in range(args.seeds)]), sharding.seed_sharding(mesh)
    )
    state_sharding = sharding.train_state_shardings(jax.eval_shape(over_seeds(ppo.init, args.seeds), keys), mesh)
    state = jax.jit(over_seeds(ppo.init, args.seeds, sharding.SEED_AXIS), out_shardings=state_sharding)(keys)

    def updates(s):
        return jax.lax.scan(lambda s, _: ppo.update(s), s, None, length=args.updates)[0]

    t = time.time()
    step = (
        jax.jit(
            over_seeds(updates, args.seeds, sharding.SEED_AXIS),
            in_shardings=(state_sharding,),
            out_shardings=state_sharding,
            donate_argnums=0,
        )
        .lower(state)
        .compile()
    )
    compile_s = time.time() - t
    state = jax.block_until_ready(step(state))  # warm
    times = []
    for _ in range(args.repeats):
        t = time.time()
        state = jax.block_until_ready(step(state))
        times.append(time.time() - t)
    seconds = min(times)
    env_steps = args.updates * config.env_steps_per_update * args.seeds
    return {
        "devices": n_devices,
        "mesh": dict(mesh.shape),
        "num_envs_per_seed": num_envs,
        "seeds": args.seeds,
        "compile_s": round(compile_s, 2),
        "seconds_per_update": seconds / args.updates,
        "env_steps_per_s": env_steps / seconds,
    }


def main(args: Args) -> None:
    available = jax.device_count()
    counts = args.devices or tuple(2**i for i in range(available.bit_length()) if 2**i <= available)
    device = jax.devices()[0]
    rows = []
    for n in counts:
        row = measure(args, n)
        base = rows[0] if rows else row
        # Speed-up in env steps/s over the first count; efficiency divides it by the device ratio.
        row["speedup"] = row["env_steps_per_s"] / base["env_steps_per_s"]
        row["efficiency"] = row["speedup"] / (n / base["devices"])
        rows.append(row)
        print(json.dumps(row), flush=True)
    out = {
        "env": args.env,
        "device": f"{device.platform}:{device.device_kind}",
        "available_devices": available,
        "jax_version": jax.__version__,
        "scaling": "weak" if args.per_device else "strong",
        "args": dataclasses.asdict(args),
        "rows": rows,
    }
    if jax.process_index() == 0:
        Path(args.out).write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main(common.cli(Args))

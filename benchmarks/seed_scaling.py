"""Cost of training several seeds in one `jax.vmap` against one seed, at the same per-seed batch.

Times PPO updates (rollout + SGD, no evaluation) after compiling; the ratio
t(n seeds) / t(1 seed) is what a sweep costs over a single run (ideal: 1, sequential runs: n).

    python benchmarks/seed_scaling.py --num-envs 512 2048 --seeds 1 8 --out seed_scaling.json
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import common
import jax
import jax.numpy as jnp

from rlfd.agents.ppo import PPO
from rlfd.config import TrainConfig, resolve
from rlfd.experiment import build_env
from rlfd.training import over_seeds


@dataclasses.dataclass(frozen=True)
class Args:
    env: str = "peg_insertion"
    num_envs: tuple[int, ...] = (256,)
    """Per-seed batch sizes to measure."""
    seeds: tuple[int, ...] = (1, 8)
    updates: int = 4
    """PPO updates per timed call."""
    num_minibatches: int = 8
    out: str = "seed_scaling.json"


def measure(args: Args, num_envs: int, n_seeds: int) -> dict:
    config = resolve(TrainConfig(env=args.env, num_envs=num_envs, num_minibatches=args.num_minibatches))
    env, _ = build_env(config)
    ppo = PPO(config, env)
    keys = jnp.stack([jax.random.PRNGKey(s) for s in range(n_seeds)])
    state = jax.jit(over_seeds(ppo.init, n_seeds))(keys)

    def updates(s):
        return jax.lax.scan(lambda s, _: ppo.update(s), s, None, length=args.updates)[0]

    t = time.time()
    step = jax.jit(over_seeds(updates, n_seeds)).lower(state).compile()
    compile_s = time.time() - t
    state = jax.block_until_ready(step(state))  # warm
    t = time.time()
    state = jax.block_until_ready(step(state))
    seconds = time.time() - t
    env_steps = args.updates * config.env_steps_per_update * n_seeds
    return {
        "num_envs_per_seed": num_envs,
        "seeds": n_seeds,
        "compile_s": round(compile_s, 2),
        "seconds_per_update": seconds / args.updates,
        "env_steps_per_s": env_steps / seconds,
    }


def main(args: Args) -> None:
    device = jax.devices()[0]
    rows = []
    for n in args.num_envs:
        base = None
        for s in args.seeds:
            row = measure(args, n, s)
            base = base or row["seconds_per_update"]
            row["time_over_one_seed"] = row["seconds_per_update"] / base
            rows.append(row)
            print(json.dumps(row), flush=True)
    out = {
        "env": args.env,
        "device": f"{device.platform}:{device.device_kind}",
        "jax_version": jax.__version__,
        "rows": rows,
    }
    Path(args.out).write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main(common.cli(Args))

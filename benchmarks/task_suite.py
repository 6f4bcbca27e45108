"""Success of the scripted expert, a random policy and the DMP prior alone, per task: a table of how hard
each registered pose-action task is before any learning.

    python -u benchmarks/task_suite.py --envs peg_insertion gear_insertion rj45_insertion \
        --episodes 1000 --out table.json

Every task with the 7-D target-pose action (`[pos(3), quat wxyz(4)]`, `envs.action_kind` "target_pose")
and the residual info keys works; others are listed as skipped. Success is judged at the end of each
`--episode-length` episode, as training's evaluations do:
- expert: the task's scripted demonstrator (`envs.make_expert`), which knows the true pose;
- random: a fresh random target every control step, position uniform in [-3, +5] cm per axis about
  the estimated goal, orientation a random rotation (normal, 0.3 rad per axis) about the world frame;
- dmp_only: the run's prior alone, built as `train.py` builds it (`rlfd.experiment.build_env`: a DMP
  fit to one expert demonstration, aimed at the noisy estimate) under a zero residual, rolled out by
  `rlfd.evaluation.rollout` as train.py's `base_success_rate` is.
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
import jaxlie
import numpy as np
import tyro

import envs
from rlfd import evaluation
from rlfd.config import TrainConfig
from rlfd.experiment import build_env

POSE_INFO_KEYS = ("start_pos", "start_quat", "goal_pos", "goal_quat", "goal_estimate_pos", "goal_estimate_quat",
                  "frame_quat")


@dataclasses.dataclass(frozen=True)
class Args:
    envs: tuple[str, ...] = ("peg_insertion", "gear_insertion", "rj45_insertion")
    """Registered tasks to measure (envs.names())."""
    episodes: int = 1000
    """Episodes per task and policy."""
    episode_length: int = TrainConfig.episode_length
    """Control steps per episode."""
    batch: int = 500
    """Episodes per compiled call (the last call is padded)."""
    seed: int = 0
    """Episode keys; the DMP's demonstration always comes from train.py's fixed key."""
    out: str = "table.json"
    """Where the table goes (JSON); it is also printed."""


def _batched(fn, keys: jax.Array, batch: int) -> dict[str, np.ndarray]:
    """fn(keys (batch,)) -> dict of (batch, ...) arrays, over all `keys` in padded chunks."""
    n = keys.shape[0]
    pad = (-n) % batch
    keys = jnp.concatenate([keys, jnp.repeat(keys[:1], pad, axis=0)])
    parts = [jax.device_get(fn(keys[i:i + batch])) for i in range(0, keys.shape[0], batch)]
    return {k: np.concatenate([p[k] for p in parts])[:n] for k in parts[0]}


def skip_reason(name: str) -> str | None:
    """Why a task cannot be measured here (None: it can)."""
    kind = envs.action_kind(name)
    if kind != "target_pose":
        return f"{kind} actions, not the 7-D target pose"
    env = envs.make(name)
    if env.action_size != 7:
        return f"action size {env.action_size}, not the 7-D target pose"
    info = jax.eval_shape(env.reset, jax.random.PRNGKey(0)).info
    missing = [k for k in POSE_INFO_KEYS if k not in info]
    return f"info lacks {missing}" if missing else None


def measure_expert_and_random(name: str, keys: jax.Array, args: Args) -> dict[str, float]:
    env = envs.make(name)
    expert = envs.make_expert(name, env)

    def episodes(keys):
        def episode(key):
            k_env, k_expert, k_random = jax.random.split(key, 3)
            s0 = env.reset(k_env)

            def expert_body(carry, _):
                s, es = carry
                es, action = expert.act(es, s)
                return (env.step(s, action), es), None

            def random_body(s, t):
                ka, kb = jax.random.split(jax.random.fold_in(k_random, t))
                pos = s.info["goal_estimate_pos"] + jax.random.uniform(ka, (3,), minval=-0.03, maxval=0.05)
                quat = jaxlie.SO3.exp(0.3 * jax.random.normal(kb, (3,))).wxyz
                return env.step(s, jnp.concatenate([pos, quat])), None

            (s_expert, _), _ = jax.lax.scan(expert_body, (s0, expert.init(k_expert)), None,
                                            length=args.episode_length)
            s_random, _ = jax.lax.scan(random_body, s0, jnp.arange(args.episode_length))
            return {"expert": s_expert.metrics["success"], "random": s_random.metrics["success"],
                    "expert_distance": s_expert.metrics["distance"]}

        return jax.vmap(episode)(keys)

    out = _batched(jax.jit(episodes), keys, args.batch)
    return {"expert": float(out["expert"].mean()), "random": float(out["random"].mean()),
            "expert_final_distance_mm": float(1e3 * np.median(out["expert_distance"]))}


def measure_dmp_only(name: str, keys: jax.Array, args: Args) -> dict[str, float]:
    residual_env, record = build_env(TrainConfig(env=name, base="dmp", episode_length=args.episode_length))
    zeros = jnp.zeros(residual_env.action_size)

    def episodes(keys):
        def episode(key):
            s, (_, metrics, _) = evaluation.rollout(residual_env, lambda obs: zeros, key, args.episode_length,
                                                    zero_residual=True)
            return {"success": s.metrics["success"], "nan_resets": metrics["nan_resets"].sum()}

        return jax.vmap(episode)(keys)

    out = _batched(jax.jit(episodes), keys, args.batch)
    return {"dmp_only": float(out["success"].mean()), "dmp_only_nan_resets": int(out["nan_resets"].sum()),
            "demo_steps": record.get("demo_steps")}


def main(args: Args) -> dict:
    unknown = [n for n in args.envs if n not in envs.names()]
    if unknown:
        raise SystemExit(f"error: unknown env(s) {unknown}; valid: {', '.join(envs.names())}")
    keys = jax.random.split(jax.random.PRNGKey(args.seed), args.episodes)
    table = {"episodes": args.episodes, "episode_length": args.episode_length, "seed": args.seed,
             "device": str(jax.devices()[0]), "envs": {}, "skipped": {}}
    for name in args.envs:
        reason = skip_reason(name)
        if reason:
            table["skipped"][name] = reason
            print(f"{name}: skipped ({reason})", flush=True)
            continue
        t = time.time()
        row = measure_expert_and_random(name, keys, args)
        row.update(measure_dmp_only(name, keys, args))
        row["wall_s"] = round(time.time() - t, 1)
        table["envs"][name] = row
        print(f"{name}: expert {row['expert']:.3f}  random {row['random']:.3f}  dmp_only {row['dmp_only']:.3f}"
              f"  ({row['wall_s']:.0f} s)", flush=True)

    lines = [f"\n{args.episodes} episodes of {args.episode_length} steps per cell, success at the episode's end",
             "| env | expert | random | DMP only |", "|---|---|---|---|"]
    for name, row in table["envs"].items():
        cells = [f"{100 * row[k]:.1f}%" for k in ("expert", "random", "dmp_only")]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    print("\n".join(lines))
    Path(args.out).write_text(json.dumps(table, indent=2) + "\n")
    print(f"wrote {args.out}")
    return table


if __name__ == "__main__":
    main(tyro.cli(Args))

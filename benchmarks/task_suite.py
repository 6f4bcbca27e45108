"""Per task: success of the scripted expert, a random policy and the DMP base alone, beside residual PPO
(from training runs' results.json) and the seeds' own numbers: how hard each registered task is before
and after learning, in one table.

    python -u benchmarks/task_suite.py --episodes 1000 --out table.json \
        --ppo-results runs/gear/results.json runs/rj45/results.json

Success is judged at the end of each episode of the task's horizon (`--episode-length` 0; 50 steps for
the insertion family), as training's evaluations do:
- expert: the task's scripted demonstrator (`envs.make_expert`), which knows the true pose;
- random: pose tasks: a fresh random target every control step, position uniform in [-3, +5] cm per axis
  about the estimated goal, orientation a random rotation (normal, 0.3 rad per axis); velocity tasks: a
  velocity uniform within the action limits; friction_finger: a uniform action (one-hot when discrete);
- dmp_only: the base built as `train.py --base dmp` builds it (`rlfd.experiment.build`: a DMP fit to one
  expert demonstration) under a zero residual, rolled out by `rlfd.evaluation.rollout`; friction_finger
  has no DMP base (n/a).
- residual PPO: mean +- std over the seeds of the runs given with --ppo-results (their own evaluation
  episodes, deterministic policy): results.json files, ENV=run/metrics.jsonl for a run stopped before
  it wrote one (its last evaluation; ENV=PATH@CARD names the card), or ENV=table.json of
  benchmarks/learning.py (its full-pose PPO row).

Tables measured in parts (on different machines, say) are put together without measuring again; each row
keeps its own episode count and device:

    python benchmarks/task_suite.py --merge part1.json part2.json --ppo-results ... --out table.json
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import common
import jax
import jax.numpy as jnp
import jaxlie
import numpy as np

import envs
from rlfd import compile_cache, evaluation
from rlfd.config import BASES, TrainConfig, resolve
from rlfd.experiment import build_env

POSE_INFO_KEYS = (
    "start_pos",
    "start_quat",
    "goal_pos",
    "goal_quat",
    "goal_estimate_pos",
    "goal_estimate_quat",
    "frame_quat",
)
# The seeds' success for the same task, where they report one (rLfD Table 4.5, full-pose PPO/PPO; real robot).
SEED_RESULTS = {"peg_insertion": "97.9% (rLfD)", "gear_insertion": "92.2% (rLfD)", "rj45_insertion": "70.6% (rLfD)"}


@dataclasses.dataclass(frozen=True)
class Args:
    envs: tuple[str, ...] = ()
    """Registered tasks to measure (default: all of envs.names())."""
    episodes: int = 1000
    """Episodes per task and policy."""
    episode_length: int = 0
    """Control steps per episode (0: each task's own horizon, as train.py)."""
    batch: int = 500
    """Episodes per compiled call (the last call is padded)."""
    seed: int = 0
    """Episode keys; the DMP's demonstration always comes from train.py's fixed key."""
    out: str = "table.json"
    """Where the table goes (JSON, and the same name .md); it is also printed."""
    ppo_results: tuple[str, ...] = ()
    """results.json files of residual PPO runs (train.py or benchmarks/learning.py) for the PPO column."""
    merge: tuple[str, ...] = ()
    """Earlier tables (this script's JSON) to combine, a later one winning a repeated task; nothing is measured."""


def _batched(fn, keys: jax.Array, batch: int) -> dict[str, np.ndarray]:
    """fn(keys (batch,)) -> dict of (batch, ...) arrays, over all `keys` in padded chunks."""
    n = keys.shape[0]
    pad = (-n) % batch
    keys = jnp.concatenate([keys, jnp.repeat(keys[:1], pad, axis=0)])
    parts = [jax.device_get(fn(keys[i : i + batch])) for i in range(0, keys.shape[0], batch)]
    return {k: np.concatenate([p[k] for p in parts])[:n] for k in parts[0]}


def skip_reason(name: str) -> str | None:
    """Why a task cannot be measured here (None: it can)."""
    if envs.action_kind(name) != "target_pose":
        return None
    env = envs.make(name)
    if env.action_size != 7:
        return f"action size {env.action_size}, not the 7-D target pose"
    info = jax.eval_shape(env.reset, jax.random.PRNGKey(0)).info
    missing = [k for k in POSE_INFO_KEYS if k not in info]
    return f"info lacks {missing}" if missing else None


def random_action(env, kind: str, state, key: jax.Array) -> jax.Array:
    """A random action of the task's kind (see the module docstring)."""
    if kind == "target_pose":
        ka, kb = jax.random.split(key)
        pos = state.info["goal_estimate_pos"] + jax.random.uniform(ka, (3,), minval=-0.03, maxval=0.05)
        return jnp.concatenate([pos, jaxlie.SO3.exp(0.3 * jax.random.normal(kb, (3,))).wxyz])
    if kind == "cartesian_velocity":
        return jax.random.uniform(key, (6,), minval=-env.action_limit, maxval=env.action_limit)
    if getattr(env.config, "discrete", False):
        return jax.nn.one_hot(jax.random.randint(key, (), 0, env.action_size), env.action_size)
    return jax.random.uniform(key, (env.action_size,), minval=-1.0, maxval=1.0)


def measure_expert_and_random(name: str, keys: jax.Array, length: int, args: Args) -> dict[str, float]:
    env = envs.make(name)
    expert = envs.make_expert(name, env)
    kind = envs.action_kind(name)

    def episodes(keys):
        def episode(key):
            k_env, k_expert, k_random = jax.random.split(key, 3)
            s0 = env.reset(k_env)

            def expert_body(carry, _):
                s, es = carry
                es, action = expert.act(es, s)
                return (env.step(s, action), es), None

            def random_body(s, t):
                return env.step(s, random_action(env, kind, s, jax.random.fold_in(k_random, t))), None

            (s_expert, _), _ = jax.lax.scan(expert_body, (s0, expert.init(k_expert)), None, length=length)
            s_random, _ = jax.lax.scan(random_body, s0, jnp.arange(length))
            return {
                "expert": s_expert.metrics["success"],
                "random": s_random.metrics["success"],
                "expert_distance": s_expert.metrics["distance"],
            }

        return jax.vmap(episode)(keys)

    out = _batched(compile_cache.jit_for(env, episodes), keys, args.batch)
    return {
        "expert": float(out["expert"].mean()),
        "random": float(out["random"].mean()),
        "expert_final_distance_mm": float(1e3 * np.median(out["expert_distance"])),
    }


def measure_dmp_only(name: str, keys: jax.Array, length: int, args: Args) -> dict[str, float]:
    if "dmp" not in BASES.get(envs.action_kind(name), ()):
        return {"dmp_only": None}
    residual_env, record = build_env(resolve(TrainConfig(env=name, base="dmp", episode_length=length)))
    zeros = jnp.zeros(residual_env.action_size)

    def episodes(keys):
        def episode(key):  # judged where the episode ends, as training's evaluations are
            out = evaluation.episode_result(residual_env, lambda obs: zeros, key, length, zero_residual=True)
            return {**out, "nan_resets": out.get("nan_resets", jnp.zeros((), jnp.int32))}

        return jax.vmap(episode)(keys)

    out = _batched(compile_cache.jit_for(residual_env, episodes), keys, args.batch)
    return {
        "dmp_only": float(out["success"].mean()),
        "dmp_only_nan_resets": int(out["nan_resets"].sum()),
        "demo_steps": record.get("demo_steps"),
        # The prior's forces and torques, means over the episodes of each episode's mean and peak.
        "dmp_only_gentleness": {k: float(v.mean()) for k, v in out.items() if k.startswith(("mean_", "peak_"))},
    }


def ppo_rows(paths: tuple[str, ...]) -> dict[str, dict]:
    """The PPO column from training runs' results.json, by task; `ENV=run/metrics.jsonl` takes a run stopped
    before it wrote results.json at its last evaluation (every seed's row of its last chunk)."""
    rows = {}
    for path in paths:
        if ".jsonl" in path:
            env, sep, file = path.partition("=")
            file, _, device = file.partition("@")  # ENV=PATH@CARD: a stopped run's metrics do not name it
            if not sep or env not in envs.names():
                raise SystemExit(
                    f"--ppo-results {path}: a metrics.jsonl needs its task, as ENV=PATH with ENV one of "
                    f"{', '.join(envs.names())}"
                )
            metrics = [json.loads(line) for line in Path(file).read_text().splitlines() if line.strip()]
            last = [m for m in metrics if m["chunk"] == max(m["chunk"] for m in metrics)]
            success = np.array([m["eval_success"] for m in last])
            rows[env] = {
                "ppo_mean": float(success.mean()),
                "ppo_std": float(success.std()),
                "ppo_seeds": len(last),
                "ppo_env_steps": int(last[0]["env_steps"]),
                "ppo_device": device,
                "ppo_run": file,
                "ppo_policy": "last evaluation of a stopped run",
            }
            continue
        env, sep, file = path.partition("=")
        if sep and file.endswith("table.json"):  # benchmarks/learning.py's table: its full-pose PPO row
            if env not in envs.names():
                raise SystemExit(f"--ppo-results {path}: ENV must be one of {', '.join(envs.names())}")
            table_rows = json.loads(Path(file).read_text())
            full = [t for t in table_rows if t.get("corrections") == "full_pose" and t.get("policy") == "PPO"]
            if not full:
                raise SystemExit(f"--ppo-results {path}: no full_pose PPO row in that learning.py table")
            t = full[0]
            rows[env] = {
                "ppo_mean": t["success_mean"],
                "ppo_std": t["success_std"],
                "ppo_seeds": len(t["per_seed"]),
                "ppo_env_steps": t.get("env_steps_per_seed"),
                "ppo_device": t.get("device", ""),
                "ppo_run": file,
                "ppo_policy": "dmp, full-pose corrections (learning.py)",
            }
            continue
        r = json.loads(Path(path).read_text())
        rows[r["env"]] = {
            "ppo_mean": r["success_rate_mean"],
            "ppo_std": r["success_rate_std"],
            "ppo_seeds": len(r["seeds"]),
            "ppo_env_steps": r["env_steps"],
            "ppo_device": r["device"],
            "ppo_run": str(path),
            "ppo_policy": r.get("prior", {}).get("base", ""),
        }
    return rows


def _percent(x) -> str:
    return "n/a" if x is None else f"{100 * x:.1f}%"


def _card(device: str) -> str:
    for card in ("H100", "H200"):
        if card in device:
            return card
    return device.split(":")[0] if device else "?"


def markdown(table: dict) -> str:
    merged = "merged_from" in table
    lines = [
        "| env | steps | expert | random | DMP only | residual PPO (mean ± std, seeds) | PPO env steps, card "
        + ("| episodes, device " if merged else "")
        + "| the seed's |",
        "|---|---|---|---|---|---|---|---|" + ("---|" if merged else ""),
    ]
    for name, row in table["envs"].items():
        ppo = (
            f"{100 * row['ppo_mean']:.1f}% ± {100 * row['ppo_std']:.1f} ({row['ppo_seeds']})"
            if "ppo_mean" in row
            else "not run"
        )
        ppo_at = (
            f"{row['ppo_env_steps'] / 1e6:.2f}M, {_card(row.get('ppo_device', ''))}" if row.get("ppo_env_steps") else ""
        )
        source = f"| {row['episodes']}, {row['device']} " if merged else ""
        lines.append(
            f"| {name} | {row['episode_length']} | {_percent(row['expert'])} | {_percent(row['random'])} | "
            f"{_percent(row['dmp_only'])} | {ppo} | {ppo_at} {source}| {SEED_RESULTS.get(name, '—')} |"
        )
    head = (
        "episodes and device per row (tables merged)"
        if merged
        else f"{table['episodes']} episodes per cell; device {table['device']}"
    )
    return f"{head}; success at the episode's end\n\n" + "\n".join(lines) + "\n"


def merge(paths: tuple[str, ...], ppo: dict[str, dict]) -> dict:
    """One table from several of this script's JSON outputs (merged ones too): each row tagged with its
    table's episodes and device, the PPO column replaced by `ppo` where given."""
    table = {"merged_from": [], "envs": {}, "skipped": {}}
    for path in paths:
        if not Path(path).is_file():
            raise SystemExit(f"error: --merge {path}: no such file")
        part = json.loads(Path(path).read_text())
        if "envs" not in part:
            raise SystemExit(f"error: --merge {path}: not a task_suite.py table (no 'envs')")
        table["merged_from"] += part.get("merged_from", [str(path)])
        for name, row in part["envs"].items():
            if "merged_from" in part:  # a merged table: its rows carry their episodes, device and PPO runs
                table["envs"][name] = row
                continue
            row = {k: v for k, v in row.items() if not k.startswith("ppo_")}
            if "episode_length" not in row:  # tables from before it was recorded ran the task's own horizon
                row["episode_length"] = (
                    part.get("args", {}).get("episode_length") or resolve(TrainConfig(env=name)).episode_length
                )
            table["envs"][name] = {**row, "episodes": part["episodes"], "device": part["device"]}
        table["skipped"].update(part.get("skipped", {}))
    order = [n for n in envs.names() if n in table["envs"]]
    table["envs"] = {n: {**table["envs"][n], **ppo.get(n, {})} for n in order}
    return table


def main(args: Args) -> dict:
    if args.merge:
        table = merge(args.merge, ppo_rows(args.ppo_results))
        write(table, Path(args.out))
        print(markdown(table))
        print(f"wrote {args.out} and {Path(args.out).with_suffix('.md')}")
        return table
    names = list(args.envs) or envs.names()
    unknown = [n for n in names if n not in envs.names()]
    if unknown:
        raise SystemExit(f"error: unknown env(s) {unknown}; valid: {', '.join(envs.names())}")
    keys = jax.random.split(jax.random.PRNGKey(args.seed), args.episodes)
    table = {"episodes": args.episodes, "seed": args.seed, "device": str(jax.devices()[0]), "envs": {}, "skipped": {}}
    ppo = ppo_rows(args.ppo_results)
    for name in names:
        reason = skip_reason(name)
        if reason:
            table["skipped"][name] = reason
            print(f"{name}: skipped ({reason})", flush=True)
            continue
        length = args.episode_length or resolve(TrainConfig(env=name)).episode_length
        t = time.time()
        row = {"episode_length": length, **measure_expert_and_random(name, keys, length, args)}
        row.update(measure_dmp_only(name, keys, length, args))
        row.update(ppo.get(name, {}))
        row["wall_s"] = round(time.time() - t, 1)
        table["envs"][name] = row
        print(
            f"{name}: expert {_percent(row['expert'])}  random {_percent(row['random'])}  "
            f"dmp_only {_percent(row['dmp_only'])}  ({row['wall_s']:.0f} s)",
            flush=True,
        )
        write(table, Path(args.out))  # after every env: a cut-off run keeps what it measured
    print(markdown(table))
    print(f"wrote {args.out} and {Path(args.out).with_suffix('.md')}")
    return table


def write(table: dict, out: Path) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(table, indent=2) + "\n")
    out.with_suffix(".md").write_text(markdown(table))


if __name__ == "__main__":
    main(common.cli(Args))

"""Seed 002's comparison (Table 4.1, Figures 5.2-5.4, Table 5.1) on our velocity tasks: refined MLP,
linear additive, linear combined, MSVF additive, MSVF combined, N seeds each in one vmap, per task.

    python -u benchmarks/strategies.py --envs box_insertion_2d cube_insertion_3d lrot --seeds 6 \
        --num-envs 2048 --num-timesteps 5000000 --out runs/strategies

Writes every run's outputs under OUT/ENV/CONFIG/, then OUT/table.json, OUT/table.md (success and steps to
goal, mean ± std over seeds, wall clock, IL alone: the MSVF base without a residual and the cloned MLP
before PPO) and OUT/curves.png (evaluation success against env steps, mean and a 95% band over seeds,
one panel per task), all rewritten after every run so a cut-off sweep keeps what it has.

A grid run in parts (say one process per configuration) is put together without training again:

    python benchmarks/strategies.py --merge runs/part1 runs/part2 --out runs/strategies

A cell trained by train.py itself (its --base and --strategy) joins with `--runs ENV:CONFIG=RUN_DIR`: its
results.json, or for a run stopped before its last evaluation, the last chunk in its metrics.jsonl (then
`ENV:CONFIG=RUN_DIR@DEVICE` names the card, which only results.json records).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import common
import numpy as np

from rlfd import results as results_lib
from rlfd.config import TrainConfig, resolve, validate
from rlfd.training import train

# (name, base, strategy): seed 002's five configurations.
CONFIGS = {
    "refined_mlp": ("mlp", "refined"),
    "linear_additive": ("linear", "additive"),
    "linear_combined": ("linear", "combined"),
    "msvf_additive": ("msvf", "additive"),
    "msvf_combined": ("msvf", "combined"),
}
# Seed 002's LRot wall clock per configuration, minutes (its own hardware), for reference.
SEED_LROT_MINUTES = {
    "refined_mlp": 57,
    "linear_additive": 65,
    "linear_combined": 106,
    "msvf_additive": 484,
    "msvf_combined": 779,
}


@dataclasses.dataclass(frozen=True)
class Args:
    envs: tuple[str, ...] = ("box_insertion_2d", "cube_insertion_3d", "lrot")
    configs: tuple[str, ...] = tuple(CONFIGS)
    """Which of: refined_mlp, linear_additive, linear_combined, msvf_additive, msvf_combined."""
    seeds: int = 6
    num_envs: int = 256
    num_timesteps: int = 1_000_000
    num_minibatches: int = 8
    num_evals: int = 5
    eval_episodes: int = 64
    merge: tuple[str, ...] = ()
    """Earlier outputs (folders with a table.json) to combine into OUT's table and plot; nothing is trained."""
    runs: tuple[str, ...] = ()
    """train.py output folders as ENV:CONFIG=DIR, combined like --merge (a later one wins a repeated cell)."""
    out: str = "runs/strategies"


def run_config(args: Args, env: str, name: str) -> dict:
    base, strategy = CONFIGS[name]
    config = TrainConfig(
        env=env,
        base=base,
        strategy=strategy,
        seeds=args.seeds,
        num_envs=args.num_envs,
        num_timesteps=args.num_timesteps,
        num_minibatches=args.num_minibatches,
        num_evals=args.num_evals,
        eval_episodes=args.eval_episodes,
        out=str(Path(args.out) / env / name),
    )
    validate(config)
    train(resolve(config))
    return row_from_run(env, name, Path(config.out))


def row_from_run(env: str, name: str, run_dir: Path, device: str = "") -> dict:
    """One cell of the grid from a train.py output folder. Success is the last evaluation's, per seed; a run
    stopped before it wrote results.json (say, cut at a time limit) gives its last chunk in metrics.jsonl,
    with no IL-alone, compile time or device (those come from results.json)."""
    metrics = run_dir / "metrics.jsonl"
    if not metrics.is_file():
        raise SystemExit(f"error: {run_dir}: no metrics.jsonl there (not a train.py output folder?)")
    rows = results_lib.read_jsonl(metrics)
    chunks = sorted({row["chunk"] for row in rows})
    last = sorted((row for row in rows if row["chunk"] == chunks[-1]), key=lambda row: row["seed"])
    results = run_dir / "results.json"
    if results.is_file():
        r = json.loads(results.read_text())
        success, il = r["success_rate"], np.mean(r["base_success_rate"])
        timing = {
            "wall_time_s": r["wall_time_s"],
            "compile_time_s": r["compile_time_s"],
            "env_steps": r["env_steps"],
            "env_steps_per_s": r["env_steps_per_s"],
            "device": r["device"],
        }
    else:
        success, il = [row["eval_success"] for row in last], None
        timing = {
            "wall_time_s": max(row["wall_time_s"] for row in last),
            "compile_time_s": None,
            "env_steps": last[0]["env_steps"],
            "env_steps_per_s": None,
            "device": device,
        }
    curve = {
        "env_steps": [next(row["env_steps"] for row in rows if row["chunk"] == c) for c in chunks],
        "success": [[row["eval_success"] for row in rows if row["chunk"] == c] for c in chunks],
    }
    if results.is_file() and len(r["base_success_rate"]) == len(curve["success"][0]):
        # At 0 env steps the policy is the base alone (the residual starts at exactly zero; refined RL's
        # starting MLP is the clone), measured on the same episodes: where each curve starts from.
        curve = {"env_steps": [0, *curve["env_steps"]], "success": [list(r["base_success_rate"]), *curve["success"]]}
    return {
        "env": env,
        "config": name,
        "success_mean": float(np.mean(success)),
        "success_std": float(np.std(success)),
        "per_seed": [float(x) for x in success],
        "steps_to_goal_mean": float(np.mean([row["eval_steps_to_goal"] for row in last])),
        "steps_to_goal_std": float(np.std([row["eval_steps_to_goal"] for row in last])),
        "il_alone": float(il) if il is not None and name in ("refined_mlp", "msvf_additive") else None,
        **timing,
        "run": str(run_dir),
        "curve": curve,
    }


def parse_run(spec: str) -> tuple[str, str, Path, str]:
    """ENV:CONFIG=DIR[@DEVICE], checked."""
    cell, sep, rest = spec.partition("=")
    run_dir, _, device = rest.partition("@")
    env, colon, name = cell.partition(":")
    if not sep or not colon or not run_dir or name not in CONFIGS:
        raise SystemExit(
            f"error: --runs {spec!r}: expected ENV:CONFIG=DIR[@DEVICE] with CONFIG one of {', '.join(CONFIGS)}"
        )
    return env, name, Path(run_dir), device


def _device_name(device: str) -> str:
    """'gpu:NVIDIA H100 80GB HBM3' -> 'H100'; the table names the card each cell ran on."""
    for card in ("H100", "H200", "A100", "L4"):
        if card in device:
            return card
    return device.split(":")[0] if device else "?"


def write_table(out: Path, rows: list[dict]) -> str:
    (out / "table.json").write_text(json.dumps(rows, indent=2))
    lines = [
        "| task | configuration | success (mean ± std) | steps to goal | env steps per seed | IL alone | wall clock "
        "| device | seed 002 LRot |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        il = "" if r["il_alone"] is None else f"{100 * r['il_alone']:.1f}%"
        ref = f"{SEED_LROT_MINUTES[r['config']]} min" if r["env"] == "lrot" else ""
        lines.append(
            f"| {r['env']} | {r['config']} | {100 * r['success_mean']:.1f}% ± {100 * r['success_std']:.1f} | "
            f"{r['steps_to_goal_mean']:.0f} ± {r['steps_to_goal_std']:.0f} | {r['env_steps'] / 1e6:.2f}M | "
            f"{il} | {r['wall_time_s'] / 60:.1f} min | {_device_name(r.get('device', ''))} | {ref} |"
        )
    text = "\n".join(lines) + "\n"
    (out / "table.md").write_text(text)
    return text


def plot(out: Path, rows: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = list(dict.fromkeys(r["env"] for r in rows))
    fig, axes = plt.subplots(1, len(tasks), figsize=(5 * len(tasks), 3.8), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        for r in (r for r in rows if r["env"] == task):
            x = np.asarray(r["curve"]["env_steps"]) / 1e6
            y = np.asarray(r["curve"]["success"])  # (evals, seeds)
            mean = y.mean(axis=1)
            half = 1.96 * y.std(axis=1, ddof=1) / np.sqrt(y.shape[1]) if y.shape[1] > 1 else 0 * mean
            ax.plot(x, 100 * mean, marker="o", ms=3, label=r["config"].replace("_", " "))
            ax.fill_between(x, 100 * np.clip(mean - half, 0, 1), 100 * np.clip(mean + half, 0, 1), alpha=0.2)
        ax.set(title=task, xlabel="env steps per seed (M)", ylabel="evaluation success (%)", ylim=(-3, 103))
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8, loc="lower right")
    fig.suptitle("Residual strategies: mean and 95% band over seeds")
    fig.tight_layout()
    fig.savefig(out / "curves.png", dpi=130)
    plt.close(fig)


def merge_tables(paths: tuple[str, ...], runs: tuple[str, ...] = ()) -> list[dict]:
    """The rows of several table.json files (each re-read from its run folder OUT/ENV/CONFIG where that is
    kept), then of train.py runs, in the grid's order (a later one wins a repeated cell)."""
    cells = {}
    for path in paths:
        table = Path(path) / "table.json"
        if not table.is_file():
            raise SystemExit(f"error: --merge {path}: no table.json there")
        for row in json.loads(table.read_text()):
            run_dir = Path(path) / row["env"] / row["config"]  # re-read from the run itself where it is kept
            if (run_dir / "metrics.jsonl").is_file():
                row = row_from_run(row["env"], row["config"], run_dir, row.get("device", ""))
            cells[(row["env"], row["config"])] = row
    for spec in runs:
        env, name, run_dir, device = parse_run(spec)
        cells[(env, name)] = row_from_run(env, name, run_dir, device)
    envs = list(dict.fromkeys(env for env, _ in cells))
    return [cells[(env, name)] for env in envs for name in CONFIGS if (env, name) in cells]


def main(args: Args) -> list[dict]:
    out = Path(args.out)
    if args.merge or args.runs:
        rows = merge_tables(args.merge, args.runs)
        out.mkdir(parents=True, exist_ok=True)
        print(write_table(out, rows), flush=True)
        plot(out, rows)
        return rows
    unknown = [c for c in args.configs if c not in CONFIGS]
    if unknown:
        raise SystemExit(f"error: unknown configuration(s) {unknown}; valid: {', '.join(CONFIGS)}")
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for env in args.envs:
        for name in args.configs:
            rows.append(run_config(args, env, name))
            print(write_table(out, rows), flush=True)
            plot(out, rows)
    return rows


if __name__ == "__main__":
    main(common.cli(Args))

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
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import tyro

import train
from rlfd import results as results_lib
from rlfd.config import TrainConfig, validate

# (name, base, strategy): seed 002's five configurations.
CONFIGS = {
    "refined_mlp": ("mlp", "refined"),
    "linear_additive": ("linear", "additive"),
    "linear_combined": ("linear", "combined"),
    "msvf_additive": ("msvf", "additive"),
    "msvf_combined": ("msvf", "combined"),
}
# Seed 002's LRot wall clock per configuration, minutes (its own hardware), for reference.
SEED_LROT_MINUTES = {"refined_mlp": 57, "linear_additive": 65, "linear_combined": 106, "msvf_additive": 484,
                     "msvf_combined": 779}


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
    out: str = "runs/strategies"


def run_config(args: Args, env: str, name: str) -> dict:
    base, strategy = CONFIGS[name]
    config = TrainConfig(env=env, base=base, strategy=strategy, seeds=args.seeds, num_envs=args.num_envs,
                         num_timesteps=args.num_timesteps, num_minibatches=args.num_minibatches,
                         num_evals=args.num_evals, eval_episodes=args.eval_episodes,
                         out=str(Path(args.out) / env / name))
    validate(config)
    r = train.run(config)
    rows = results_lib.read_jsonl(Path(config.out) / "metrics.jsonl")
    last = [row for row in rows if row["chunk"] == config.num_evals - 1]
    return {"env": env, "config": name, "success_mean": r["success_rate_mean"], "success_std": r["success_rate_std"],
            "per_seed": r["success_rate"],
            "steps_to_goal_mean": float(np.mean([row["eval_steps_to_goal"] for row in last])),
            "steps_to_goal_std": float(np.std([row["eval_steps_to_goal"] for row in last])),
            "il_alone": float(np.mean(r["base_success_rate"])) if name in ("refined_mlp", "msvf_additive") else None,
            "wall_time_s": r["wall_time_s"], "compile_time_s": r["compile_time_s"], "env_steps": r["env_steps"],
            "env_steps_per_s": r["env_steps_per_s"], "device": r["device"],
            "curve": {"env_steps": sorted({row["env_steps"] for row in rows}),
                      "success": [[row["eval_success"] for row in rows if row["chunk"] == c]
                                  for c in range(config.num_evals)]}}


def write_table(out: Path, rows: list[dict]) -> str:
    (out / "table.json").write_text(json.dumps(rows, indent=2))
    lines = ["| task | configuration | success (mean ± std) | steps to goal | IL alone | wall clock | seed 002 LRot |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        il = "" if r["il_alone"] is None else f"{100 * r['il_alone']:.1f}%"
        ref = f"{SEED_LROT_MINUTES[r['config']]} min" if r["env"] == "lrot" else ""
        lines.append(f"| {r['env']} | {r['config']} | {100 * r['success_mean']:.1f}% ± {100 * r['success_std']:.1f} | "
                     f"{r['steps_to_goal_mean']:.0f} ± {r['steps_to_goal_std']:.0f} | {il} | "
                     f"{r['wall_time_s'] / 60:.1f} min | {ref} |")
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


def merge_tables(paths: tuple[str, ...]) -> list[dict]:
    """The rows of several table.json files, in the grid's order (a later file wins a repeated cell)."""
    cells = {}
    for path in paths:
        table = Path(path) / "table.json"
        if not table.is_file():
            raise SystemExit(f"error: --merge {path}: no table.json there")
        for row in json.loads(table.read_text()):
            cells[(row["env"], row["config"])] = row
    envs = list(dict.fromkeys(env for env, _ in cells))
    return [cells[(env, name)] for env in envs for name in CONFIGS if (env, name) in cells]


def main(args: Args) -> list[dict]:
    out = Path(args.out)
    if args.merge:
        rows = merge_tables(args.merge)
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
    main(tyro.cli(Args))

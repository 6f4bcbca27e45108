"""rLfD's Table 4.5 on our env: the prior alone, translation residual, full-pose residual; N seeds each,
every seed in one vmap. Writes each run's outputs under --out, and table.json / table.md beside them.

    python benchmarks/learning.py --seeds 5 --num-envs 2048 --num-timesteps 5000000 --out runs/table45
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import common
import numpy as np

from rlfd.config import TrainConfig, resolve, validate
from rlfd.training import train

# rLfD Table 4.5 (real robot), the same task's column, for reference.
PAPER = {
    "peg_insertion": {"none": 0.526, "translation": 0.942, "full_pose": 0.979},
    "gear_insertion": {"none": 0.415, "translation": 0.500, "full_pose": 0.922},
    "rj45_insertion": {"none": 0.0, "translation": 0.572, "full_pose": 0.706},
}


@dataclasses.dataclass(frozen=True)
class Args:
    env: str = "peg_insertion"
    """One of the rLfD insertion tasks: peg_insertion, gear_insertion, rj45_insertion."""
    seeds: int = 5
    num_envs: int = 256
    num_timesteps: int = 700_000
    num_minibatches: int = 8
    num_evals: int = 7
    eval_episodes: int = 128
    corrections: tuple[str, ...] = ("translation", "full_pose")
    out: str = "runs/table45"


def write_table(out: Path, rows: list[dict], base_rates, env: str = "peg_insertion") -> str:
    """table.json and table.md from the rows so far (written after every row: a cut-off sweep keeps them)."""
    rows = [
        {
            "corrections": "none",
            "policy": "DMP alone",
            "success_mean": float(np.mean(base_rates)),
            "success_std": float(np.std(base_rates)),
            "per_seed": base_rates,
            "paper": PAPER[env]["none"],
        }
    ] + rows
    (out / "table.json").write_text(json.dumps(rows, indent=2))
    lines = [
        f"| corrections | policy | success (mean ± std over seeds) | per seed | rLfD real robot, {env} |",
        "|---|---|---|---|---|",
    ]
    for row in rows:
        per_seed = ", ".join(f"{100 * x:.1f}" for x in row["per_seed"])
        lines.append(
            f"| {row['corrections']} | {row['policy']} | {100 * row['success_mean']:.1f}% ± "
            f"{100 * row['success_std']:.1f} | {per_seed} | {100 * row['paper']:.1f}% |"
        )
    text = "\n".join(lines) + "\n"
    (out / "table.md").write_text(text)
    return text


def main(args: Args) -> None:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    base_rates = None
    for corrections in args.corrections:
        config = TrainConfig(
            env=args.env,
            corrections=corrections,
            seeds=args.seeds,
            num_envs=args.num_envs,
            num_timesteps=args.num_timesteps,
            num_minibatches=args.num_minibatches,
            num_evals=args.num_evals,
            eval_episodes=args.eval_episodes,
            out=str(out / corrections),
        )
        validate(config)
        r = train(resolve(config))
        base_rates = r["base_success_rate"]
        rows.append(
            {
                "corrections": corrections,
                "policy": "PPO",
                "success_mean": r["success_rate_mean"],
                "success_std": r["success_rate_std"],
                "per_seed": r["success_rate"],
                "wall_time_s": r["wall_time_s"],
                "compile_time_s": r["compile_time_s"],
                "env_steps_per_seed": r["env_steps"],
                "env_steps_per_s": r["env_steps_per_s"],
                "device": r["device"],
                "paper": PAPER[args.env][corrections],
            }
        )
        print(write_table(out, rows, base_rates, args.env), flush=True)


if __name__ == "__main__":
    main(common.cli(Args))

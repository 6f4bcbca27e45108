"""Seed 000's HinDRL comparison (its Table 1) on our goal-conditioned tasks: SAC alone, the demonstrations
replayed and cloned on DDPG (dpgfd, the seed's DPGfD) and on SAC (sacfd), HER (final), HER (future) and
HinDRL (goals from the demonstrations, which it replays and clones too), N seeds each in one vmap, per task.

    python -u benchmarks/hindrl.py --envs reach_waypoints bring_near bring_near_orient --seeds 5 --num-envs 128 \
        --grad-updates-per-step 16 --num-timesteps 1000000 --out runs/hindrl

Off-policy learning is bound by gradient steps, not env steps: a run takes `num_timesteps / num_envs x
grad_updates_per_step` of them per seed, so a wide batch needs more per step (512 envs at 2 per step,
4,000 gradient steps in 1M env steps, learnt nothing on reach_waypoints; 128 at 16, 77,000 in 614K, did).

Writes every run's outputs under OUT/ENV/METHOD/, then OUT/table.json, OUT/table.md (success, mean ± std
over seeds and its standard error, episodes to 90% success, wall clock, device) and OUT/curves.png
(evaluation success against env steps and against episodes, mean and a 95% band over seeds), rewritten
after every run so a cut-off sweep keeps what it has.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import common
import numpy as np

import envs
from envs.goal_task import GoalTask
from rlfd import results as results_lib
from rlfd.config import TrainConfig, resolve, validate
from rlfd.training import train

# method -> its TrainConfig fields (--algo sac unless it says). dpgfd keeps the demonstrations in the replay
# with a cloning term on DDPG (the seed's baseline), sacfd the same on SAC; HinDRL is demonstration-driven
# too, with its goals from them.
DEMOS = {"demo_ratio": 0.25, "bc_weight": 1.0}
METHODS = {
    "sac": {"relabel": "none"},
    "dpgfd": {"algo": "dpgfd", "relabel": "none", **DEMOS},
    "sacfd": {"relabel": "none", **DEMOS},
    "her_final": {"relabel": "final"},
    "her_future": {"relabel": "future"},
    "hindrl": {"relabel": "hindrl", **DEMOS},
}
# Seed 000's Table 1, success % (mean over its seeds); our tasks' names.
SEED_TABLE = {
    "reach_waypoints": {"dpgfd": 88.62, "her_final": 84.92, "her_future": 86.92, "hindrl": 92.61},
    "bring_near": {"hindrl": 98.79},
    "bring_near_orient": {"hindrl": 90.77},
}


@dataclasses.dataclass(frozen=True)
class Args:
    envs: tuple[str, ...] = ("reach_waypoints",)
    """Which of the goal-conditioned tasks: reach_waypoints, bring_near, bring_near_orient."""
    methods: tuple[str, ...] = tuple(METHODS)
    """Which of: sac, dpgfd, sacfd, her_final, her_future, hindrl."""
    seeds: int = 5
    num_envs: int = 128
    unroll_length: int = 0
    """Env steps per update (0: the episode length: each stored row a whole episode)."""
    num_timesteps: int = 1_000_000
    grad_updates_per_step: int = 16
    batch_size: int = 256
    replay_size: int = 1_000_000
    num_evals: int = 10
    eval_episodes: int = 128
    num_demos: int = 10
    """Demonstrations HinDRL draws its goals from."""
    threshold: float = 0.9
    """Success that counts as learnt, for the episodes-to-success column."""
    out: str = "runs/hindrl"


def run_method(args: Args, env: str, method: str) -> dict:
    config = TrainConfig(
        env=env,
        **{"algo": "sac", **METHODS[method]},
        seeds=args.seeds,
        num_envs=args.num_envs,
        unroll_length=args.unroll_length,
        num_timesteps=args.num_timesteps,
        grad_updates_per_step=args.grad_updates_per_step,
        batch_size=args.batch_size,
        replay_size=args.replay_size,
        num_evals=args.num_evals,
        eval_episodes=args.eval_episodes,
        num_demos=args.num_demos,
        out=str(Path(args.out) / env / method),
    )
    validate(config)
    resolved = resolve(config)
    train(resolved)
    return row_from_run(env, method, Path(config.out), args.threshold)


def row_from_run(env: str, method: str, run_dir: Path, threshold: float) -> dict:
    """One cell: the last evaluation's success per seed, the curve over the evaluations, and the episodes
    (per seed: env steps / episode length, episodes never end early on these tasks) to `threshold`."""
    r = json.loads((run_dir / "results.json").read_text())
    rows = results_lib.read_jsonl(run_dir / "metrics.jsonl")
    chunks = sorted({row["chunk"] for row in rows})
    steps = [next(row["env_steps"] for row in rows if row["chunk"] == c) for c in chunks]
    success = [[row["eval_success"] for row in rows if row["chunk"] == c] for c in chunks]
    episode_length = r["config"]["episode_length"]
    mean = np.mean(success, axis=1)
    reached = np.flatnonzero(mean >= threshold)
    episodes_to = None if not len(reached) else steps[reached[0]] // episode_length
    final = np.asarray(r["success_rate"])
    return {
        "env": env,
        "method": method,
        "success_mean": float(final.mean()),
        "success_std": float(final.std()),
        # Of the mean over seeds: the seeds' spread, which holds each seed's episode noise too.
        "success_se": float(final.std(ddof=1) / np.sqrt(len(final))) if len(final) > 1 else None,
        "per_seed": final.tolist(),
        "episodes_to_threshold": episodes_to,
        "threshold": threshold,
        "env_steps": r["env_steps"],
        "wall_time_s": r["wall_time_s"],
        "compile_time_s": r["compile_time_s"],
        "env_steps_per_s": r["env_steps_per_s"],
        "device": r["device"],
        "curve": {"env_steps": steps, "episodes": [s // episode_length for s in steps], "success": success},
        "run": str(run_dir),
    }


def write_table(out: Path, rows: list[dict]) -> str:
    (out / "table.json").write_text(json.dumps(rows, indent=2))
    lines = [
        "| task | method | success, mean ± std (SE) | per seed | episodes to 90% | env steps per seed | wall clock "
        "| device | the seed's success |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        se = "" if r["success_se"] is None else f" ({100 * r['success_se']:.1f})"
        per_seed = ", ".join(f"{100 * x:.0f}" for x in r["per_seed"])
        to = "not reached" if r["episodes_to_threshold"] is None else f"{r['episodes_to_threshold']:,}"
        seed = SEED_TABLE.get(r["env"], {}).get(r["method"])
        lines.append(
            f"| {r['env']} | {r['method']} | {100 * r['success_mean']:.1f}% ± {100 * r['success_std']:.1f}{se} "
            f"| {per_seed} | {to} | {r['env_steps'] / 1e6:.2f}M | {r['wall_time_s'] / 60:.1f} min | {r['device']} "
            f"| {'' if seed is None else f'{seed:.1f}%'} |"
        )
    text = "\n".join(lines) + "\n"
    (out / "table.md").write_text(text)
    return text


def plot(out: Path, rows: list[dict]) -> None:
    plt = common.pyplot()
    tasks = list(dict.fromkeys(r["env"] for r in rows))
    fig, axes = plt.subplots(len(tasks), 2, figsize=(10, 3.8 * len(tasks)), squeeze=False)
    for (ax_steps, ax_episodes), task in zip(axes, tasks):
        for r in (r for r in rows if r["env"] == task):
            y = np.asarray(r["curve"]["success"])  # (evals, seeds)
            mean = y.mean(axis=1)
            half = 1.96 * y.std(axis=1, ddof=1) / np.sqrt(y.shape[1]) if y.shape[1] > 1 else 0 * mean
            for ax, x in ((ax_steps, np.asarray(r["curve"]["env_steps"]) / 1e6), (ax_episodes, r["curve"]["episodes"])):
                ax.plot(x, 100 * mean, marker="o", ms=3, label=r["method"].replace("_", " "))
                ax.fill_between(x, 100 * np.clip(mean - half, 0, 1), 100 * np.clip(mean + half, 0, 1), alpha=0.2)
        ax_steps.set(title=task, xlabel="env steps per seed (M)", ylabel="evaluation success (%)", ylim=(-3, 103))
        ax_episodes.set(title=task, xlabel="episodes per seed", ylim=(-3, 103))
        for ax in (ax_steps, ax_episodes):
            ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8, loc="lower right")
    fig.suptitle("Hindsight relabelling: mean and 95% band over seeds")
    fig.tight_layout()
    fig.savefig(out / "curves.png", dpi=130)
    plt.close(fig)


def main(args: Args) -> list[dict]:
    unknown = [m for m in args.methods if m not in METHODS]
    if unknown:
        raise SystemExit(f"error: unknown method(s) {unknown}; valid: {', '.join(METHODS)}")
    goal_tasks = [n for n in envs.names() if issubclass(envs.task_class(n), GoalTask)]
    bad = [e for e in args.envs if e not in goal_tasks]
    if bad:
        raise SystemExit(f"error: --envs {', '.join(bad)}: not goal-conditioned; valid: {', '.join(goal_tasks)}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for env in args.envs:
        for method in args.methods:
            rows.append(run_method(args, env, method))
            print(write_table(out, rows), flush=True)
            plot(out, rows)
    return rows


if __name__ == "__main__":
    main(common.cli(Args))

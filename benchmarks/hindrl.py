"""Seed 000's HinDRL comparison (its Table 1, and its table over demonstration counts) on our
goal-conditioned tasks: behaviour cloning alone (bc), SAC alone, the demonstrations replayed and cloned on
DDPG (dpgfd, the seed's DPGfD) and on SAC (sacfd), HER (final), HER (future) and HinDRL (goals from the
demonstrations, which it replays and clones too), N seeds each in one vmap, per task.

    python -u benchmarks/hindrl.py --envs reach_waypoints bring_near bring_near_orient bimanual_insertion \
        --seeds 5 --num-envs 128 --grad-updates-per-step 16 --num-timesteps 1000000 --out runs/hindrl
    python -u benchmarks/hindrl.py --envs bimanual_insertion --num-demos 55 10 5 1 --out runs/hindrl_demos

Off-policy learning is bound by gradient steps, not env steps: a run takes `num_timesteps / num_envs x
grad_updates_per_step` of them per seed, so a wide batch needs more per step (512 envs at 2 per step,
4,000 gradient steps in 1M env steps, learnt nothing on reach_waypoints; 128 at 16, 77,000 in 614K, did).

With several `--num-demos`, the methods that use demonstrations (bc, dpgfd, sacfd, hindrl) run once per
count and the rest once. bc fits the goal-conditioned MLP to every step of the same demonstrations the
other methods get (rlfd.priors.bc.fit_goal_policy), one fit per seed, and is evaluated on the same number
of fresh episodes per seed.

Writes every run's outputs under OUT/ENV/METHOD/ (OUT/ENV/METHOD/demos_N/ with several counts), then
OUT/table.json, OUT/table.md (success, mean ± std over seeds and its standard error, episodes to 90%
success, wall clock, device) and OUT/curves.png (evaluation success against env steps and against
episodes, mean and a 95% band over seeds; bc, which takes no env steps, a dashed line), rewritten after
every run so a cut-off sweep keeps what it has.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import common
import jax
import numpy as np

import envs
from envs.goal_task import GoalTask
from rlfd import evaluation, experiment
from rlfd import results as results_lib
from rlfd.config import TrainConfig, resolve, validate
from rlfd.priors import bc
from rlfd.training import train

# method -> its TrainConfig fields (--algo sac unless it says). dpgfd keeps the demonstrations in the replay
# with a cloning term on DDPG (the seed's baseline), sacfd the same on SAC; HinDRL is demonstration-driven
# too, with its goals from them.
DEMOS = {"demo_ratio": 0.25, "bc_weight": 1.0}
METHODS = {
    "bc": {},  # no learner: the cloned MLP alone (run_bc)
    "sac": {"relabel": "none"},
    "dpgfd": {"algo": "dpgfd", "relabel": "none", **DEMOS},
    "sacfd": {"relabel": "none", **DEMOS},
    "her_final": {"relabel": "final"},
    "her_future": {"relabel": "future"},
    "hindrl": {"relabel": "hindrl", **DEMOS},
}
DEMO_METHODS = ("bc", "dpgfd", "sacfd", "hindrl")  # the methods a demonstration count changes
# Seed 000's Table 1, success % (mean over its seeds); our tasks' names. Its bimanual row is its 55-demo row.
SEED_TABLE = {
    "reach_waypoints": {"bc": 82.05, "dpgfd": 88.62, "her_final": 84.92, "her_future": 86.92, "hindrl": 92.61},
    "bring_near": {"bc": 88.90, "dpgfd": 99.74, "her_final": 32.03, "her_future": 97.75, "hindrl": 98.79},
    "bring_near_orient": {"bc": 57.89, "dpgfd": 83.52, "her_final": 8.33, "her_future": 23.28, "hindrl": 90.77},
    "bimanual_insertion": {"bc": 16.06, "dpgfd": 4.28, "her_final": 3.38, "her_future": 18.39, "hindrl": 78.92},
}
# Its table over demonstration counts on bimanual insertion: count -> method -> success %.
SEED_DEMO_TABLE = {
    55: {"bc": 16.06, "dpgfd": 4.28, "her_future": 18.39, "hindrl": 78.92},
    10: {"bc": 2.94, "dpgfd": 0.0, "her_future": 0.0, "hindrl": 32.05},
    5: {"bc": 0.52, "dpgfd": 0.0, "her_future": 0.0, "hindrl": 17.78},
    1: {"bc": 0.13, "dpgfd": 0.0, "her_future": 0.0, "hindrl": 12.58},
}


@dataclasses.dataclass(frozen=True)
class Args:
    envs: tuple[str, ...] = ("reach_waypoints",)
    """Which of the goal-conditioned tasks: reach_waypoints, bring_near, bring_near_orient, bimanual_insertion."""
    methods: tuple[str, ...] = tuple(METHODS)
    """Which of: bc, sac, dpgfd, sacfd, her_final, her_future, hindrl."""
    seeds: int = 5
    num_envs: int = 128
    unroll_length: int = 0
    """Env steps per update (0: the episode length: each stored row a whole episode)."""
    num_timesteps: int = 1_000_000
    grad_updates_per_step: int = 16
    batch_size: int = 256
    replay_size: int = 1_000_000
    n_step: int = 1
    """Steps of the learners' replayed returns (TrainConfig.n_step; the seed's DPGfD uses n-step returns)."""
    num_evals: int = 10
    eval_episodes: int = 128
    num_demos: tuple[int, ...] = (10,)
    """Expert demonstrations the demonstration methods get (several: one run of each per count; the
    seed's count table is 55 10 5 1)."""
    bc_epochs: int = 100
    """Behaviour-cloning epochs over the demonstrations (bc)."""
    threshold: float = 0.9
    """Success that counts as learnt, for the episodes-to-success column."""
    out: str = "runs/hindrl"


def run_method(args: Args, env: str, method: str, num_demos: int, out: Path) -> dict:
    if method == "bc":
        return run_bc(args, env, num_demos, out)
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
        n_step=args.n_step,
        num_evals=args.num_evals,
        eval_episodes=args.eval_episodes,
        num_demos=num_demos,
        out=str(out),
    )
    validate(config)
    resolved = resolve(config)
    train(resolved)
    return {
        **row_from_run(env, method, out, args.threshold),
        "num_demos": num_demos if method in DEMO_METHODS else None,
    }


def run_bc(args: Args, env: str, num_demos: int, out: Path) -> dict:
    """The BC cell: per seed, the goal-conditioned MLP cloned from the run's demonstrations (the same
    expert episodes every method gets, rlfd.experiment.DEMO_KEY) and evaluated on `eval_episodes` fresh
    episodes of its own; writes OUT/results.json and returns the table row."""
    config = TrainConfig(
        env=env, algo="sac", relabel="hindrl", seeds=args.seeds, eval_episodes=args.eval_episodes, num_demos=num_demos
    )
    validate(config)
    resolved = resolve(config)
    t0 = time.perf_counter()
    built = experiment.build(resolved)
    task, length = built.env, resolved.episode_length
    if getattr(task.config, "discrete", False):
        raise SystemExit(f"error: bc clones continuous actions; {env} is configured with discrete ones")
    demos = jax.device_get(built.demonstrations)
    limit = np.ones(demos["action"].shape[-1], np.float32)
    success, reports, evaluate = [], [], None
    for seed in range(resolved.seed, resolved.seed + resolved.seeds):
        k_fit, k_eval = jax.random.split(jax.random.PRNGKey(seed))
        networks, normalizer, params, report = bc.fit_goal_policy(demos, k_fit, epochs=args.bc_epochs)
        if evaluate is None:  # one program for every seed: the parameters are its arguments
            evaluate = jax.jit(
                lambda n, p, keys, networks=networks: evaluation.evaluate(
                    task, bc.mlp_act(networks, n, p, limit), keys, length
                )["success"]
            )
        success.append(float(evaluate(normalizer, params, jax.random.split(k_eval, args.eval_episodes))))
        ends = (("first", 0), ("final", -1))
        losses = {f"{w}_{k}": report[k][i] for k in ("train_loss", "val_loss") for w, i in ends}
        reports.append({k: v for k, v in report.items() if not k.endswith("_loss")} | losses)
    device = jax.devices()[0]
    record = {
        "config": {**dataclasses.asdict(resolved), "episode_length": length},
        "method": "bc",
        "success_rate": success,
        "seeds": list(range(resolved.seed, resolved.seed + resolved.seeds)),
        "demo_successes": built.prior_record.get("demo_successes"),
        "fits": reports,
        "env_steps": 0,
        "wall_time_s": time.perf_counter() - t0,
        "device": f"{device.platform}:{device.device_kind}",
    }
    out.mkdir(parents=True, exist_ok=True)
    common.write_json(out, "results", record)
    final = np.asarray(success)
    return {
        "env": env,
        "method": "bc",
        "num_demos": num_demos,
        "success_mean": float(final.mean()),
        "success_std": float(final.std()),
        "success_se": float(final.std(ddof=1) / np.sqrt(len(final))) if len(final) > 1 else None,
        "per_seed": final.tolist(),
        "episodes_to_threshold": 0 if final.mean() >= args.threshold else None,
        "threshold": args.threshold,
        "env_steps": 0,
        "wall_time_s": record["wall_time_s"],
        "compile_time_s": None,
        "env_steps_per_s": None,
        "device": record["device"],
        "curve": {"env_steps": [0], "episodes": [0], "success": [final.tolist()]},
        "run": str(out),
    }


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
        "n_step": r["config"].get("n_step", 1),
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


def seed_success(row: dict) -> float | None:
    """The seed's success % for a row's task, method and (bimanual insertion) demonstration count."""
    if row["env"] == "bimanual_insertion" and row.get("num_demos") in SEED_DEMO_TABLE:
        return SEED_DEMO_TABLE[row["num_demos"]].get(row["method"])
    return SEED_TABLE.get(row["env"], {}).get(row["method"])


def write_table(out: Path, rows: list[dict]) -> str:
    (out / "table.json").write_text(json.dumps(rows, indent=2))
    lines = [
        "| task | method | demos | success, mean ± std (SE) | per seed | episodes to 90% | env steps per seed "
        "| wall clock | device | the seed's success |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        se = "" if r["success_se"] is None else f" ({100 * r['success_se']:.1f})"
        per_seed = ", ".join(f"{100 * x:.0f}" for x in r["per_seed"])
        to = "not reached" if r["episodes_to_threshold"] is None else f"{r['episodes_to_threshold']:,}"
        seed = seed_success(r)
        demos = "" if r.get("num_demos") is None else str(r["num_demos"])
        n_step = f" (n-step {r['n_step']})" if r.get("n_step", 1) > 1 else ""
        success = f"{100 * r['success_mean']:.1f}% ± {100 * r['success_std']:.1f}{se}"
        lines.append(
            f"| {r['env']} | {r['method']}{n_step} | {demos} | {success} "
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
            label = r["method"].replace("_", " ") + ("" if r.get("num_demos") is None else f", {r['num_demos']} demos")
            y = np.asarray(r["curve"]["success"])  # (evals, seeds)
            mean = y.mean(axis=1)
            if r["method"] == "bc":  # no env steps: the cloned policy's level across the plot
                for ax in (ax_steps, ax_episodes):
                    ax.axhline(100 * mean[0], ls="--", lw=1.2, color="0.3", label=label if ax is ax_steps else None)
                continue
            half = 1.96 * y.std(axis=1, ddof=1) / np.sqrt(y.shape[1]) if y.shape[1] > 1 else 0 * mean
            for ax, x in ((ax_steps, np.asarray(r["curve"]["env_steps"]) / 1e6), (ax_episodes, r["curve"]["episodes"])):
                ax.plot(x, 100 * mean, marker="o", ms=3, label=label)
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
    if not args.num_demos or min(args.num_demos) < 1:
        raise SystemExit(f"error: --num-demos {' '.join(map(str, args.num_demos))}: give one or more counts >= 1")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for env in args.envs:
        for method in args.methods:
            counts = args.num_demos if method in DEMO_METHODS else args.num_demos[:1]
            for n in counts:
                run_dir = out / env / method / (f"demos_{n}" if len(args.num_demos) > 1 else "")
                rows.append(run_method(args, env, method, n, run_dir))
                print(write_table(out, rows), flush=True)
                plot(out, rows)
    return rows


if __name__ == "__main__":
    main(common.cli(Args))

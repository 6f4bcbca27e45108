"""Seed 000's Table 4.7 (peg's full-pose residual moved to gear and RJ-45) and the robustness table.

    python -u benchmarks/rlfd_transfer.py --table 4.7 --source runs/peg --out runs/table_4_7
    python -u benchmarks/rlfd_transfer.py --table robustness --policies narrow=runs/peg --out runs/robustness

`--table 4.7`, on each of `--targets`, the rows of the document's Table 4.7:

- π_targ (full training): a full-pose residual trained on the target itself, read from `--targ-results
  ENV=RUN` (a run directory or its results.json; default: the H100 records of docs/performance.md §2.3);
- π_src (zero-shot): the source policy (`--source`, peg's exported policy) on the target over the target's
  own prior, unchanged (`train.py eval --checkpoint SRC --env TARGET`);
- π_targ (3-shot): PPO from a zero residual on the target, `--few-shot-episodes` episodes per seed;
- π_src→targ (3-shot): the same PPO started from the source policy (`--init-from SRC`).

The few-shot rows train `--seeds` seeds in one vmap on `--few-shot-envs` envs whose whole episodes form
each update's batch, and are measured on the runs' own deterministic evaluation episodes (`--eval-episodes`
per seed, held out from training); the zero-shot row on `--eval-episodes` fresh episodes of `--eval-seed`.

`--table robustness`: every policy of `--policies NAME=RUN` (any insertion task; its task is the run's)
evaluated on `--eval-episodes` fresh episodes under each of `--shifts`, world changes relative to the task's
defaults (`SHIFTS`): the camera-like estimate of the hole off by 1.5x and 2x as much (its xy radius and yaw
range), the hole's placement spread 2x as wide, and both at 2x. Each shift's conditions are the task's
defaults plus the shift alone, whatever the policy was trained under (a randomised policy is measured on the
same worlds as a narrow one); the prior alone on the same episodes beside it.

Both write OUT/table.json, OUT/table.md and OUT/table.png, rewritten after every row.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Literal

import common
import numpy as np

import envs
from rlfd.config import ConfigError, EvalConfig, TrainConfig, resolve, validate
from rlfd.results import standard_error

ROOT = Path(__file__).resolve().parent
# π_targ fully trained: the full-pose residual PPO runs of docs/performance.md §2.3 (5 seeds, 5.12M env steps).
H100_RUNS = {env: ROOT / "results" / "h100" / "insertion" / env for env in ("gear_insertion", "rj45_insertion")}
# The document's real-robot Table 4.7: success per task and row (its full rows 500 episodes, 3-shot 60).
SEED_4_7 = {
    "gear_insertion": {"full": "92.2%", "zero_shot": "85.4%", "scratch": "70.3%", "fine_tune": "92.0%"},
    "rj45_insertion": {"full": "70.6%", "zero_shot": "54.5%", "scratch": "59.1%", "fine_tune": "70.6%"},
}
LABELS_4_7 = {
    "full": "π_targ (full training)",
    "zero_shot": "π_src (zero-shot)",
    "scratch": "π_targ (3-shot)",
    "fine_tune": "π_src→targ (3-shot)",
}
# World changes, as factors on the task's default config fields.
SHIFTS = {
    "nominal": {},
    "estimate_x1.5": {"estimate_xy_error": 1.5, "estimate_yaw_error": 1.5},
    "estimate_x2": {"estimate_xy_error": 2.0, "estimate_yaw_error": 2.0},
    "hole_range_x2": {"hole_xy_range": 2.0},
    "both_x2": {"estimate_xy_error": 2.0, "estimate_yaw_error": 2.0, "hole_xy_range": 2.0},
}


@dataclasses.dataclass
class Args:
    table: Literal["4.7", "robustness"] = "4.7"
    """Which table: 4.7 (transfer from peg) or robustness (policies under world changes)."""
    source: str = ""
    """4.7: the source run (peg's full-pose residual, a run directory or its policy/)."""
    targets: tuple[str, ...] = ("gear_insertion", "rj45_insertion")
    """4.7: tasks the source policy moves to."""
    rows: tuple[str, ...] = ("full", "zero_shot", "scratch", "fine_tune")
    """4.7: rows to run: full, zero_shot, scratch, fine_tune."""
    targ_results: tuple[str, ...] = ()
    """4.7: ENV=RUN for the fully trained π_targ (default: the H100 records of docs/performance.md §2.3)."""
    few_shot_episodes: int = 60
    """4.7: training episodes per seed of the 3-shot rows (the document's 60)."""
    few_shot_envs: int = 4
    """4.7: parallel envs of the 3-shot rows; each update is their whole episodes."""
    seeds: int = 5
    """4.7: seeds of each 3-shot row, in one vmap."""
    policies: tuple[str, ...] = ()
    """robustness: NAME=RUN, the policies measured (e.g. narrow=runs/peg randomised=runs/peg_dr)."""
    shifts: tuple[str, ...] = tuple(SHIFTS)
    """robustness: the world changes (SHIFTS' names)."""
    eval_episodes: int = 256
    """Held-out deterministic episodes per policy (and per seed of a trained row)."""
    eval_seed: int = 1000
    """Seed of the fresh evaluation episodes (zero-shot and robustness rows)."""
    out: str = "runs/table_4_7"


def named_paths(items: tuple[str, ...], flag: str) -> dict[str, Path]:
    named = {}
    for item in items:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            raise SystemExit(f"error: {flag} {item!r}: expected NAME=PATH")
        named[name] = Path(path)
    return named


def _results(path: Path) -> dict:
    path = path / "results.json" if path.is_dir() else path
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise SystemExit(f"error: {path}: not a readable results.json ({type(e).__name__})") from None


def _over_seeds(success, base, episodes: int) -> dict:
    s, b = np.asarray(success, float).reshape(-1), np.asarray(base, float).reshape(-1)
    std = float(s.std(ddof=1)) if s.size > 1 else 0.0
    # The SE of the mean: over seeds where there are several, else the binomial SE of one policy's episodes.
    se = std / np.sqrt(s.size) if s.size > 1 else standard_error(float(s.mean()), episodes)
    return {
        "success_per_seed": s.tolist(),
        "success_mean": float(s.mean()),
        "success_std": std,
        "success_se": float(se),
        "prior_mean": float(b.mean()),
        "eval_episodes_per_seed": episodes,
    }


def evaluate_policy(run: Path, env: str, env_config: tuple[str, ...], episodes: int, seed: int, out: Path) -> dict:
    """`train.py eval --checkpoint RUN --env ENV --env-config ...`: the policy on ENV's defaults plus
    `env_config`, over its own prior, and the prior alone, on the same fresh episodes."""
    from rlfd.policy import evaluate_exported

    t0 = time.perf_counter()
    config = EvalConfig(checkpoint=str(run), env=env, env_config=env_config, episodes=episodes, seed=seed, out=str(out))
    record = evaluate_exported(config)
    record["wall_s"] = time.perf_counter() - t0
    return record


def few_shot(args: Args, env: str, init_from: str, out: Path) -> dict:
    """PPO on `env` for `few_shot_episodes` episodes per seed, from a zero residual or from `init_from`."""
    from rlfd.training import train

    length = resolve(TrainConfig(env=env)).episode_length
    config = TrainConfig(
        env=env,
        init_from=init_from,
        seeds=args.seeds,
        num_envs=args.few_shot_envs,
        unroll_length=length,  # each update: every env's whole episode
        num_minibatches=math.gcd(2, args.few_shot_envs),  # minibatches must divide the envs
        num_timesteps=args.few_shot_episodes * length,
        num_evals=1,
        eval_episodes=args.eval_episodes,
        out=str(out),
    )
    try:
        validate(config)
    except ConfigError as e:
        raise SystemExit(f"error: the 3-shot run on {env}: {e}") from None
    t0 = time.perf_counter()
    train(resolve(config), progress=False)
    wall = time.perf_counter() - t0
    record = _results(out)
    row = _over_seeds(record["success_rate"], record["base_success_rate"], record["eval_episodes"])
    return {**row, "episodes_per_seed": int(record["env_steps"]) // length, "wall_s": wall, "run": str(out)}


def check(args: Args) -> None:
    """Exits (status 2) naming the first bad argument, before anything is written."""
    if args.eval_episodes < 1 or args.seeds < 1 or args.few_shot_episodes < 1 or args.few_shot_envs < 1:
        raise SystemExit("error: --eval-episodes, --seeds, --few-shot-episodes and --few-shot-envs must be >= 1")
    if args.table == "4.7":
        if not args.source or not Path(args.source).exists():
            raise SystemExit(f"error: --source {args.source!r}: a run directory is needed (peg's: `python train.py`)")
        unknown = [r for r in args.rows if r not in LABELS_4_7]
        if unknown:
            raise SystemExit(f"error: --rows {' '.join(unknown)}: valid: {', '.join(LABELS_4_7)}")
        bad = [t for t in args.targets if t not in envs.names()]
        if bad:
            raise SystemExit(f"error: --targets {' '.join(bad)}: valid: {', '.join(envs.names())}")
        named_paths(args.targ_results, "--targ-results")
    else:
        policies = named_paths(args.policies, "--policies")
        if not policies:
            raise SystemExit("error: --table robustness needs --policies NAME=RUN ...")
        missing = [f"{n}={p}" for n, p in policies.items() if not (p / "results.json").exists()]
        if missing:
            raise SystemExit(f"error: --policies {' '.join(missing)}: not a run directory (no results.json)")
        bad = [s for s in args.shifts if s not in SHIFTS]
        if bad:
            raise SystemExit(f"error: --shifts {' '.join(bad)}: valid: {', '.join(SHIFTS)}")


def table_4_7(args: Args, out: Path, machine: dict) -> list[dict]:
    full_runs = {**H100_RUNS, **named_paths(args.targ_results, "--targ-results")}
    rows: list[dict] = []
    for target in args.targets:
        for kind in args.rows:
            if kind == "full":
                if target not in full_runs:
                    continue
                record = _results(full_runs[target])
                row = _over_seeds(record["success_rate"], record["base_success_rate"], record["eval_episodes"])
                length = record["config"]["episode_length"]
                row.update(episodes_per_seed=int(record["env_steps"]) // length, run=str(full_runs[target]))
                row["device"] = record.get("device", "")
            elif kind == "zero_shot":
                record = evaluate_policy(
                    Path(args.source), target, (), args.eval_episodes, args.eval_seed, out / f"zero_shot_{target}.json"
                )
                row = _over_seeds([record["success_rate"]], [record["base_success_rate"]], record["episodes"])
                row.update(episodes_per_seed=0, wall_s=record["wall_s"], metrics=record["metrics"])
            else:
                init = str(args.source) if kind == "fine_tune" else ""
                row = few_shot(args, target, init, out / f"{kind}_{target}")
            rows.append({"target": target, "row": kind, **row})
            write_4_7(args, out, rows, machine)
    return rows


def write_4_7(args: Args, out: Path, rows: list[dict], machine: dict) -> None:
    record = {"table": "4.7", "machine": machine, "args": dataclasses.asdict(args), "rows": rows}
    common.write_json(out, "table", record)
    lines = [
        "# Table 4.7: peg's full-pose residual moved to other tasks",
        "",
        common.machine_line(machine) + "; "
        f"source {args.source}; success mean ± std over seeds (SE), held-out episodes; the prior alone beside it. "
        "The document's numbers are a real robot's; ours are simulated.",
        "",
        "| task | row | success | per seed, % | prior alone | episodes per seed | wall (s) | the document's (real) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        seed = SEED_4_7.get(r["target"], {}).get(r["row"], "")
        per_seed = ", ".join(f"{100 * s:.0f}" for s in r["success_per_seed"])
        spread = f" ± {100 * r['success_std']:.1f}" if len(r["success_per_seed"]) > 1 else ""  # one policy: SE alone
        wall = f"{r['wall_s']:.0f}" if r.get("wall_s") is not None else "—"
        lines.append(
            f"| {r['target']} | {LABELS_4_7[r['row']]} | {100 * r['success_mean']:.1f}%{spread} "
            f"({100 * r['success_se']:.1f}) | {per_seed} | {100 * r['prior_mean']:.1f}% "
            f"| {r['episodes_per_seed'] or '—'} | {wall} | {seed} |"
        )
    (out / "table.md").write_text("\n".join(lines) + "\n")
    plt = common.pyplot()
    targets = list(dict.fromkeys(r["target"] for r in rows))
    fig, ax = plt.subplots(figsize=(1.6 + 2.4 * len(targets), 3.6))
    kinds = [k for k in LABELS_4_7 if any(r["row"] == k for r in rows)]
    width = 0.8 / max(len(kinds), 1)
    for i, kind in enumerate(kinds):
        xs, ys, es = [], [], []
        for j, target in enumerate(targets):
            for r in rows:
                if r["target"] == target and r["row"] == kind:
                    xs.append(j + i * width)
                    ys.append(100 * r["success_mean"])
                    es.append(100 * r["success_std"])
        ax.bar(xs, ys, width, yerr=es, capsize=3, label=LABELS_4_7[kind])
    for j, target in enumerate(targets):
        prior = [r["prior_mean"] for r in rows if r["target"] == target]
        ax.hlines(100 * np.mean(prior), j - width / 2, j + 0.8 - width / 2, colors="k", linestyles="--", lw=1)
    ax.set_xticks([j + 0.4 - width / 2 for j in range(len(targets))], targets)
    ax.set(ylabel="success (%)", ylim=(0, 105), title="transfer from peg (dashed: the target's prior alone)")
    ax.legend(fontsize=7)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "table.png", dpi=130)
    plt.close(fig)


def shifted_config(env: str, shift: str) -> tuple[str, ...]:
    """The env-config overrides of `shift` for `env`: its default values times the shift's factors."""
    defaults = envs.make(env).config
    return tuple(f"{name}={getattr(defaults, name) * factor:.6g}" for name, factor in SHIFTS[shift].items())


def robustness(args: Args, out: Path, machine: dict) -> list[dict]:
    rows: list[dict] = []
    for name, run in named_paths(args.policies, "--policies").items():
        config = _results(run)["config"]
        env = config["env"]
        for shift in args.shifts:
            overrides = shifted_config(env, shift)
            record = evaluate_policy(
                run, env, overrides, args.eval_episodes, args.eval_seed, out / f"{name}_{shift}.json"
            )
            rows.append(
                {
                    "policy": name,
                    "run": str(run),
                    "env": env,
                    "trained_with": list(config.get("env_config", [])),
                    "shift": shift,
                    "env_config": list(overrides),
                    "success": record["success_rate"],
                    "success_se": record["success_rate_se"],
                    "prior": record["base_success_rate"],
                    "episodes": record["episodes"],
                    "peak_contact_force": record["metrics"].get("peak_contact_force"),
                    "wall_s": record["wall_s"],
                }
            )
            write_robustness(args, out, rows, machine)
    return rows


def write_robustness(args: Args, out: Path, rows: list[dict], machine: dict) -> None:
    common.write_json(out, "table", {"table": "robustness", "machine": machine, "shifts": SHIFTS, "rows": rows})
    shifts = list(dict.fromkeys(r["shift"] for r in rows))
    names = list(dict.fromkeys(r["policy"] for r in rows))
    lines = [
        "# Robustness: policies under world changes they were not trained on",
        "",
        common.machine_line(machine) + "; "
        f"{args.eval_episodes} fresh episodes (seed {args.eval_seed}) per cell, success (SE), the prior alone in "
        "brackets. Shifts, as factors on the task's defaults: "
        + "; ".join(f"{s}: " + (", ".join(f"{k} ×{v:g}" for k, v in SHIFTS[s].items()) or "none") for s in shifts)
        + ".",
        "",
        "| policy | task | trained with | " + " | ".join(shifts) + " |",
        "|---|---|---|" + "---|" * len(shifts),
    ]
    for name in names:
        mine = {r["shift"]: r for r in rows if r["policy"] == name}
        first = next(iter(mine.values()))
        cells = [
            f"{100 * mine[s]['success']:.1f}% ({100 * mine[s]['success_se']:.1f}) [{100 * mine[s]['prior']:.1f}%]"
            if s in mine
            else ""
            for s in shifts
        ]
        trained = " ".join(first["trained_with"]) or "defaults"
        lines.append(f"| {name} | {first['env']} | {trained} | " + " | ".join(cells) + " |")
    (out / "table.md").write_text("\n".join(lines) + "\n")
    plt = common.pyplot()
    fig, ax = plt.subplots(figsize=(1.5 + 1.4 * len(shifts), 3.6))
    for name in names:
        mine = {r["shift"]: r for r in rows if r["policy"] == name}
        xs = [j for j, s in enumerate(shifts) if s in mine]
        line = ax.errorbar(
            xs,
            [100 * mine[shifts[j]]["success"] for j in xs],
            [100 * mine[shifts[j]]["success_se"] for j in xs],
            marker="o",
            capsize=3,
            label=name,
        )
        ax.plot(xs, [100 * mine[shifts[j]]["prior"] for j in xs], ls="--", color=line[0].get_color(), alpha=0.6)
    ax.set_xticks(range(len(shifts)), shifts)
    ax.set(ylabel="success (%)", ylim=(0, 105), title="under world changes (dashed: the prior alone)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "table.png", dpi=130)
    plt.close(fig)


def main(args: Args) -> list[dict]:
    check(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    machine = common.machine()
    rows = table_4_7(args, out, machine) if args.table == "4.7" else robustness(args, out, machine)
    print((out / "table.md").read_text(), flush=True)
    return rows


if __name__ == "__main__":
    main(common.cli(Args))

"""Seed 000's rLfD tables on our tasks. `--table 4.1`: adapting the DMP itself on peg, against the residual;
`--table 4.5`: hand-designed pose corrections on peg, gear and RJ-45, beside the residual PPO rows.

    python -u benchmarks/rlfd_tables.py --table 4.1 --episodes 8192 --seeds 3 --out runs/table_4_1
    python -u benchmarks/rlfd_tables.py --table 4.1 --episodes 1024 --methods none power fdg --variants easy
    python -u benchmarks/rlfd_tables.py --table 4.5 --sweep --eval-episodes 256 --eval-seeds 4 --out runs/table_4_5
    python -u benchmarks/rlfd_tables.py --table all --out runs/rlfd_tables
    python -u benchmarks/rlfd_tables.py --table all --quick --out runs/rlfd_tables_quick

`--table 4.7` and `--table robustness` are benchmarks/rlfd_transfer.py's tables, on `--source` (peg's
full-pose residual run; empty: trained first into OUT/source as `python train.py` trains it) and, for the
robustness table, the source beside any `--policies NAME=RUN`. `--table all` runs 4.1, 4.5, 4.7 and the
robustness table one after another into OUT/table_4_1, OUT/table_4_5, OUT/table_4_7 and OUT/robustness.

Table 4.1's rows, on an easy and a hard variant of peg_insertion (`VARIANTS`): the camera-like estimate
of the hole is off by a calibration offset, the same every episode (1.4 mm or 2.3 mm along the hole's x),
plus a random error of up to 1 mm or 2 mm in the plane, and up to 1 degree of yaw (within the peg's yaw
play, so a translation can seat it); the peg's clearance is 0.5 mm a side either way. `easy_random` and
`hard_random` have no offset and a random error of up to 4 mm or 10 mm (and the task's 3 degrees of yaw).

- none: the DMP prior alone (fit to one expert demonstration, as `--base dmp` builds it);
- enac: episodic natural actor-critic on a phase-modulated coupling term of the DMP (rlfd.policy_search);
- fdg: finite-difference gradients on the DMP's forcing-term weights;
- power: PoWER on the forcing-term weights;
- residual: the translation residual on the same DMP (rLfD), trained by rlfd.training with the sparse
  success reward at `--residual-timesteps` env steps per seed (SAC, as the seed's row; 0: left out, its
  command written into table.md).

The policy-search rows spend `--episodes` episodes per seed (`--rollouts` per iteration, N seeds in one
vmap), reward exp(-L1 / 1 cm) of the final position error (docs/methods.md §14); every row's success is
1[L2 <= kappa] at the episode's last step, of the final parameters on `--eval-episodes` noise-free episodes
per seed. Physics: MuJoCo's C engine (`--physics c`, the CPU's fast path) or MJX.

Writes OUT/table.json, OUT/table.md (success mean ± std over seeds, episodes, wall clock, device) and
OUT/curves.png (the exploring episodes' success against episodes), rewritten after every row.

Table 4.5's rows (translation law / orientation law, rlfd.hand_designed; docs/methods.md §15), on each
task's DMP prior as `train.py --base dmp` builds it, under full-pose corrections (6 mm, 0.1 rad):
None / None (the prior alone), Linear / None, Linear / Random, Random / Random and Linear / Linear. With
`--sweep`, each row's gains are first chosen per task on `--sweep-episodes` training episodes (their own
keys, the same episodes for every grid point; OUT/sweep.json); without it, rlfd.hand_designed.DEFAULT_GAINS
(what that sweep chose). Every row is then measured on `--eval-episodes` held-out episodes for each of
`--eval-seeds` evaluation seeds (the wiggle's seed too), all rows and seeds of a task in one program:
success mean ± std over seeds (SE std/sqrt(n-1)), and how gently (the mean and the episode peak of the
contact and commanded forces). The PPO rows (translation PPO / None, full-pose PPO / PPO) come from
training runs (`--ppo-results TASK=results.json`, or a `train.py eval` JSON as TASK:CORRECTIONS=PATH, which
also carries the forces); missing ones are listed with the train.py commands that make them. Writes
OUT/table.json, OUT/table.md and OUT/success.png, rewritten after every task.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import time
from pathlib import Path
from typing import Literal

import common
import jax
import numpy as np

import envs
from rlfd import experiment
from rlfd import hand_designed as hd
from rlfd import policy_search as ps
from rlfd.config import TrainConfig, resolve, validate

# The estimate's error that makes each variant. The DMP alone on 512 episodes (2-core CPU, C physics): easy
# 25.0%, hard 7.6% (the seed's 24.0% / 8.0%); with the offset taken out, 100% and 60.5%: what a residual
# that learns the offset can reach. The random variants (256 episodes): 24.2% at 4 mm, 8.2% at 10 mm.
ONE_DEGREE = math.radians(1.0)
VARIANTS = {
    "easy": {"estimate_bias_xy": (0.0014, 0.0), "estimate_xy_error": 0.001, "estimate_yaw_error": ONE_DEGREE},
    "hard": {"estimate_bias_xy": (0.0023, 0.0), "estimate_xy_error": 0.002, "estimate_yaw_error": ONE_DEGREE},
    "easy_random": {"estimate_xy_error": 0.004},
    "hard_random": {"estimate_xy_error": 0.010},
}
# Exploration and step sizes per method (forcing-weight units, tau^2 m/s^2; the fitted weights' std is ~300).
# PoWER at sigma 10 explored so wildly that its rollouts succeeded 4% of the time on easy (the prior 24%).
DEFAULTS = {
    "none": {},
    "power": {"sigma": 2.0, "n_best": 16},
    "fdg": {"sigma": 2.0, "step_size": 2.0},
    "enac": {"sigma": 2.0, "step_size": 2.0},
}
SEARCH_METHODS = ("none", "enac", "fdg", "power")
LABELS = {
    "none": "DMP alone (no corrections)",
    "enac": "eNAC, phase-modulated coupling",
    "fdg": "FDG, forcing-term weights",
    "power": "PoWER, forcing-term weights",
    "residual": "rLfD translation residual (SAC)",
}


@dataclasses.dataclass
class Args:
    table: Literal["4.1", "4.5", "4.7", "robustness", "all"] = "4.1"
    """Which table: 4.1 (adapting the DMP itself on peg), 4.5 (hand-designed corrections on the insertion
    tasks), 4.7 (peg's residual moved to gear and RJ-45), robustness (policies under world changes), all."""
    methods: tuple[str, ...] = ("none", "enac", "fdg", "power", "residual")
    """Rows to run: none, enac, fdg, power, residual."""
    variants: tuple[str, ...] = ("easy", "hard")
    """Variants of peg (VARIANTS): easy and hard (a calibration offset of 1.4 / 2.3 mm plus a random error up to
    1 / 2 mm and 1° of yaw), easy_random and hard_random (a random error up to 4 / 10 mm)."""
    episodes: int = 8192
    """Episodes per seed of each policy search."""
    rollouts: int = 64
    """Episodes per iteration of a search."""
    seeds: int = 3
    """Seeds per row, in one vmap."""
    eval_episodes: int = 256
    """Noise-free episodes per seed on which a row's final success is measured."""
    sigma: float = 0.0
    """Exploration std for every search (0: each method's own, DEFAULTS)."""
    step_size: float = 0.0
    """FDG / eNAC step length (0: each method's own)."""
    residual_timesteps: int = 0
    """Env steps per seed of the residual row (700 episodes of 50 steps: 35000); 0 leaves it out."""
    physics: Literal["c", "mjx"] = "c"
    """Physics of every row's episodes: the searches' and the residual's training and evaluation."""
    power_memory: bool = True
    """PoWER keeps its best rollouts from every iteration (False: of the current batch alone)."""
    tasks: tuple[str, ...] = ("peg_insertion", "gear_insertion", "rj45_insertion")
    """Table 4.5: the tasks."""
    rows: tuple[str, ...] = tuple(hd.ROWS)
    """Table 4.5: the hand-designed rows (translation law _ orientation law)."""
    eval_seeds: int = 4
    """Table 4.5: evaluation seeds, each its own --eval-episodes episodes (and wiggle seed)."""
    sweep: bool = False
    """Table 4.5: choose each row's gains per task on training episodes first (else DEFAULT_GAINS)."""
    sweep_episodes: int = 256
    """Table 4.5: training episodes per grid point of the sweep."""
    ppo_results: tuple[str, ...] = ()
    """Table 4.5: PPO rows, TASK=results.json of a train.py run (its corrections from its config) or
    TASK:CORRECTIONS=eval.json of `train.py eval`."""
    source: str = ""
    """Tables 4.7 and robustness: peg's full-pose residual run (empty: trained first into OUT/source)."""
    policies: tuple[str, ...] = ()
    """Robustness: NAME=RUN policies measured beside the source (e.g. randomised=runs/peg_randomised)."""
    out: str = ""
    """Output directory (default runs/table_4_1, runs/table_4_5, runs/table_4_7, runs/robustness or
    runs/rlfd_tables)."""
    quick: bool = False
    """A reduced size for a 2-core CPU: every size still at its default takes QUICK's value instead."""


# `--quick`: the sizes that bring `--table all` within 20 minutes on a 2-core CPU (docs/performance.md
# §2.13). The transfer tables' 3-shot rows train TRANSFER_QUICK["seeds"] seeds, and the robustness table
# keeps the shifts that §2.16 reports (each shift is its own compile, about 40 s on two cores).
QUICK = {"episodes": 1024, "seeds": 2, "eval_episodes": 128, "eval_seeds": 2}
TRANSFER_QUICK = {"seeds": 2, "shifts": ("nominal", "estimate_x2", "hole_range_x2")}


def with_quick(args: Args) -> Args:
    """`args` with QUICK's sizes in place of those left at their defaults, when `--quick` is on."""
    if not args.quick:
        return args
    defaults = Args()
    return dataclasses.replace(args, **{k: v for k, v in QUICK.items() if getattr(args, k) == getattr(defaults, k)})


def search_config(args: Args, method: str) -> ps.SearchConfig:
    fields = dict(DEFAULTS[method])
    if args.sigma > 0 and "sigma" in fields:
        fields["sigma"] = args.sigma
    if args.step_size > 0 and "step_size" in fields:
        fields["step_size"] = args.step_size
    if method == "power":
        fields["power_memory"] = args.power_memory
    return ps.SearchConfig(
        method=method,
        rollouts=args.rollouts,
        # The prior alone learns nothing: one batch of its episodes is its curve.
        iterations=1 if method == "none" else ps.iterations_for(args.episodes, args.rollouts),
        eval_episodes=args.eval_episodes,
        **fields,
    )


# The residual row's learner: SAC as in the episode-budget runs that came furthest (docs/performance.md
# §2.17): 16 envs, 4 gradient steps per env step, a small starting temperature, the actor held for a
# 100-episode critic burn-in, 20-step returns; 7 evaluations along the budget.
RESIDUAL_SAC = {
    "num_envs": 16,
    "num_evals": 7,
    "grad_updates_per_step": 4,
    "init_alpha": 0.1,
    "burn_in_steps": 5000,
    "n_step": 20,
}


def _env_value(value) -> str:
    """An env override's value as `--env-config` reads it: a tuple as comma-separated items."""
    return ",".join(f"{x:g}" for x in value) if isinstance(value, tuple) else f"{value:g}"


def residual_config(args: Args, variant: str, out: Path) -> TrainConfig:
    """The residual row's train.py run on `variant`: the translation residual on the DMP, sparse reward, on
    the searches' physics (named, so the printed command runs what the table ran)."""
    variant_items = tuple(f"{k}={_env_value(v)}" for k, v in VARIANTS[variant].items())
    return TrainConfig(
        env="peg_insertion",
        algo="sac",
        base="dmp",
        corrections="translation",
        env_config=(*variant_items, f"physics={args.physics}"),
        seeds=args.seeds,
        num_timesteps=args.residual_timesteps or 35000,
        eval_episodes=args.eval_episodes,
        out=str(out),
        **RESIDUAL_SAC,
    )


def residual_command(args: Args, variant: str, out: Path) -> str:
    """`residual_config` as the train.py command line that runs it."""
    c = residual_config(args, variant, out)
    overrides = "--env-config " + " ".join(c.env_config) if c.env_config else ""
    sac = " ".join(f"--{k.replace('_', '-')} {v}" for k, v in RESIDUAL_SAC.items())
    return (
        f"python train.py --env {c.env} --algo {c.algo} --base {c.base} --corrections {c.corrections} {overrides} "
        f"{sac} --seeds {c.seeds} --num-timesteps {c.num_timesteps} --eval-episodes {c.eval_episodes} --out {c.out}"
    )


def prior_for_table() -> tuple[object, int]:
    """The DMP prior `--base dmp` builds on peg (one expert demonstration, rlfd.experiment.DEMO_KEY), and
    the episode length. The demonstration knows the true hole, so every variant shares this prior."""
    config = resolve(TrainConfig(env="peg_insertion", base="dmp", corrections="translation"))
    return experiment.build(config).env.base, config.episode_length


def run_search_row(args: Args, prior, horizon: int, variant: str, method: str) -> dict:
    task = envs.make("peg_insertion", physics=args.physics, **VARIANTS[variant])
    config = search_config(args, method)
    t0 = time.perf_counter()
    program = jax.jit(jax.vmap(ps.make_search(task, prior, horizon, config)))
    keys = jax.vmap(jax.random.PRNGKey)(np.arange(args.seeds))
    compiled = program.lower(keys).compile()
    compile_s = time.perf_counter() - t0
    t1 = time.perf_counter()
    params, curves, final = jax.device_get(jax.block_until_ready(compiled(keys)))
    run_s = time.perf_counter() - t1
    success = np.asarray(final["success"])
    episodes = ps.episodes_per_seed(config) if method != "none" else 0
    return {
        "variant": variant,
        "method": method,
        "success_per_seed": success.tolist(),
        "success_mean": float(success.mean()),
        "success_std": float(success.std(ddof=1)) if success.size > 1 else 0.0,
        "final_return_mean": float(np.mean(final["return"])),
        "final_l1_mean_m": float(np.mean(final["l1"])),
        "final_l2_mean_m": float(np.mean(final["l2"])),
        "episodes_per_seed": episodes,
        "eval_episodes_per_seed": args.eval_episodes,
        # How far each seed's search moved the forcing weights (max |change|) and its coupling (max |W|).
        "weights_change_max": np.abs(params["weights_pos"] - np.asarray(prior.dmp.weights_pos))
        .max(axis=(1, 2))
        .tolist(),
        "coupling_max": np.abs(params["coupling"]).max(axis=(1, 2)).tolist(),
        "search": dataclasses.asdict(config),
        "curve": {
            "episodes": np.asarray(curves["episodes"][0]).tolist(),
            "success": np.asarray(curves["success"]).tolist(),
            "return": np.asarray(curves["return"]).tolist(),
        },
        "compile_s": compile_s,
        "wall_s": run_s,
        "physics": args.physics,
    }


def run_residual_row(args: Args, variant: str, out: Path) -> dict:
    from rlfd.training import train

    config = residual_config(args, variant, out)
    validate(config)
    t0 = time.perf_counter()
    train(resolve(config), progress=False)
    wall = time.perf_counter() - t0
    record = _read_json(out)
    success = np.asarray(record["success_rate"], float).reshape(-1)
    return {
        "variant": variant,
        "method": "residual",
        "success_per_seed": success.tolist(),
        "success_mean": float(success.mean()),
        "success_std": float(success.std(ddof=1)) if success.size > 1 else 0.0,
        "episodes_per_seed": int(record.get("env_steps", args.residual_timesteps)) // 50,
        "eval_episodes_per_seed": args.eval_episodes,
        # The prior alone on the residual's own evaluation episodes (train.py's), per seed.
        "prior_success_per_seed": [float(x) for x in record["base_success_rate"]],
        "compile_s": record["compile_time_s"],
        "wall_s": wall,
        "command": residual_command(args, variant, out),
    }


def _read_json(out: Path) -> dict:
    import json

    return json.loads((out / "results.json").read_text())


def describe_variant(name: str) -> str:
    """`easy` -> "estimate offset 1.4 mm, random error up to 1 mm, yaw up to 1 deg"."""
    v = VARIANTS[name]
    parts = []
    if any(v.get("estimate_bias_xy", (0.0, 0.0))):
        parts.append(f"estimate offset {math.hypot(*v['estimate_bias_xy']) * 1e3:g} mm")
    parts.append(f"random error up to {v['estimate_xy_error'] * 1e3:g} mm")
    if "estimate_yaw_error" in v:
        parts.append(f"yaw up to {math.degrees(v['estimate_yaw_error']):.3g} deg")
    return ", ".join(parts)


def write_table(args: Args, out: Path, rows: list[dict], machine: dict) -> str:
    variants = ", ".join(f"{v} ({describe_variant(v)})" for v in args.variants)
    common.write_json(out, "table", {"table": args.table, "machine": machine, "variants": VARIANTS, "rows": rows})
    lines = [
        f"# Table {args.table}: adapting the DMP itself on peg_insertion",
        "",
        common.machine_line(machine) + "; "
        f"{args.seeds} seeds; success 1[L2 <= 5 mm] on {args.eval_episodes} noise-free episodes per seed. "
        f"Variants: {variants}.",
        "",
        "| row | variant | success (mean ± std over seeds) | episodes per seed | compile (s) | wall (s) |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {LABELS[r['method']]} | {r['variant']} | {100 * r['success_mean']:.1f}% ± {100 * r['success_std']:.1f} "
            f"| {r['episodes_per_seed'] or 'n/a'} | {r.get('compile_s', float('nan')):.0f} | {r['wall_s']:.0f} |"
        )
    if "residual" in args.methods and not args.residual_timesteps:
        lines += ["", "The residual row, not run here:", ""]
        lines += [f"    {residual_command(args, v, out / f'residual_{v}')}" for v in args.variants]
    text = "\n".join(lines) + "\n"
    (out / "table.md").write_text(text)
    return text


def plot(out: Path, rows: list[dict]) -> None:
    plt = common.pyplot()
    variants = sorted({r["variant"] for r in rows if "curve" in r}, key=list(VARIANTS).index)
    if not variants:
        return
    fig, axes = plt.subplots(1, len(variants), figsize=(6 * len(variants), 4), squeeze=False)
    for ax, variant in zip(axes[0], variants):
        for r in rows:
            if r["variant"] != variant or "curve" not in r:
                continue
            y = np.asarray(r["curve"]["success"])  # [seeds, iterations]
            if r["method"] == "none":  # one batch: a level line across the searches' budget
                mean = 100 * y.mean()
                ax.axhline(mean, color="k", ls="--", lw=1, label=f"{LABELS['none']} ({mean:.1f}%)")
                continue
            ax.plot(r["curve"]["episodes"], 100 * y.mean(axis=0), label=LABELS[r["method"]])
            ax.fill_between(r["curve"]["episodes"], 100 * y.min(axis=0), 100 * y.max(axis=0), alpha=0.2)
        ax.set(title=f"peg, {variant}", xlabel="episodes per seed", ylabel="exploring episodes' success (%)")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "curves.png", dpi=130)
    plt.close(fig)


def train_source(out: Path) -> Path:
    """Peg's full-pose residual as `python train.py` trains it (its defaults and default physics), in `out`."""
    from rlfd import sharding
    from rlfd.config import with_default_physics
    from rlfd.training import train

    config = TrainConfig(out=str(out))
    validate(config)
    config = resolve(config)
    train(with_default_physics(config, jax.default_backend(), sharding.num_devices(config)))
    return out


def check_4_1(args: Args) -> None:
    """Exits naming the first bad Table 4.1 argument, before anything is written."""
    unknown = [m for m in args.methods if m not in (*SEARCH_METHODS, "residual")]
    if unknown:
        raise SystemExit(f"error: --methods {' '.join(unknown)}: valid: {', '.join((*SEARCH_METHODS, 'residual'))}")
    bad = [v for v in args.variants if v not in VARIANTS]
    if bad:
        raise SystemExit(f"error: --variants {' '.join(bad)}: valid: {', '.join(VARIANTS)}")
    if args.episodes < 1 or args.rollouts < 2 or args.seeds < 1:
        raise SystemExit("error: --episodes >= 1, --rollouts >= 2 and --seeds >= 1 are needed")


def check_4_5(args: Args) -> None:
    """Exits naming the first bad Table 4.5 argument, before anything is written."""
    bad = [r for r in args.rows if r not in hd.ROWS]
    if bad:
        raise SystemExit(f"error: --rows {' '.join(bad)}: valid: {', '.join(hd.ROWS)}")
    bad = (
        [t for t in args.tasks if envs.action_kind(t) != "target_pose"]
        if all(t in envs.names() for t in args.tasks)
        else args.tasks
    )
    if bad:
        raise SystemExit(f"error: --tasks {' '.join(bad)}: valid: the pose tasks, e.g. {', '.join(TASKS_4_5)}")
    if args.eval_episodes < 1 or args.eval_seeds < 1 or args.sweep_episodes < 1:
        raise SystemExit("error: --eval-episodes, --eval-seeds and --sweep-episodes must be >= 1")


def check_transfer(args: Args) -> None:
    """Exits naming a --source or --policies that is not a run directory, before anything is trained."""
    import rlfd_transfer

    named = rlfd_transfer.named_paths(args.policies, "--policies")
    missing = [f"{n}={p}" for n, p in named.items() if not (p / "results.json").exists()]
    if args.source and not Path(args.source).exists():
        missing.insert(0, f"--source {args.source}")
    if missing:
        raise SystemExit(f"error: {' '.join(missing)}: not a run directory (no results.json)")


def main_transfer(args: Args, table: str, out: Path) -> list[dict]:
    """Table 4.7 or the robustness table (benchmarks/rlfd_transfer.py) on `--source`, trained first if empty."""
    import rlfd_transfer

    check_transfer(args)
    source = Path(args.source) if args.source else train_source(out.parent / "source")
    transfer = rlfd_transfer.Args(
        table=table,
        source=str(source),
        policies=(f"source={source}", *args.policies),
        eval_episodes=args.eval_episodes,
        out=str(out),
        **(TRANSFER_QUICK if args.quick else {}),
    )
    return rlfd_transfer.main(transfer)


def main(args: Args) -> list[dict]:
    args = with_quick(args)
    if args.table == "4.5":
        return main_4_5(args)
    if args.table in ("4.7", "robustness"):
        default = "runs/table_4_7" if args.table == "4.7" else "runs/robustness"
        return main_transfer(args, args.table, Path(args.out or default))
    if args.table == "all":  # every table's arguments checked before the first is run
        check_4_1(args)
        check_4_5(args)
        check_transfer(args)
        root = Path(args.out or "runs/rlfd_tables")
        rows = main(dataclasses.replace(args, table="4.1", out=str(root / "table_4_1")))
        rows += main(dataclasses.replace(args, table="4.5", out=str(root / "table_4_5")))
        source = args.source or str(train_source(root / "source"))
        rows += main_transfer(dataclasses.replace(args, source=source), "4.7", root / "table_4_7")
        return rows + main_transfer(dataclasses.replace(args, source=source), "robustness", root / "robustness")
    check_4_1(args)
    out = Path(args.out or "runs/table_4_1")
    out.mkdir(parents=True, exist_ok=True)
    machine = common.machine()
    prior, horizon = prior_for_table()
    rows: list[dict] = []
    for variant in args.variants:
        for method in args.methods:
            if method == "residual":
                if not args.residual_timesteps:
                    continue
                rows.append(run_residual_row(args, variant, out / f"residual_{variant}"))
            else:
                rows.append(run_search_row(args, prior, horizon, variant, method))
            print(write_table(args, out, rows, machine), flush=True)
            plot(out, rows)
    return rows


# ---------------------------------------------------------------- Table 4.5: hand-designed corrections
TASKS_4_5 = ("peg_insertion", "gear_insertion", "rj45_insertion")
SHORT = {"peg_insertion": "peg", "gear_insertion": "gear", "rj45_insertion": "RJ-45"}
LAW_NAMES = {"none": "None", "linear": "Linear", "random": "Random"}
# The document's success (%, peg / gear / RJ-45), measured on the real robot; Linear / Linear is not in it.
DOCUMENT_4_5 = {
    "none_none": (52.6, 41.5, 0.0),
    "linear_none": (80.7, 58.7, 14.6),
    "linear_random": (60.3, 76.2, 57.3),
    "random_random": (91.0, 86.9, 64.8),
    "ppo_translation": (94.2, 50.0, 57.2),
    "ppo_full_pose": (97.9, 92.2, 70.6),
}
PPO_ROWS = {"translation": "ppo_translation", "full_pose": "ppo_full_pose"}
# Episode keys: the sweep's training episodes and the evaluation seeds' episodes never share a key.
SWEEP_KEY, EVAL_KEY = 4500, 4501
# The gentleness metrics (rlfd.evaluation: per-step means, and each episode's peak).
FORCES = (
    "mean_contact_force",
    "peak_contact_force",
    "mean_commanded_force",
    "peak_commanded_force",
    "mean_commanded_torque",
    "peak_commanded_torque",
)


def env_for_table_4_5(task: str, physics: str) -> tuple[object, int, dict]:
    """Task `task`'s residual env as `train.py --env TASK --base dmp --corrections full_pose` builds it
    (its DMP fit to one expert demonstration, rlfd.experiment.DEMO_KEY), its episode length and the prior's
    record."""
    config = resolve(TrainConfig(env=task, base="dmp", corrections="full_pose", env_config=(f"physics={physics}",)))
    built = experiment.build(config)
    return built.env, config.episode_length, built.prior_record


def evaluator(env, horizon: int):
    """The jitted rlfd.hand_designed.evaluate on `env`: (policies [P], keys [P, E]) -> means per policy."""
    return jax.jit(functools.partial(hd.evaluate, env, episode_length=horizon))


def _label(row: str) -> str:
    if row in PPO_ROWS.values():
        return "PPO / None" if row == "ppo_translation" else "PPO / PPO"
    translation, orientation = hd.ROWS[row]
    return f"{LAW_NAMES[translation]} / {LAW_NAMES[orientation]}"


def _kind(row: str) -> str:
    """The document's grouping: no corrections, translation only, or full pose."""
    if row == "none_none":
        return "no corrections"
    if row in ("linear_none", "ppo_translation"):
        return "translation"
    return "full pose"


def _gains_record(hand: hd.HandDesigned) -> dict:
    return {k: float(v) for k, v in dataclasses.asdict(hand).items() if k != "seed"}


def sweep_task(args: Args, task: str, program, rows: list[str]) -> tuple[dict[str, hd.HandDesigned], dict]:
    """Each row's gains on `task`: the grid point of highest success on the training episodes (ties: the
    lower mean contact force). Returns (gains by row, the sweep's record)."""
    points = [(row, hd.policy(*hd.ROWS[row], point)) for row in rows for point in hd.SWEEP[row].points()]
    keys = jax.random.split(jax.random.PRNGKey(SWEEP_KEY), args.sweep_episodes)
    t0 = time.perf_counter()
    batch = hd.stack([p for _, p in points])
    out = jax.device_get(program(batch, np.broadcast_to(keys, (len(points), *keys.shape))))
    wall = time.perf_counter() - t0
    chosen, record = {}, {"wall_s": wall, "episodes_per_point": args.sweep_episodes, "points": []}
    for i, (row, point) in enumerate(points):
        record["points"].append(
            {
                "row": row,
                "gains": _gains_record(point),
                "success": float(out["success"][i]),
                "mean_contact_force": float(out["mean_contact_force"][i]),
            }
        )
    for row in rows:
        mine = [(i, p) for i, (r, p) in enumerate(points) if r == row]
        best = max(mine, key=lambda ip: (out["success"][ip[0]], -out["mean_contact_force"][ip[0]]))
        chosen[row] = best[1]
        record.setdefault("chosen", {})[row] = {
            "gains": _gains_record(best[1]),
            "success": float(out["success"][best[0]]),
        }
    return chosen, record


def evaluate_task(args: Args, task: str, program, gains: dict[str, hd.HandDesigned]) -> tuple[list[dict], float]:
    """Every row on `task`, `--eval-seeds` × `--eval-episodes` held-out episodes, in one call."""
    seeds = range(args.eval_seeds)
    rows = list(gains)
    batch = hd.stack([gains[row].replace(seed=s) for row in rows for s in seeds])
    seed_keys = [
        jax.random.split(jax.random.fold_in(jax.random.PRNGKey(EVAL_KEY), s), args.eval_episodes) for s in seeds
    ]
    keys = np.stack([k for _ in rows for k in seed_keys])
    t0 = time.perf_counter()
    out = jax.device_get(program(batch, keys))
    wall = time.perf_counter() - t0
    n = args.eval_seeds
    results = []
    for r, row in enumerate(rows):
        per_seed = {k: np.asarray(v[r * n : (r + 1) * n], float) for k, v in out.items()}
        success = per_seed["success"]
        results.append(
            {
                "task": task,
                "row": row,
                "label": _label(row),
                "kind": _kind(row),
                "gains": _gains_record(gains[row]),
                "success_per_seed": success.tolist(),
                "success_mean": float(success.mean()),
                "success_std": float(success.std()),
                "success_se": float(success.std() / np.sqrt(n - 1)) if n > 1 else float("nan"),
                "success_binomial_se": float(np.sqrt(success.mean() * (1 - success.mean()) / (n * args.eval_episodes))),
                **{k: float(per_seed[k].mean()) for k in FORCES if k in per_seed},
                "nan_resets": int(per_seed["nan_resets"].sum()) if "nan_resets" in per_seed else 0,
                "eval_episodes_per_seed": args.eval_episodes,
                "eval_seeds": n,
                "source": "measured",
            }
        )
    return results, wall


def ppo_rows_4_5(paths: tuple[str, ...]) -> list[dict]:
    """The PPO rows from training runs: TASK=results.json (train.py; success over its seeds, corrections
    from its config) or TASK:CORRECTIONS=eval.json (train.py eval; success and forces of its episodes)."""
    rows = []
    for item in paths:
        name, sep, path = item.partition("=")
        task, _, corrections = name.partition(":")
        if not sep or task not in envs.names():
            raise SystemExit(f"error: --ppo-results {item}: TASK=PATH or TASK:CORRECTIONS=PATH, TASK a task")
        record = json.loads(Path(path).read_text())
        corrections = corrections or record.get("config", {}).get("corrections", "")
        if corrections not in PPO_ROWS:
            raise SystemExit(
                f"error: --ppo-results {item}: corrections {corrections!r} (from TASK:CORRECTIONS or the run's "
                f"config); valid: {', '.join(PPO_ROWS)}"
            )
        row = {"task": task, "row": PPO_ROWS[corrections], "kind": _kind(PPO_ROWS[corrections]), "source": path}
        row["label"] = _label(row["row"])
        if "metrics" in record:  # train.py eval
            metrics = record["metrics"]
            row.update(
                success_mean=float(record["success_rate"]),
                success_std=None,
                success_se=float(record.get("success_rate_se", float("nan"))),
                eval_episodes_per_seed=int(record["episodes"]),
                eval_seeds=1,
                **{k: float(metrics[k]) for k in FORCES if k in metrics},
            )
        else:
            success = np.asarray(record["success_rate"], float).reshape(-1)
            row.update(
                success_per_seed=success.tolist(),
                success_mean=float(success.mean()),
                success_std=float(success.std()),
                success_se=float(success.std() / np.sqrt(success.size - 1)) if success.size > 1 else float("nan"),
                eval_episodes_per_seed=int(record.get("eval_episodes", 0)),
                eval_seeds=int(success.size),
                device=record.get("device", ""),
                env_steps=record.get("env_steps"),
            )
        rows.append(row)
    return rows


def ppo_commands(task: str, corrections: str, out: Path) -> list[str]:
    """The train.py commands that make a PPO row (the run, then an evaluation that records its forces)."""
    run = out / f"ppo_{task}_{corrections}"
    return [
        f"python train.py --env {task} --base dmp --corrections {corrections} --seeds 5 --num-envs 2048 "
        f"--num-minibatches 16 --num-timesteps 5000000 --num-evals 5 --eval-episodes 256 --out {run}",
        f"python train.py eval --checkpoint {run} --episodes 1024 --out {run}/eval.json",
    ]


def _percent(row: dict) -> str:
    if row is None:
        return "—"
    text = f"{100 * row['success_mean']:.1f}%"
    if row.get("success_std") is not None:
        text += f" ± {100 * row['success_std']:.1f}"
    if np.isfinite(row.get("success_se", float("nan"))):
        text += f" (SE {100 * row['success_se']:.1f})"
    return text


def write_table_4_5(args: Args, out: Path, record: dict) -> str:
    common.write_json(out, "table", record)
    rows, tasks, machine = record["rows"], record["tasks"], record["machine"]
    by = {(r["task"], r["row"]): r for r in rows}
    order = [r for r in ("none_none", "linear_none", "ppo_translation") if r in args.rows or r.startswith("ppo")]
    order += [
        r
        for r in ("linear_random", "random_random", "linear_linear", "ppo_full_pose")
        if r in args.rows or r.startswith("ppo")
    ]
    lines = [
        "# Table 4.5: hand-designed pose corrections (translation policy / orientation policy)",
        "",
        common.machine_line(machine) + "; "
        f"physics {args.physics}; each task's DMP prior (`--base dmp`), full-pose corrections (6 mm, 0.1 rad). "
        f"Success at the episode's end on {args.eval_episodes} held-out episodes × {args.eval_seeds} evaluation "
        f"seeds, mean ± std over seeds (SE std/√(n−1)); gains {record['gains_from']}. "
        "The document's numbers are the real robot's; ours are simulation.",
        "",
        "| corrections | translation / orientation | "
        + " | ".join(SHORT.get(t, t) for t in tasks)
        + " | the document's (real robot, peg / gear / RJ-45) |",
        "|---|---|" + "---|" * len(tasks) + "---|",
    ]
    for row in order:
        cells = [_percent(by.get((t, row))) for t in tasks]
        document = " / ".join(f"{x:.1f}" for x in DOCUMENT_4_5[row]) + "%" if row in DOCUMENT_4_5 else "not in it"
        lines.append(f"| {_kind(row)} | {_label(row)} | " + " | ".join(cells) + f" | {document} |")
    lines += [
        "",
        "How gently (N, N m; means over episodes of the per-step mean and of the episode's peak):",
        "",
        "| task | translation / orientation | contact force, mean / peak | commanded force, mean / peak "
        "| commanded torque, mean / peak |",
        "|---|---|---|---|---|",
    ]
    for t in tasks:
        for row in order:
            r = by.get((t, row))
            if r is None or "mean_contact_force" not in r:
                continue
            pair = [
                f"{r[f'mean_{m}']:.2f} / {r[f'peak_{m}']:.2f}" if f"peak_{m}" in r else f"{r[f'mean_{m}']:.2f} / —"
                for m in ("contact_force", "commanded_force", "commanded_torque")
                if f"mean_{m}" in r
            ]
            lines.append(f"| {SHORT.get(t, t)} | {_label(row)} | " + " | ".join(pair) + " |")
    lines += [
        "",
        "Gains (k_f mm/N, k_τ rad/(N m), wiggle amplitudes A_t / A_r of the bounds, f Hz, contact gate N):",
        "",
    ]
    lines += ["| task | translation / orientation | gains | training success of the choice |", "|---|---|---|---|"]
    for t in tasks:
        for row in args.rows:
            r = by.get((t, row))
            if r is None:
                continue
            g = r["gains"]
            text = ", ".join(
                part
                for part, on in (
                    (f"k_f {1e3 * g['force_gain']:g}", g["force_gain"] > 0),
                    (f"k_τ {g['torque_gain']:g}", g["torque_gain"] > 0),
                    (f"A_t {g['wiggle_translation']:g}", g["wiggle_translation"] > 0),
                    (f"A_r {g['wiggle_rotation']:g}", g["wiggle_rotation"] > 0),
                    (
                        f"f {g['wiggle_frequency']:g}, gate {g['wiggle_contact']:g}",
                        g["wiggle_translation"] + g["wiggle_rotation"] > 0,
                    ),
                )
                if on
            )
            trained = record.get("sweep", {}).get(t, {}).get("chosen", {}).get(row)
            lines.append(
                f"| {SHORT.get(t, t)} | {_label(row)} | {text or '—'} | "
                + (f"{100 * trained['success']:.1f}% of {args.sweep_episodes}" if trained else "—")
                + " |"
            )
    missing = [(t, c) for t in tasks for c, row in PPO_ROWS.items() if (t, row) not in by]
    if missing:
        lines += ["", "PPO rows not given (`--ppo-results`); the commands that make them:", ""]
        lines += [f"    {cmd}" for t, c in missing for cmd in ppo_commands(t, c, out)]
    lines += [
        "",
        "Wall clock per task (s): " + ", ".join(f"{SHORT.get(t, t)} {w:.0f}" for t, w in record["wall_s"].items()),
    ]
    text = "\n".join(lines) + "\n"
    (out / "table.md").write_text(text)
    return text


def plot_4_5(out: Path, record: dict) -> None:
    plt = common.pyplot()
    rows = [r for r in record["rows"] if r["source"] == "measured"]
    tasks = record["tasks"]
    labels = list(dict.fromkeys(r["row"] for r in rows))
    fig, ax = plt.subplots(figsize=(2.5 + 1.5 * len(labels), 4))
    width = 0.8 / len(tasks)
    for i, t in enumerate(tasks):
        mine = {r["row"]: r for r in rows if r["task"] == t}
        x = np.arange(len(labels)) + (i - (len(tasks) - 1) / 2) * width
        y = [100 * mine[r]["success_mean"] if r in mine else np.nan for r in labels]
        err = [100 * mine[r]["success_std"] if r in mine else 0 for r in labels]
        ax.bar(x, y, width, yerr=err, label=SHORT.get(t, t), capsize=2)
    ax.set_xticks(np.arange(len(labels)), [_label(r) for r in labels], fontsize=8)
    ax.set(ylabel="success (%)", title="Table 4.5, hand-designed corrections (simulation)")
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "success.png", dpi=130)
    plt.close(fig)


def main_4_5(args: Args) -> list[dict]:
    check_4_5(args)
    out = Path(args.out or "runs/table_4_5")
    out.mkdir(parents=True, exist_ok=True)
    record = {
        "table": "4.5",
        "machine": common.machine(),
        "tasks": list(args.tasks),
        "physics": args.physics,
        "gains_from": "chosen by the sweep (sweep.json)" if args.sweep else "rlfd.hand_designed.DEFAULT_GAINS",
        "document": DOCUMENT_4_5,
        "rows": ppo_rows_4_5(args.ppo_results),
        "wall_s": {},
        "sweep": {},
        "priors": {},
    }
    for task in args.tasks:
        t0 = time.perf_counter()
        env, horizon, prior = env_for_table_4_5(task, args.physics)
        record["priors"][task] = prior
        program = evaluator(env, horizon)
        if args.sweep:
            gains, record["sweep"][task] = sweep_task(args, task, program, list(args.rows))
            common.write_json(out, "sweep", record["sweep"])
        else:
            gains = {row: hd.policy(*hd.ROWS[row], hd.default_gains(task, row)) for row in args.rows}
        rows, eval_s = evaluate_task(args, task, program, gains)
        record["rows"] += rows
        record["wall_s"][task] = time.perf_counter() - t0
        record.setdefault("eval_wall_s", {})[task] = eval_s
        print(write_table_4_5(args, out, record), flush=True)
        plot_4_5(out, record)
    return record["rows"]


if __name__ == "__main__":
    main(common.cli(Args))

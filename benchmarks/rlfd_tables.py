"""Seed 000's rLfD tables on our tasks. `--table 4.1`: adapting the DMP itself on peg, against the residual.

    python -u benchmarks/rlfd_tables.py --table 4.1 --episodes 8192 --seeds 3 --out runs/table_4_1
    python -u benchmarks/rlfd_tables.py --table 4.1 --episodes 1024 --methods none power fdg --variants easy

Table 4.1's rows, on an easy and a hard variant of peg_insertion (`VARIANTS`: the camera-like estimate of
the hole is off by up to 4 mm or 10 mm in the plane; the peg's clearance is 0.5 mm a side either way):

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
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Literal

import common
import jax
import numpy as np

import envs
from rlfd import experiment
from rlfd import policy_search as ps
from rlfd.config import TrainConfig, resolve, validate

# The estimate error (m, radius) that makes each variant; measured DMP-alone success on 256 episodes
# (2-core CPU, C physics): 24.2% at 4 mm, 8.2% at 10 mm (the seed's 24.0% / 8.0%); 42.6% at the default 2.5 mm.
VARIANTS = {"easy": {"estimate_xy_error": 0.004}, "hard": {"estimate_xy_error": 0.010}}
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
    table: Literal["4.1"] = "4.1"
    """Which table (4.1: adapting the DMP itself on peg)."""
    methods: tuple[str, ...] = ("none", "enac", "fdg", "power", "residual")
    """Rows to run: none, enac, fdg, power, residual."""
    variants: tuple[str, ...] = ("easy", "hard")
    """Variants of peg: easy (4 mm estimate error), hard (10 mm)."""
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
    """Physics of the searches' episodes."""
    power_memory: bool = True
    """PoWER keeps its best rollouts from every iteration (False: of the current batch alone)."""
    out: str = "runs/table_4_1"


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


def residual_command(args: Args, variant: str, out: Path) -> str:
    overrides = " ".join(f"--env-config {k}={v}" for k, v in VARIANTS[variant].items())
    steps = args.residual_timesteps or 35000
    return (
        f"python train.py --env peg_insertion --algo sac --base dmp --corrections translation {overrides} "
        f"--seeds {args.seeds} --num-timesteps {steps} --eval-episodes {args.eval_episodes} --out {out}"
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

    config = TrainConfig(
        env="peg_insertion",
        algo="sac",
        base="dmp",
        corrections="translation",
        env_config=tuple(f"{k}={v}" for k, v in VARIANTS[variant].items()),
        seeds=args.seeds,
        num_timesteps=args.residual_timesteps,
        eval_episodes=args.eval_episodes,
        out=str(out),
    )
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
        "wall_s": wall,
        "command": residual_command(args, variant, out),
    }


def _read_json(out: Path) -> dict:
    import json

    return json.loads((out / "results.json").read_text())


def write_table(args: Args, out: Path, rows: list[dict], machine: dict) -> str:
    variants = ", ".join(f"{v} (estimate error {VARIANTS[v]['estimate_xy_error'] * 1e3:g} mm)" for v in VARIANTS)
    common.write_json(out, "table", {"table": args.table, "machine": machine, "variants": VARIANTS, "rows": rows})
    lines = [
        f"# Table {args.table}: adapting the DMP itself on peg_insertion",
        "",
        f"Device {machine['device']}, load {machine['load_average_1min']} at start on {machine['cpu_count']} cores; "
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


def main(args: Args) -> list[dict]:
    unknown = [m for m in args.methods if m not in (*SEARCH_METHODS, "residual")]
    if unknown:
        raise SystemExit(f"error: --methods {' '.join(unknown)}: valid: {', '.join((*SEARCH_METHODS, 'residual'))}")
    bad = [v for v in args.variants if v not in VARIANTS]
    if bad:
        raise SystemExit(f"error: --variants {' '.join(bad)}: valid: {', '.join(VARIANTS)}")
    if args.episodes < 1 or args.rollouts < 2 or args.seeds < 1:
        raise SystemExit("error: --episodes >= 1, --rollouts >= 2 and --seeds >= 1 are needed")
    out = Path(args.out)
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


if __name__ == "__main__":
    main(common.cli(Args))

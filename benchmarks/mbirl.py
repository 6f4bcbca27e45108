"""Seed 000's MBIRL table on the placing task: the final keypoint distance to the demonstration of the
actions optimised on each learned cost (weighted, time-dependent, RBF) and on the default cost, from the
demonstration's start and an unseen one, mean ± std over seeds, for each inner-loop model.

    python -u benchmarks/mbirl.py --out runs/mbirl                 # models mjx and learned (a GPU job)
    python -u benchmarks/mbirl.py --quick --out runs/mbirl_quick   # 2-core CPU, minutes

The demonstration is the placing expert's episode from `env.start(0)`; its keypoints z_demo [T, K, 3] and
its final keypoints z_goal are all the costs see. Per model, the three costs are learnt at once by the
bi-level loop (rlfd/irl/bilevel.py: `inner_steps` SGD steps on the actions through the model, `outer_steps`
Adam steps on ψ through the unrolled inner loop), every seed from its own initial actions, in one vmap.
Then, from each start, the inner loop optimises the actions on each cost through the same model, and they
are executed in MJX (the task itself): the table gives the distance, in cm, between the executed final
keypoints and the expert's own from that start (mean over the K keypoints; both end at the placement), and
the trajectory's mean distance to that demonstration.

Models (`--models`): `mjx` (the rollout through MJX itself), `learned` (rlfd/irl/dynamics.py's keypoint
MLP, fit to random rollouts first), `commanded` (the task's commanded-motion model,
`Placing.commanded_keypoints`). The mjx model's bi-level program differentiates MJX twice: on a 2-core
CPU it took 90 s to trace, 5.4 min to compile and 44 s per outer step (15 rows, the tests' XLA flags), so
`--quick` leaves it out and runs `learned` and `commanded` with fewer steps.

Writes OUT/table.json, OUT/table.md and OUT/trajectories.png (the demonstration's keypoints against those
reproduced by each cost, seed 0, per start and model).
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

import common
import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

import envs
from rlfd.irl import bilevel, costs

COSTS = ("weighted", "time_dependent", "rbf", "default")
# The seed's table (final distance to the demonstration, its units; start 1 / start 2): for reference.
SEED = {
    "weighted": ("40.99 (9.08)", "3.61 (0.40)"),
    "time_dependent": ("6.12 (0.94)", "3.53 (0.21)"),
    "rbf": ("4.26 (1.20)", "4.40 (0.15)"),
    "default": ("26.96 (5.41)", "15.76 (1.34)"),
}


@dataclasses.dataclass(frozen=True)
class Args:
    out: str = "runs/mbirl"
    quick: bool = False  # 2-core CPU: models learned and commanded, fewer steps
    models: tuple[str, ...] = ()  # empty: mjx and learned (quick: learned and commanded)
    seeds: int = 5
    inner_steps: int = 10
    inner_lr: float = 0.05
    outer_steps: int = 0  # 0: 60 (quick 40)
    outer_lr: float = 0.1
    model_episodes: int = 0  # random episodes the keypoint model is fit to; 0: 1024 (quick 256)
    model_steps: int = 0  # its Adam steps; 0: 4000 (quick 1500)
    seed: int = 0


def _settings(args: Args) -> dict:
    quick = args.quick
    return {
        "models": args.models or (("learned", "commanded") if quick else ("mjx", "learned")),
        "outer_steps": args.outer_steps or (40 if quick else 60),
        "model_episodes": args.model_episodes or (256 if quick else 1024),
        "model_steps": args.model_steps or (1500 if quick else 4000),
    }


def _stack(a, b, rows):
    """Per row, the leaf of a (row 0) or b (row 1): rows an int array."""
    return jax.tree.map(lambda x, y: jnp.stack([x, y])[rows], a, b)


def main(args: Args) -> dict:
    settings = _settings(args)
    unknown = set(settings["models"]) - set(bilevel.MODELS)
    if unknown:
        raise SystemExit(f"--models {sorted(unknown)}: valid are mjx, learned, commanded")
    config = bilevel.BilevelConfig(
        inner_steps=args.inner_steps,
        inner_lr=args.inner_lr,
        outer_steps=settings["outer_steps"],
        outer_lr=args.outer_lr,
    )
    config.validate()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    env = envs.make("placing")
    horizon, k, a = env.horizon, env.num_keypoints, env.action_size
    starts = (env.start(0), env.start(1))
    expert = env.demonstrator()

    def play(start, actions):
        """The keypoints MJX reaches from `start` under `actions` [T, A]."""
        return bilevel.mjx_rollout(env, start)(actions)

    def demo(start):
        def body(s, _):
            _, action = expert.act({}, s)
            n = env.step(s, action)
            return n, (env.keypoints(n), n.metrics["success"])

        return jax.lax.scan(body, start, None, length=horizon)[1]

    both = _stack(*starts, jnp.arange(2))
    z_demo, demo_success = jax.device_get(jax.jit(jax.vmap(demo))(both))
    z_goal = jnp.asarray(z_demo[0, -1])
    timings = {"demonstrations_s": time.perf_counter() - t_start}
    play_rows = jax.jit(jax.vmap(play))

    keys = jax.random.split(jax.random.PRNGKey(args.seed), args.seeds)
    u0 = jax.vmap(lambda key: bilevel.initial_actions(key, horizon, a, config))(keys)
    initial = {name: costs.make_cost(name, horizon, k) for name in COSTS}
    results, trajectories, model_info = {}, {}, {}
    for model in settings["models"]:
        t0 = time.perf_counter()
        key = jax.random.fold_in(jax.random.PRNGKey(args.seed), 1)
        origins, rollout_of, info = bilevel.inner_model(
            env, model, starts, key, settings["model_episodes"], settings["model_steps"]
        )
        if info:
            model_info[model] = info
        timings[f"{model}_model_s"] = time.perf_counter() - t0
        print(f"{model}: inner-loop model ready in {timings[f'{model}_model_s']:.1f} s", file=sys.stderr, flush=True)
        programs = bilevel.weight_programs(rollout_of, config)
        bar = tqdm(total=config.outer_steps, desc=f"{model}: outer steps", unit="step", file=sys.stderr)
        t_outer = time.perf_counter()

        def on_step(i, value, model=model, bar=bar, t_outer=t_outer):
            jax.block_until_ready(value)  # the bar counts finished steps
            if i == 0:  # tracing and compiling the bi-level program, then its first step
                timings[f"{model}_first_outer_step_s"] = time.perf_counter() - t_outer
                bar.write(
                    f"{model}: first outer step (compile included) {timings[f'{model}_first_outer_step_s']:.1f} s"
                )
            bar.update(1)

        learned, losses = bilevel.learn_costs(
            initial, programs, origins[0], z_goal, jnp.asarray(z_demo[0]), u0, config, on_step=on_step
        )
        jax.block_until_ready(losses)
        bar.close()
        t_learn = time.perf_counter() - t0
        # Evaluation rows: every cost x start x seed.
        weights, rows_start, names = [], [], []
        for name in COSTS:
            per_seed = (
                jax.vmap(lambda c: costs.weights_of(c, horizon, k))(learned[name])
                if name in learned
                else jnp.broadcast_to(costs.weights_of(initial[name], horizon, k), (args.seeds, horizon, k, 3))
            )
            for s in (0, 1):
                weights.append(per_seed)
                rows_start += [s] * args.seeds
                names += [(name, s)]
        rows_start = jnp.asarray(rows_start)
        n_rows = len(rows_start)
        actions = programs[1](
            jnp.concatenate(weights),
            _stack(*origins, rows_start),
            jnp.broadcast_to(z_goal, (n_rows, k, 3)),
            jnp.tile(u0, (len(COSTS) * 2, 1, 1)),
        )
        z = np.asarray(play_rows(_stack(*starts, rows_start), actions))
        timings[f"{model}_s"] = time.perf_counter() - t0
        timings[f"{model}_learning_s"] = t_learn
        z = z.reshape(len(COSTS), 2, args.seeds, horizon, k, 3)
        results[model] = {}
        for i, name in enumerate(COSTS):
            results[model][name] = {}
            for s in (0, 1):
                final = 100 * np.linalg.norm(z[i, s, :, -1] - z_demo[s, -1], axis=-1).mean(-1)  # cm, per seed
                path = 100 * np.linalg.norm(z[i, s] - z_demo[s], axis=-1).mean((-1, -2))
                results[model][name][f"start{s + 1}"] = {
                    "final_cm": final.tolist(),
                    "final_mean": float(final.mean()),
                    "final_std": float(final.std()),
                    "trajectory_cm_mean": float(path.mean()),
                }
            if name in losses:
                lo = np.asarray(losses[name])
                results[model][name]["outer_loss_first_last"] = [float(lo[:, 0].mean()), float(lo[:, -1].mean())]
                # A non-finite outer gradient leaves ψ NaN: the inner loop's actions are then NaN, which the
                # env's fault guard refuses (it keeps the start state), so the row's distances mean nothing.
                finite = all(bool(np.isfinite(np.asarray(v)).all()) for v in jax.tree.leaves(learned[name]))
                results[model][name]["parameters_finite"] = finite
        trajectories[model] = z[:, :, 0]  # seed 0: [cost, start, T, K, 3]
        _write(out, args, settings, config, results, timings, model_info, demo_success, t_start)
    _plot(out, z_demo, trajectories)
    return _write(out, args, settings, config, results, timings, model_info, demo_success, t_start)


def _write(out, args, settings, config, results, timings, model_info, demo_success, t_start) -> dict:
    record = {
        "task": "placing",
        "settings": {**settings, "seeds": args.seeds, "bilevel": dataclasses.asdict(config), "quick": args.quick},
        "demonstration_placed": [float(demo_success[s, -1]) for s in (0, 1)],
        "results": results,
        "keypoint_model": model_info,
        "timings_s": timings,
        "wall_s": time.perf_counter() - t_start,
        "machine": common.machine(),
        "seed_table": SEED,
    }
    common.write_json(out, "table", record)
    lines = [
        f"# MBIRL on placing: final keypoint distance to the demonstration (cm, mean ± std over {args.seeds} seeds)",
        "",
        "| model | cost | start 1 (the demo's) | start 2 (unseen) | trajectory, start 1 / 2 (cm) | seed, 1 / 2 |",
        "|---|---|---|---|---|---|",
    ]
    for model, per_cost in results.items():
        for name in COSTS:
            r = per_cost[name]
            cells = [f"{r[s]['final_mean']:.2f} ± {r[s]['final_std']:.2f}" for s in ("start1", "start2")]
            if not r.get("parameters_finite", True):
                cells = [c + " (ψ NaN)" for c in cells]
            path = f"{r['start1']['trajectory_cm_mean']:.2f} / {r['start2']['trajectory_cm_mean']:.2f}"
            lines.append(f"| {model} | {name} | {cells[0]} | {cells[1]} | {path} | {SEED[name][0]} / {SEED[name][1]} |")
    m = record["machine"]
    lines += [
        "",
        common.machine_line(m) + "; wall "
        f"{record['wall_s']:.0f} s ({', '.join(f'{k} {v:.0f} s' for k, v in timings.items())}).",
    ]
    (out / "table.md").write_text("\n".join(lines) + "\n")
    return record


def _plot(out: Path, z_demo: np.ndarray, trajectories: dict) -> None:
    plt = common.pyplot()
    models = list(trajectories)
    fig, axes = plt.subplots(2, 2 * len(models), figsize=(5 * 2 * len(models), 8), squeeze=False)
    for j, model in enumerate(models):
        for s in (0, 1):
            xy, height = axes[s, 2 * j], axes[s, 2 * j + 1]
            for kp, style in ((0, "-"), (2, ":")):  # a capsule end and the palm
                xy.plot(z_demo[s, :, kp, 0], z_demo[s, :, kp, 1], "k" + style, lw=2, label="demo" if kp == 0 else None)
                height.plot(z_demo[s, :, kp, 2], "k" + style, lw=2)
                for i, name in enumerate(COSTS):
                    z = trajectories[model][i, s]
                    xy.plot(z[:, kp, 0], z[:, kp, 1], style, color=f"C{i}", label=name if kp == 0 else None)
                    height.plot(z[:, kp, 2], style, color=f"C{i}")
            xy.set_title(f"{model}, start {s + 1}: keypoints x-y (m)")
            height.set_title(f"{model}, start {s + 1}: height (m) against step")
            xy.set_aspect("equal")
            xy.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "trajectories.png", dpi=90)


if __name__ == "__main__":
    record = main(common.cli(Args))
    print(json.dumps({k: record[k] for k in ("timings_s", "wall_s")}, indent=1))

"""Train a residual policy on a behavioural prior: `python train.py --help`.

Every seed trains inside one `jax.vmap`, compiled once; the host only loops over chunks
(an evaluation and a checkpoint each) to draw the progress bar and write the outputs.
"""

from __future__ import annotations

import dataclasses
import pathlib
import sys
import time

import numpy as np
import tyro


def over_seeds(fn, n_seeds: int):
    """`jax.vmap(fn)` over a leading seed axis. One seed runs unbatched with the axis added back: a vmap
    over a size-1 axis doubled the step time of MJX on CPU (measured 6.1 s vs 3.2 s per update)."""
    import jax
    import jax.numpy as jnp

    if n_seeds > 1:
        return jax.vmap(fn)

    def single(x):
        out = fn(jax.tree.map(lambda a: a[0], x))
        return jax.tree.map(lambda a: jnp.asarray(a)[None], out)

    return single


def run(config, progress: bool = True, resume: bool = False) -> dict:
    """Trains `config` and writes its outputs; returns the results dict (also results.json).
    With `resume`, continues from the newest readable checkpoint in `config.out`."""
    import jax
    import jax.numpy as jnp
    from tqdm import tqdm

    from rlfd import results as results_lib
    from rlfd.checkpoint import Checkpointer
    from rlfd.experiment import build_env
    from rlfd.ppo import PPO

    t_start = time.time()
    out = pathlib.Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    metrics_path = out / "metrics.jsonl"

    env, prior_record = build_env(config)
    ppo = PPO(config, env)
    seeds = [config.seed + i for i in range(config.seeds)]
    keys = jnp.stack([jax.random.PRNGKey(s) for s in seeds])

    t_compile = time.time()
    state = jax.jit(over_seeds(ppo.init, len(seeds)))(keys)
    chunk = jax.jit(over_seeds(ppo.train_chunk, len(seeds))).lower(state).compile()
    evaluate_prior = jax.jit(over_seeds(lambda s: ppo.evaluate(s, zero_residual=True), len(seeds))).lower(
        state).compile()
    compile_time = time.time() - t_compile

    base = jax.device_get(evaluate_prior(state))
    checkpointer = Checkpointer(out / "checkpoints")
    rows: list[dict] = []
    start = 0
    if resume:
        state, _, start = checkpointer.restore_latest_good(state)
        rows = [r for r in results_lib.read_jsonl(metrics_path) if r["chunk"] < start]
    metrics_path.write_text("")
    results_lib.append_jsonl(metrics_path, rows)
    train_time = 0.0
    bar = tqdm(range(start, config.num_evals), desc=f"{config.env} {config.base}+{config.corrections}",
               unit="chunk", disable=not progress, dynamic_ncols=True, initial=start, total=config.num_evals)
    for i in bar:
        t0 = time.time()
        state, metrics = chunk(state)
        metrics = jax.device_get(metrics)
        train_time += time.time() - t0
        if not np.all(np.isfinite(metrics["total_loss"])):
            bad = [s for s, v in zip(seeds, metrics["total_loss"]) if not np.isfinite(v)]
            raise FloatingPointError(f"loss became NaN/Inf in chunk {i} (seeds {bad}); "
                                     f"last good checkpoint kept in {checkpointer.directory}")
        wall = time.time() - t_start
        chunk_rows = [{"seed": s, "chunk": i, "wall_time_s": round(wall, 3),
                       **{k: float(np.asarray(v)[j]) for k, v in metrics.items()}} for j, s in enumerate(seeds)]
        for r in chunk_rows:
            r["env_steps"] = int(r["env_steps"])
        results_lib.append_jsonl(metrics_path, chunk_rows)
        rows += chunk_rows
        checkpointer.save(i + 1, state, {"config": dataclasses.asdict(config), "chunk": i})
        steps_done = (i + 1 - start) * config.updates_per_eval * config.env_steps_per_update * len(seeds)
        bar.set_postfix(success=f"{np.mean(metrics['eval_success']):.2f}",
                        train=f"{np.mean(metrics['train_success']):.2f}",
                        steps_s=f"{steps_done / train_time:,.0f}")
    bar.close()
    checkpointer.close()
    if start == config.num_evals:  # resumed a finished run: report its last evaluation
        metrics = {k: np.array([r[k] for r in rows if r["chunk"] == start - 1]) for k in ("eval_success",)}

    success = [float(x) for x in metrics["eval_success"]]
    env_steps = config.total_env_steps
    trained = (config.num_evals - start) * config.updates_per_eval * config.env_steps_per_update  # this process
    device = jax.devices()[0]
    results = {
        "env": config.env,
        "config": dataclasses.asdict(config),
        "prior": prior_record,
        "seeds": seeds,
        "success_rate": success,
        "success_rate_mean": float(np.mean(success)),
        "success_rate_std": float(np.std(success)),
        "base_success_rate": [float(x) for x in base["success"]],
        "eval_episodes": config.eval_episodes,
        "env_steps": env_steps,
        "env_steps_total": env_steps * len(seeds),
        "wall_time_s": round(time.time() - t_start, 2),
        "compile_time_s": round(compile_time, 2),
        "train_time_s": round(train_time, 2),
        "resumed_from_chunk": start if resume else None,
        "env_steps_per_s": round(trained * len(seeds) / max(train_time, 1e-9), 1),
        "physics_steps_per_s": round(trained * len(seeds) * env.env.n_substeps / max(train_time, 1e-9), 1),
        "device": f"{device.platform}:{device.device_kind}",
        "jax_version": jax.__version__,
    }
    results_lib.write_json_atomic(out / "results.json", results)
    results_lib.plot_learning_curves(rows, results["base_success_rate"], out / "learning_curve.png",
                                     f"{config.env}: {config.base} + {config.corrections} residual")
    return results


def resumed_config(directory: str):
    """The config a run in `directory` was started with (stored in its checkpoints)."""
    from rlfd.checkpoint import Checkpointer
    from rlfd.config import ConfigError, TrainConfig

    ckpt = pathlib.Path(directory) / "checkpoints"
    if not ckpt.is_dir() or not any(p.name.isdigit() for p in ckpt.iterdir()):
        raise ConfigError(f"--resume {directory}: no checkpoints/ with a saved chunk in it; "
                          f"start a run with --out {directory} first")
    try:
        meta = Checkpointer(ckpt).latest_metadata()
    except FileNotFoundError as e:
        raise ConfigError(f"--resume {directory}: {e}") from None
    fields = {f.name for f in dataclasses.fields(TrainConfig)}
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in meta["config"].items() if k in fields}
    return dataclasses.replace(TrainConfig(**values), out=str(directory), resume="")


def main(argv: list[str] | None = None) -> int:
    from rlfd.config import ConfigError, TrainConfig, validate

    config = tyro.cli(TrainConfig, args=argv)
    resume = bool(config.resume)
    try:
        if resume:
            config = resumed_config(config.resume)
        elif (pathlib.Path(config.out) / "checkpoints").is_dir():
            raise ConfigError(f"--out {config.out} already holds a run; continue it with --resume {config.out} "
                              f"or choose another --out (nothing is overwritten)")
        validate(config)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    r = run(config, resume=resume)
    print(f"success {r['success_rate_mean']:.3f} +- {r['success_rate_std']:.3f} over {len(r['seeds'])} seed(s) "
          f"(prior alone {np.mean(r['base_success_rate']):.3f}); {r['env_steps_per_s']:,.0f} env steps/s, "
          f"compile {r['compile_time_s']:.0f} s, wall {r['wall_time_s']:.0f} s on {r['device']}; "
          f"outputs in {config.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

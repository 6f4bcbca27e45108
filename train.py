"""Train a residual policy on a behavioural prior, and evaluate one.

    python train.py --help                      # train (the default command)
    python train.py eval --checkpoint DIR       # evaluate an exported policy, optionally render a video

Every seed trains inside one `jax.vmap`, compiled once; the host only loops over chunks
(an evaluation and a checkpoint each) to draw the progress bar and write the outputs.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import pathlib
import sys
import time

import numpy as np
import tyro

TRAIN_DESCRIPTION = ("Train a residual policy by PPO on top of a behavioural prior, in one compiled loop. "
                     "Evaluate or film a trained policy with `train.py eval --checkpoint DIR` "
                     "(see `train.py eval --help`).")
EXIT_USER_ERROR = 2
EXIT_NAN = 3


def over_seeds(fn, n_seeds: int, spmd_axis_name: str | None = None):
    """`jax.vmap(fn)` over a leading seed axis. One seed runs unbatched with the axis added back: a vmap
    over a size-1 axis doubled the step time of MJX on CPU (measured 6.1 s vs 3.2 s per update).
    `spmd_axis_name`: the mesh axis the seed axis is split over (sharding constraints inside `fn` keep it)."""
    import jax
    import jax.numpy as jnp

    if n_seeds > 1:
        return jax.vmap(fn, spmd_axis_name=spmd_axis_name)

    def single(x):
        out = fn(jax.tree.map(lambda a: a[0], x))
        return jax.tree.map(lambda a: jnp.asarray(a)[None], out)

    return single



PROGRAMS = ("train_updates", "evaluate", "init")  # train.py's compiled programs, the longest compile first
# XLA options per program on a GPU (absent: XLA's defaults). The evaluation's compile is the last to end
# (it is lowered second and contends with the updates'); without autotuning and Triton GEMMs it compiles
# faster (a PPO update compiled so: 26% less compile, 13% slower, H100), which costs little as the
# evaluation is ~5% of a chunk. The updates keep XLA's defaults: their speed is the training throughput.
# Measured in benchmarks/README.md ("Compile: pipelined threads, XLA options per program").
_FAST_COMPILE = {"xla_gpu_autotune_level": 0, "xla_gpu_enable_triton_gemm": False}
GPU_COMPILER_OPTIONS: dict[str, dict] = {"evaluate": _FAST_COMPILE, "init": _FAST_COMPILE}
GPU_FAST_COMPILER_OPTIONS: dict[str, dict] = {name: _FAST_COMPILE for name in PROGRAMS}  # --fast-compile


def program_compiler_options(backend: str, fast_compile: bool) -> dict[str, dict]:
    """XLA options per program train.py compiles with on `backend` (absent: XLA's defaults)."""
    if backend != "gpu":
        return {}
    return GPU_FAST_COMPILER_OPTIONS if fast_compile else GPU_COMPILER_OPTIONS


def compile_programs(ppo, n_seeds: int, mesh, keys, threads: bool | None = None,
                     compiler_options: dict[str, dict] | None = None) -> dict:
    """train.py's three programs for `n_seeds` seeds on `mesh`, compiled ahead of time: `init` (keys ->
    state; no physics but the envs' reset), `train_updates` (a chunk of updates) and `evaluate` ((state,
    zero_residual flags) -> (metrics, observation statistics); one program for the prior's row, whose
    statistics seed the normaliser (PPO.with_prior_statistics), and every chunk's evaluation). The
    physics is compiled into two of them. Each is traced and lowered in turn (Python, holding the GIL);
    XLA then compiles them one after another, or with `threads` each in its own thread as soon as it is
    lowered, so the longest compile (the updates, lowered first) overlaps the tracing of the other two
    (None: threads on an accelerator, in turn on a CPU). `benchmarks/compile_time.py --compile-threads`
    compares the two: on one H200 at 2048 envs threads took 0.47-0.69x the sequential time (peg, gear,
    RJ-45); on a 2-core CPU, where XLA's compile already uses both cores, 1.02x.
    `compiler_options`: program name -> XLA options (None: on a GPU GPU_COMPILER_OPTIONS, or with the
    config's fast_compile GPU_FAST_COMPILER_OPTIONS; none elsewhere).
    Also returns the state's shape and shardings and `timings` (s): lower, compile, total."""
    import concurrent.futures

    import jax
    import jax.numpy as jnp

    from rlfd import sharding

    if threads is None:
        threads = jax.default_backend() != "cpu"
    if compiler_options is None:
        compiler_options = program_compiler_options(jax.default_backend(), ppo.config.fast_compile)
    unknown = sorted(set(compiler_options) - set(PROGRAMS))
    if unknown:
        raise ValueError(f"compiler_options for {unknown}: no such program; valid: {list(PROGRAMS)}")
    axis = sharding.SEED_AXIS
    t0 = time.perf_counter()
    # One function object for the shape and the compile: jit's tracing cache then traces init once.
    init_fn = over_seeds(ppo.init, n_seeds, axis)
    state_shape = jax.eval_shape(init_fn, keys)
    state_sharding = sharding.train_state_shardings(state_shape, mesh)
    replicated = sharding.replicated(mesh)
    flag_sharding = sharding.seed_sharding(mesh)
    lowerings = {  # the longest compile first
        "train_updates": lambda: jax.jit(over_seeds(ppo.train_updates, n_seeds, axis),
                                         in_shardings=(state_sharding,),
                                         out_shardings=(state_sharding, replicated)).lower(state_shape),
        "evaluate": lambda: jax.jit(over_seeds(lambda s_z: ppo.evaluate_and_observe(*s_z), n_seeds, axis),
                                    in_shardings=((state_sharding, flag_sharding),),
                                    out_shardings=(replicated, state_sharding.normalizer)).lower(
            (state_shape, jax.ShapeDtypeStruct((n_seeds,), jnp.bool_))),
        "init": lambda: jax.jit(init_fn, out_shardings=state_sharding).lower(keys),
    }

    def timed_compile(name, low):
        t = time.perf_counter()
        return low.compile(compiler_options.get(name)), time.perf_counter() - t

    lower_s = {"init_shape": time.perf_counter() - t0}
    compiled = {}
    with concurrent.futures.ThreadPoolExecutor(len(lowerings)) as pool:
        for name, lower in lowerings.items():
            t = time.perf_counter()
            low = lower()
            lower_s[name] = time.perf_counter() - t
            # XLA compiles outside the GIL: in threads the next program traces meanwhile.
            compiled[name] = pool.submit(timed_compile, name, low) if threads else timed_compile(name, low)
        if threads:
            compiled = {name: future.result() for name, future in compiled.items()}
    t_done = time.perf_counter()
    return {**{name: c for name, (c, _) in compiled.items()}, "state_shape": state_shape,
            "state_sharding": state_sharding, "flag_sharding": flag_sharding, "threads": threads,
            "compiler_options": compiler_options,
            "timings": {"lower_s": sum(lower_s.values()), "compile_s": t_done - t0 - sum(lower_s.values()),
                        "total_s": t_done - t0, "lower_s_per_program": lower_s,
                        "compile_s_per_program": {name: s for name, (_, s) in compiled.items()}}}


def run(config, progress: bool = True, resume: bool = False) -> dict:
    """Trains `config` and writes its outputs; returns the results dict (also results.json).
    With `resume`, continues from the newest readable checkpoint in `config.out`."""
    import jax
    from tqdm import tqdm

    from rlfd import results as results_lib
    from rlfd import sharding
    from rlfd.checkpoint import Checkpointer
    from rlfd.demos import save_demo
    from rlfd.experiment import build
    from rlfd.policy import export_policy
    from rlfd.ppo import PPO

    from rlfd.config import resolve

    config = resolve(config)  # the task's own horizon and demo count filled in: what is logged
    t_start = time.time()
    out = pathlib.Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    metrics_path = out / "metrics.jsonl"
    writes = sharding.is_main_process()  # of several processes, only process 0 writes outputs

    experiment = build(config)
    env, prior_record = experiment.env, experiment.prior_record
    if experiment.demo is not None and writes:
        save_demo(out / "demo.npz", experiment.demo)
    if writes:  # before training: a run stopped early still says what it was (benchmarks/compare_runs.py)
        results_lib.write_json_atomic(out / "config.json", dataclasses.asdict(config))
    seeds = [config.seed + i for i in range(config.seeds)]
    # The state lives on a ('seed', 'env') mesh of the run's devices (rlfd/sharding.py): env states split
    # over both axes, the rest over seeds; metrics come back replicated so every process can read them.
    mesh = sharding.make_mesh(sharding.num_devices(config), len(seeds))
    ppo = PPO(config, env, mesh, experiment.initial_policy)
    keys = sharding.put(np.stack([np.asarray(jax.random.PRNGKey(s)) for s in seeds]), sharding.seed_sharding(mesh))
    n = len(seeds)
    t_compile = time.time()
    programs = compile_programs(ppo, n, mesh, keys)
    init, updates, evaluate = programs["init"], programs["train_updates"], programs["evaluate"]
    flag_sharding = programs["flag_sharding"]
    replicated = sharding.replicated(mesh)
    refined = config.strategy == "refined"
    prior_only = sharding.put(np.full(n, not refined), flag_sharding)
    with_residual = sharding.put(np.zeros(n, bool), flag_sharding)
    compile_time = time.time() - t_compile
    sharding.barrier("compiled")  # several processes: all compiled before the first collective
    state = init(keys)
    base, statistics = evaluate((state, prior_only))
    state = ppo.with_prior_statistics(state, statistics)  # before any resume: a restore replaces it
    base = jax.device_get(base)
    checkpointer = Checkpointer(out / "checkpoints")
    rows: list[dict] = []
    start = 0
    if resume:
        state, _, start = checkpointer.restore_latest_good(state)
        rows = [r for r in results_lib.read_jsonl(metrics_path) if r["chunk"] < start]
    if writes:
        results_lib.write_jsonl_atomic(metrics_path, rows)  # the rows of the chunks kept, never half of them
    writers = _tensorboard_writers(out, seeds) if config.tensorboard and writes else None
    train_time = 0.0
    bar = tqdm(range(start, config.num_evals), desc=f"{config.env} {run_label(config)}",
               unit="chunk", disable=not (progress and writes), dynamic_ncols=True, initial=start,
               total=config.num_evals)
    for i in bar:
        t0 = time.time()
        state, metrics = updates(state)
        evaluated, _ = evaluate((state, with_residual))  # queued behind the updates: no host sync between
        metrics, evaluated = jax.device_get((metrics, evaluated))
        metrics.update({f"eval_{k}": v for k, v in evaluated.items()})
        train_time += time.time() - t0
        first_bad = np.asarray(metrics.pop("first_nonfinite_update"))
        if np.any(first_bad >= 0) or not np.all(np.isfinite(metrics["total_loss"])):
            bar.close()
            checkpointer.close()
            bad = [s for s, u in zip(seeds, first_bad) if u >= 0]
            # 1-based over the run; a loss that is non-finite only in the chunk's mean counts as its first update
            update = i * config.updates_per_eval + (int(first_bad[first_bad >= 0].min()) if bad else 0) + 1
            kept = checkpointer.latest_step()
            raise FloatingPointError(
                f"the PPO loss became NaN/Inf at update {update} of {config.num_evals * config.updates_per_eval} "
                f"(chunk {i}, seeds {bad}); training stopped, nothing of that chunk was saved; "
                + (f"the last good checkpoint (chunk {kept}) is kept in {checkpointer.directory}" if kept
                   else "no checkpoint had been written yet"))
        wall = time.time() - t_start
        chunk_rows = [{"seed": s, "chunk": i, "wall_time_s": round(wall, 3),
                       **{k: float(np.asarray(v)[j]) for k, v in sorted(metrics.items())}} for j, s in enumerate(seeds)]
        for r in chunk_rows:
            r["env_steps"] = int(r["env_steps"])
        if writes:
            results_lib.append_jsonl(metrics_path, chunk_rows)
        if writers is not None:
            results_lib.log_tensorboard(writers, chunk_rows)
        rows += chunk_rows
        checkpointer.save(i + 1, state, {"config": dataclasses.asdict(config), "chunk": i})
        steps_done = (i + 1 - start) * config.updates_per_eval * config.env_steps_per_update * len(seeds)
        bar.set_postfix(success=f"{np.mean(metrics['eval_success']):.2f}",
                        train=f"{np.mean(metrics['train_success']):.2f}",
                        steps_s=f"{steps_done / train_time:,.0f}")
    bar.close()
    checkpointer.close()
    if writers is not None:
        for w in writers.values():
            w.close()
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
        "compile_threads": programs["threads"],
        # Tracing and lowering against XLA's compile (s): a persistent-cache hit saves only the latter.
        "compile_timings": {k: (round(v, 2) if isinstance(v, float) else {n: round(t, 2) for n, t in v.items()})
                            for k, v in programs["timings"].items()},
        "compiler_options": programs["compiler_options"],
        "train_time_s": round(train_time, 2),
        "resumed_from_chunk": start if resume else None,
        "env_steps_per_s": round(trained * len(seeds) / max(train_time, 1e-9), 1),
        "physics_steps_per_s": round(trained * len(seeds) * getattr(env, "env", env).n_substeps
                                     / max(train_time, 1e-9), 1),
        "device": f"{device.platform}:{device.device_kind}",
        "devices": mesh.size,
        "mesh": dict(mesh.shape),
        "processes": jax.process_count(),
        "jax_version": jax.__version__,
    }
    # The exported policy is the best seed's (ties: the first), loadable without any training state.
    best = int(np.argmax(success))
    pick = jax.jit(lambda tree: jax.tree.map(lambda x: x[best], tree), out_shardings=replicated)
    normalizer, policy_params = jax.device_get(pick((state.normalizer, state.params.policy)))
    results["policy"] = {"directory": str(out / "policy"), "seed": seeds[best]}
    if not writes:
        return results
    export_policy(out / "policy", config, normalizer, policy_params, env.observation_size,
                  env.action_size, experiment.demo,
                  {"seed": seeds[best], "success_rate": success[best], "eval_episodes": config.eval_episodes,
                   "env_steps": env_steps, "prior": prior_record},
                  msvf_policy=experiment.base_params)
    results_lib.write_json_atomic(out / "results.json", results)
    results_lib.plot_learning_curves(rows, results["base_success_rate"], out / "learning_curve.png",
                                     f"{config.env}: {run_label(config)}",
                                     base_return=[float(x) for x in base["return"]],
                                     policy_label="residual" if experiment.has_base else "policy",
                                     base_label=("cloned MLP before PPO" if refined else "prior alone")
                                     if experiment.has_base or refined else "zero action")
    return results


def run_label(config) -> str:
    """How the run's policy is made, for titles: base + corrections (pose tasks) or base + strategy."""
    import envs

    kind = envs.action_kind(config.env)
    if kind == "target_pose":
        return f"{config.base} + {config.corrections} residual"
    if kind == "cartesian_velocity":
        return "refined BC MLP" if config.strategy == "refined" else f"{config.base} + {config.strategy} residual"
    return "policy alone (no base)"


def _tensorboard_writers(out: pathlib.Path, seeds: list[int]) -> dict:
    from tensorboardX import SummaryWriter

    return {s: SummaryWriter(str(out / "tensorboard" / f"seed_{s}")) for s in seeds}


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


def parse(config_class, argv: list[str] | None, prog: str, description: str | None = None):
    """tyro's parse, with its boxed error turned into one `error:` line (exit 2); --help prints as usual."""
    import difflib

    from rlfd.config import ConfigError

    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            return tyro.cli(config_class, args=argv, prog=prog, description=description)
    except SystemExit as e:
        if e.code in (0, None):
            sys.stderr.write(err.getvalue())
            raise
        # The box's text up to its first divider, on one line.
        body = []
        for line in err.getvalue().splitlines()[1:]:
            text = line.strip().strip("│").strip()
            if text.startswith("─") or line.strip().startswith("╰"):
                break
            body.append(text)
        message = " ".join(" ".join(body).split())
        flags = ["--" + f.name.replace("_", "-") for f in dataclasses.fields(config_class)]
        unknown = [a.split("=")[0] for a in (argv or []) if a.startswith("--") and a.split("=")[0] not in flags]
        close = sorted({m for a in unknown for m in difflib.get_close_matches(a, flags, n=2)})
        if "Unrecognized options" in message and close:
            message += f"; did you mean {' or '.join(close)}?"
        raise ConfigError(message + f" (see {prog} --help)") from None


def evaluate_policy(config) -> dict:
    """`train.py eval`: the exported policy and its prior alone on the same fresh episodes, and a video."""
    import jax
    import jax.numpy as jnp

    from rlfd import evaluation, results as results_lib
    from rlfd.policy import load_policy

    t_start = time.time()
    policy = load_policy(config.checkpoint)
    env = policy.make_env()
    length = policy.config.episode_length
    if config.video:  # fail before evaluating if offscreen rendering is unavailable
        from rlfd.render import make_renderer

        make_renderer(getattr(env, "env", env).mj_model, config.width, config.height).close()
    keys = jax.random.split(jax.random.PRNGKey(config.seed), config.episodes)
    run_eval = jax.jit(lambda keys, zero: evaluation.evaluate(env, policy.act, keys, length, zero),
                       static_argnums=1)
    residual = jax.device_get(run_eval(keys, False))
    prior = jax.device_get(run_eval(keys, True))
    out = {"policy": str(policy.directory), "env": policy.config.env, "episodes": config.episodes,
           "seed": config.seed, "success_rate": float(residual["success"]),
           "base_success_rate": float(prior["success"]),
           "metrics": {k: float(v) for k, v in residual.items()},
           "base_metrics": {k: float(v) for k, v in prior.items()}}
    if config.video:
        from rlfd.render import render_frames, write_video

        def keep(s):
            # Markers: the estimated goal and the base's target (pose tasks); the goal itself otherwise.
            goal = s.info.get("goal_pos", jnp.zeros(3))
            goal = jnp.zeros(3).at[: goal.shape[-1]].set(goal)
            return {"qpos": s.data.qpos, "mocap_pos": s.data.mocap_pos, "mocap_quat": s.data.mocap_quat,
                    "estimate": s.info.get("goal_estimate_pos", goal), "target": s.info.get("base_pos", goal),
                    "success": s.metrics["success"]}

        def episode(key):  # the reset state, then every control step
            _, (_, _, kept) = evaluation.rollout(env, policy.act, key, length, keep=keep)
            return jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), keep(env.reset(key)), kept)

        n = min(config.video_episodes, config.episodes)
        frames = jax.device_get(jax.jit(jax.vmap(episode))(keys[:n]))
        hold = int(round(0.5 / env.dt))  # half a second on each episode's last frame
        frames = {k: np.concatenate([np.concatenate([v[e], np.repeat(v[e][-1:], hold, 0)]) for e in range(n)])
                  for k, v in frames.items()}
        images = render_frames(getattr(env, "env", env).mj_model, frames, config.width, config.height)
        write_video(config.video, images, fps=1.0 / env.dt)
        import imageio.v2 as imageio

        still = pathlib.Path(config.video).with_suffix(".png")
        imageio.imwrite(still, images[len(images) // (2 * n)])  # mid-first-episode frame, for reports
        out["video"] = {"path": str(config.video), "frames": int(len(images)), "fps": 1.0 / env.dt,
                        "episodes": n, "still": str(still)}
    out["wall_time_s"] = round(time.time() - t_start, 2)
    path = pathlib.Path(config.out) if config.out else policy.directory / "eval.json"
    results_lib.write_json_atomic(path, out)
    out["json"] = str(path)
    return out


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["eval"] and any(a.split("=")[0] == "--video" for a in argv):
        # Before anything imports mujoco: its GL backend is fixed then, and a missing library fails the import.
        from rlfd.render import RenderError, import_mujoco_for_rendering

        try:
            import_mujoco_for_rendering()
        except RenderError as e:
            print(f"error: {e}", file=sys.stderr)
            return EXIT_USER_ERROR

    from rlfd.config import ConfigError, EvalConfig, TrainConfig, validate, validate_eval

    try:
        if argv[:1] == ["eval"]:
            from rlfd.render import RenderError

            config = parse(EvalConfig, argv[1:], "train.py eval")
            validate_eval(config)
            try:
                r = evaluate_policy(config)
            except RenderError as e:
                raise ConfigError(str(e)) from None
            video = f"; video {r['video']['path']} ({r['video']['frames']} frames)" if "video" in r else ""
            print(f"{r['env']}: success {r['success_rate']:.3f} (prior alone {r['base_success_rate']:.3f}) over "
                  f"{r['episodes']} episodes{video}; written to {r['json']}")
            return 0
        config = parse(TrainConfig, argv, "train.py", TRAIN_DESCRIPTION)
        resume = bool(config.resume)
        if resume:  # the saved config, on the devices and processes of this launch
            launch = {k: getattr(config, k) for k in ("devices", "coordinator", "num_processes", "process_id")}
            config = dataclasses.replace(resumed_config(config.resume), **launch)
        validate(config)  # a bad flag is named first, whatever --out holds
        if not resume and (pathlib.Path(config.out) / "checkpoints").is_dir():
            raise ConfigError(f"--out {config.out} already holds a run; continue it with --resume {config.out} "
                              f"or choose another --out (nothing is overwritten)")
        import jax

        from rlfd import sharding

        sharding.initialize_distributed(config)  # before anything touches a device
        sharding.validate_devices(config, jax.device_count(), jax.process_count())
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_USER_ERROR
    from envs.base import AssetError

    try:
        r = run(config, resume=resume)
    except AssetError as e:  # a task's XML asset is missing or malformed: the message names the file
        print(f"error: {e}", file=sys.stderr)
        return EXIT_USER_ERROR
    except ConfigError as e:  # found when the task is built (a value its constructor refuses)
        print(f"error: {e}", file=sys.stderr)
        return EXIT_USER_ERROR
    except FloatingPointError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_NAN
    print(f"success {r['success_rate_mean']:.3f} +- {r['success_rate_std']:.3f} over {len(r['seeds'])} seed(s) "
          f"(prior alone {np.mean(r['base_success_rate']):.3f}); {r['env_steps_per_s']:,.0f} env steps/s, "
          f"compile {r['compile_time_s']:.0f} s, wall {r['wall_time_s']:.0f} s on {r['device']}; "
          f"outputs in {config.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The one training loop: config -> experiment -> compiled programs -> chunks -> outputs.

    from rlfd.config import TrainConfig, resolve
    from rlfd.training import train

    results = train(resolve(TrainConfig(env="peg_insertion", seeds=4, out="runs/peg")))

Every seed trains inside one `jax.vmap`, compiled once. Three programs are compiled ahead of time (`init`,
`train_updates`, `evaluate`); the host only loops over chunks (updates in `checkpoints_per_eval` parts,
each followed by a checkpoint, then an evaluation) to draw the progress bar and write the outputs:
results.json, metrics.jsonl, learning_curve.png, checkpoints/, policy/, config.json, demo.npz.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import envs
from rlfd import compile_cache, residual, sharding
from rlfd.config import ConfigError, ResolvedConfig, TrainConfig, require_resolved


def over_seeds(fn, n_seeds: int, spmd_axis_name: str | None = None):
    """`jax.vmap(fn)` over a leading seed axis. One seed runs unbatched with the axis added back: a vmap
    over a size-1 axis doubled the step time of MJX on CPU (measured 6.1 s vs 3.2 s per update).
    `spmd_axis_name`: the mesh axis the seed axis is split over (sharding constraints inside `fn` keep it)."""
    if n_seeds > 1:
        return jax.vmap(fn, spmd_axis_name=spmd_axis_name)

    def single(x):
        out = fn(jax.tree.map(lambda a: a[0], x))
        return jax.tree.map(lambda a: jnp.asarray(a)[None], out)

    return single


PROGRAMS = ("train_updates", "evaluate", "init")  # the compiled programs, the longest compile first
# XLA options per program on a GPU (absent: XLA's defaults). The evaluation's compile is the last to end
# (it is lowered second and contends with the updates'); without autotuning and Triton GEMMs it compiles
# faster (a PPO update compiled so: 26% less compile, 13% slower, H100), which costs little as the
# evaluation is ~5% of a chunk. The updates keep XLA's defaults: their speed is the training throughput
# (docs/performance.md §5).
_FAST_COMPILE = {"xla_gpu_autotune_level": 0, "xla_gpu_enable_triton_gemm": False}
GPU_COMPILER_OPTIONS: dict[str, dict] = {"evaluate": _FAST_COMPILE, "init": _FAST_COMPILE}
GPU_FAST_COMPILER_OPTIONS: dict[str, dict] = {name: _FAST_COMPILE for name in PROGRAMS}  # --fast-compile


def program_compiler_options(backend: str, fast_compile: bool, env_options: dict | None = None) -> dict[str, dict]:
    """XLA options per program a run compiles with on `backend` (absent: XLA's defaults), with the task's
    `env_options` (compile_cache.env_compiler_options) added to every program."""
    base = {} if backend != "gpu" else GPU_FAST_COMPILER_OPTIONS if fast_compile else GPU_COMPILER_OPTIONS
    if not env_options:
        return base
    return {name: {**base.get(name, {}), **env_options} for name in PROGRAMS}


@residual.tracing_once()  # the task's reset traced once for the three programs (rlfd.residual.traced_once)
def compile_programs(
    learner, n_seeds: int, mesh, keys, threads: bool | None = None, compiler_options: dict[str, dict] | None = None
) -> dict:
    """A run's three programs for `n_seeds` seeds on `mesh`, compiled ahead of time: `init` (keys ->
    state; no physics but the envs' reset), `train_updates` (a chunk's part of updates) and `evaluate` ((state,
    zero_residual flags) -> (metrics, observation statistics); one program for the prior's row, whose
    statistics seed the normaliser (PPO.with_prior_statistics), and every chunk's evaluation). The
    physics is compiled into two of them. Each is traced and lowered in turn (Python, holding the GIL);
    XLA then compiles them one after another, or with `threads` each in its own thread as soon as it is
    lowered, so the longest compile (the updates, lowered first) overlaps the tracing of the other two
    (None: threads on an accelerator, where they took 0.47-0.69x the sequential time; in turn on a CPU, where
    XLA's compile already uses every core; `benchmarks/compile_time.py --compile-threads`).
    `compiler_options`: program name -> XLA options (None: on a GPU GPU_COMPILER_OPTIONS, or with the
    config's fast_compile GPU_FAST_COMPILER_OPTIONS; none elsewhere; and on a CPU the task's own, then the
    learner's own over them (Learner.cpu_compiler_options)).
    Also returns the state's shape and shardings, `timings` (s): lower, compile, total, and `reused`: the
    programs an earlier run of this process compiled (compile_cache.compile_reusing)."""
    if threads is None:
        threads = jax.default_backend() != "cpu"
    if compiler_options is None:
        env_options = compile_cache.env_compiler_options(learner.env)
        if jax.default_backend() == "cpu":
            env_options = {**env_options, **learner.cpu_compiler_options}
        compiler_options = program_compiler_options(jax.default_backend(), learner.config.fast_compile, env_options)
    unknown = sorted(set(compiler_options) - set(PROGRAMS))
    if unknown:
        raise ValueError(f"compiler_options for {unknown}: no such program; valid: {list(PROGRAMS)}")
    axis = sharding.SEED_AXIS
    t0 = time.perf_counter()
    # One function object for the shape and the compile: jit's tracing cache then traces init once.
    init_fn = over_seeds(learner.init, n_seeds, axis)
    state_shape = jax.eval_shape(init_fn, keys)
    state_sharding = sharding.train_state_shardings(state_shape, mesh)
    replicated = sharding.replicated(mesh)
    flag_sharding = sharding.seed_sharding(mesh)
    lowerings = {  # the longest compile first
        "train_updates": lambda: jax.jit(
            over_seeds(learner.train_updates, n_seeds, axis),
            in_shardings=(state_sharding,),
            out_shardings=(state_sharding, replicated),
        ).lower(state_shape),
        "evaluate": lambda: jax.jit(
            over_seeds(lambda s_z: learner.evaluate_and_observe(*s_z), n_seeds, axis),
            in_shardings=((state_sharding, flag_sharding),),
            out_shardings=(replicated, state_sharding.normalizer),
        ).lower((state_shape, jax.ShapeDtypeStruct((n_seeds,), jnp.bool_))),
        "init": lambda: jax.jit(init_fn, out_shardings=state_sharding).lower(keys),
    }

    engine = getattr(learner.env.unwrapped, "host_callback_key", None)
    devices = tuple(int(d.id) for d in mesh.devices.flat)
    reused = []

    def timed_compile(name, low):
        t = time.perf_counter()
        compiled, hit = compile_cache.compile_reusing(low, compiler_options.get(name), engine, devices)
        if hit:
            reused.append(name)
        return compiled, time.perf_counter() - t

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
    return {
        **{name: c for name, (c, _) in compiled.items()},
        "state_shape": state_shape,
        "state_sharding": state_sharding,
        "flag_sharding": flag_sharding,
        "threads": threads,
        "compiler_options": compiler_options,
        "timings": {
            "lower_s": sum(lower_s.values()),
            "compile_s": t_done - t0 - sum(lower_s.values()),
            "total_s": t_done - t0,
            "lower_s_per_program": lower_s,
            "compile_s_per_program": {name: s for name, (_, s) in compiled.items()},
        },
        "reused": sorted(reused),
    }


class Trainer:
    """One run's parts: the experiment (task, base, residual env), the seeds' mesh, the learner and its
    three compiled programs. `train` drives them through the chunks and writes the outputs; a benchmark
    may drive the same parts with its own timing.

    Args:
      config: the resolved run config (rlfd.config.resolve).
      experiment: what to train on (default: rlfd.experiment.build(config)).
    """

    def __init__(self, config: ResolvedConfig, experiment=None):
        from rlfd.agents import make_learner
        from rlfd.experiment import build

        require_resolved(config)
        self.config = config
        self.experiment = build(config) if experiment is None else experiment
        self.env = self.experiment.env
        self.seeds = [config.seed + i for i in range(config.seeds)]
        # The state lives on a ('seed', 'env') mesh of the run's devices (rlfd/sharding.py): env states split
        # over both axes, the rest over seeds; metrics come back replicated so every process can read them.
        self.mesh = sharding.make_mesh(sharding.num_devices(config), len(self.seeds))
        self.learner = make_learner(
            config, self.env, self.mesh, self.experiment.initial_policy, self.experiment.demonstrations
        )
        self.keys = sharding.put(
            np.stack([np.asarray(jax.random.PRNGKey(s)) for s in self.seeds]), sharding.seed_sharding(self.mesh)
        )
        self.programs: dict | None = None

    def compile(self) -> dict:
        """Compiles init, train_updates and evaluate (compile_programs); returns their record."""
        self.programs = compile_programs(self.learner, len(self.seeds), self.mesh, self.keys)
        n, flags = len(self.seeds), self.programs["flag_sharding"]
        self.init, self.updates, self.evaluate = (self.programs[k] for k in ("init", "train_updates", "evaluate"))
        # The base's row: refined RL's "base" is the cloned MLP, evaluated as the policy it starts as.
        self.base_only = sharding.put(np.full(n, self.config.strategy != "refined"), flags)
        self.with_residual = sharding.put(np.zeros(n, bool), flags)
        return self.programs

    def start(self):
        """The state training begins from, and the base's evaluation on the seeds' evaluation episodes
        (whose observations seed the normaliser unless normalizer_start is empty)."""
        state = self.init(self.keys)
        base, statistics = self.evaluate((state, self.base_only))
        return self.learner.with_prior_statistics(state, statistics), base

    def evaluate_policy(self, state):
        """The policy's evaluation on the seeds' fixed episodes (left on the device)."""
        evaluated, _ = self.evaluate((state, self.with_residual))
        return evaluated


def part_record(metrics: dict) -> dict[str, list]:
    """One part's metrics (per seed) as lists of Python floats: what a mid-chunk checkpoint stores, so a
    chunk's metrics come out alike whether or not the run was resumed inside it."""
    return {k: [float(x) for x in np.asarray(v).reshape(-1)] for k, v in metrics.items()}


def chunk_metrics(parts: list[dict[str, list]], evaluated: dict, updates_per_part: int) -> dict[str, np.ndarray]:
    """A chunk's metrics from its parts' (part_record) and its evaluation's: the parts' means, the last
    part's env step count, the training episodes that ended in the chunk (`train_episodes`, a sum), and
    per seed the chunk's first update with a non-finite loss (-1: none)."""
    stacked = {k: np.array([p[k] for p in parts], np.float64) for k in parts[0]}
    bad = stacked.pop("first_nonfinite_update")  # [parts, seeds], each counted within its part
    episodes = {"train_episodes": stacked.pop("train_episodes").sum(axis=0)} if "train_episodes" in stacked else {}
    offsets = np.arange(len(parts))[:, None] * updates_per_part
    counted = np.where(bad >= 0, bad + offsets, np.inf).min(axis=0)
    env_steps = stacked.pop("env_steps")[-1]
    return {
        **{k: v.mean(axis=0) for k, v in stacked.items()},
        "env_steps": env_steps,
        **episodes,
        "first_nonfinite_update": np.where(np.isfinite(counted), counted, -1).astype(int),
        **{f"eval_{k}": np.asarray(v) for k, v in evaluated.items()},
    }


def _metadata(config, chunk: int, parts: list | None = None) -> dict:
    """A checkpoint's JSON beside the state: the config, its chunk and, inside a chunk, the metrics of the
    parts trained so far (the chunk's row needs them when a resumed run finishes it)."""
    return {"config": dataclasses.asdict(config), "chunk": chunk, **({"parts": parts} if parts else {})}


def _stop_if_nonfinite(config, seeds, chunk: int, parts: list, checkpointer, bar) -> None:
    """Raises FloatingPointError, naming the first update and the seeds, if any part so far had a
    non-finite loss; nothing of that part is saved."""
    per_part = config.updates_per_checkpoint
    last = parts[-1]
    first_bad = np.asarray(last["first_nonfinite_update"])
    if not (np.any(first_bad >= 0) or not np.all(np.isfinite(last["total_loss"]))):
        return
    bar.close()
    checkpointer.close()
    bad = [s for s, u in zip(seeds, first_bad) if u >= 0]
    # 1-based over the run; a loss that is non-finite only in the part's mean counts as its first update
    done = chunk * config.updates_per_eval + (len(parts) - 1) * per_part
    update = done + (int(first_bad[first_bad >= 0].min()) if bad else 0) + 1
    kept = checkpointer.latest_step()
    raise FloatingPointError(
        f"the {config.algo.upper()} loss became NaN/Inf at update {update} of "
        f"{config.num_evals * config.updates_per_eval} "
        f"(chunk {chunk}, seeds {bad}); training stopped, nothing of that chunk was saved; "
        + (
            f"the last good checkpoint ({_checkpoint_name(kept, config.checkpoints_per_eval)}) is kept in "
            f"{checkpointer.directory}"
            if kept
            else "no checkpoint had been written yet"
        )
    )


def _checkpoint_name(step: int, parts_per_chunk: int) -> str:
    """`chunk 3`, or `chunk 3, part 1 of 2` for one written inside a chunk."""
    chunk, part = divmod(step, parts_per_chunk)
    return f"chunk {chunk}" if not part else f"chunk {chunk + 1}, part {part} of {parts_per_chunk}"


def train(config: ResolvedConfig, progress: bool = True, resume: bool = False) -> dict:
    """Trains `config` and writes its outputs to `config.out`, which this process holds for the whole run
    (rlfd.run_dir.RunDirectory: a second writer is refused; a failed start leaves nothing behind).

    Args:
      config: the resolved run config (rlfd.config.resolve).
      progress: draw a progress bar and the start-up phases (process 0 only).
      resume: continue from the newest readable checkpoint in `config.out`.

    Returns:
      The results dict, also written as results.json.

    Raises:
      ConfigError: `config.out` is not writable, is held by another process, or holds a run (not resuming).
      FloatingPointError: the loss became NaN/Inf (nothing of that chunk is saved).
      rlfd.run_dir.Interrupted: SIGTERM or SIGINT arrived; the run stopped after the chunk in flight, whose
        checkpoint is kept.
    """
    from rlfd.run_dir import RunDirectory, StopOnSignal

    require_resolved(config)
    out = pathlib.Path(config.out)
    # Of several processes only process 0 writes outputs, so only it holds the directory.
    holder = RunDirectory(out, resume=resume) if config.process_id == 0 else contextlib.nullcontext()
    with holder as run, StopOnSignal() as stop, contextlib.ExitStack() as cleanup:
        if not resume and (out / "checkpoints").is_dir():
            raise ConfigError(
                f"--out {config.out} already holds a run; continue it with --resume {config.out} "
                f"or choose another --out (nothing is overwritten)"
            )
        return _train(config, progress, resume, run, stop, cleanup)


def _train(config: ResolvedConfig, progress: bool, resume: bool, run, stop, cleanup) -> dict:
    from tqdm import tqdm

    from rlfd import results as results_lib
    from rlfd.checkpoint import Checkpointer
    from rlfd.policy import export_policy
    from rlfd.priors.demos import save_demo
    from rlfd.run_dir import Interrupted

    t_start = time.time()
    out = pathlib.Path(config.out)
    metrics_path = out / "metrics.jsonl"
    writes = sharding.is_main_process()  # of several processes, only process 0 writes outputs
    say = (lambda text: tqdm.write(f"[rlfd] {text}", file=sys.stderr)) if progress and writes else (lambda text: None)

    say(f"{config.env}: building the task and its prior ({run_label(config)}) ...")
    trainer = Trainer(config)
    say(f"built in {time.time() - t_start:.1f} s{_prior_phases(trainer.experiment.prior_record)}; compiling ...")
    experiment, env, seeds, mesh = trainer.experiment, trainer.env, trainer.seeds, trainer.mesh
    prior_record = experiment.prior_record
    if experiment.demo is not None and writes:
        save_demo(out / "demo.npz", experiment.demo)
    if writes:  # before training: a run stopped early still says what it was (benchmarks/compare_runs.py)
        results_lib.write_json_atomic(out / "config.json", dataclasses.asdict(config))
    t_compile = time.time()
    programs = trainer.compile()
    replicated = sharding.replicated(mesh)
    refined = config.strategy == "refined"
    compile_time = time.time() - t_compile
    timings = programs["timings"]
    say(
        f"compiled {len(PROGRAMS)} programs in {compile_time:.1f} s (tracing {timings['lower_s']:.1f} s, "
        f"XLA {timings['compile_s']:.1f} s{_cache_note(programs['reused'])}); evaluating the prior ..."
    )
    sharding.barrier("compiled")  # several processes: all compiled before the first collective
    state, base = trainer.start()  # before any resume: a restore replaces the state
    base = jax.device_get(base)
    checkpointer = Checkpointer(out / "checkpoints")
    rows: list[dict] = []
    parts_per_chunk = config.checkpoints_per_eval
    steps_per_part = config.updates_per_checkpoint * config.env_steps_per_update
    done_parts, resumed_parts = 0, []  # checkpoints are numbered by the parts trained before them
    if resume:
        state, metadata, done_parts = checkpointer.restore_latest_good(state)
        resumed_parts = metadata.get("parts", []) if done_parts % parts_per_chunk else []
    start = done_parts // parts_per_chunk
    if resume:
        rows = [r for r in results_lib.read_jsonl(metrics_path) if r["chunk"] < start]
    if stop.signum is not None:  # arrived while building or compiling
        checkpointer.close()
        raise Interrupted(stop.signum, done_parts, config.num_evals, out, parts_per_chunk)
    if writes:
        results_lib.write_jsonl_atomic(metrics_path, rows)  # the rows of the chunks kept, never half of them
    writers = tensorboard_writers(out, seeds) if config.tensorboard and writes else None
    tracker = None
    if config.wandb_project and writes:
        tracker = results_lib.WandbLogger(config, out, f"{config.env} {run_label(config)} ({out.name})")
        cleanup.push(lambda kind, error, tb: tracker.finish(failed=kind is not None))  # a no-op once finished
    train_time = 0.0
    bar = tqdm(
        range(start, config.num_evals),
        desc=f"{config.env} {run_label(config)}",
        unit="chunk",
        disable=not (progress and writes),
        dynamic_ncols=True,
        initial=start,
        total=config.num_evals,
    )
    for i in bar:
        t0 = time.time()
        parts, resumed_parts = resumed_parts, []
        while len(parts) < parts_per_chunk:
            state, part = trainer.updates(state)  # a part: updates_per_checkpoint updates
            if len(parts) + 1 < parts_per_chunk:  # a checkpoint inside the chunk
                parts.append(part_record(jax.device_get(part)))
                _stop_if_nonfinite(config, seeds, i, parts, checkpointer, bar)
                checkpointer.save(i * parts_per_chunk + len(parts), state, _metadata(config, i, parts))
                if run is not None:
                    run.checkpointed = True
                if stop.signum is not None:
                    bar.close()
                    checkpointer.close()
                    raise Interrupted(
                        stop.signum, i * parts_per_chunk + len(parts), config.num_evals, out, parts_per_chunk
                    )
            else:
                evaluated = trainer.evaluate_policy(state)  # queued behind the updates: no host sync
                part, evaluated = jax.device_get((part, evaluated))
                parts.append(part_record(part))
        train_time += time.time() - t0
        _stop_if_nonfinite(config, seeds, i, parts, checkpointer, bar)
        metrics = chunk_metrics(parts, evaluated, config.updates_per_checkpoint)
        metrics.pop("first_nonfinite_update")
        wall = time.time() - t_start
        chunk_rows = [
            {
                "seed": s,
                "chunk": i,
                "wall_time_s": round(wall, 3),
                **{k: float(np.asarray(v)[j]) for k, v in sorted(metrics.items())},
            }
            for j, s in enumerate(seeds)
        ]
        for r in chunk_rows:
            r["env_steps"] = int(r["env_steps"])
        if writes:
            results_lib.append_jsonl(metrics_path, chunk_rows)
        if writers is not None:
            results_lib.log_tensorboard(writers, chunk_rows)
        if tracker is not None:
            tracker.log(chunk_rows)
        rows += chunk_rows
        checkpointer.save((i + 1) * parts_per_chunk, state, _metadata(config, i))
        if run is not None:
            run.checkpointed = True
        if stop.signum is not None and i + 1 < config.num_evals:
            bar.close()
            checkpointer.close()
            raise Interrupted(stop.signum, (i + 1) * parts_per_chunk, config.num_evals, out, parts_per_chunk)
        steps_done = ((i + 1) * parts_per_chunk - done_parts) * steps_per_part * len(seeds)
        bar.set_postfix(
            success=f"{np.mean(metrics['eval_success']):.2f}",
            train=f"{np.mean(metrics['train_success']):.2f}",
            steps_s=f"{steps_done / train_time:,.0f}",
        )
    bar.close()
    checkpointer.close()
    if writers is not None:
        for w in writers.values():
            w.close()
    if start == config.num_evals:  # resumed a finished run: report its last evaluation
        metrics = {k: np.array([r[k] for r in rows if r["chunk"] == start - 1]) for k in ("eval_success",)}

    success = [float(x) for x in metrics["eval_success"]]
    env_steps = config.total_env_steps
    trained = (config.num_evals * parts_per_chunk - done_parts) * steps_per_part  # by this process
    device = jax.devices()[0]
    results = {
        "env": config.env,
        "config": dataclasses.asdict(config),
        "prior": prior_record,
        "seeds": seeds,
        "success_rate": success,
        "success_rate_mean": float(np.mean(success)),
        "success_rate_std": float(np.std(success)),
        # Per seed, over its eval_episodes held-out episodes (binomial): the error of each seed's rate.
        "success_rate_se": [round(results_lib.standard_error(p, config.eval_episodes), 4) for p in success],
        "base_success_rate": [float(x) for x in base["success"]],
        # The prior alone on the same episodes, every evaluation metric (gentleness too), per seed.
        "base_metrics": {k: [float(x) for x in np.ravel(v)] for k, v in base.items()},
        "eval_episodes": config.eval_episodes,
        "env_steps": env_steps,
        "env_steps_total": env_steps * len(seeds),
        "wall_time_s": round(time.time() - t_start, 2),
        "compile_time_s": round(compile_time, 2),
        "compile_threads": programs["threads"],
        # Tracing and lowering against XLA's compile (s): a persistent-cache hit saves only the latter.
        "compile_timings": {
            k: (round(v, 2) if isinstance(v, float) else {n: round(t, 2) for n, t in v.items()})
            for k, v in programs["timings"].items()
        },
        "compiler_options": programs["compiler_options"],
        "compile_cache": compile_cache.record(),  # on / dir / programs loaded from it and written to it
        "compile_reused": programs["reused"],  # compiled by an earlier run of this process (compile_reusing)
        "train_time_s": round(train_time, 2),
        "resumed_from_chunk": start if resume else None,
        "resumed_from_checkpoint": done_parts if resume else None,
        "env_steps_per_s": round(trained * len(seeds) / max(train_time, 1e-9), 1),
        "physics_steps_per_s": round(trained * len(seeds) * env.unwrapped.n_substeps / max(train_time, 1e-9), 1),
        "device": f"{device.platform}:{device.device_kind}",
        "devices": mesh.size,
        "mesh": dict(mesh.shape),
        "processes": jax.process_count(),
        "jax_version": jax.__version__,
        "versions": results_lib.versions(),
    }
    # The exported policy is the best seed's (ties: the first), loadable without any training state.
    best = int(np.argmax(success))
    pick = jax.jit(lambda tree: jax.tree.map(lambda x: x[best], tree), out_shardings=replicated)
    normalizer, policy_params = jax.device_get(pick((state.normalizer, state.params.policy)))
    results["policy"] = {"directory": str(out / "policy"), "seed": seeds[best]}
    if not writes:
        return results
    export_policy(
        out / "policy",
        config,
        normalizer,
        policy_params,
        env.observation_size,
        env.action_size,
        experiment.demo,
        {
            "seed": seeds[best],
            "success_rate": success[best],
            "eval_episodes": config.eval_episodes,
            "env_steps": env_steps,
            "prior": prior_record,
        },
        msvf_policy=experiment.base_params,
    )
    results_lib.write_json_atomic(out / "results.json", results)
    if tracker is not None:
        tracker.finish({k: results[k] for k in ("success_rate_mean", "success_rate_std", "env_steps", "wall_time_s")})
    results_lib.plot_learning_curves(
        rows,
        results["base_success_rate"],
        out / "learning_curve.png",
        f"{config.env}: {run_label(config)}",
        base_return=[float(x) for x in base["return"]],
        policy_label="residual" if experiment.has_base else "policy",
        base_label=("cloned MLP before PPO" if refined else "prior alone")
        if experiment.has_base or refined
        else "zero action",
    )
    return results


def _prior_phases(prior_record: dict | None) -> str:
    """The behaviour cloning's time, where the prior was cloned (msvf, mlp)."""
    bc = (prior_record or {}).get("bc")
    return f" (behaviour cloning {bc['wall_time_s']:.1f} s)" if isinstance(bc, dict) and "wall_time_s" in bc else ""


def _cache_note(reused: list[str]) -> str:
    hits = compile_cache.record().get("hits")
    note = f", {hits} loaded from the compile cache" if hits else ""
    return note + (f", {' and '.join(reused)} reused from an earlier run in this process" if reused else "")


def run_label(config) -> str:
    """How the run's policy is made, for titles: base + corrections (pose tasks) or base + strategy."""
    kind = envs.action_kind(config.env)
    if kind == "target_pose":
        return f"{config.base} + {config.corrections} residual"
    if kind == "cartesian_velocity":
        return "refined BC MLP" if config.strategy == "refined" else f"{config.base} + {config.strategy} residual"
    return "policy alone (no base)"


def tensorboard_writers(out: pathlib.Path, seeds: list[int]) -> dict:
    from tensorboardX import SummaryWriter

    return {s: SummaryWriter(str(out / "tensorboard" / f"seed_{s}")) for s in seeds}


def resumed_config(directory: str) -> TrainConfig:
    """The config a run in `directory` was started with (stored in its checkpoints)."""
    from rlfd.checkpoint import Checkpointer

    ckpt = pathlib.Path(directory) / "checkpoints"
    if not ckpt.is_dir() or not any(p.name.isdigit() for p in ckpt.iterdir()):
        raise ConfigError(
            f"--resume {directory}: no checkpoints/ with a saved chunk in it; start a run with --out {directory} first"
        )
    try:
        with Checkpointer(ckpt) as checkpointer:
            meta = checkpointer.latest_metadata()
    except FileNotFoundError as e:
        raise ConfigError(f"--resume {directory}: {e}") from None
    fields = {f.name for f in dataclasses.fields(TrainConfig)}
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in meta["config"].items() if k in fields}
    return dataclasses.replace(TrainConfig(**values), out=str(directory), resume="")

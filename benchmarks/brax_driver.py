"""Peer: Brax's own PPO driver (`brax.training.agents.ppo.train`) against our compiled loop, on the same
residual peg env, budget, network and PPO settings, in one process.

    python benchmarks/brax_driver.py --part single --out DIR    # one seed each: env steps/s, success, compile
    python benchmarks/brax_driver.py --part sweep --out DIR     # 8 seeds: our jit(vmap) vs 8 sequential Brax runs
    python benchmarks/brax_driver.py --part sweep --sweep-drivers brax --sweep-seeds 1 --seed S  # one Brax run
    python benchmarks/brax_driver.py --part pool --pool A/brax_driver_sweep.json B/... --out DIR  # seeds pooled

What is compared:
- env steps/s: ours = steps of chunks 2.. / their wall time (each chunk ends in an evaluation); Brax's =
  its own `training/sps` (evaluations excluded), median over epochs after the first;
- success after the same env steps: both final policies evaluated by rlfd.evaluation on the same fresh
  deterministic episodes (Brax's own eval sums per-step metrics, not success at the episode's end);
- compile: ours = lower().compile() of init + updates + evaluation (rlfd.training's three programs); Brax
  compiles its training epoch inside its first epoch (estimated as first epoch minus a later one) and
  its evaluator, env reset and init before its initial evaluation (estimated as that time minus a later
  evaluation's). Two ratios: against the epoch alone (Brax's best case) and against both, which holds
  the same work as ours; time to first eval (compile included) is exact for both;
- sweep: wall time for `sweep_seeds` seeds, ours one vmapped program, Brax one run after another. JAX's
  persistent compilation cache is on for the whole process, so Brax's runs after the first load their
  compiled epoch from it: the comparison is Brax's best case.

Brax differs in two ways that are its design, not this adapter's: its AutoResetWrapper replays each env's
first episode forever (ours draws a fresh one; `--fixed-starts` gives ours Brax's), and its normaliser
starts empty (ours starts from the prior's evaluation episodes). Sweeps of distinct `--seed`s pool into
one success comparison with `--part pool`.
Compatibility: brax 0.14.2 calls `jax.device_put_replicated`, removed in jax 0.10; `install_jax_shims`
adds it back in this process only (never in the library).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import statistics
import tempfile
import threading
import time
from pathlib import Path
from typing import Literal

import common  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from brax.envs import base as brax_base  # noqa: E402
from brax.training.agents.ppo import networks as ppo_networks  # noqa: E402

from envs.base import State  # noqa: E402
from rlfd import evaluation  # noqa: E402
from rlfd.agents.networks import make_networks  # noqa: E402
from rlfd.config import TrainConfig  # noqa: E402
from rlfd.training import Trainer  # noqa: E402

EVAL_KEY = 10_000  # the fresh episodes both final policies are judged on


@dataclasses.dataclass(frozen=True)
class Args:
    part: str = "single"
    """single (one seed each), sweep (8 seeds), all, or pool (pools the seeds of --pool sweeps, no training)."""
    num_envs: int = 256
    num_timesteps: int = 640_000
    num_evals: int = 5
    eval_episodes: int = 128
    num_minibatches: int = 8
    unroll_length: int = 20
    episode_length: int = 50
    sweep_seeds: int = 8
    sweep_timesteps: int = 0
    """Env steps per seed in the sweep (0: num_timesteps)."""
    sweep_brax_runs: int = -1
    """Brax runs in the sweep (-1: sweep_seeds; fewer: the speedup is estimated from their mean wall)."""
    sweep_drivers: Literal["both", "ours", "brax"] = "both"
    """--part sweep: both drivers (the speedup needs both), or one alone, so that several processes can
    share one card (e.g. Brax's runs beside ours); their walls are then no speed comparison. --part pool
    pools one-driver sweeps with the rest."""
    seed: int = 0
    """First seed of both drivers: ours trains seed, seed+1, ... in one vmap, Brax's runs take the same."""
    fixed_starts: bool = False
    """Ours: TrainConfig.fixed_starts (every env replays its first episode start, as Brax's auto-reset)."""
    ours_normalizer: Literal["prior", "empty"] = "prior"
    """Ours: TrainConfig.normalizer_start (prior: from the prior's evaluation episodes, train.py's
    default; empty: Brax's)."""
    pool: tuple[str, ...] = ()
    """--part pool: sweep JSONs (brax_driver_sweep.json) of one setting whose seeds are pooled."""
    fast_compile: bool = False
    """Ours: TrainConfig.fast_compile (the updates also compiled without autotuning and Triton GEMMs)."""
    physics: str = "mjx"
    """The task's physics backend for both drivers ("c": MuJoCo C through a host callback, CPU only)."""
    out: str = "benchmarks/results/cpu"


def install_jax_shims() -> None:
    """What brax 0.14.2's driver needs from jax that jax >= 0.10 removed (this process only)."""
    if not hasattr(jax, "device_put_replicated"):

        def device_put_replicated(x, devices):
            # One copy per device on a leading axis, placed by an identity pmap so it carries the sharding
            # pmap's own outputs have: a plain stacked array made Brax's epoch compile twice (measured).
            stacked = jax.tree.map(lambda a: jnp.stack([jnp.asarray(a)] * len(devices)), x)
            # Under Brax's own pmap axis name: arrays from two pmaps with different axis names do not mix.
            from brax.training.agents.ppo import train as brax_ppo_train

            return jax.pmap(lambda t: t, axis_name=brax_ppo_train._PMAP_AXIS_NAME, devices=devices)(stacked)

        jax.device_put_replicated = device_put_replicated


def use_persistent_compilation_cache() -> None:
    """Brax's best case for the sweep: its runs after the first load their compiled programs from JAX's
    persistent cache (programs with host callbacks, i.e. physics "c", are never cached)."""
    if not jax.config.jax_compilation_cache_dir:
        jax.config.update("jax_compilation_cache_dir", tempfile.mkdtemp(prefix="brax-driver-jax-cache-"))


class BraxEnv(brax_base.Env):
    """Our ResidualEnv as a Brax env. Our per-episode state (the prior's state, the hole and its estimate)
    lives in `info`, which Brax's AutoResetWrapper does not restore; here it rides in `pipeline_state`
    with the physics data, so Brax's reset restores a whole episode start."""

    def __init__(self, env):
        self.env = env

    def reset(self, rng: jax.Array) -> brax_base.State:
        s = self.env.reset(rng)
        return brax_base.State(
            pipeline_state=(s.data, s.info), obs=s.obs, reward=s.reward, done=s.done, metrics=s.metrics, info={}
        )

    def step(self, state: brax_base.State, action: jax.Array) -> brax_base.State:
        data, info = state.pipeline_state
        s = self.env.step(State(data, state.obs, state.reward, state.done, state.metrics, info), action)
        return state.replace(
            pipeline_state=(s.data, s.info),
            obs=s.obs,
            reward=s.reward,
            done=s.done,
            metrics={**state.metrics, **s.metrics},
        )

    @property
    def observation_size(self) -> int:
        return self.env.observation_size

    @property
    def action_size(self) -> int:
        return self.env.action_size

    @property
    def backend(self) -> str:
        return "mjx"


def train_config(args: Args, num_timesteps: int, seeds: int = 1) -> TrainConfig:
    return common.train_config(
        num_envs=args.num_envs,
        num_timesteps=num_timesteps,
        num_evals=args.num_evals,
        eval_episodes=args.eval_episodes,
        num_minibatches=args.num_minibatches,
        unroll_length=args.unroll_length,
        episode_length=args.episode_length,
        seeds=seeds,
        seed=args.seed,
        fast_compile=args.fast_compile,
        fixed_starts=args.fixed_starts,
        normalizer_start=args.ours_normalizer,
    )


class CompileLog:
    """JAX's own compile events (jax.monitoring) while a driver runs: trace, lower to MLIR, and XLA's
    compile (its GPU autotuning included), summed, with each XLA compile by name. Brax compiles in its
    driver's thread, one program after another, so its sum is a lower bound of its compile wall time;
    ours compiles its programs in parallel threads, so its sum exceeds its wall time."""

    EVENTS = {
        "/jax/core/compile/jaxpr_trace_duration": "trace_s",
        "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower_s",
        "/jax/core/compile/backend_compile_duration": "xla_compile_s",
    }

    def __init__(self):
        self.record: dict | None = None
        self.lock = threading.Lock()  # our programs compile in threads
        jax.monitoring.register_event_duration_secs_listener(self._listen)

    def _listen(self, event: str, duration: float, **kwargs) -> None:
        with self.lock:
            if self.record is not None and event in self.EVENTS:
                self.record[self.EVENTS[event]] += duration
                if event.endswith("backend_compile_duration") and duration > 0.1:
                    self.record["xla_compiles"].append([str(kwargs.get("fun_name", "?")), round(duration, 3)])

    @contextlib.contextmanager
    def measure(self):
        self.record = {"trace_s": 0.0, "lower_s": 0.0, "xla_compile_s": 0.0, "xla_compiles": []}
        try:
            yield self.record
        finally:
            self.record["total_s"] = self.record["trace_s"] + self.record["lower_s"] + self.record["xla_compile_s"]
            self.record = None


COMPILE_LOG: CompileLog | None = None  # made in main, once per process (listeners cannot all be removed)

_EVALUATORS: dict = {}


def final_success(env, config: TrainConfig, normalizer, policy_params, networks) -> float:
    """Deterministic success of a trained policy on the shared fresh episodes. One compiled evaluator per
    env and episode count serves every run (all networks come from the same make_networks config)."""
    key = (id(env), config.eval_episodes, config.episode_length)
    if key not in _EVALUATORS:
        make_policy = ppo_networks.make_inference_fn(networks)

        def success(normalizer, policy_params, keys):
            policy = make_policy((normalizer, policy_params), deterministic=True)
            act = lambda obs: policy(obs, jax.random.PRNGKey(0))[0]  # noqa: E731
            return evaluation.evaluate(env, act, keys, config.episode_length)["success"]

        _EVALUATORS[key] = jax.jit(success)
    keys = jax.random.split(jax.random.PRNGKey(EVAL_KEY), config.eval_episodes)
    return float(_EVALUATORS[key](normalizer, policy_params, keys))


# ---------------------------------------------------------------------------- ours
def run_ours(config: TrainConfig, env) -> dict:
    with COMPILE_LOG.measure() as compiles:  # training and its evaluations, as Brax's below
        ours = _train_ours(config, env)
    state, ppo = ours.pop("state"), ours.pop("ppo")
    pick = lambda tree, i: jax.tree.map(lambda x: x[i], tree)  # noqa: E731
    success = [
        final_success(env, config, pick(state.normalizer, i), pick(state.params.policy, i), ppo.networks)
        for i in range(config.seeds)
    ]
    return {**ours, "final_success": success, "compile_events": compiles}


def _train_ours(config: TrainConfig, env) -> dict:
    """Our side through the run's own Trainer (rlfd.training): its programs, compiled its way, its start
    (the prior's evaluation seeds the normaliser unless normalizer_start is empty); only the timing is
    this benchmark's."""
    from rlfd.experiment import build

    t0 = time.perf_counter()
    trainer = Trainer(config, dataclasses.replace(build(config), env=env))
    programs = trainer.compile()
    updates, evaluate, ppo = trainer.updates, trainer.evaluate, trainer.learner
    state = jax.block_until_ready(trainer.start()[0])
    flags = trainer.with_residual
    compile_s = time.perf_counter() - t0  # the programs compiled, init and the prior's evaluation run
    # Training and evaluation timed apart (the block between them costs one sync per chunk): Brax's
    # `training/sps` is its epoch's training alone, so `env_steps_per_s` is ours alone too.
    chunk_s, train_s, evals = [], [], []
    for _ in range(config.num_evals):
        t = time.perf_counter()
        state, _ = jax.block_until_ready(updates(state))
        train_s.append(time.perf_counter() - t)
        evals.append(np.asarray(jax.device_get(evaluate((state, flags))[0]["success"])).reshape(-1).tolist())
        chunk_s.append(time.perf_counter() - t)
    wall = time.perf_counter() - t0
    steps_per_chunk = config.updates_per_eval * config.env_steps_per_update * config.seeds
    steady = lambda seconds: (
        steps_per_chunk * (len(seconds) - 1) / sum(seconds[1:])  # noqa: E731
        if len(seconds) > 1
        else None
    )
    return {
        "state": state,
        "ppo": ppo,
        "env_steps": config.total_env_steps,
        "seeds": config.seeds,
        "compile_s": compile_s,
        "compile_threads": programs["threads"],
        "compile_timings": programs["timings"],
        "compiler_options": programs["compiler_options"],
        "time_to_first_eval_s": compile_s + chunk_s[0],
        "wall_s": wall,
        "chunk_s": chunk_s,
        "train_s": train_s,
        "eval_s": [c - t for c, t in zip(chunk_s, train_s)],
        "env_steps_per_s": steady(train_s),
        "env_steps_per_s_with_eval": steady(chunk_s),
        # The mean over seeds after each chunk (on each seed's own evaluation episodes), and each seed's.
        "train_eval_success": [float(np.mean(e)) for e in evals],
        "train_eval_success_per_seed": evals,
    }


# ---------------------------------------------------------------------------- Brax
def run_brax(config: TrainConfig, env, seed: int) -> dict:
    from brax.training.agents.ppo import train as brax_ppo

    c = config
    networks = []

    def network_factory(observation_size, action_size, preprocess_observations_fn):
        # Our networks exactly (clipped normaliser included), whatever preprocessing Brax passes.
        size = observation_size[0] if isinstance(observation_size, tuple) else observation_size
        networks.append(make_networks(c, size, action_size))
        return networks[-1]

    progress = []
    t0 = time.perf_counter()
    with COMPILE_LOG.measure() as compiles:
        _, params, _ = brax_ppo.train(
            environment=BraxEnv(env),
            num_timesteps=c.total_env_steps,
            episode_length=c.episode_length,
            num_envs=c.num_envs,
            batch_size=c.num_envs // c.num_minibatches,
            num_minibatches=c.num_minibatches,
            unroll_length=c.unroll_length,
            num_updates_per_batch=c.num_updates_per_batch,
            learning_rate=c.learning_rate,
            entropy_cost=c.entropy_cost,
            discounting=c.discounting,
            gae_lambda=c.gae_lambda,
            clipping_epsilon=c.clipping_epsilon,
            max_grad_norm=c.max_grad_norm,
            reward_scaling=c.reward_scaling,
            normalize_observations=True,
            network_factory=network_factory,
            seed=seed,
            num_evals=c.num_evals + 1,
            num_eval_envs=c.eval_episodes,
            deterministic_eval=True,
            progress_fn=lambda step, m: progress.append((time.perf_counter() - t0, int(step), dict(m))),
        )
    wall = time.perf_counter() - t0
    times = [p[0] for p in progress]
    epochs = [float(p[2]["training/sps"]) for p in progress[1:] if "training/sps" in p[2]]
    epoch_s = np.diff([0.0] + [float(p[2].get("training/walltime", 0.0)) for p in progress[1:]])
    compile_estimate = float(epoch_s[0] - statistics.median(epoch_s[1:])) if len(epoch_s) > 1 else None
    # An evaluation after epoch k: the time between progress calls k-1 and k less epoch k's training time.
    eval_s = [times[k] - times[k - 1] - epoch_s[k - 1] for k in range(1, len(times))]
    evaluator_compile = float(times[0] - statistics.median(eval_s)) if eval_s else None
    # With its evaluations: epoch k's steps over the time between progress calls k-1 and k.
    with_eval = [(progress[k][1] - progress[k - 1][1]) / (times[k] - times[k - 1]) for k in range(2, len(times))]
    return {
        "env_steps": progress[-1][1],
        "compile_estimate_s": compile_estimate,
        "evaluator_compile_estimate_s": evaluator_compile,
        "eval_s": eval_s,
        "compile_with_evaluator_estimate_s": (
            compile_estimate + evaluator_compile if compile_estimate is not None and eval_s else None
        ),
        "time_to_initial_eval_s": times[0],
        "time_to_first_eval_s": times[1] if len(times) > 1 else None,
        "wall_s": wall,
        "epoch_s": epoch_s.tolist(),
        "sps_per_epoch": epochs,
        "env_steps_per_s": statistics.median(epochs[1:]) if len(epochs) > 1 else (epochs or [None])[0],
        "env_steps_per_s_with_eval": statistics.median(with_eval) if with_eval else None,
        "final_success": [final_success(env, c, params[0], params[1], networks[-1])],
        "compile_events": compiles,
    }


# ---------------------------------------------------------------------------- parts
def part_single(args: Args) -> dict:
    config = train_config(args, args.num_timesteps)
    env = common.residual_env(config, args.physics)
    ours = run_ours(config, env)
    print(
        f"ours: compile {ours['compile_s']:.1f} s (threads {ours['compile_threads']}), "
        f"{ours['env_steps_per_s']:.0f} env steps/s, success {ours['final_success']}",
        flush=True,
    )
    brax = run_brax(config, env, seed=config.seed)
    print(
        f"Brax: epoch compile {brax['compile_estimate_s']}, with its evaluator "
        f"{brax['compile_with_evaluator_estimate_s']}, {brax['env_steps_per_s']:.0f} env steps/s, "
        f"success {brax['final_success']}",
        flush=True,
    )
    for name, d in (("ours", ours), ("Brax", brax)):
        e = d["compile_events"]
        print(
            f"{name}'s compile events: trace {e['trace_s']:.1f} s, lower {e['lower_s']:.1f} s, "
            f"XLA {e['xla_compile_s']:.1f} s; {e['xla_compiles']}",
            flush=True,
        )
    return {
        "ours": ours,
        "brax": brax,
        "targets": {
            "env_steps_per_s_ratio (>= 0.95)": ours["env_steps_per_s"] / brax["env_steps_per_s"],
            "env_steps_per_s_ratio_with_eval": (
                ours["env_steps_per_s_with_eval"] / brax["env_steps_per_s_with_eval"]
                if ours["env_steps_per_s_with_eval"] and brax["env_steps_per_s_with_eval"]
                else None
            ),
            "success_ours_minus_brax (>= 0)": ours["final_success"][0] - brax["final_success"][0],
            "compile_ratio (<= 0.5)": (
                ours["compile_s"] / brax["compile_estimate_s"] if brax["compile_estimate_s"] else None
            ),
            "compile_ratio_with_brax_evaluator (<= 0.5)": (
                ours["compile_s"] / brax["compile_with_evaluator_estimate_s"]
                if brax["compile_with_evaluator_estimate_s"]
                else None
            ),
            # Brax's compile as JAX itself timed it (trace + lower + XLA, every program of its run, its
            # evaluator's second compile after its first epoch included): a lower bound of its compile wall time.
            "compile_ratio_to_brax_compile_events (<= 0.5)": (
                ours["compile_s"] / brax["compile_events"]["total_s"] if brax["compile_events"]["total_s"] else None
            ),
            "time_to_first_eval_ratio": ours["time_to_first_eval_s"] / brax["time_to_first_eval_s"],
        },
    }


def part_sweep(args: Args) -> dict:
    steps = args.sweep_timesteps or args.num_timesteps
    config = train_config(args, steps, seeds=args.sweep_seeds)
    env = common.residual_env(config, args.physics)
    seed_list = [config.seed + s for s in range(config.seeds)]
    ours = None
    if args.sweep_drivers != "brax":
        ours = run_ours(config, env)
        ours["seed_list"] = seed_list
        print(
            f"ours, {config.seeds} seeds in one vmap: wall {ours['wall_s']:.1f} s (compile {ours['compile_s']:.1f} s), "
            f"success {ours['final_success']}",
            flush=True,
        )
    single = dataclasses.replace(config, seeds=1)
    brax_runs = []
    n_brax = (
        0 if args.sweep_drivers == "ours" else args.sweep_seeds if args.sweep_brax_runs < 0 else args.sweep_brax_runs
    )
    for s in (seed_list + [seed_list[-1] + 1 + i for i in range(max(0, n_brax - len(seed_list)))])[:n_brax]:
        brax_runs.append({**run_brax(single, env, seed=s), "seed": s})  # printed as they finish: a run
        print(
            f"Brax run {s}: wall {brax_runs[-1]['wall_s']:.1f} s, "  # cut short still shows its part
            f"success {brax_runs[-1]['final_success']}",
            flush=True,
        )
    # Both walls leave out the final-success evaluation on the shared episodes.
    brax_wall = sum(r["wall_s"] for r in brax_runs)
    targets = {}
    if ours and len(brax_runs) == config.seeds:
        targets["sweep_speedup (>= 3)"] = brax_wall / ours["wall_s"]
    elif ours and brax_runs:  # fewer runs: as many sequential runs as seeds, each as long as these on average
        targets["sweep_speedup_estimate (>= 3)"] = brax_wall / len(brax_runs) * config.seeds / ours["wall_s"]
    if ours and brax_runs:
        targets.update(success_difference(ours["final_success"], [r["final_success"][0] for r in brax_runs]))
    return {"ours": ours, "brax_runs": brax_runs, "brax_wall_s": brax_wall, "targets": targets}


# What must match for two sweeps' seeds to pool (the seeds and ours' reset mode may differ).
POOLED_SETTING = (
    "num_envs",
    "num_minibatches",
    "unroll_length",
    "episode_length",
    "eval_episodes",
    "num_evals",
    "physics",
    "fast_compile",
)


def ours_group(args: dict) -> str:
    """Ours' pooled group: its reset mode and normaliser start, the two ways Brax's driver differs."""
    return (
        "ours"
        + ("_fixed_starts" if args.get("fixed_starts") else "")
        + ("_empty_normalizer" if args.get("ours_normalizer", "prior") == "empty" else "")
    )


def part_pool(paths: tuple[str, ...]) -> dict:
    """Pools the per-seed final successes of several sweeps of one setting: Brax's runs from all of
    them, ours grouped by reset mode (fresh episodes, or fixed starts as Brax's). Each seed counts once
    per driver and mode; a seed seen twice is refused (it would count one run twice)."""
    if not paths:
        raise SystemExit("--part pool needs --pool A.json B.json ...: sweeps written by --part sweep")
    records = [json.loads(Path(p).read_text()) for p in paths]
    setting = lambda a: ({k: a.get(k) for k in POOLED_SETTING}, a.get("sweep_timesteps") or a["num_timesteps"])  # noqa: E731
    for p, r in zip(paths, records):
        if "sweep" not in r:
            raise SystemExit(f"{p} has no sweep part (written by --part {r['args']['part']})")
        if setting(r["args"]) != setting(records[0]["args"]):
            raise SystemExit(
                f"{p}'s setting {setting(r['args'])} differs from {paths[0]}'s "
                f"{setting(records[0]['args'])}: only sweeps of one setting pool"
            )
    groups: dict[str, dict[int, float]] = {"brax": {}}

    def add(group: str, seed: int, success: float, path: str) -> None:
        seen = groups.setdefault(group, {})
        if seed in seen:
            raise SystemExit(f"seed {seed} of {group} appears twice (again in {path}): pool sweeps of distinct seeds")
        seen[seed] = success

    for p, r in zip(paths, records):
        first = r["args"].get("seed", 0)
        ours = r["sweep"]["ours"] or {"final_success": []}  # None: a Brax-only sweep (--sweep-drivers brax)
        mode = ours_group(r["args"])
        for i, success in enumerate(ours["final_success"]):
            add(mode, ours.get("seed_list", [first + j for j in range(len(ours["final_success"]))])[i], success, p)
        for i, run in enumerate(r["sweep"]["brax_runs"]):
            add("brax", run.get("seed", first + i), run["final_success"][0], p)
    summary = {
        g: {
            "seeds": sorted(v),
            "success": [v[k] for k in sorted(v)],
            "mean": float(np.mean(list(v.values()))) if v else None,
        }
        for g, v in groups.items()
    }
    targets = {}
    for g in sorted(summary):
        if g != "brax" and summary["brax"]["success"]:
            diff = success_difference(summary[g]["success"], summary["brax"]["success"])
            targets[g] = {k.replace("ours", g, 1): v for k, v in diff.items()}
    devices = sorted({r.get("machine", {}).get("device", "?") for r in records})
    return {
        "sources": list(paths),
        "devices": devices,
        "env_steps": setting(records[0]["args"])[1],
        "groups": summary,
        "targets": targets,
    }


def success_difference(ours: list[float], brax: list[float]) -> dict:
    """Mean success, ours less Brax's, over the seeds, with its standard error (Welch: each side's own
    spread) and Welch's p: the success target is the difference at least 0, which one seed per side
    cannot show."""
    w = common.welch(ours, brax)
    return {
        "success_mean_ours_minus_brax (>= 0)": w["difference"],
        "success_difference_standard_error": w["standard_error"],
        "welch_p_value": w["p_value"],
    }


def plot_pool(record: dict, path: Path) -> None:
    """Every seed's final success by driver (dots), with each group's mean and its standard error."""
    plt = common.pyplot()
    names = sorted(g for g in record["groups"] if g != "brax") + ["brax"]
    label = lambda g: (
        "Brax" if g == "brax" else g.replace("ours_", "ours\n").replace("_", " ").replace(" empty", "\nempty")
    )  # noqa: E731
    groups = [(g, label(g)) for g in names if record["groups"][g]["success"]]
    fig, ax = plt.subplots(figsize=(2.2 * len(groups) + 1.5, 4))
    rng = np.random.default_rng(0)
    for x, (g, _label) in enumerate(groups):
        y = np.asarray(record["groups"][g]["success"])
        ax.scatter(x + rng.uniform(-0.12, 0.12, y.size), y, s=18, alpha=0.6, color=f"C{x}")
        se = y.std(ddof=1) / np.sqrt(y.size) if y.size > 1 else 0.0
        ax.errorbar(x + 0.25, y.mean(), yerr=se, fmt="o", color="k", capsize=4)
        ax.annotate(f"{y.mean():.3f}\n(n={y.size})", (x + 0.3, y.mean()), fontsize=8, va="center")
    ax.set_xticks(range(len(groups)), [label for _, label in groups])
    ax.set_xlim(-0.5, len(groups) - 0.2)
    ax.set_ylabel("final success (fresh episodes)")
    ax.set_title(
        f"{', '.join(record['devices'])}: final success after {record['env_steps'] / 1e6:.1f}M env steps "
        f"per seed, mean ± standard error"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot(record: dict, path: Path) -> None:
    plt = common.pyplot()
    panels = [k for k in ("single", "sweep") if k in record]
    fig, axes = plt.subplots(1, len(panels) * 2, figsize=(5 * len(panels) * 2, 4))
    axes = np.atleast_1d(axes)
    i = 0
    if "single" in record:
        s = record["single"]
        ax = axes[i]
        kinds = [("env_steps_per_s", "training alone"), ("env_steps_per_s_with_eval", "with evaluations")]
        for j, (key, label) in enumerate(kinds):
            ax.bar(
                np.arange(2) + 0.4 * j - 0.2,
                [s["ours"].get(key) or 0, s["brax"].get(key) or 0],
                0.4,
                label=label,
                color=["C0", "C1"],
                alpha=1.0 - 0.45 * j,
                hatch="//" if j else None,
            )
        ax.set_xticks(np.arange(2), ["ours", "Brax"])
        ax.legend(loc="lower center")
        ax.set_ylabel("env steps / s (steady)")
        ax.set_title("one seed")
        ax = axes[i + 1]
        x = np.arange(3)
        ax.bar(
            x - 0.2, [s["ours"]["compile_s"], s["ours"]["time_to_first_eval_s"], s["ours"]["wall_s"]], 0.4, label="ours"
        )
        ax.bar(
            x + 0.2,
            [s["brax"]["compile_estimate_s"] or 0, s["brax"]["time_to_first_eval_s"] or 0, s["brax"]["wall_s"]],
            0.4,
            label="Brax",
        )
        if s["brax"].get("evaluator_compile_estimate_s"):  # stacked on its epoch's compile
            ax.bar(
                x[:1] + 0.2,
                [s["brax"]["evaluator_compile_estimate_s"]],
                0.4,
                bottom=[s["brax"]["compile_estimate_s"] or 0],
                color="C1",
                alpha=0.5,
                hatch="//",
                label="Brax's evaluator, env reset, init",
            )
        events = s["brax"].get("compile_events")
        if events:  # what JAX itself timed compiling in Brax's run: trace + lower + XLA
            ax.scatter(
                x[:1] + 0.2,
                [events["total_s"]],
                marker="_",
                s=900,
                color="k",
                zorder=3,
                label="Brax's compile events (JAX)",
            )
        ax.set_xticks(x, ["compile", "to first eval", "whole run"])
        ax.set_ylabel("s")
        ax.set_title(f"success ours {s['ours']['final_success'][0]:.2f}, Brax {s['brax']['final_success'][0]:.2f}")
        ax.legend()
        i += 2
    if "sweep" in record:
        s = record["sweep"]
        ax = axes[i]
        # A one-driver sweep (--sweep-drivers) plots its driver alone.
        drivers = ([("ours (vmap)", s["ours"]["wall_s"], s["ours"]["final_success"])] if s["ours"] else []) + (
            [("Brax (sequential)", s["brax_wall_s"], [r["final_success"][0] for r in s["brax_runs"]])]
            if s["brax_runs"]
            else []
        )
        ax.bar([d[0] for d in drivers], [d[1] for d in drivers], color=["C0", "C1"][: len(drivers)])
        ax.set_ylabel("s")
        ax.set_title(f"{s['ours']['seeds'] if s['ours'] else len(s['brax_runs'])} seeds, wall time")
        ax = axes[i + 1]
        ax.boxplot([d[2] for d in drivers], tick_labels=[d[0].split()[0] for d in drivers])
        ax.set_ylabel("final success")
        ax.set_title("mean " + ", ".join(f"{d[0].split()[0]} {np.mean(d[2]):.3f}" for d in drivers))
    physics = record["args"].get("physics", "mjx")  # records before the flag existed ran MJX
    fig.suptitle(
        f"{record['machine']['device']}: our loop vs Brax's ppo.train, {record['args']['num_envs']} envs, "
        f"{'MuJoCo C' if physics == 'c' else 'MJX'} physics"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(args: Args) -> None:
    global COMPILE_LOG
    COMPILE_LOG = COMPILE_LOG or CompileLog()
    if args.part == "pool":  # no training: the sweeps' records only
        record = part_pool(args.pool)
        print(
            json.dumps(
                {"targets": record["targets"], "means": {g: v["mean"] for g, v in record["groups"].items()}}, indent=1
            ),
            flush=True,
        )
        common.write_json(Path(args.out), "brax_driver_pool", record)
        plot_pool(record, Path(args.out) / "brax_driver_pool.png")
        print(f"wrote {Path(args.out) / 'brax_driver_pool'}.json and .png")
        return
    install_jax_shims()
    use_persistent_compilation_cache()
    record: dict = {"args": dataclasses.asdict(args), "machine": common.machine()}
    if args.part in ("single", "all"):
        record["single"] = part_single(args)
        print(record["single"]["targets"], flush=True)
    if args.part in ("sweep", "all"):
        record["sweep"] = part_sweep(args)
        print(record["sweep"]["targets"], flush=True)
    record["machine_after"] = common.machine()
    record["peak_memory_bytes"] = common.peak_memory_bytes()
    out = Path(args.out)
    name = f"brax_driver_{args.part}"
    common.write_json(out, name, record)
    plot(record, out / f"{name}.png")
    print(f"wrote {out / name}.json and .png")


if __name__ == "__main__":
    main(common.cli(Args))

"""Compile time of the training program and of its pieces: what dominates it.

    python benchmarks/compile_time.py --out DIR                       # peg, ~6 min on a 2-core CPU
    python benchmarks/compile_time.py --envs peg_insertion gear_insertion rj45_insertion --out DIR
    python benchmarks/compile_time.py --no-programs --xla-flags --xla-variants default gpu_autotune_0 --out DIR
        # one PPO update compiled under each XLA_FLAGS variant, a process each: compile s, run s, same params?

Each piece is traced (`lower`) and compiled (`compile`) separately, with JAX's persistent cache off:
- mjx_step: one batched `mjx.step` (the physics every other piece contains);
- env_step: one training env step (n_substeps physics steps in a scan, prior, residual, auto-reset);
- unroll: `unroll_length` env steps with the policy (acting.generate_unroll);
- update: one PPO update (unroll + normaliser + GAE + SGD epochs);
- evaluate: the deterministic evaluation (eval_episodes x episode_length);
- init, train_updates, evaluate: the three programs a run compiles (rlfd.training.compile_programs, one
after another; `--compile-threads` also times them compiled in parallel threads), with their total. The
physics is in two of them: the unroll and the evaluation (one program, a traced flag zeroing the residual
for the prior's row, whose observations seed the normaliser). `physics="c"` rows show the same programs
without MJX inside.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

import common  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from brax.training import acting  # noqa: E402

from envs.base import mjx  # noqa: E402
from rlfd import sharding  # noqa: E402
from rlfd.agents.ppo import PPO  # noqa: E402
from rlfd.training import compile_programs, over_seeds  # noqa: E402

jax.config.update("jax_enable_compilation_cache", False)  # measure compiles, not cache loads


@dataclasses.dataclass(frozen=True)
class Args:
    envs: tuple[str, ...] = ("peg_insertion",)
    physics: tuple[str, ...] = ("mjx",)
    """Backends to compile for ("c": MuJoCo C through a host callback, envs/c_physics.py)."""
    seeds: int = 1
    num_envs: int = 256
    pieces: bool = True
    """Also the pieces (mjx_step ... evaluate), not only train.py's three programs."""
    compiler_options: str = ""
    """XLA options per train.py program as JSON, e.g. '{"evaluate": {"xla_gpu_autotune_level": 0}}'
    ("": train.py's own, rlfd.training.GPU_COMPILER_OPTIONS on a GPU; "{}": XLA's defaults)."""
    sequential: bool = True
    """Compile train.py's three programs one after another (--no-sequential: only in threads)."""
    compile_threads: bool = False
    """Also compile train.py's three programs in parallel threads (rlfd.training.compile_programs(threads=True),
    what train.py does on an accelerator), beside one after another (what it does on a CPU)."""
    base: str = ""
    """Base policy ("": each task's default, as train.py; e.g. linear against msvf for a velocity task)."""
    programs: bool = True
    """Compile the pieces and train.py's programs per env (--no-programs: only the --xla-flags runs)."""
    xla_flags: bool = False
    """Also compile one PPO update under each of XLA_FLAG_VARIANTS (a subprocess each): compile s, run s,
    and whether the updated parameters are bitwise those of the default flags."""
    xla_variants: tuple[str, ...] = ("default", "llvm_no_expensive_passes", "backend_opt_level_1")
    """Which of XLA_FLAG_VARIANTS `--xla-flags` compiles (default first: the others compare to it)."""
    update_only: bool = False
    """Internal: compile and run one update, print JSON (the XLA-flag subprocesses)."""
    out: str = "benchmarks/results/cpu"


XLA_FLAG_VARIANTS = {
    "default": "",
    "llvm_no_expensive_passes": "--xla_llvm_disable_expensive_passes=true",
    "backend_opt_level_1": "--xla_backend_optimization_level=1",
    # GPU: XLA times candidate kernels (GEMM algorithms, fusion tilings) while compiling; level 0 skips it.
    "gpu_autotune_0": "--xla_gpu_autotune_level=0",
    # GPU: XLA's Triton GEMM fusions, each autotuned over tilings; off, dots go to cuBLAS.
    "gpu_no_triton_gemm": "--xla_gpu_enable_triton_gemm=false",
    "gpu_autotune_0_no_triton_gemm": "--xla_gpu_autotune_level=0 --xla_gpu_enable_triton_gemm=false",
    # GPU: autotuning on, without its default level 4's buffer init / reinit / correctness checks.
    "gpu_autotune_1": "--xla_gpu_autotune_level=1",
    "gpu_autotune_2": "--xla_gpu_autotune_level=2",
}


def options(args: Args) -> dict | None:
    """--compiler-options parsed (None: train.py's own)."""
    if not args.compiler_options:
        return None
    try:
        parsed = json.loads(args.compiler_options)
    except json.JSONDecodeError as e:
        raise SystemExit(f"--compiler-options {args.compiler_options!r}: not JSON ({e})") from None
    if not isinstance(parsed, dict) or not all(isinstance(v, dict) for v in parsed.values()):
        raise SystemExit(
            f"--compiler-options {args.compiler_options!r}: must map program names to dicts "
            'of XLA options, e.g. \'{"evaluate": {"xla_gpu_autotune_level": 0}}\''
        )
    return parsed


def lower_compile(fn, *args) -> dict:
    t = time.perf_counter()
    lowered = jax.jit(fn).lower(*args)
    t_lower = time.perf_counter() - t
    lowered.compile()
    return {"lower_s": t_lower, "compile_s": time.perf_counter() - t - t_lower, "total_s": time.perf_counter() - t}


def measure(args: Args, env_name: str, physics: str) -> dict:
    config = common.train_config(env=env_name, num_envs=args.num_envs, seeds=args.seeds, base=args.base)
    env = common.residual_env(config, physics)
    mesh = sharding.make_mesh(1, args.seeds)  # what train.py builds on one device
    ppo = PPO(config, env, mesh)
    keys = jnp.stack([jax.random.PRNGKey(s) for s in range(args.seeds)])
    row: dict = {
        "env": env_name,
        "base": config.base,
        "physics": physics,
        "seeds": args.seeds,
        "num_envs": args.num_envs,
        "pieces": {},
    }
    if args.pieces:
        state = jax.jit(over_seeds(ppo.init, args.seeds))(keys)
        one = jax.tree.map(lambda x: x[0], state)  # one seed's state, for the pieces
        pieces = row["pieces"]
        if physics == "mjx":
            pieces["mjx_step"] = lower_compile(
                jax.vmap(mjx.step, in_axes=(None, 0)), env.env.mjx_model, one.env_state.data
            )
        zeros = jnp.zeros((args.num_envs, env.action_size))
        pieces["env_step"] = lower_compile(lambda s: ppo.train_env.step(s, zeros), one.env_state)
        policy = lambda s: ppo.make_policy((s.normalizer, s.params.policy))  # noqa: E731
        pieces["unroll"] = lower_compile(
            lambda s: acting.generate_unroll(
                ppo.train_env,
                s.env_state,
                policy(s),
                s.key,
                config.unroll_length,
                extra_fields=("truncation", "episode_end", "episode_success"),
            ),
            one,
        )
        pieces["update"] = lower_compile(ppo.update, one)
        pieces["evaluate"] = lower_compile(ppo.evaluate, one)
    # a run's own path (rlfd.training.compile_programs): the three programs traced and lowered in turn, then
    # compiled one after another; with --compile-threads also in parallel threads.
    if args.sequential:
        sequential = compile_programs(ppo, args.seeds, mesh, keys, threads=False, compiler_options=options(args))[
            "timings"
        ]
        row["train_py_lower_s"] = sequential["lower_s"]
        row["train_py_programs"] = {name: {"compile_s": t} for name, t in sequential["compile_s_per_program"].items()}
        row["train_py_compile_s"] = sequential["total_s"]
        print(
            f"{env_name} ({physics}): train.py's programs one after another {sequential['total_s']:.1f} s "
            f"(lower {sequential['lower_s']:.1f} s)",
            flush=True,
        )
    if args.compile_threads:
        programs = compile_programs(ppo, args.seeds, mesh, keys, threads=True, compiler_options=options(args))
        threaded = programs["timings"]
        row["train_py_threads"] = threaded
        row["train_py_compiler_options"] = programs["compiler_options"]
        row["train_py_compile_threads_s"] = threaded["total_s"]
        print(
            f"{env_name} ({physics}): train.py's programs in threads {threaded['total_s']:.1f} s "
            f"(lower {threaded['lower_s']:.1f} s, {threaded['compile_s_per_program']})",
            flush=True,
        )
        if args.sequential:
            row["threads_over_sequential"] = threaded["total_s"] / sequential["total_s"]
    return row


def update_only(args: Args) -> dict:
    """Compile + one run of one PPO update; a digest of the resulting parameters (bitwise comparison)."""
    import hashlib

    import numpy as np

    config = common.train_config(env=args.envs[0], num_envs=args.num_envs)
    env = common.residual_env(config, args.physics[0])
    ppo = PPO(config, env)
    state = jax.jit(ppo.init)(jax.random.PRNGKey(0))
    t = time.perf_counter()
    compiled = jax.jit(ppo.update).lower(state).compile()
    timing = {"total_s": time.perf_counter() - t}
    run_s = common.time_call(lambda: compiled(state))
    run_s = min(run_s, common.time_call(lambda: compiled(state)))
    leaves = jax.tree.leaves(jax.device_get(compiled(state)[0].params))
    digest = hashlib.sha256(b"".join(np.asarray(x).tobytes() for x in leaves)).hexdigest()[:16]
    return {**timing, "run_s": run_s, "params_digest": digest}


def xla_flag_variants(args: Args) -> dict:
    import os
    import subprocess

    out = {}
    for name in args.xla_variants:
        flags = XLA_FLAG_VARIANTS[name]
        cmd = [
            sys.executable,
            __file__,
            "--update-only",
            "--envs",
            args.envs[0],
            "--physics",
            args.physics[0],
            "--num-envs",
            str(args.num_envs),
        ]
        p = subprocess.run(cmd, env={**os.environ, "XLA_FLAGS": flags}, capture_output=True, text=True)
        out[name] = (
            json.loads(p.stdout.strip().splitlines()[-1])
            if p.returncode == 0
            else {"failed": p.stderr.strip().splitlines()[-1][:300]}
        )
        out[name]["flags"] = flags
        out[name]["load_average_1min"] = common.machine()["load_average_1min"]
        print(name, json.dumps(out[name]), flush=True)
    digest = out["default"].get("params_digest")
    for r in out.values():
        r["bitwise_same_as_default"] = r.get("params_digest") == digest
    return out


def plot(record: dict, path: Path) -> None:
    plt = common.pyplot()
    rows = record["rows"]
    fig, axes = plt.subplots(1, len(rows), figsize=(6 * len(rows), 4.5), squeeze=False)
    for ax, row in zip(axes[0], rows):
        items = {f"piece: {k}": v for k, v in row["pieces"].items()}
        if "train_py_programs" in row:  # one after another
            items["train.py: trace + lower (3 programs)"] = {"lower_s": row["train_py_lower_s"], "compile_s": 0.0}
            items.update({f"train.py: {k}": {"lower_s": 0.0, **v} for k, v in row["train_py_programs"].items()})
        if "train_py_threads" in row:
            t = row["train_py_threads"]
            items["train.py: 3 programs, threads"] = {"lower_s": t["lower_s"], "compile_s": t["compile_s"]}
        names = list(items)
        lower = [items[n]["lower_s"] for n in names]
        comp = [items[n]["compile_s"] for n in names]
        ax.barh(names, lower, label="trace + lower")
        ax.barh(names, comp, left=lower, label="XLA compile")
        ax.invert_yaxis()
        ax.set_xlabel("s")
        title = f"{row['env']} ({row['physics']}): train.py compiles"
        if "train_py_compile_s" in row:
            title += f" {row['train_py_compile_s']:.0f} s in turn"
        if "train_py_compile_threads_s" in row:
            title += f" {row['train_py_compile_threads_s']:.0f} s in threads"
        ax.set_title(title)
        ax.legend()
    fig.suptitle(f"compile time on {record['machine']['device']} (load {record['machine']['load_average_1min']})")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(args: Args) -> None:
    unknown = sorted(set(args.xla_variants) - set(XLA_FLAG_VARIANTS))
    if unknown or "default" not in args.xla_variants:
        raise SystemExit(
            f"--xla-variants {list(args.xla_variants)}: must include 'default' and name only "
            f"{sorted(XLA_FLAG_VARIANTS)} (unknown: {unknown})"
        )
    from rlfd.config import ConfigError, validate

    for env_name in args.envs:
        try:  # a bad --envs / --base fails here, in one line, before anything compiles
            validate(common.train_config(env=env_name, num_envs=args.num_envs, seeds=args.seeds, base=args.base))
        except ConfigError as e:
            raise SystemExit(f"compile_time.py: {e}") from None
    options(args)  # a bad --compiler-options fails here too
    if args.update_only:
        print(json.dumps(update_only(args)))
        return
    record: dict = {"args": dataclasses.asdict(args), "machine": common.machine(), "rows": []}
    for env_name in args.envs if args.programs else ():
        for physics in args.physics:
            row = measure(args, env_name, physics)
            record["rows"].append(row)
            print(json.dumps(row), flush=True)
    if args.xla_flags:
        record["xla_flags"] = xla_flag_variants(args)
    record["machine_after"] = common.machine()
    out = Path(args.out)
    common.write_json(out, "compile_time", record)
    if record["rows"]:
        plot(record, out / "compile_time.png")
    print(f"wrote {out / 'compile_time.json'}" + (" and .png" if record["rows"] else ""))


if __name__ == "__main__":
    main(common.cli(Args))

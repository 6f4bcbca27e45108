"""Scaling: physics steps/s of raw `mjx.step`, the env step and the PPO training loop, against the
batch (num_envs) and against seeds in one vmap, with compile time and peak device memory.

    python benchmarks/scaling.py --sweep num_envs --env peg_insertion --out DIR
    python benchmarks/scaling.py --sweep seeds --env peg_insertion --out DIR
    python benchmarks/scaling.py --sweep num_envs --env lrot --out DIR

Each row compiles three programs (H100, peg: 8-21 s each; 256 to 4096 envs took 240 s in all). The JSON
and plot are rewritten after every row, so a sweep cut off at a time limit keeps the rows it measured.

Columns (all in physics steps/s; an env step is n_substeps physics steps):
- raw: the bare scene, `jit(scan(vmap(mjx.step)))`, from reset states (nothing drives the body);
- env: the training env's step with a zero action, auto-reset included (peg: DMP prior + residual +
  impedance; lrot: its default MSVF prior + additive residual, fit once per process);
- train: one PPO update (rollout + SGD, rlfd.ppo.PPO.update) on `rlfd.experiment.build`'s env. A task
  that train.py cannot train yet (rlfd.config.validate refuses it) gets a note instead.
Seeds: every column gets a leading seed axis (`vmap`, or unbatched for one seed as train.py does),
num_envs per seed fixed. Compile = lower().compile() seconds. Peak memory is the device's
peak_bytes_in_use after the row (monotone over a process, rows run smallest first); CPU reports none.
"""

from __future__ import annotations

import dataclasses
import json
import statistics
import time
from pathlib import Path

import common  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import envs  # noqa: E402
from envs.base import mjx  # noqa: E402
from envs.wrappers import AutoResetEnv, VmapEnv  # noqa: E402
from rlfd.config import ConfigError, validate  # noqa: E402
from rlfd.training import over_seeds  # noqa: E402

GPU_NUM_ENVS = (256, 1024, 4096, 16384, 65536)
GPU_SEEDS = (1, 2, 4, 8, 16)


@dataclasses.dataclass(frozen=True)
class Args:
    env: str = "peg_insertion"
    sweep: str = "num_envs"
    """num_envs (seeds = 1) or seeds (num_envs = seed_num_envs per seed)."""
    num_envs: tuple[int, ...] = GPU_NUM_ENVS
    seeds: tuple[int, ...] = GPU_SEEDS
    seed_num_envs: int = 2048
    """Envs per seed in the seeds sweep."""
    control_steps: int = 10
    """Control steps per timed env / raw call."""
    repeats: int = 3
    columns: tuple[str, ...] = ("raw", "env", "train")
    num_minibatches: int = 8
    out: str = "benchmarks/results/cpu"


def _timed(fn, arg, repeats: int) -> dict:
    t = time.perf_counter()
    compiled = jax.jit(fn).lower(arg).compile()
    compile_s = time.perf_counter() - t
    common.block(compiled(arg))  # warm
    times = [common.time_call(lambda: compiled(arg)) for _ in range(repeats)]
    return {"compile_s": compile_s, "median_s": statistics.median(times)}


def train_support(env_name: str) -> str | None:
    """None if train.py can train `env_name`, else why not (rlfd.config.validate's message)."""
    try:
        validate(common.train_config(env=env_name))
    except ConfigError as e:
        return str(e)
    return None


def _built_env(config):
    """rlfd.experiment.build's env, once per process: it depends on the task and its prior, not on num_envs,
    and building an MSVF prior (demos + BC fit) takes a minute, which every row would otherwise repeat."""
    from rlfd.experiment import build

    key = dataclasses.replace(config, num_envs=1, num_minibatches=1)
    if key not in _BUILT:
        _BUILT[key] = build(config).env
    return _BUILT[key]


_BUILT: dict = {}


def measure(args: Args, num_envs: int, seeds: int) -> dict:
    config = common.train_config(env=args.env, num_envs=num_envs, num_minibatches=min(args.num_minibatches, num_envs))
    task = envs.make(args.env)
    n_sub = task.n_substeps
    row: dict = {"env": args.env, "num_envs": num_envs, "seeds": seeds, "n_substeps": n_sub}
    keys = jax.random.split(jax.random.PRNGKey(0), seeds * num_envs).reshape(seeds, num_envs, 2)
    batch = seeds * num_envs

    def record(column, timing, physics_steps):
        row[f"{column}_physics_steps_per_s"] = physics_steps / timing["median_s"]
        row[f"{column}_compile_s"] = timing["compile_s"]

    if "raw" in args.columns:
        data = jax.jit(jax.vmap(jax.vmap(task.reset)))(keys).data
        step = jax.vmap(mjx.step, in_axes=(None, 0))

        def raw(d):
            return jax.lax.scan(
                lambda d, _: (step(task.mjx_model, d), None), d, None, length=args.control_steps * n_sub
            )[0]

        record("raw", _timed(over_seeds(raw, seeds), data, args.repeats), batch * args.control_steps * n_sub)

    why_not = train_support(args.env)
    env = task
    if why_not is None and {"env", "train"} & set(args.columns):
        try:
            env = _built_env(config)
        except Exception as e:  # noqa: BLE001 (a training path still being written: note it, measure the rest)
            why_not = f"rlfd.experiment.build failed: {type(e).__name__}: {e}"
    if why_not is not None:
        row["train_note"] = f"not measured: {why_not}"
    if "env" in args.columns:
        train_env = VmapEnv(AutoResetEnv(env, config.episode_length))
        state = jax.jit(jax.vmap(train_env.reset))(keys)
        zeros = jnp.zeros((num_envs, env.action_size))

        def env_steps(s):
            return jax.lax.scan(lambda s, _: (train_env.step(s, zeros), None), s, None, length=args.control_steps)[0]

        record("env", _timed(over_seeds(env_steps, seeds), state, args.repeats), batch * args.control_steps * n_sub)
    if "train" in args.columns and why_not is None:
        from rlfd.agents.ppo import PPO

        ppo = PPO(config, env)
        seed_keys = jnp.stack([jax.random.PRNGKey(s) for s in range(seeds)])
        tstate = jax.jit(over_seeds(ppo.init, seeds))(seed_keys)
        update = over_seeds(lambda s: ppo.update(s)[0], seeds)
        record("train", _timed(update, tstate, args.repeats), seeds * config.env_steps_per_update * n_sub)
    row["peak_memory_bytes"] = common.peak_memory_bytes()
    return row


def plot(record: dict, path: Path) -> None:
    plt = common.pyplot()
    rows = record["rows"]
    x_key = "num_envs" if record["args"]["sweep"] == "num_envs" else "seeds"
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for column in ("raw", "env", "train"):
        key = f"{column}_physics_steps_per_s"
        pts = [(r[x_key], r[key]) for r in rows if key in r]
        if pts:
            axes[0].plot(*zip(*pts), "o-", label=column)
        ckey = f"{column}_compile_s"
        pts = [(r[x_key], r[ckey]) for r in rows if ckey in r]
        if pts:
            axes[1].plot(*zip(*pts), "o-", label=column)
    for ax, ylabel in zip(axes, ["physics steps / s", "compile s"]):
        ax.set_xscale("log", base=2)
        ax.set_yscale("log" if ylabel.startswith("physics") else "linear")
        ax.set_xlabel(x_key + ("" if x_key == "num_envs" else f" ({record['args']['seed_num_envs']} envs each)"))
        ax.set_ylabel(ylabel)
        ax.legend()
    note = next((r["train_note"] for r in rows if "train_note" in r), "")
    fig.suptitle(f"{record['args']['env']} on {record['machine']['device']}" + (" (no train column)" if note else ""))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def finish(record: dict, out: Path) -> Path:
    """Derived columns, then the JSON and the plot; called after every row so a sweep cut off at a time
    limit keeps the rows it measured."""
    if record["args"]["sweep"] == "seeds" and record["rows"]:
        base = record["rows"][0]
        for r in record["rows"]:  # time of an n-seed update over a 1-seed update (ideal 1, sequential n)
            if "train_physics_steps_per_s" in r and "train_physics_steps_per_s" in base:
                r["train_time_over_one_seed"] = (
                    base["train_physics_steps_per_s"] * r["seeds"] / r["train_physics_steps_per_s"] / base["seeds"]
                )
    name = f"scaling_{record['args']['env']}_{record['args']['sweep']}"
    common.write_json(out, name, record)
    plot(record, out / f"{name}.png")
    return out / name


def main(args: Args) -> None:
    record: dict = {"args": dataclasses.asdict(args), "machine": common.machine(), "rows": []}
    points = (
        [(n, 1) for n in sorted(args.num_envs)]
        if args.sweep == "num_envs"
        else [(args.seed_num_envs, s) for s in sorted(args.seeds)]
    )
    out = Path(args.out)
    for num_envs, seeds in points:
        row = measure(args, num_envs, seeds)
        record["rows"].append(row)
        print(json.dumps(row), flush=True)
        record["machine_after"] = common.machine()
        path = finish(record, out)
    print(f"wrote {path}.json and .png")


if __name__ == "__main__":
    main(common.cli(Args))

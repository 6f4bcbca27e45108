"""CPU physics: MuJoCo's C engine (`mujoco.rollout`, all cores) against MJX on the CPU, on the same
scene and batch, and why MJX is slower here.

    python benchmarks/cpu_physics.py --out benchmarks/results/cpu          # ~6 min on a 2-core CPU

Measures (physics steps/s, each pair interleaved in one process):
- raw: the bare scene stepped open-loop from the same in-contact states (the peg resting where it fell),
  C `rollout` vs `jit(scan(vmap(mjx.step)))`;
- env: the training env step (prior + zero residual + impedance + auto-reset), physics "mjx" vs "c";
- train: one PPO update (rollout + SGD, rlfd.ppo.PPO.update), physics "mjx" vs "c", as a fraction of
  the C engine's raw rate (the target: >= 40%);
- why: MJX's per-stage cost (smooth dynamics, collision, constraint rows, solver, integrator), its
  fixed contact/constraint sizes against C's active ones, the solver settings, and XLA CPU flags
  (flags are per process: each runs in a subprocess, alternated with a default-flag subprocess).
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import common  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from mujoco import rollout  # noqa: E402

import envs  # noqa: E402
from envs.base import mjx  # noqa: E402

XLA_FLAG_VARIANTS = {
    "default": "",
    "eigen_single_thread": "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1",
    "no_fast_math": "--xla_cpu_enable_fast_math=false",
}


@dataclasses.dataclass(frozen=True)
class Args:
    env: str = "peg_insertion"
    num_envs: tuple[int, ...] = (256, 1024)
    physics_steps: int = 200
    """Physics steps per timed raw call."""
    control_steps: int = 10
    """Control steps per timed env call."""
    rounds: int = 3
    """Timed calls per variant, interleaved."""
    env_step: bool = True
    """Also the env step comparison (mjx vs c backends)."""
    training: bool = True
    why: bool = True
    """Also the MJX breakdown, solver settings and XLA-flag subprocesses."""
    out: str = "benchmarks/results/cpu"
    raw_mjx_only: bool = False
    """Internal: print the raw MJX rate as JSON and exit (the XLA-flag subprocesses)."""


def resting_states(env, num_envs: int, settle_steps: int = 200):
    """Reset states stepped open-loop until the peg rests (on the rim, a wall or in the hole)."""
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), num_envs))
    settle = jax.jit(
        lambda d: jax.lax.scan(
            lambda d, _: (jax.vmap(mjx.step, in_axes=(None, 0))(env.mjx_model, d), None), d, None, length=settle_steps
        )[0]
    )
    return settle(states.data)


def mjx_raw(mjx_model, steps: int):
    step = jax.vmap(mjx.step, in_axes=(None, 0))
    return jax.jit(lambda d: jax.lax.scan(lambda d, _: (step(mjx_model, d), None), d, None, length=steps)[0])


def c_raw(mj_model: mujoco.MjModel, data, steps: int):
    """A closure stepping the same states open-loop in C on all cores (zero applied forces, like MJX raw)."""
    nthread = os.cpu_count() or 1
    runner = rollout.Rollout(nthread=nthread)
    datas = [mujoco.MjData(mj_model) for _ in range(nthread)]
    spec = mujoco.mjtState.mjSTATE_MOCAP_POS | mujoco.mjtState.mjSTATE_MOCAP_QUAT
    state0 = np.concatenate(
        [
            np.asarray(data.time, np.float64)[:, None],
            np.asarray(data.qpos, np.float64),
            np.asarray(data.qvel, np.float64),
        ],
        axis=1,
    )
    control = np.concatenate(
        [
            np.asarray(data.mocap_pos, np.float64).reshape(len(state0), -1),
            np.asarray(data.mocap_quat, np.float64).reshape(len(state0), -1),
        ],
        axis=1,
    )[:, None]
    out = np.zeros((len(state0), steps, state0.shape[1]))
    return runner, lambda: runner.rollout(
        mj_model, datas, state0, control, control_spec=int(spec), nstep=steps, state=out
    )


def measure_raw(args: Args, env, num_envs: int) -> dict:
    data = resting_states(env, num_envs)
    runner, c_call = c_raw(env.mj_model, data, args.physics_steps)
    f = mjx_raw(env.mjx_model, args.physics_steps)
    try:
        t = common.interleaved({"c": c_call, "mjx": lambda: f(data)}, args.rounds)
    finally:
        runner.close()
    steps = num_envs * args.physics_steps
    return {
        "num_envs": num_envs,
        "c_physics_steps_per_s": steps / t["c"]["median_s"],
        "mjx_physics_steps_per_s": steps / t["mjx"]["median_s"],
        "c_over_mjx": t["mjx"]["median_s"] / t["c"]["median_s"],
        "timings": t,
    }


def measure_env_and_train(args: Args, num_envs: int) -> dict:
    from envs.wrappers import AutoResetEnv, VmapEnv
    from rlfd.agents.ppo import PPO

    config = common.train_config(env=args.env, num_envs=num_envs)
    row: dict = {"num_envs": num_envs}
    env_calls, train_calls, n_sub = {}, {}, None
    for physics in ("mjx", "c"):
        env = common.residual_env(config, physics)
        n_sub = env.env.n_substeps
        train_env = VmapEnv(AutoResetEnv(env, config.episode_length))
        state = jax.jit(train_env.reset)(jax.random.split(jax.random.PRNGKey(1), num_envs))
        zeros = jnp.zeros((num_envs, env.action_size))
        run = jax.jit(
            lambda s, e=train_env: jax.lax.scan(
                lambda s, _: (e.step(s, zeros), None), s, None, length=args.control_steps
            )[0]
        )
        env_calls[physics] = lambda r=run, s=state: r(s)
        if args.training:
            ppo = PPO(config, env)
            tstate = jax.jit(ppo.init)(jax.random.PRNGKey(2))
            update = jax.jit(ppo.update)
            train_calls[physics] = lambda u=update, s=tstate: u(s)[0].env_steps
    t = common.interleaved(env_calls, args.rounds)
    for physics in env_calls:
        row[f"env_{physics}_physics_steps_per_s"] = num_envs * args.control_steps * n_sub / t[physics]["median_s"]
    row["env_timings"] = t
    if args.training:
        t = common.interleaved(train_calls, args.rounds)
        for physics in train_calls:
            row[f"train_{physics}_physics_steps_per_s"] = config.env_steps_per_update * n_sub / t[physics]["median_s"]
            row[f"train_{physics}_compile_plus_first_s"] = t[physics]["first_call_s"]
        row["train_timings"] = t
    return row


# ---------------------------------------------------------------------------- why MJX is slower
def mjx_breakdown(env, num_envs: int, rounds: int) -> dict:
    """Seconds per batched call of cumulative prefixes of mjx.step, from the same resting states."""
    from mujoco.mjx._src import collision_driver, constraint, smooth
    from mujoco.mjx._src.forward import forward

    m = env.mjx_model
    data = resting_states(env, num_envs)

    def smooth_only(d):
        for f in (smooth.kinematics, smooth.com_pos, smooth.crb, smooth.factor_m):
            d = f(m, d)
        return d

    prefixes = {
        "smooth": smooth_only,
        "+collision": lambda d: collision_driver.collision(m, smooth_only(d)),
        "+constraint_rows": lambda d: constraint.make_constraint(m, collision_driver.collision(m, smooth_only(d))),
        "forward (+velocity, solver)": lambda d: forward(m, d),
        "step (+implicit integrator)": lambda d: mjx.step(m, d),
    }
    calls = {name: (lambda f=jax.jit(jax.vmap(fn)): f(data)) for name, fn in prefixes.items()}  # noqa: B008 (one jit per prefix)
    t = common.interleaved(calls, rounds)
    cumulative = {name: t[name]["median_s"] for name in prefixes}
    names = list(prefixes)
    stages = {names[0]: cumulative[names[0]]}
    for a, b in zip(names, names[1:]):
        stages[b] = max(cumulative[b] - cumulative[a], 0.0)
    d = mjx.make_data(m)
    cd = mujoco.MjData(env.mj_model)
    ncon_c, nefc_c = [], []
    for i in range(min(num_envs, 64)):  # the C engine's active contacts and rows in the same states
        cd.qpos[:], cd.qvel[:] = np.asarray(data.qpos[i]), np.asarray(data.qvel[i])
        cd.mocap_pos[:], cd.mocap_quat[:] = np.asarray(data.mocap_pos[i]), np.asarray(data.mocap_quat[i])
        mujoco.mj_forward(env.mj_model, cd)
        ncon_c.append(cd.ncon)
        nefc_c.append(cd.nefc)
    return {
        "num_envs": num_envs,
        "seconds_per_call": cumulative,
        "stage_seconds": stages,
        "stage_fraction": {k: v / cumulative[names[-1]] for k, v in stages.items()},
        "mjx_contact_slots": int(d._impl.contact.dist.shape[0]) if hasattr(d, "_impl") else None,
        "mjx_constraint_rows": int(d._impl.efc_J.shape[0]) if hasattr(d, "_impl") else None,
        "c_active_contacts_mean": float(np.mean(ncon_c)),
        "c_active_contacts_max": int(np.max(ncon_c)),
        "c_constraint_rows_mean": float(np.mean(nefc_c)),
        "c_constraint_rows_max": int(np.max(nefc_c)),
    }


def solver_settings(env, num_envs: int, steps: int, rounds: int) -> list[dict]:
    """Raw MJX rate with other solver iteration counts (changes results: for explanation only)."""
    data = resting_states(env, num_envs)
    calls, rows = {}, []
    for iterations, ls_iterations in [(1, 1), (2, 4), (4, 8), (8, 16)]:
        mj_model = _copy_model(env.mj_model)
        mj_model.opt.iterations, mj_model.opt.ls_iterations = iterations, ls_iterations
        f = mjx_raw(mjx.put_model(mj_model), steps)
        calls[f"{iterations}/{ls_iterations}"] = lambda f=f: f(data)
    t = common.interleaved(calls, rounds)
    for name, r in t.items():
        rows.append({"iterations/ls_iterations": name, "mjx_physics_steps_per_s": num_envs * steps / r["median_s"]})
    return rows


def _copy_model(m: mujoco.MjModel) -> mujoco.MjModel:
    import copy

    return copy.deepcopy(m)


def xla_flags(args: Args, num_envs: int, repeats: int = 1) -> dict:
    """Raw MJX rate under XLA CPU flag variants, each in its own process, variants alternated."""
    results: dict[str, list] = {name: [] for name in XLA_FLAG_VARIANTS}
    for _ in range(repeats):
        for name, flags in XLA_FLAG_VARIANTS.items():
            env = {**os.environ, "XLA_FLAGS": flags}
            cmd = [
                sys.executable,
                __file__,
                "--raw-mjx-only",
                "--num-envs",
                str(num_envs),
                "--env",
                args.env,
                "--physics-steps",
                str(args.physics_steps),
                "--rounds",
                str(args.rounds),
            ]
            p = subprocess.run(cmd, env=env, capture_output=True, text=True)
            if p.returncode == 0:
                results[name].append(json.loads(p.stdout.strip().splitlines()[-1])["mjx_physics_steps_per_s"])
            else:
                results[name].append(f"failed: {p.stderr.strip().splitlines()[-1][:200]}")
    return {"num_envs": num_envs, "flags": XLA_FLAG_VARIANTS, "mjx_physics_steps_per_s": results}


# ---------------------------------------------------------------------------- output
def plot(record: dict, path: Path) -> None:
    plt = common.pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    ax = axes[0]
    labels, values = [], []
    for raw, rest in zip(record["raw"], record["env_train"] or [{}] * len(record["raw"])):
        n = raw["num_envs"]
        for key, label in [("c_physics_steps_per_s", "C raw"), ("mjx_physics_steps_per_s", "MJX raw")]:
            labels.append(f"{label}\n{n}")
            values.append(raw[key])
        for key, label in [
            ("env_mjx_physics_steps_per_s", "env MJX"),
            ("env_c_physics_steps_per_s", "env C"),
            ("train_mjx_physics_steps_per_s", "train MJX"),
            ("train_c_physics_steps_per_s", "train C"),
        ]:
            if key in rest:
                labels.append(f"{label}\n{n}")
                values.append(rest[key])
    ax.bar(
        range(len(values)),
        values,
        color=[
            "C0" if "C" in lab.split()[0] or lab.startswith("env C") or lab.startswith("train C") else "C1"
            for lab in labels
        ],
    )
    ax.set_xticks(range(len(values)), labels, fontsize=7)
    ax.set_ylabel("physics steps / s")
    ax.set_title(f"{record['env']} on {record['machine']['device']} ({record['machine']['cpu_count']} cores)")
    ax = axes[1]
    if record.get("why"):
        stages = record["why"]["breakdown"]["stage_fraction"]
        ax.barh(list(stages), [100 * v for v in stages.values()], color="C1")
        ax.set_xlabel("% of one MJX step")
        ax.set_title(f"MJX step by stage ({record['why']['breakdown']['num_envs']} envs)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(args: Args) -> None:
    env = envs.make(args.env)
    if args.raw_mjx_only:
        data = resting_states(env, args.num_envs[0])
        f = mjx_raw(env.mjx_model, args.physics_steps)
        t = common.interleaved({"mjx": lambda: f(data)}, args.rounds)
        print(json.dumps({"mjx_physics_steps_per_s": args.num_envs[0] * args.physics_steps / t["mjx"]["median_s"]}))
        return
    record: dict = {
        "env": args.env,
        "args": dataclasses.asdict(args),
        "machine": common.machine(),
        "raw": [],
        "env_train": [],
    }
    for n in args.num_envs:
        row = measure_raw(args, env, n)
        record["raw"].append(row)
        print(json.dumps({k: v for k, v in row.items() if k != "timings"}), flush=True)
    for n in args.num_envs if args.env_step else ():
        row = measure_env_and_train(args, n)
        c_rate = next(r["c_physics_steps_per_s"] for r in record["raw"] if r["num_envs"] == n)
        if "train_c_physics_steps_per_s" in row:
            row["train_c_over_c_raw"] = row["train_c_physics_steps_per_s"] / c_rate
            row["train_mjx_over_c_raw"] = row["train_mjx_physics_steps_per_s"] / c_rate
        record["env_train"].append(row)
        print(json.dumps({k: v for k, v in row.items() if not k.endswith("timings")}), flush=True)
    if args.why:
        n = args.num_envs[0]
        record["why"] = {
            "breakdown": mjx_breakdown(env, n, args.rounds),
            "solver_settings": solver_settings(env, n, args.physics_steps, args.rounds),
            "xla_flags": xla_flags(args, n),
        }
        print(json.dumps(record["why"]), flush=True)
    record["machine_after"] = common.machine()
    out = Path(args.out)
    common.write_json(out, "cpu_physics", record)
    plot(record, out / "cpu_physics.png")
    print(f"wrote {out / 'cpu_physics.json'} and .png")


if __name__ == "__main__":
    main(common.cli(Args))

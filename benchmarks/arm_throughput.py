"""Physics throughput of the peg on the 7-DoF arm (envs/peg_insertion_arm.py) against the floating peg:
raw `mjx.step` (the arm's torques held at zero) and the env step (the arm's operational-space law inside
every physics step, both holding the reset pose), vmapped over N envs, `--control-steps` steps per timed
call in one scan, interleaved, median of `--rounds` calls.

    python benchmarks/arm_throughput.py --num-envs 2048 16384 --out runs/arm_throughput   # a GPU job

MJX's forward kinematics on the arm's chain is pathologically slow on XLA's CPU backend (docs/tasks.md),
so on a CPU use a handful of envs. Writes OUT/arm_throughput.json, .md and .png.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import common
import jax
import jax.numpy as jnp
import mujoco

import envs
from envs.base import ASSETS, mjx, part_pose_of
from envs.peg_insertion_arm import PegInsertionArm


@dataclasses.dataclass(frozen=True)
class Args:
    out: str = "runs/arm_throughput"
    num_envs: tuple[int, ...] = (2048, 16384)
    control_steps: int = 10  # steps per timed call (env steps; raw: this many mjx.step)
    rounds: int = 3


def _raw(m: mujoco.MjModel, n: int, steps: int):
    model, data0 = mjx.put_model(m), mjx.make_data(m)
    data = jax.vmap(lambda _: data0)(jnp.arange(n))
    run = jax.jit(
        lambda d: jax.lax.scan(lambda d, _: (jax.vmap(lambda x: mjx.step(model, x))(d), None), d, None, steps)[0]
    )
    return lambda: run(data)


def _env_step(env, n: int, steps: int):
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), n))
    pos, quat = jax.vmap(part_pose_of(env))(state.data)
    hold = jnp.concatenate([pos, quat], axis=-1)
    run = jax.jit(lambda s: jax.lax.scan(lambda s, _: (jax.vmap(env.step)(s, hold), None), s, None, steps)[0])
    return lambda: run(state)


def main(args: Args) -> dict:
    if args.control_steps < 1 or args.rounds < 1 or not args.num_envs or min(args.num_envs) < 1:
        raise SystemExit(
            f"--control-steps {args.control_steps}, --rounds {args.rounds}, --num-envs {args.num_envs}: "
            "each must be positive"
        )
    floating, arm = envs.make("peg_insertion"), PegInsertionArm()
    substeps = {"floating": floating.n_substeps, "arm": arm.n_substeps}
    rows = []
    for n in args.num_envs:
        k = args.control_steps
        variants = {
            "raw_floating": _raw(mujoco.MjModel.from_xml_path(str(ASSETS / floating.xml)), n, k),
            "raw_arm": _raw(arm.mj_model, n, k),  # the model the task composes (envs/insertion_arm.py)
            "env_floating": _env_step(floating, n, k),
            "env_arm": _env_step(arm, n, k),
        }
        t = common.interleaved(variants, args.rounds)
        rate = {name: n * k / t[name]["median_s"] for name in variants}  # raw: physics steps; env: env steps
        physics = {
            "raw_floating": rate["raw_floating"],
            "raw_arm": rate["raw_arm"],
            "env_floating": rate["env_floating"] * substeps["floating"],
            "env_arm": rate["env_arm"] * substeps["arm"],
        }
        rows.append(
            {
                "num_envs": n,
                "physics_steps_per_s": physics,
                "env_steps_per_s": {"floating": rate["env_floating"], "arm": rate["env_arm"]},
                "arm_over_floating": {
                    "raw": physics["raw_arm"] / physics["raw_floating"],
                    "env": physics["env_arm"] / physics["env_floating"],
                },
                "timings": t,
            }
        )
        print(
            f"{n} envs: raw mjx.step floating {physics['raw_floating']:,.0f} / arm {physics['raw_arm']:,.0f} "
            f"physics steps/s; env step floating {physics['env_floating']:,.0f} / arm {physics['env_arm']:,.0f} "
            f"(arm / floating {rows[-1]['arm_over_floating']['env']:.2f})",
            flush=True,
        )
    record = {"args": dataclasses.asdict(args), "substeps": substeps, "rows": rows, "machine": common.machine()}
    out = Path(args.out)
    common.write_json(out, "arm_throughput", record)
    lines = [
        "| envs | raw `mjx.step`, floating / arm | arm / floating | env step, floating / arm | arm / floating |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        p, ratio = r["physics_steps_per_s"], r["arm_over_floating"]
        lines.append(
            f"| {r['num_envs']} | {p['raw_floating']:,.0f} / {p['raw_arm']:,.0f} | {ratio['raw']:.2f} | "
            f"{p['env_floating']:,.0f} / {p['env_arm']:,.0f} | {ratio['env']:.2f} |"
        )
    lines += ["", f"Physics steps/s. {common.machine_line(record['machine'])}."]
    (out / "arm_throughput.md").write_text("\n".join(lines) + "\n")
    _plot(out, rows)
    return record


def _plot(out: Path, rows: list[dict]) -> None:
    plt = common.pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharey=True)
    x = jnp.arange(len(rows))
    for ax, part, title in zip(axes, ("raw", "env"), ("raw mjx.step", "env step (controller inside)")):
        for j, body in enumerate(("floating", "arm")):
            values = [r["physics_steps_per_s"][f"{part}_{body}"] for r in rows]
            ax.bar(x + (j - 0.5) * 0.4, values, width=0.4, label=body)
        ax.set_xticks(x, [str(r["num_envs"]) for r in rows])
        ax.set_xlabel("envs")
        ax.set_title(title)
    axes[0].set_ylabel("physics steps / s")
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(out / "arm_throughput.png", dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main(common.cli(Args))

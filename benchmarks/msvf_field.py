"""Fit the MSVF base (and the refined-RL MLP) to expert demonstrations and draw the learnt field, as seed
002's Figure 5.1: a stream plot of the translational velocity over the x-z slice through the goal (the body
at the goal rotation), coloured by speed, with the demonstrations' paths on top.

    python benchmarks/msvf_field.py --env box_insertion_2d --out field.png
    python benchmarks/msvf_field.py --env lrot --episodes 200 --time-batch 4096 --out lrot_field.png

Beside `--out` goes `<out stem>_report.json`: the BC reports (train/val loss per epoch, errors, wall times),
the demonstrations' success, and with `--episodes N` the success of each policy alone (no RL) on N fresh
episodes; with `--time-batch B` the time of one jitted policy evaluation over B states, MSVF against the
linear base and the MSVF's parts.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import common
import jax
import jax.numpy as jnp
import jaxlie
import numpy as np

import envs
from rlfd.priors import bases, bc, msvf, se3


@dataclasses.dataclass(frozen=True)
class Args:
    env: str = "box_insertion_2d"
    """box_insertion_2d, cube_insertion_3d or lrot."""
    out: str = "field.png"
    """The stream plot; the report JSON goes beside it."""
    demos: int | None = None
    """Demonstrations (default: seed 002's 10 / 10 / 15)."""
    epochs: int = 60
    """BC epochs, both policies (seed 002: 60)."""
    mlp: bool = True
    """Also clone the MLP (512, 512) that refined RL starts from."""
    episodes: int = 0
    """Fresh episodes to measure each policy alone on (0: skip)."""
    time_batch: int = 0
    """States per timed policy evaluation (0: skip)."""
    plane: str = "xz"
    """The slice through the goal: xz (seed's Figure 5.1) or yz."""
    seed: int = 0


# -------------------------------------------------------------------- the stream plot
def field_on_slice(
    policy: msvf.MSVFPolicy,
    rotation_goal: np.ndarray,
    axes: tuple[int, int],
    extent: tuple[float, float, float, float],
    n: int = 60,
) -> tuple[np.ndarray, ...]:
    """The translational velocity on a grid of positions in a plane through the goal (goal rotation)."""
    u = np.linspace(extent[0], extent[1], n)
    w = np.linspace(extent[2], extent[3], n)
    uu, ww = np.meshgrid(u, w)
    p = np.zeros((n * n, 3), np.float32)
    p[:, axes[0]], p[:, axes[1]] = uu.ravel(), ww.ravel()
    r_goal = jnp.asarray(rotation_goal, jnp.float32)
    velocity = jax.jit(jax.vmap(lambda q: msvf.msvf_velocity(policy, q, r_goal, jnp.zeros(3), r_goal)))(jnp.asarray(p))
    velocity = np.asarray(velocity)
    return uu, ww, velocity[:, axes[0]].reshape(n, n), velocity[:, axes[1]].reshape(n, n)


def plot_field(path: Path, name: str, policy: msvf.MSVFPolicy, demos: dict, plane: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    axes = {"xz": (0, 2), "yz": (1, 2)}[plane]
    valid = demos["valid"].astype(bool)
    paths = [demos["obs"][i][valid[i]][:, :3] for i in range(len(valid))]
    pts = np.concatenate(paths)
    pad = 0.02
    extent = (
        pts[:, axes[0]].min() - pad,
        pts[:, axes[0]].max() + pad,
        min(pts[:, axes[1]].min(), 0.0) - pad,
        pts[:, axes[1]].max() + pad,
    )
    goal_rotation = np.eye(3)  # the goal symmetry of a body at the identity (box, cube) and lrot's final pose
    uu, ww, vu, vw = field_on_slice(policy, goal_rotation, axes, extent)
    speed = np.hypot(vu, vw)
    fig, ax = plt.subplots(figsize=(7, 5.5))
    stream = ax.streamplot(uu, ww, vu, vw, color=speed, cmap="viridis", density=1.4, linewidth=0.9)
    fig.colorbar(stream.lines, ax=ax, label="speed in the plane (m/s)", shrink=0.8)
    for i, path_i in enumerate(paths):
        ax.plot(
            path_i[:, axes[0]],
            path_i[:, axes[1]],
            color="tab:red",
            lw=1.2,
            alpha=0.8,
            label="demonstrations" if i == 0 else None,
        )
        ax.plot(path_i[0, axes[0]], path_i[0, axes[1]], "o", color="tab:red", ms=3)
    ax.plot(0.0, 0.0, "*", color="k", ms=12, label="goal")
    labels = "xyz"
    ax.set_xlabel(f"{labels[axes[0]]} (m, hole frame, goal-relative)")
    ax.set_ylabel(f"{labels[axes[1]]} (m)")
    ax.set_title(f"{name}: learnt MSVF\n{plane.upper()} slice through the goal, body at the goal rotation", fontsize=10)
    ax.set_aspect("equal")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


# -------------------------------------------------------------------- timing
def _time(fn, *args, repeats: int = 30) -> float:
    """Fastest of `repeats` calls of a jitted fn (compiled first), in seconds: on shared cores the minimum
    is the least disturbed measure of the work itself."""
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return float(np.min(times))


def time_policies(policy: msvf.MSVFPolicy, batch: int, key: jax.Array, env=None) -> dict[str, float]:
    """Per-call time over `batch` states of the MSVF, the linear base and the MSVF's stages; with `env`,
    also one env step (physics) of the same batch for scale."""
    k1, k2, k3 = jax.random.split(key, 3)
    p = 0.05 * jax.random.normal(k1, (batch, 3))
    rotation = jaxlie.SO3.exp(0.5 * jax.random.normal(k2, (batch, 3))).as_matrix()
    p_goal, r_goal = jnp.zeros((batch, 3)), jnp.broadcast_to(jnp.eye(3), (batch, 3, 3))
    gains = jnp.array([5.0] * 3 + [5.0] * 3)
    x = jax.random.normal(k3, (batch, 6))
    vm = lambda f: jax.jit(jax.vmap(f))
    env_step = {}
    if env is not None:
        states = jax.jit(jax.vmap(env.reset))(jax.random.split(key, batch))
        env_step["env_step_s"] = _time(jax.jit(jax.vmap(env.step)), states, jnp.zeros((batch, 6)), repeats=5)
    return {
        **env_step,
        "batch": batch,
        "device": str(jax.devices()[0]),
        "linear_base_s": _time(
            vm(
                lambda a, b, c, d: jnp.clip(
                    gains * bases.pose_error(a, b, c, d), -policy.action_limit, policy.action_limit
                )
            ),
            p,
            rotation,
            p_goal,
            r_goal,
        ),
        "msvf_jacfwd_s": _time(
            vm(lambda a, b, c, d: msvf.msvf_velocity(policy, a, b, c, d)), p, rotation, p_goal, r_goal
        ),
        "msvf_inverse_jvp_s": _time(
            vm(lambda a, b, c, d: msvf.msvf_velocity(policy.replace(pullback="inverse_jvp"), a, b, c, d)),
            p,
            rotation,
            p_goal,
            r_goal,
        ),
        # The stages of the jacfwd path, each alone.
        "stage_coupling_forward_s": _time(vm(lambda u: msvf.latent(policy, u)), x),
        "stage_latent_velocity_s": _time(vm(lambda u: msvf.latent_velocity(policy, u)), x),
        "stage_jacfwd_s": _time(vm(jax.jacfwd(lambda u: msvf.latent(policy, u))), x),
        "stage_jacfwd_and_solve_s": _time(vm(lambda u: msvf.chart_velocity(policy, u)), x),
        "stage_chart_and_exact_pullback_s": _time(
            vm(
                lambda a, b, c, d: se3.chart_velocity_to_velocity(
                    se3.pose(c, d), se3.pose(a, b), se3.chart(se3.pose(c, d), se3.pose(a, b))
                )
            ),
            p,
            rotation,
            p_goal,
            r_goal,
        ),
    }


# -------------------------------------------------------------------- main
def main(args: Args) -> dict:
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    env = envs.make(args.env)
    expert = envs.make_expert(args.env, env)
    key = jax.random.PRNGKey(args.seed)
    k_demo, k_msvf, k_mlp, k_eval, k_time = jax.random.split(key, 5)
    num_demos = args.demos or envs.train_defaults(args.env)["num_demos"]

    t0 = time.perf_counter()
    demos = bc.collect_demonstrations(env, expert, k_demo, num_demos)
    report = {
        "env": args.env,
        "demos": num_demos,
        "demo_success": float(demos["success"].mean()),
        "demo_steps": demos["valid"].sum(axis=1).tolist(),
        "collect_wall_time_s": time.perf_counter() - t0,
        "device": str(jax.devices()[0]),
    }
    print(
        f"{args.env}: {num_demos} demos, expert success {report['demo_success']:.0%}, "
        f"{report['collect_wall_time_s']:.0f} s",
        flush=True,
    )

    policy, report["msvf"] = bc.fit_msvf(env, demos, k_msvf, epochs=args.epochs)
    m = report["msvf"]
    print(
        f"MSVF BC: {m['wall_time_s']:.0f} s, loss train {m['train_loss'][-1]:.4f} val {m['val_loss'][-1]:.4f}, "
        f"val error {m['val_translation_velocity_error'] * 100:.2f} cm/s, "
        f"{m['val_rotation_velocity_error']:.3f} rad/s, "
        f"|c(0)| {m['origin_norm']:.1e}",
        flush=True,
    )
    if args.mlp:
        networks = bc.make_policy_networks(demos["obs"].shape[-1])
        normalizer, mlp_params, report["mlp"] = bc.fit_mlp(env, demos, k_mlp, epochs=args.epochs, networks=networks)
        r = report["mlp"]
        print(
            f"MLP BC: {r['wall_time_s']:.0f} s, loss train {r['train_loss'][-1]:.4f} val {r['val_loss'][-1]:.4f}",
            flush=True,
        )

    plot_field(out, args.env, policy, demos, args.plane)
    print(f"wrote {out}", flush=True)

    if args.episodes:
        report["il_msvf"] = bc.il_success(env, bc.msvf_act(env, policy), k_eval, args.episodes)
        print(f"MSVF alone: {report['il_msvf']}", flush=True)
        if args.mlp:
            report["il_mlp"] = bc.il_success(env, bc.mlp_act(networks, normalizer, mlp_params), k_eval, args.episodes)
            print(f"MLP alone: {report['il_mlp']}", flush=True)
    if args.time_batch:
        report["timing"] = time_policies(policy, args.time_batch, k_time, env)
        print(f"timing: {report['timing']}", flush=True)

    path = out.with_name(f"{out.stem}_report.json")
    path.write_text(json.dumps(report, indent=1))
    print(f"wrote {path}")
    return report


if __name__ == "__main__":
    main(common.cli(Args))

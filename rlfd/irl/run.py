"""`python train.py irl`: learn one cost from the placing expert's demonstration by the bi-level loop
(`bilevel`, docs/methods.md §13) through one inner-loop model, then reproduce the demonstration from each
start and judge the reproduction in MJX.

The demonstration is the expert's episode from `env.start(0)`: its keypoints z_demo [T, K, 3] and its final
keypoints z_goal are all the cost sees. Every seed learns from its own initial actions u0, all seeds in one
vmap. From each start the inner loop then optimises the actions on the learned cost through the same model,
and they are executed in MJX; the final keypoint distance is the mean over the K keypoints of ‖z_T − z_T^E‖,
z^E the expert's own episode from that start (both end at the placement).

Writes OUT/results.json, OUT/trajectories.png (the demonstration's keypoints against the reproduced ones)
and, where asked, a video of the reproduced executions (seed 0, each start in turn).
"""

from __future__ import annotations

import dataclasses
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np

import envs
from rlfd import results as results_lib
from rlfd.config import IrlConfig, env_overrides
from rlfd.irl import bilevel, costs


def _stack(items, rows):
    """Per row, the leaf of items[rows[i]] (items: pytrees of one structure; rows an int array)."""
    return jax.tree.map(lambda *x: jnp.stack(x)[rows], *items)


def _parameters(cost) -> dict:
    """The cost's learnt leaves by field name, as nested lists (stacked over seeds)."""
    return {
        f.name: np.asarray(getattr(cost, f.name)).tolist()
        for f in dataclasses.fields(cost)
        if f.metadata.get("pytree_node", True)
    }


def run(config: IrlConfig) -> dict:
    """Learns the cost, reproduces from each start, writes the outputs.

    Args:
      config: a validated IrlConfig (rlfd.config.validate_irl).

    Returns:
      The results.json record, with "json" (its path) added.

    Raises:
      rlfd.render.RenderError: a video was asked for and offscreen rendering is unavailable (before
        anything is computed or written).
    """
    t_start = time.perf_counter()
    env = envs.make("placing", **env_overrides(config))
    if config.video:  # fail before computing anything if offscreen rendering is unavailable
        from rlfd.render import make_renderer

        make_renderer(env.mj_model, config.width, config.height).close()
    horizon, num_keypoints, action_size = env.horizon, env.num_keypoints, env.action_size
    bi = bilevel.BilevelConfig(
        inner_steps=config.inner_steps,
        inner_lr=config.inner_lr,
        outer_steps=config.outer_steps,
        outer_lr=config.outer_lr,
        init_noise=config.init_noise,
    )
    bi.validate()
    starts = (env.start(0), env.start(1))
    expert = env.demonstrator()

    def keep(s):
        return {
            "keypoints": env.keypoints(s),
            "qpos": s.data.qpos,
            "mocap_pos": s.data.mocap_pos,
            "mocap_quat": s.data.mocap_quat,
            "success": s.metrics["success"],
        }

    def execute(start, actions, expert_acts):
        """What MJX does from `start` under `actions` [T, A], or under the expert where `expert_acts`: `keep`
        of every state reached. One program for the demonstrations and the reproductions (one compile)."""

        def body(s, a):
            a = jnp.where(expert_acts, expert.act({}, s)[1], a)
            n = env.step(s, a)
            return n, keep(n)

        return jax.lax.scan(body, start, actions)[1]

    n_rows = len(config.starts) * config.seeds
    width = max(2, n_rows)  # the rows of every call of the program: the demonstrations' two starts, padded
    execute_rows = jax.jit(jax.vmap(execute))

    def run_rows(start_rows, actions, expert_acts):
        pad = width - len(start_rows)
        start_rows = jnp.concatenate([start_rows, jnp.zeros(pad, start_rows.dtype)])
        actions = jnp.concatenate([actions, jnp.zeros((pad, *actions.shape[1:]), actions.dtype)])
        kept = execute_rows(_stack(starts, start_rows), actions, jnp.full(width, expert_acts))
        return jax.tree.map(lambda v: np.asarray(v)[: width - pad], jax.device_get(kept))

    demos = run_rows(jnp.arange(2), jnp.zeros((2, horizon, action_size)), True)
    z_demo = jnp.asarray(demos["keypoints"][0])
    z_goal = z_demo[-1]
    timings = {"demonstrations_s": time.perf_counter() - t_start}

    t0 = time.perf_counter()
    key = jax.random.fold_in(jax.random.PRNGKey(config.seed), 1)
    origins, rollout_of, model_info = bilevel.inner_model(
        env, config.model, starts, key, config.model_episodes, config.model_steps
    )
    if model_info:
        timings["model_fit_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    keys = jax.random.split(jax.random.PRNGKey(config.seed), config.seeds)
    u0 = jax.vmap(lambda key: bilevel.initial_actions(key, horizon, action_size, bi))(keys)
    initial = costs.make_cost(config.cost, horizon, num_keypoints)
    programs = bilevel.weight_programs(rollout_of, bi)
    if jax.tree.leaves(initial):
        learned, losses = bilevel.learn_costs({config.cost: initial}, programs, origins[0], z_goal, z_demo, u0, bi)
        learned, losses = learned[config.cost], np.asarray(losses[config.cost])
    else:  # the default cost: nothing to learn
        learned = jax.tree.map(lambda v: jnp.broadcast_to(v, (config.seeds, *jnp.shape(v))), initial)
        losses = None
    if jax.tree.leaves(learned):
        weights = jax.vmap(lambda c: costs.weights_of(c, horizon, num_keypoints))(learned)
    else:  # no parameters to map over: every seed's weights are the cost's one W
        weights = jnp.broadcast_to(
            costs.weights_of(learned, horizon, num_keypoints), (config.seeds, horizon, num_keypoints, 3)
        )
    jax.block_until_ready(weights)
    timings["learning_s"] = time.perf_counter() - t0

    # Reproduction rows: every start x seed, the inner loop through the model, executed in MJX.
    t0 = time.perf_counter()
    rows = jnp.asarray([s for s in config.starts for _ in range(config.seeds)])
    actions = programs[1](
        jnp.tile(weights, (len(config.starts), 1, 1, 1)),
        _stack(origins, rows),
        jnp.broadcast_to(z_goal, (n_rows, num_keypoints, 3)),
        jnp.tile(u0, (len(config.starts), 1, 1)),
    )
    done = run_rows(rows, actions, False)
    timings["reproduction_s"] = time.perf_counter() - t0

    shape = (len(config.starts), config.seeds)
    z = done["keypoints"].reshape(*shape, horizon, num_keypoints, 3)
    per_start = {}
    for i, s in enumerate(config.starts):
        expert_z = demos["keypoints"][s]
        final = 100 * np.linalg.norm(z[i, :, -1] - expert_z[-1], axis=-1).mean(-1)  # cm, per seed
        path = 100 * np.linalg.norm(z[i] - expert_z, axis=-1).mean((-1, -2))
        placed = done["success"].reshape(*shape, horizon)[i, :, -1]
        per_start[f"start{s}"] = {
            "final_distance_cm": final.tolist(),
            "final_distance_cm_mean": float(final.mean()),
            "final_distance_cm_std": float(final.std()),
            "trajectory_distance_cm_mean": float(path.mean()),
            "placed": placed.tolist(),
            "demonstration_placed": float(demos["success"][s, -1]),
        }
    finite = all(bool(np.isfinite(np.asarray(v)).all()) for v in jax.tree.leaves(learned))
    out = pathlib.Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    record = {
        "task": "placing",
        "cost": config.cost,
        "model": config.model,
        "config": dataclasses.asdict(config),
        "bilevel": dataclasses.asdict(bi),
        "horizon": horizon,
        "results": per_start,
        # A NaN gradient would leave ψ NaN, the inner loop's actions NaN and the env's fault guard keeping
        # the start state: then the distances above mean nothing.
        "parameters_finite": finite,
        "parameters": _parameters(learned),
        # W_ψ [seeds, T, K, 3] (costs.weights_of): what a learned-cost reward reads (envs/placing.py's
        # reward=learned_cost cost_from=...), the same for every cost representation.
        "weights": np.asarray(weights).tolist(),
        "weights_mean_per_step": np.asarray(weights).mean((-1, -2)).tolist(),  # [seeds, T]
        "outer_loss": None if losses is None else {"first": losses[:, 0].tolist(), "last": losses[:, -1].tolist()},
        "keypoint_model": model_info,
        "timings_s": timings,
        "device": str(jax.devices()[0].device_kind),
        "versions": results_lib.versions(),
    }
    _plot(out / "trajectories.png", demos["keypoints"], z, config)
    record["plot"] = str(out / "trajectories.png")
    if config.video:
        record["video"] = _video(env, config, demos, done, starts, shape)
    record["wall_time_s"] = time.perf_counter() - t_start
    results_lib.write_json_atomic(out / "results.json", record)
    record["json"] = str(out / "results.json")
    return record


def _plot(path: pathlib.Path, z_demo: np.ndarray, z: np.ndarray, config: IrlConfig) -> None:
    """Per start: the keypoints' x-y paths and their heights against the step, the expert's episode from
    that start (black) against the reproductions (seed 0 full colour, the other seeds faint); a capsule
    end solid, the palm dotted."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(config.starts), 2, figsize=(10, 4 * len(config.starts)), squeeze=False)
    for i, s in enumerate(config.starts):
        xy, height = axes[i]
        for kp, style in ((0, "-"), (2, ":")):
            label = "demonstration" if s == 0 else "expert"
            xy.plot(z_demo[s, :, kp, 0], z_demo[s, :, kp, 1], "k" + style, lw=2, label=label if kp == 0 else None)
            height.plot(z_demo[s, :, kp, 2], "k" + style, lw=2)
            for seed in range(z.shape[1]):
                kw = {"color": "C0", "alpha": 1.0 if seed == 0 else 0.35}
                name = f"reproduced ({config.cost}, {config.model})" if seed == 0 and kp == 0 else None
                xy.plot(z[i, seed, :, kp, 0], z[i, seed, :, kp, 1], style, label=name, **kw)
                height.plot(z[i, seed, :, kp, 2], style, **kw)
        xy.set_title(f"start {s}: keypoints x-y (m)")
        height.set_title(f"start {s}: keypoint height (m) against step")
        xy.set_aspect("equal")
        xy.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _video(env, config: IrlConfig, demos, done, starts, shape) -> dict:
    """Seed 0's reproduced execution from each start, one after another (the start state, then every
    control step, half a second held on the last)."""
    from rlfd.render import render_frames, task_view, write_video

    hold = int(round(0.5 / env.dt))
    parts = []
    for i, s in enumerate(config.starts):
        first = {
            "qpos": np.asarray(starts[s].data.qpos)[None],
            "mocap_pos": np.asarray(starts[s].data.mocap_pos)[None],
            "mocap_quat": np.asarray(starts[s].data.mocap_quat)[None],
            "success": np.zeros(1),
        }
        for k in first:
            seq = done[k].reshape(*shape, *done[k].shape[1:])[i, 0]
            seq = np.concatenate([first[k], seq])
            parts.append((k, np.concatenate([seq, np.repeat(seq[-1:], hold, 0)])))
    fields = ("qpos", "mocap_pos", "mocap_quat", "success")
    frames = {k: np.concatenate([v for name, v in parts if name == k]) for k in fields}
    images = render_frames(env.mj_model, frames, config.width, config.height, *task_view(env))
    path = write_video(config.video, images, fps=1.0 / env.dt)
    return {"path": str(path), "frames": int(len(images)), "fps": 1.0 / env.dt, "starts": list(config.starts)}

"""Behaviour cloning on the velocity tasks (seed 002 §4.3.1): expert demonstrations, the MSVF base policy
and the MLP that refined RL starts from, and the success of either alone (no RL); and on the goal-conditioned
tasks, the seed 000 BC baseline (`fit_goal_policy`).

- Demonstrations: jit + vmap rollouts of the task's scripted expert; a step is recorded while the
  episode has not yet succeeded.
- Split 80/20 by demonstration (never by step: neighbouring steps are near copies).
- MSVF targets are the chart velocities of the expert's *commanded* action (mapped exactly into the
  chart, rlfd.se3.velocity_to_chart_velocity), not finite differences of consecutive poses: the policy's
  output is a command, and in contact (pressing into the seat, pushing along the channel) the body is
  blocked, so the achieved velocity is ~0 while the expert keeps commanding the push that holds it.
- The MLP is Brax's PPO policy network (`normal`, `log` std): its mean head is trained on action / limit
  in [-1, 1], with a normaliser state built from the demo observations, so PPO can start from it.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
from brax.training.acme import running_statistics
from brax.training.agents.ppo import networks as ppo_networks

from envs.base import scan_rows
from envs.velocity_task import OBS_ROT, observed_pose
from rlfd import evaluation
from rlfd.priors import msvf, se3


def goal_pose(env: Any, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(p_goal (3,), R_goal (3, 3)) in the hole frame, goal-relative like the observation, from obs alone:
    the origin, and the task's goal rotation for the body's (box / cube: the symmetry nearest to it, as the
    env's success and reward use; lrot: the final pose, whose phase goals the expert passes through on the
    way, and the field learns that path)."""
    return jnp.zeros(3), env.goal_rotation(obs[OBS_ROT].reshape(3, 3))


def velocity_limits(env: Any, action_limit: Sequence[float] | None = None) -> np.ndarray:
    """The per-axis action limits: given, else the env's (`env.action_limit`)."""
    return np.asarray(env.action_limit if action_limit is None else action_limit, np.float32)


# -------------------------------------------------------------------- demonstrations
def collect_demonstrations(
    env: Any, expert: Any, key: jax.Array, num_demos: int, episode_length: int | None = None
) -> dict[str, np.ndarray]:
    """Expert rollouts: obs (N, T, obs), actions (N, T, 6) (what the expert sent; the env clips the same
    way), valid (N, T) (steps before the first success), success (N,) (succeeded within T steps).

    T is the task's horizon unless given. The observation recorded is the one the action was chosen on.
    """
    length = int(episode_length or env.horizon)

    def start(k):
        k_env, k_expert = jax.random.split(k)
        return env.reset(k_env), expert.init(k_expert), jnp.zeros((), bool)

    def body(carry, _):
        s, es, done = carry
        es, action = expert.act(es, s)
        nxt = env.step(s, action)
        return (nxt, es, done | (nxt.metrics["success"] > 0)), (s.obs, action, ~done)

    def episodes(keys):
        (_, _, succeeded), (obs, actions, valid) = scan_rows(body, jax.vmap(start)(keys), length=length)
        return obs, actions, valid, succeeded

    obs, actions, valid, success = jax.jit(episodes)(jax.random.split(key, num_demos))
    return {
        "obs": np.asarray(obs),
        "actions": np.asarray(actions),
        "valid": np.asarray(valid),
        "success": np.asarray(success),
    }


def split_demonstrations(demos: dict, key: jax.Array, val_fraction: float = 0.2) -> tuple[np.ndarray, np.ndarray]:
    """(train, validation) demonstration indices: an 80/20 split by demonstration, at least one each."""
    n = demos["obs"].shape[0]
    if n < 2:
        raise ValueError("need at least 2 demonstrations for a train/validation split")
    order = np.asarray(jax.random.permutation(key, n))
    n_val = min(max(1, int(round(val_fraction * n))), n - 1)
    return np.sort(order[n_val:]), np.sort(order[:n_val])


def flat_steps(demos: dict, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(obs (M, obs), actions (M, 6)) of the valid steps of demonstrations `idx`."""
    valid = demos["valid"][idx].astype(bool)
    return demos["obs"][idx][valid], demos["actions"][idx][valid]


# -------------------------------------------------------------------- a jitted minibatch trainer
def _steps_per_epoch(n: int, batch_size: int) -> int:
    return max(1, n // min(batch_size, n))


def _optimizer(learning_rate: float, max_grad_norm: float, total_steps: int) -> optax.GradientTransformation:
    """Adam with global-norm clipping and a cosine decay to 1% over the run: the late steps are small,
    which the SmoothL1(c(0), 0) term (slope 1 down to |c(0)| ~ 1e-4) needs to settle."""
    schedule = optax.cosine_decay_schedule(learning_rate, max(total_steps, 1), alpha=0.01)
    return optax.chain(optax.clip_by_global_norm(max_grad_norm), optax.adam(schedule))


def _fit(
    loss_fn: Callable[[Any, dict], jax.Array],
    params: Any,
    train: dict,
    val: dict,
    key: jax.Array,
    optimizer: optax.GradientTransformation,
    epochs: int,
    batch_size: int,
    trainable: Callable[[Any], Any],
    merge: Callable[[Any, Any], Any],
) -> tuple[Any, dict]:
    """Minibatch SGD over `epochs` shuffled passes, the whole run one compiled lax.scan.

    `trainable(params)` picks what is optimised and `merge(params, trained)` puts it back, so frozen parts
    (a policy's std, the chart scale) never move. Returns (params, {train_loss, val_loss} per epoch).
    """
    n = next(iter(train.values())).shape[0]
    batch_size = min(batch_size, n)
    steps = _steps_per_epoch(n, batch_size)

    def epoch(carry, k):
        params, opt_state = carry
        perm = jax.random.permutation(k, n)[: steps * batch_size].reshape(steps, batch_size)

        def step(carry, idx):
            params, opt_state = carry
            batch = jax.tree.map(lambda a: a[idx], train)
            loss, grads = jax.value_and_grad(lambda t: loss_fn(merge(params, t), batch))(trainable(params))
            updates, opt_state = optimizer.update(grads, opt_state, trainable(params))
            return (merge(params, optax.apply_updates(trainable(params), updates)), opt_state), loss

        (params, opt_state), losses = jax.lax.scan(step, (params, opt_state), perm)
        return (params, opt_state), (losses.mean(), loss_fn(params, val))

    @jax.jit
    def run(params, key):
        opt_state = optimizer.init(trainable(params))
        (params, _), (train_loss, val_loss) = jax.lax.scan(epoch, (params, opt_state), jax.random.split(key, epochs))
        return params, train_loss, val_loss

    params, train_loss, val_loss = run(params, key)
    return params, {"train_loss": np.asarray(train_loss).tolist(), "val_loss": np.asarray(val_loss).tolist()}


# -------------------------------------------------------------------- the MSVF base policy
def chart_targets(env: Any, obs: np.ndarray, actions: np.ndarray) -> dict[str, np.ndarray]:
    """Chart points x̂ (M, 6), chart velocities dx̂ of the actions (M, 6), and whether each is in the chart."""

    def one(o, a):
        p, rotation = observed_pose(o)
        p_goal, rotation_goal = goal_pose(env, o)
        goal, current = se3.pose(p_goal, rotation_goal), se3.pose(p, rotation)
        x_hat = se3.chart(goal, current)
        return x_hat, se3.velocity_to_chart_velocity(goal, current, a), se3.in_chart(x_hat)

    x_hat, dx_hat, inside = jax.jit(jax.vmap(one))(jnp.asarray(obs), jnp.asarray(actions))
    return {"x_hat": np.asarray(x_hat), "dx_hat": np.asarray(dx_hat), "in_chart": np.asarray(inside)}


def chart_scale_of(x_hat: np.ndarray, floor: Sequence[float] = (0.005, 0.05)) -> np.ndarray:
    """Per-group chart scale: the RMS distance to the goal of the demo states, translation and rotation,
    isotropic within each group (so the chart's geometry is kept), floored."""
    t = max(float(np.sqrt(np.mean(np.sum(x_hat[:, :3] ** 2, axis=-1)))), floor[0])
    r = max(float(np.sqrt(np.mean(np.sum(x_hat[:, 3:] ** 2, axis=-1)))), floor[1])
    return np.array([t] * 3 + [r] * 3, np.float32)


def smooth_l1(error: jax.Array, beta: float = 1.0) -> jax.Array:
    """PyTorch's SmoothL1: 0.5 e² / beta for |e| < beta, else |e| - 0.5 beta (slope 1 outside)."""
    return optax.huber_loss(error, delta=beta) / beta


def msvf_loss(
    policy: msvf.MSVFPolicy,
    batch: dict,
    rotation_weight: float = 1.0,
    origin_weight: float = 10.0,
    origin_beta: float = 1e-4,
) -> jax.Array:
    """SmoothL1 on the scaled chart velocities (rotation part weighted) + SmoothL1(c(0), 0) (docs/methods.md §4.7).

    The origin term's small beta keeps its slope down to |c(0)| ~ 1e-4 (with beta 1 it is quadratic and
    left c(0) at ~8e-3); weight 10 and the decaying step bring |c(0)| to ~3e-5 in 60 epochs on box_insertion_2d.
    (φ is centred, so the policy's goal is exact regardless.)
    """
    scale = policy.chart_scale
    predicted = jax.vmap(lambda x: msvf.chart_velocity(policy, x))(batch["x_hat"] / scale)
    error = smooth_l1(predicted - batch["dx_hat"] / scale)
    weights = jnp.array([1.0] * 3 + [rotation_weight] * 3) * policy.active_axes
    per_step = jnp.sum(error * weights, axis=-1) / jnp.sum(weights)
    mask = batch["in_chart"].astype(per_step.dtype)
    velocity_loss = jnp.sum(per_step * mask) / jnp.maximum(jnp.sum(mask), 1.0)
    origin = msvf.coupling_stack(policy, jnp.zeros(6))
    return velocity_loss + origin_weight * jnp.mean(smooth_l1(origin, origin_beta))


def fit_msvf(
    env: Any,
    demos: dict,
    key: jax.Array,
    epochs: int = 60,
    batch_size: int = 100,
    learning_rate: float = 1e-3,
    max_grad_norm: float = 1.0,
    hidden: int = 64,
    layers: int = 6,
    rotation_weight: float = 1.0,
    softening: float = 0.2,
    action_limit: Sequence[float] | None = None,
) -> tuple[msvf.MSVFPolicy, dict]:
    """Fit an MSVF policy to `demos` (from collect_demonstrations on `env`).

    Adam (lr 1e-3, cosine decay to 1%, batch 100, global-norm clip 1); the official code uses Adamax at
    lr 1e-4 with clip 0.1, not compared here. Report: train/val loss per epoch, the validation error of
    the chart velocity in physical units, |c(0)|, sizes, wall time (compile included).
    """
    t0 = time.perf_counter()
    k_split, k_init, k_fit = jax.random.split(key, 3)
    train_idx, val_idx = split_demonstrations(demos, k_split)
    train = chart_targets(env, *flat_steps(demos, train_idx))
    val = chart_targets(env, *flat_steps(demos, val_idx))
    policy = msvf.init_msvf(
        k_init,
        hidden,
        layers,
        chart_scale=chart_scale_of(train["x_hat"]),
        action_limit=velocity_limits(env, action_limit),
        active_axes=env.active_axes,
        softening=softening,
    )
    loss = functools.partial(msvf_loss, rotation_weight=rotation_weight)
    optimizer = _optimizer(learning_rate, max_grad_norm, epochs * _steps_per_epoch(train["x_hat"].shape[0], batch_size))
    to_jnp = lambda d: {k: jnp.asarray(v) for k, v in d.items()}
    policy, report = _fit(
        loss,
        policy,
        to_jnp(train),
        to_jnp(val),
        k_fit,
        optimizer,
        epochs,
        batch_size,
        trainable=lambda p: p.net,
        merge=lambda p, net: p.replace(net=net),
    )
    origin_norm = float(jnp.linalg.norm(msvf.coupling_stack(policy, jnp.zeros(6))))
    report.update(
        _msvf_errors(policy, val),
        origin_norm=origin_norm,
        chart_scale=np.asarray(policy.chart_scale).tolist(),
        train_steps=int(train["x_hat"].shape[0]),
        val_steps=int(val["x_hat"].shape[0]),
        train_demos=train_idx.tolist(),
        val_demos=val_idx.tolist(),
        epochs=epochs,
        wall_time_s=time.perf_counter() - t0,
    )
    return policy, report


def _msvf_errors(policy: msvf.MSVFPolicy, data: dict) -> dict:
    """Mean |dx̂ error| on `data`, translation (m/s) and rotation (rad/s), over the task's axes."""
    scale = policy.chart_scale
    predicted = jax.jit(jax.vmap(lambda x: msvf.chart_velocity(policy, x)))(jnp.asarray(data["x_hat"]) / scale) * scale
    error = np.abs(np.asarray(predicted) - data["dx_hat"])[data["in_chart"]]
    axes = np.asarray(policy.active_axes) > 0
    return {
        "val_translation_velocity_error": float(error[:, :3][:, axes[:3]].mean()),
        "val_rotation_velocity_error": float(error[:, 3:][:, axes[3:]].mean()),
    }


def msvf_act(env: Any, policy: msvf.MSVFPolicy) -> Callable[[jax.Array], jax.Array]:
    """obs -> action of the MSVF policy on task `env` (one observation; vmap for a batch)."""

    def act(obs):
        return msvf.msvf_velocity(policy, *observed_pose(obs), *goal_pose(env, obs))

    return act


# -------------------------------------------------------------------- the MLP for refined RL
def make_policy_networks(
    observation_size: int, action_size: int = 6, hidden: Sequence[int] = (512, 512)
) -> ppo_networks.PPONetworks:
    """Brax PPO networks as refined RL builds them: a normal policy with a log std, clipped normaliser."""
    return ppo_networks.make_ppo_networks(
        observation_size,
        action_size,
        preprocess_observations_fn=functools.partial(running_statistics.normalize, max_abs_value=10.0),
        policy_hidden_layer_sizes=tuple(hidden),
        distribution_type="normal",
        noise_std_type="log",
    )


def fit_mlp(
    env: Any,
    demos: dict,
    key: jax.Array,
    epochs: int = 60,
    batch_size: int = 100,
    learning_rate: float = 1e-3,
    max_grad_norm: float = 1.0,
    hidden: Sequence[int] = (512, 512),
    networks: ppo_networks.PPONetworks | None = None,
    action_limit: Sequence[float] | None = None,
) -> tuple[Any, Any, dict]:
    """Behaviour-clone Brax's PPO policy network: its mean (the first of `policy_network.apply`'s
    (mean, std)) is fit to action / limit by SmoothL1; the std parameter is left untouched.

    Returns (normalizer_state, policy_params, report): the normaliser is built from the demo
    observations (running_statistics init_state + update), so `policy_network.apply(normalizer_state,
    policy_params, obs)` is the cloned policy, with the networks of `make_policy_networks` (or `networks`).
    """
    t0 = time.perf_counter()
    k_split, k_init, k_fit = jax.random.split(key, 3)
    train_idx, val_idx = split_demonstrations(demos, k_split)
    limit = velocity_limits(env, action_limit)
    networks = networks or make_policy_networks(demos["obs"].shape[-1], demos["actions"].shape[-1], hidden)
    normalizer, params, report = _clone(
        networks, demos, (train_idx, val_idx), limit, (k_init, k_fit), epochs, batch_size, learning_rate, max_grad_norm
    )
    return normalizer, params, {**report, "wall_time_s": time.perf_counter() - t0}


def _clone(networks, demos, split, limit, keys, epochs, batch_size, learning_rate, max_grad_norm):
    """The policy network's mean fit to action / limit (clipped to [-1, 1]) on the valid steps of the
    demonstrations `split` = (train, validation) indices by SmoothL1; its normaliser built from the training
    observations; `keys` = (init, fit). Returns (normalizer_state, policy_params, report)."""
    (train_idx, val_idx), (k_init, k_fit) = split, keys
    (obs_train, act_train), (obs_val, act_val) = flat_steps(demos, train_idx), flat_steps(demos, val_idx)
    obs_size = obs_train.shape[-1]
    normalizer = running_statistics.init_state(jax.ShapeDtypeStruct((obs_size,), jnp.float32))
    normalizer = running_statistics.update(normalizer, jnp.asarray(obs_train))
    limit = jnp.asarray(limit, jnp.float32)
    params = networks.policy_network.init(k_init)

    def loss(policy_params, batch):
        mean, _ = networks.policy_network.apply(normalizer, policy_params, batch["obs"])
        return jnp.mean(smooth_l1(mean - batch["target"]))

    data = lambda o, a: {"obs": jnp.asarray(o), "target": jnp.clip(jnp.asarray(a) / limit, -1.0, 1.0)}  # noqa: E731
    optimizer = _optimizer(learning_rate, max_grad_norm, epochs * _steps_per_epoch(obs_train.shape[0], batch_size))
    params, report = _fit(
        loss,
        params,
        data(obs_train, act_train),
        data(obs_val, act_val),
        k_fit,
        optimizer,
        epochs,
        batch_size,
        trainable=lambda p: p,
        merge=lambda _, t: t,
    )
    report.update(
        train_steps=int(obs_train.shape[0]),
        val_steps=int(obs_val.shape[0]),
        train_demos=train_idx.tolist(),
        val_demos=val_idx.tolist(),
        epochs=epochs,
    )
    return normalizer, params, report


def mlp_act(
    networks: ppo_networks.PPONetworks,
    normalizer: Any,
    policy_params: Any,
    action_limit: Sequence[float] = msvf.DEFAULT_ACTION_LIMIT,
) -> Callable[[jax.Array], jax.Array]:
    """obs -> action of the cloned MLP's mean (deterministic), scaled back to the velocity limits."""
    limit = jnp.asarray(action_limit, jnp.float32)

    def act(obs):
        mean, _ = networks.policy_network.apply(normalizer, policy_params, obs)
        return jnp.clip(mean, -1.0, 1.0) * limit

    return act


def fit_goal_policy(
    demos: dict,
    key: jax.Array,
    epochs: int = 100,
    batch_size: int = 256,
    learning_rate: float = 1e-3,
    max_grad_norm: float = 1.0,
    hidden: Sequence[int] = (64, 64),
) -> tuple[ppo_networks.PPONetworks, Any, Any, dict]:
    """Behaviour cloning on a goal-conditioned task's expert episodes (envs.goal_task.GoalTask.demonstrations:
    `observation` [episodes, T, obs] ending with the goal, `action` [episodes, T, act] in [-1, 1]): the
    seed's BC baseline, the goal-conditioned MLP fit to every step of the episodes (on these tasks the
    expert keeps acting after success: holding the object at the target is part of what it shows).

    Split 80/20 by episode where there are two or more; one episode trains and validates on itself. The
    small network and short fit are what generalised best to held-out episodes of the parameterised reach
    (docs/performance.md): a few demonstrations of random goals are memorised, not learnt, by a wide one.
    Returns (networks, normalizer_state, policy_params, report): `mlp_act(networks, normalizer_state,
    policy_params, np.ones(act))` is the cloned policy.
    """
    t0 = time.perf_counter()
    obs, act = np.asarray(demos["observation"], np.float32), np.asarray(demos["action"], np.float32)
    if act.ndim != 3 or obs.shape[:2] != act.shape[:2]:
        raise ValueError(f"demonstrations: observation {obs.shape} and action {act.shape} must be [episodes, T, ...]")
    data = {"obs": obs, "actions": act, "valid": np.ones(obs.shape[:2], bool)}
    k_split, k_init, k_fit = jax.random.split(key, 3)
    if obs.shape[0] >= 2:
        split = split_demonstrations(data, k_split)
    else:
        split = (np.arange(obs.shape[0]), np.arange(obs.shape[0]))
    networks = make_policy_networks(obs.shape[-1], act.shape[-1], hidden)
    limit = np.ones(act.shape[-1])
    normalizer, params, report = _clone(
        networks, data, split, limit, (k_init, k_fit), epochs, batch_size, learning_rate, max_grad_norm
    )
    return networks, normalizer, params, {**report, "wall_time_s": time.perf_counter() - t0}


# -------------------------------------------------------------------- imitation alone
def il_success(
    env: Any, act: Callable[[jax.Array], jax.Array], key: jax.Array, episodes: int, episode_length: int | None = None
) -> dict[str, float]:
    """Success of a policy alone on `episodes` fresh episodes of the task's horizon, the rollout kept going
    to the horizon: at its last step and at any step (the absorbing goal reached, which is where
    rlfd.evaluation ends such an episode), with the wall time."""
    length = int(episode_length or env.horizon)

    def run(keys):
        final, (_, metrics, _) = evaluation.rollouts(env, act, keys, length)
        return final.metrics["success"], jnp.max(metrics["success"], axis=1), metrics["distance"][:, -1]

    t0 = time.perf_counter()
    final, ever, distance = jax.jit(run)(jax.random.split(key, episodes))
    final, ever = np.asarray(final), np.asarray(ever)
    return {
        "success_final": float(final.mean()),
        "success_any_step": float(ever.mean()),
        "final_distance_median_m": float(np.median(np.asarray(distance))),
        "episodes": episodes,
        "wall_time_s": time.perf_counter() - t0,
    }

"""Deterministic rollouts of a policy on a residual env: what training's evaluations and
`train.py eval` both measure. An episode ends at its last step or at the first step that is `done` (an
absorbing goal, a fault), as it does in training: success is judged there, and the return and the
metric means count the steps up to it. Force and torque metrics also give their episode's peak."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from envs.base import scan_rows

# obs -> residual action (deterministic)
ActFn = Callable[[jax.Array], jax.Array]
# Per-step metrics whose episode peak is reported beside their mean (`peak_<name>`): how gently it went.
FORCE_SUFFIXES = ("_force", "_torque")


def rollout(
    env: Any,
    act: ActFn,
    key: jax.Array,
    episode_length: int,
    zero_residual: bool = False,
    keep: Callable[[Any], Any] = lambda s: None,
    observe: bool = False,
):
    """One episode from `env.reset(key)`: (final state, per-step (reward, metrics, keep(state))).
    `keep` picks what of each step's state to return (for a video: poses); nothing by default.
    `observe` appends the observation each step's action was computed from."""
    s = env.reset(key)

    def body(s, _):
        action = act(s.obs)
        action = jnp.where(zero_residual, jnp.zeros_like(action), action)
        nxt = env.step(s, action)
        out = (nxt.reward, nxt.metrics, keep(nxt))
        return nxt, (out + (s.obs,) if observe else out)

    return jax.lax.scan(body, s, None, length=episode_length)


def rollouts(
    env: Any,
    act: ActFn,
    keys: jax.Array,
    episode_length: int,
    zero_residual: bool = False,
    keep: Callable[[Any], Any] = lambda s: None,
    observe: bool = False,
):
    """`rollout` of every key's episode, stepped together (envs.base.scan_rows: one scan over time of the
    vmapped step): (final states [E], per-step outputs [E, T])."""
    s = depend_on(jax.vmap(env.reset)(keys), keys)

    def body(s, _):  # one episode's step; scan_rows vmaps it
        action = act(s.obs)
        action = jnp.where(zero_residual, jnp.zeros_like(action), action)
        nxt = env.step(s, action)
        out = (nxt.reward, nxt.metrics, keep(nxt))
        return nxt, (out + (s.obs,) if observe else out)

    return scan_rows(body, s, length=episode_length)


def depend_on(tree: Any, witness: jax.Array) -> Any:
    """`tree` unchanged, each leaf made to depend on `witness` (XLA folds it away). Under a vmap (the run's
    over seeds), a scan's carry leaf that does not depend on the vmapped input starts unbatched, becomes
    batched after a step, and the scan's batching rule re-batches the whole body once per round of that
    discovery: four times for peg's evaluation. Started from leaves that all depend on the seed's keys,
    the carry is batched from the start and the body is batched once."""
    flat = jnp.ravel(witness)
    same = flat[0] == flat[0]  # True, but data-dependent on witness
    return jax.tree.map(lambda x: jnp.where(same, x, x), tree)


def _summary(reward, metrics, done, episode_length: int):
    """One episode's results from its per-step reward, metrics and done ([T]), and the weights of its
    steps (1 up to and including the first done, 0 after)."""
    # Steps up to and including the first done; a rollout keeps stepping past it, training does not.
    ended = jnp.cumsum(done > 0) > 0
    alive = jnp.concatenate([jnp.ones((1,), bool), ~ended[:-1]]).astype(jnp.float32)
    last = jnp.where(jnp.any(done > 0), jnp.argmax(done > 0), episode_length - 1)
    out = {
        f"mean_{k}": jnp.sum(v * alive) / jnp.sum(alive)
        for k, v in metrics.items()
        if k not in ("success", "nan_resets")
    }
    # Gentleness: the largest force or torque a step of the episode saw, beside its mean.
    out.update(
        {f"peak_{k}": jnp.max(jnp.where(alive > 0, v, 0.0)) for k, v in metrics.items() if k.endswith(FORCE_SUFFIXES)}
    )
    out.update(success=metrics["success"][last], **{"return": jnp.sum(reward * alive)})
    # Control steps until the goal was first reached (the episode's length if never): seed 002's
    # "steps to goal".
    reached = metrics["success"] > 0
    out["steps_to_goal"] = jnp.where(jnp.any(reached), jnp.argmax(reached) + 1, episode_length).astype(jnp.float32)
    if "nan_resets" in metrics:
        out["nan_resets"] = metrics["nan_resets"].sum()
    return out, alive


def episode_result(
    env: Any, act: ActFn, key: jax.Array, episode_length: int, zero_residual: bool = False, observe: bool = False
):
    """One episode's success (where it ended), return, per-step metric means and, where the env counts
    them, `nan_resets` (a total). With `observe`, also (observations the policy acted on [T, obs],
    their weights [T]: 1 up to and including the first done, 0 after)."""
    _, (reward, metrics, done, *acted_on) = rollout(
        env, act, key, episode_length, zero_residual, keep=lambda s: s.done, observe=observe
    )
    out, alive = _summary(reward, metrics, done, episode_length)
    return (out, (acted_on[0], alive)) if observe else out


def _episode_results(env, act, keys, episode_length, zero_residual, observe):
    """`episode_result` of every key's episode, from one `rollouts`: ([E] results, ([E, T, obs], [E, T]))."""
    _, (reward, metrics, done, *acted_on) = rollouts(
        env, act, keys, episode_length, zero_residual, keep=lambda s: s.done, observe=observe
    )
    out, alive = jax.vmap(lambda r, m, d: _summary(r, m, d, episode_length))(reward, metrics, done)
    return out, ((acted_on[0], alive) if observe else None)


def evaluate(
    env: Any, act: ActFn, keys: jax.Array, episode_length: int, zero_residual: bool = False
) -> dict[str, jax.Array]:
    """Means over the episodes of `keys` of `episode_result`; `nan_resets` is a total."""
    out, _ = _episode_results(env, act, keys, episode_length, zero_residual, observe=False)
    return _means(out)


def evaluate_and_observe(env: Any, act: ActFn, keys: jax.Array, episode_length: int, zero_residual: bool = False):
    """`evaluate`, and the observations its episodes acted on with their weights ([episodes, T, obs],
    [episodes, T]): what a normaliser can be seeded from."""
    out, observed = _episode_results(env, act, keys, episode_length, zero_residual, observe=True)
    return _means(out), observed


def _means(out: dict[str, jax.Array]) -> dict[str, jax.Array]:
    return {k: jnp.sum(v) if k == "nan_resets" else jnp.mean(v) for k, v in out.items()}

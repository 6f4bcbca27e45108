"""Deterministic rollouts of a policy on a residual env: what training's evaluations and
`train.py eval` both measure. Success is judged at the episode's end; other metrics are averaged."""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp

# obs -> residual action (deterministic)
ActFn = Callable[[jax.Array], jax.Array]


def rollout(env: Any, act: ActFn, key: jax.Array, episode_length: int, zero_residual: bool = False,
            keep: Callable[[Any], Any] = lambda s: None):
    """One episode from `env.reset(key)`: (final state, per-step (reward, metrics, keep(state))).
    `keep` picks what of each step's state to return (for a video: poses); nothing by default."""
    s = env.reset(key)

    def body(s, _):
        action = act(s.obs)
        action = jnp.where(zero_residual, jnp.zeros_like(action), action)
        s = env.step(s, action)
        return s, (s.reward, s.metrics, keep(s))

    return jax.lax.scan(body, s, None, length=episode_length)


def evaluate(env: Any, act: ActFn, keys: jax.Array, episode_length: int,
             zero_residual: bool = False) -> dict[str, jax.Array]:
    """Means over the episodes of `keys`: success (at the end), return, per-step metric means;
    `nan_resets` is a total."""

    def episode(key):
        s, (reward, metrics, _) = rollout(env, act, key, episode_length, zero_residual)
        out = {f"mean_{k}": v.mean() for k, v in metrics.items() if k not in ("success", "nan_resets")}
        out.update(success=s.metrics["success"], **{"return": reward.sum()})
        # Control steps until the goal was first reached (the episode's length if never): seed 002's
        # "steps to goal".
        reached = metrics["success"] > 0
        out["steps_to_goal"] = jnp.where(jnp.any(reached), jnp.argmax(reached) + 1, episode_length).astype(jnp.float32)
        if "nan_resets" in metrics:
            out["nan_resets"] = metrics["nan_resets"].sum()
        return out

    out = jax.vmap(episode)(keys)
    return {k: jnp.sum(v) if k == "nan_resets" else jnp.mean(v) for k, v in out.items()}

"""Training-time wrappers: episode limit with truncation, and auto-reset to a *fresh* random episode.

Brax's AutoResetWrapper restarts every env from its first state forever, so a batch of N envs only
ever sees N hole poses; here a finished env draws a new episode from its own key (`fixed_starts`
gives Brax's behaviour, for comparing with its driver).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Protocol, runtime_checkable

import jax
import jax.numpy as jnp

from envs.base import State
from envs.goal_task import is_goal_task


@runtime_checkable
class TwoPhaseEnv(Protocol):
    """An env whose step splits into the transition and what is derived from the state kept (a base
    policy's action, the observation built from it): `step(s, a) == observe(step_unobserved(s, a))` and
    `reset(k) == observe(reset_unobserved(k))`. An auto-reset then derives once per step, on the state
    it keeps (rlfd.residual.ResidualEnv)."""

    def reset_unobserved(self, rng: jax.Array) -> State: ...

    def step_unobserved(self, state: State, action: jax.Array) -> State: ...

    def observe(self, state: State) -> State: ...


def _select(pred: jax.Array, on_true: Any, on_false: Any) -> Any:
    return jax.tree.map(lambda a, b: jnp.where(pred, a, b), on_true, on_false)


@dataclasses.dataclass(frozen=True)
class AutoResetEnv:
    """Ends an episode after `episode_length` steps (truncation) or on the env's own `done`,
    and resets it in place. `info` gains `steps`, `truncation`, `episode_end`, `episode_success` (and on a
    goal-conditioned task `achieved_goal` and `goal_reward_weight`, the step's ψ(s') and w, envs.goal_task).
    `fixed_starts`: every reset of an env replays its first episode start (its first key, kept in
    `info["start_key"]`), as Brax's AutoResetWrapper does; otherwise each reset draws a fresh episode."""

    env: Any
    episode_length: int
    fixed_starts: bool = False

    @property
    def action_size(self) -> int:
        return self.env.action_size

    @property
    def unwrapped(self) -> Any:
        return self.env.unwrapped

    @property
    def _two_phase(self) -> bool:
        return isinstance(self.env, TwoPhaseEnv)

    @property
    def _goal_task(self) -> Any:
        task = getattr(self.env, "unwrapped", self.env)
        return task if is_goal_task(task) else None

    def _reset(self, rng: jax.Array, observed: bool) -> State:
        state = self.env.reset(rng) if observed else self.env.reset_unobserved(rng)
        zero = jnp.zeros(())
        info = {**state.info, "steps": zero, "truncation": zero, "episode_end": zero, "episode_success": zero}
        if self._goal_task is not None:
            info["achieved_goal"] = self._goal_task.achieved_goal(state)
            info["goal_reward_weight"] = self._goal_task.goal_reward_weight(state)
        if self.fixed_starts:
            info["start_key"] = rng
        return state.replace(info=info)

    def reset(self, rng: jax.Array) -> State:
        return self._reset(rng, observed=True)

    def step(self, state: State, action: jax.Array) -> State:
        two_phase = self._two_phase
        nstate = self.env.step_unobserved(state, action) if two_phase else self.env.step(state, action)
        steps = state.info["steps"] + 1
        timeout = steps >= self.episode_length
        done = jnp.maximum(nstate.done, timeout.astype(jnp.float32))
        truncation = timeout * (1 - nstate.done)
        rng, key = jax.random.split(nstate.info["rng"])
        if self.fixed_starts:
            key = state.info["start_key"]
        fresh = self._reset(key, observed=not two_phase)
        info = _select(done > 0, fresh.info, {**nstate.info, "steps": steps})
        info = {
            **info,
            "rng": rng,
            "truncation": truncation,
            "episode_end": done,
            "episode_success": done * nstate.metrics["success"],
        }
        if self._goal_task is not None:  # the step's own ψ(s') and w, not the fresh episode's
            info["achieved_goal"] = self._goal_task.achieved_goal(nstate)
            info["goal_reward_weight"] = self._goal_task.goal_reward_weight(nstate)
        # Reward, done and metrics describe the transition just taken; obs and data the next episode's start.
        out = nstate.replace(
            data=_select(done > 0, fresh.data, nstate.data),
            obs=jnp.where(done > 0, fresh.obs, nstate.obs),
            done=done,
            info=info,
        )
        return self.env.observe(out) if two_phase else out


@dataclasses.dataclass(frozen=True)
class VmapEnv:
    """A batch of envs: `reset` takes a batch of keys."""

    env: Any

    @property
    def action_size(self) -> int:
        return self.env.action_size

    @property
    def unwrapped(self) -> Any:
        return self.env.unwrapped

    def reset(self, rng: jax.Array) -> State:
        return jax.vmap(self.env.reset)(rng)

    def step(self, state: State, action: jax.Array) -> State:
        return jax.vmap(self.env.step)(state, action)

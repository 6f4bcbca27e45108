"""How a velocity task's action is made from its base policy and the learnt residual (seed 002).

- additive: `a = a_b(s) + pi(s)`;
- combined: `a = a_b(s) + pi([s, a_b(s)])`: the residual also sees what the base is about to do;
- refined:  `a = pi(s)`, where pi starts as the behaviour-cloned MLP (rlfd/bc.py) and PPO fine-tunes it.

The policy's action lives in [-1, 1]^6; the residual is scaled by `residual_scale` times the task's
action limits, the refined policy by the limits, and the task clips the sum. With the residual's mean
initialised to zero, additive and combined stacks start out as the base policy itself.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from envs.base import State

STRATEGIES = ("additive", "combined", "refined")


@dataclasses.dataclass(frozen=True)
class VelocityResidualEnv:
    """A velocity task under a strategy. The observation gains a clock (the base's phase, or the episode's
    time left) and, for `combined`, the base action over the limits; the base's state rides in
    `info['base']`, its action for the current state in `info['base_action']`."""

    env: Any
    base: Any  # a velocity base (rlfd/velocity_bases.py), or None: no base (refined, or --base none)
    strategy: str = "additive"
    residual_scale: float = 1.0
    horizon: int = 200  # control steps: the clock's scale when the base has no phase

    def __post_init__(self):
        if self.strategy not in STRATEGIES:
            raise ValueError(f"strategy {self.strategy!r}; valid: {', '.join(STRATEGIES)}")

    @property
    def dt(self) -> float:
        return self.env.dt

    @property
    def action_size(self) -> int:
        return 6

    @property
    def observation_size(self) -> int:
        return int(jax.eval_shape(self.reset, jax.random.PRNGKey(0)).obs.shape[-1])

    @property
    def limit(self) -> jax.Array:
        return self.env.action_limit

    def _base_act(self, base_state: Any, obs: jax.Array) -> tuple[Any, jax.Array]:
        if self.base is None:
            return base_state, jnp.zeros(6)
        return self.base.act(base_state, obs)

    # Two phases, so that an auto-reset (envs/wrappers.py) runs the base once per step: the unobserved
    # fresh and next states are selected first and the base acts on the one kept. Acting on both doubled
    # the base in every compiled step (the MSVF's coupling stack and its pullback, twice).
    def reset_unobserved(self, rng: jax.Array) -> State:
        """The task's fresh state with the base's initial state; `observe` makes it the policy's."""
        state = self.env.reset(rng)
        base_state = self.base.init(state.obs) if self.base is not None else jnp.zeros(())
        info = {**state.info, "base": base_state, "base_action": jnp.zeros(6), "base_steps": jnp.zeros(())}
        return state.replace(info=info)

    def step_unobserved(self, state: State, action: jax.Array) -> State:
        """The task's next state (its own observation); the base's state carried, acted on by `observe`."""
        nstate = self.env.step(state, self.compose(state.info["base_action"], action))
        info = {**nstate.info, "base": state.info["base"], "base_action": state.info["base_action"],
                "base_steps": state.info["base_steps"] + 1}
        return nstate.replace(info=info)

    def observe(self, state: State) -> State:
        """The base acts on the task's observation; the policy's observation gains the clock (and the
        base's action for `combined`)."""
        base_state, base_action = self._base_act(state.info["base"], state.obs)
        info = {**state.info, "base": base_state, "base_action": base_action}
        return state.replace(obs=self._obs(state.obs, info), info=info)

    def reset(self, rng: jax.Array) -> State:
        return self.observe(self.reset_unobserved(rng))

    def compose(self, base_action: jax.Array, action: jax.Array) -> jax.Array:
        """The task's action from the base's and the policy's (before the task's own clip)."""
        a = jnp.clip(action, -1.0, 1.0) * self.limit
        if self.strategy == "refined":
            return a
        return base_action + self.residual_scale * a

    def step(self, state: State, action: jax.Array) -> State:
        return self.observe(self.step_unobserved(state, action))

    def _clock(self, info: dict) -> jax.Array:
        phase = self.base.phase(info["base"]) if self.base is not None else None
        if phase is None:
            phase = 1.0 - jnp.clip(info["base_steps"] / self.horizon, 0.0, 1.0)
        return jnp.asarray(phase, jnp.float32)

    def _obs(self, obs: jax.Array, info: dict) -> jax.Array:
        parts = [obs, self._clock(info)[None]]
        if self.strategy == "combined":
            parts.append(info["base_action"] / self.limit)
        return jnp.concatenate(parts)


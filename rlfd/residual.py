"""How a residual action composes onto the base policy's target pose, and the env that does it.

Position is added, orientation composed on the left: `p_f = p_b + Δp`, `Q_f = Q_Δ ∘ Q_b` with
`Q_Δ = SO3.exp(ρ)` (rLfD). The policy's action lives in [-1, 1]^k and is scaled by the bounds;
both Δp and ρ are expressed in the env's `frame_quat` (the estimated hole frame) and rotated to world.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

import jax
import jax.numpy as jnp
import jaxlie

from envs.base import State

Corrections = Literal["translation", "full_pose"]
CORRECTIONS = ("translation", "full_pose")


def action_size(corrections: Corrections) -> int:
    return {"translation": 3, "full_pose": 6}[corrections]


def compose(base_pos: jax.Array, base_quat: jax.Array, action: jax.Array, corrections: Corrections,
            max_translation: float, max_rotation: float, frame_quat: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The final target pose from the base pose and a residual action in [-1, 1]^k (clipped)."""
    frame = jaxlie.SO3(frame_quat)
    a = jnp.clip(action, -1.0, 1.0)
    pos = base_pos + frame.apply(max_translation * a[:3])
    if corrections == "translation":
        return pos, base_quat
    rho = frame.apply(max_rotation * a[3:6])
    return pos, (jaxlie.SO3.exp(rho) @ jaxlie.SO3(base_quat)).wxyz


@dataclasses.dataclass(frozen=True)
class ResidualEnv:
    """An env whose action is a residual on a frozen prior. The observation gains the prior's phase
    and its target in the estimated frame; the prior's state rides in `info['prior']`."""

    env: Any
    prior: Any
    corrections: Corrections = "full_pose"
    max_translation: float = 0.006  # m
    max_rotation: float = 0.1  # rad

    @property
    def dt(self) -> float:
        return self.env.dt

    @property
    def action_size(self) -> int:
        return action_size(self.corrections)

    @property
    def observation_size(self) -> int:
        return int(jax.eval_shape(self.reset, jax.random.PRNGKey(0)).obs.shape[-1])

    def reset(self, rng: jax.Array) -> State:
        state = self.env.reset(rng)
        prior_state = self.prior.init(state.info)
        info = {**state.info, "prior": prior_state, "base_pos": state.info["start_pos"]}
        return state.replace(obs=self._obs(state.obs, info), info=info)

    def step(self, state: State, action: jax.Array) -> State:
        prior_state, base_pos, base_quat = self.prior.step(state.info["prior"])
        pos, quat = compose(base_pos, base_quat, action, self.corrections, self.max_translation,
                            self.max_rotation, state.info["frame_quat"])
        nstate = self.env.step(state, jnp.concatenate([pos, quat]))
        info = {**nstate.info, "prior": prior_state, "base_pos": base_pos}
        return nstate.replace(obs=self._obs(nstate.obs, info), info=info)

    def _obs(self, obs: jax.Array, info: dict) -> jax.Array:
        frame = jaxlie.SO3(info["frame_quat"]).inverse()
        base = frame.apply(info["base_pos"] - info["goal_estimate_pos"])
        return jnp.concatenate([obs, base, self.prior.phase(info["prior"])[None]])

"""Shared by the insertion task tests: one compiled batch of scripted episodes per task.

MJX compiles slowly on a CPU, so each test module runs a single jitted, vmapped batch in which every
episode is the task's expert with its own perturbation (a yaw offset, a lateral offset, a limited
press), or random targets; the tests then check different episodes of the same batch.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np


@dataclasses.dataclass(frozen=True)
class Case:
    """One episode of the batch: the expert, perturbed, or random targets."""

    random: bool = False  # random target poses instead of the expert's
    yaw_offset: float = 0.0  # rad, turns the expert's target orientation about z
    xy_offset: tuple[float, float] = (0.0, 0.0)  # m, shifts the expert's targets, in the true hole frame
    press: float | None = None  # m: the target never goes further than this below the seat (None: expert's)


def run_cases(env, expert, cases: list[Case], n_steps: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Runs the cases as one jitted vmapped batch; per-step arrays have shape (len(cases), n_steps)."""
    is_random = jnp.array([c.random for c in cases])
    yaw = jnp.array([c.yaw_offset for c in cases], jnp.float32)
    xy = jnp.array([c.xy_offset for c in cases], jnp.float32)
    press = jnp.array([expert.press_depth if c.press is None else c.press for c in cases], jnp.float32)
    keys = jax.random.split(jax.random.PRNGKey(seed), len(cases))

    def episode(key, is_random, yaw, xy, press):
        k_env, k_expert, k_random = jax.random.split(key, 3)
        s0 = env.reset(k_env)
        hole_rot = jaxlie.SO3(s0.data.mocap_quat[0])

        def body(carry, t):
            s, es = carry
            es, a = expert.act(es, s)
            pos = a[:3] + hole_rot.apply(jnp.concatenate([xy, jnp.zeros(1)]))
            pos = pos.at[2].set(jnp.maximum(pos[2], s.info["goal_pos"][2] - press))
            quat = (jaxlie.SO3.from_z_radians(yaw) @ jaxlie.SO3(a[3:7])).wxyz
            ka, kb = jax.random.split(jax.random.fold_in(k_random, t))
            random_pos = s.info["goal_estimate_pos"] + jax.random.uniform(ka, (3,), minval=-0.03, maxval=0.05)
            random_quat = jaxlie.SO3.exp(jax.random.normal(kb, (3,)) * 0.3).wxyz
            action = jnp.where(is_random, jnp.concatenate([random_pos, random_quat]), jnp.concatenate([pos, quat]))
            s = env.step(s, action)
            out = {
                "success": s.metrics["success"],
                "distance": s.metrics["distance"],
                "contact_force": s.metrics["contact_force"],
                "nan_resets": s.metrics["nan_resets"],
                "reward": s.reward,
                "done": s.done,
                "obs_finite": jnp.all(jnp.isfinite(s.obs)),
                "dz": s.data.qpos[2] - s.info["goal_pos"][2],
                "qpos": s.data.qpos,
            }
            return (s, es), out

        (s, _), out = jax.lax.scan(body, (s0, expert.init(k_expert)), jnp.arange(n_steps))
        first = {f"info0_{k}": v for k, v in s0.info.items() if k != "rng"}
        first.update(obs0=s0.obs, obs_final=s.obs, mocap_quat=s0.data.mocap_quat[0])
        return {**out, **first}

    return jax.device_get(jax.jit(jax.vmap(episode))(keys, is_random, yaw, xy, press))


def yaw_of(quat: np.ndarray) -> np.ndarray:
    """Yaw of wxyz quaternions that turn about z only."""
    return 2 * np.arctan2(quat[..., 3], quat[..., 0])


def wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2 * np.pi) - np.pi

"""A learned keypoint dynamics model (seed 000's MBIRL learns its dynamics in keypoint space): an MLP
z_{t+1} = z_t + f_θ(z_t, a_t) over the flattened keypoints [K·3] and the action, fit to random rollouts of
the env, usable as the inner loop's rollout in place of MJX (`KeypointModel.rollout`).

Keypoints alone are a state here because the placing task's velocity loop settles within a control period
(docs/tasks.md), so the next keypoints depend on the current ones and the action, little on the velocity.
"""

from __future__ import annotations

import flax.linen as nn
import flax.struct
import jax
import jax.numpy as jnp
import optax


class _MLP(nn.Module):
    hidden: tuple[int, ...]
    out: int

    @nn.compact
    def __call__(self, x):
        for width in self.hidden:
            x = nn.swish(nn.Dense(width)(x))
        return nn.Dense(self.out)(x)


@flax.struct.dataclass
class KeypointModel:
    """The fitted model: the MLP's parameters and the normalisers of its inputs and outputs."""

    params: dict
    z_mean: jax.Array  # [K·3]
    z_scale: jax.Array  # [K·3]
    dz_scale: jax.Array  # [K·3]
    hidden: tuple[int, ...] = flax.struct.field(pytree_node=False, default=(128, 128))

    def step(self, z: jax.Array, action: jax.Array) -> jax.Array:
        """z_{t+1} [K, 3] from z_t [K, 3] and a_t [A] (in [-1, 1])."""
        flat = z.reshape(-1)
        x = jnp.concatenate([(flat - self.z_mean) / self.z_scale, jnp.clip(action, -1.0, 1.0)])
        delta = _MLP(self.hidden, flat.shape[0]).apply(self.params, x) * self.dz_scale
        return (flat + delta).reshape(z.shape)

    def rollout(self, z0: jax.Array):
        """The inner loop's rollout from keypoints z0 [K, 3]: actions [T, A] -> keypoints [T, K, 3]."""

        def rollout(actions):
            def body(z, a):
                n = self.step(z, a)
                return n, n

            return jax.lax.scan(body, z0, actions)[1]

        return rollout


def random_transitions(env, key: jax.Array, episodes: int) -> dict[str, jax.Array]:
    """(z_t, a_t, z_{t+1}) of `episodes` random episodes of `env.horizon` steps from random resets, flattened
    to [episodes · horizon, ...]. Each episode's actions are a constant drawn in [-1, 1]^A plus noise
    (N(0, 0.5²), clipped): drifts that reach the table and sweep the workspace, as i.i.d. actions would not."""
    size = env.action_size

    def episode(k):
        k_reset, k_bias, k_noise = jax.random.split(k, 3)
        bias = jax.random.uniform(k_bias, (size,), minval=-1.0, maxval=1.0)
        actions = jnp.clip(bias + 0.5 * jax.random.normal(k_noise, (env.horizon, size)), -1.0, 1.0)

        def body(s, a):
            n = env.step(s, a)
            return n, (env.keypoints(s), a, env.keypoints(n))

        return jax.lax.scan(body, env.reset(k_reset), actions)[1]

    z, a, z_next = jax.vmap(episode)(jax.random.split(key, episodes))
    flat = lambda v: v.reshape(-1, *v.shape[2:])
    return {"z": flat(z), "action": flat(a), "z_next": flat(z_next)}


def fit(
    key: jax.Array,
    data: dict[str, jax.Array],
    steps: int = 2000,
    batch_size: int = 256,
    learning_rate: float = 3e-3,
    hidden: tuple[int, ...] = (128, 128),
) -> tuple[KeypointModel, jax.Array]:
    """Fits the model to transitions (`random_transitions`) by Adam on the normalised Δz's squared error.

    Returns:
      (the model, the training loss of each step [steps]).
    """
    z = data["z"].reshape(len(data["z"]), -1)
    dz = data["z_next"].reshape(len(z), -1) - z
    z_mean, z_scale = z.mean(0), z.std(0) + 1e-3
    dz_scale = dz.std(0) + 1e-4
    k_init, k_batch = jax.random.split(key)
    net = _MLP(hidden, z.shape[1])
    params = net.init(k_init, jnp.zeros(z.shape[1] + data["action"].shape[1]))
    x_all = jnp.concatenate([(z - z_mean) / z_scale, data["action"]], axis=1)
    y_all = dz / dz_scale
    schedule = optax.cosine_decay_schedule(learning_rate, steps)
    opt = optax.adam(schedule)

    def loss(p, idx):
        return jnp.mean(jnp.square(net.apply(p, x_all[idx]) - y_all[idx]))

    def body(carry, k):
        p, s = carry
        idx = jax.random.randint(k, (batch_size,), 0, len(z))
        value, grad = jax.value_and_grad(loss)(p, idx)
        updates, s = opt.update(grad, s, p)
        return (optax.apply_updates(p, updates), s), value

    (params, _), losses = jax.lax.scan(body, (params, opt.init(params)), jax.random.split(k_batch, steps))
    return KeypointModel(params, z_mean, z_scale, dz_scale, tuple(hidden)), losses

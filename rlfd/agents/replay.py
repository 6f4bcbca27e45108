"""A replay buffer on the device: a ring of transitions, as a pytree, inside the compiled loop.

Brax's `replay_buffers.UniformSamplingQueue` keeps its fill count on the host (`insert` is not jittable)
and, once full, rolls the whole buffer on every insert; under a seed `vmap` its `lax.cond` becomes a
select that rolls every time. This ring writes each batch in place and samples uniformly among the filled
slots, with its count and position in the state: it vmaps over seeds, checkpoints with the train state
and shards like it (a leading seed axis).
"""

from __future__ import annotations

from typing import Any

import flax.struct
import jax
import jax.numpy as jnp


@flax.struct.dataclass
class ReplayState:
    data: Any  # pytree, every leaf [capacity, ...]
    position: jax.Array  # the slot the next batch starts at
    count: jax.Array  # filled slots (at most capacity)


class RingBuffer:
    """`capacity` transitions shaped like `example` (one transition, no batch axis), inserted in batches of
    `batch` (capacity a multiple of it, so a batch never wraps: one in-place write).

    Args:
      capacity: transitions kept; the oldest are overwritten once full.
      batch: transitions per `insert` (the envs of one step).
      example: one transition (a pytree of arrays) giving the shapes and dtypes.

    Raises:
      ValueError: capacity is not a positive multiple of batch.
    """

    def __init__(self, capacity: int, batch: int, example: Any):
        if batch < 1 or capacity < batch or capacity % batch:
            raise ValueError(f"replay capacity {capacity} must be a positive multiple of the insert batch {batch}")
        self.capacity, self.batch = capacity, batch
        self._example = jax.tree.map(lambda x: jax.ShapeDtypeStruct(jnp.shape(x), jnp.asarray(x).dtype), example)

    def init(self) -> ReplayState:
        data = jax.tree.map(lambda s: jnp.zeros((self.capacity, *s.shape), s.dtype), self._example)
        return ReplayState(data=data, position=jnp.zeros((), jnp.int32), count=jnp.zeros((), jnp.int32))

    def insert(self, state: ReplayState, batch: Any) -> ReplayState:
        """`batch` (leaves [batch, ...]) written at the ring's position, overwriting the oldest once full."""
        data = jax.tree.map(
            lambda buf, x: jax.lax.dynamic_update_slice_in_dim(buf, x.astype(buf.dtype), state.position, axis=0),
            state.data,
            batch,
        )
        return ReplayState(
            data=data,
            position=(state.position + self.batch) % self.capacity,
            count=jnp.minimum(state.count + self.batch, self.capacity),
        )

    def sample(self, state: ReplayState, key: jax.Array, size: int) -> Any:
        """`size` transitions drawn uniformly (with replacement) from the filled slots."""
        index = jax.random.randint(key, (size,), 0, jnp.maximum(state.count, 1))
        return jax.tree.map(lambda buf: buf[index], state.data)

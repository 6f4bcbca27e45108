"""A replay buffer on the device: a ring of trajectory rows, as a pytree, inside the compiled loop.

Brax's `replay_buffers.UniformSamplingQueue` keeps its fill count on the host (`insert` is not jittable)
and, once full, rolls the whole buffer on every insert; under a seed `vmap` its `lax.cond` becomes a
select that rolls every time; and it stores flat transitions, so a transition's later steps (what
hindsight relabelling draws its goals from) are lost. This ring keeps rows of `steps` consecutive
transitions of one env (one update's unroll), writes each update's rows in place and samples uniformly
among the filled rows and their steps, with its count and position in the state: it vmaps over seeds,
checkpoints with the train state and shards like it (a leading seed axis).
"""

from __future__ import annotations

from typing import Any

import flax.struct
import jax
import jax.numpy as jnp


@flax.struct.dataclass
class ReplayState:
    data: Any  # pytree, every leaf [capacity, steps, ...]
    position: jax.Array  # the row the next insert starts at
    count: jax.Array  # filled rows (at most capacity)


class RingBuffer:
    """`capacity` rows of `steps` transitions shaped like `example` (one transition, no batch axis), inserted
    `rows` at a time (capacity a multiple of it, so an insert never wraps: one in-place write).

    Args:
      capacity: rows kept; the oldest are overwritten once full.
      rows: rows per `insert` (one per env).
      steps: transitions per row (the unroll's length).
      example: one transition (a pytree of arrays) giving the shapes and dtypes.

    Raises:
      ValueError: capacity is not a positive multiple of rows, or steps < 1.
    """

    def __init__(self, capacity: int, rows: int, steps: int, example: Any):
        if rows < 1 or steps < 1 or capacity < rows or capacity % rows:
            raise ValueError(f"replay capacity {capacity} must be a positive multiple of the insert's {rows} rows")
        self.capacity, self.rows, self.steps = capacity, rows, steps
        self._example = jax.tree.map(lambda x: jax.ShapeDtypeStruct(jnp.shape(x), jnp.asarray(x).dtype), example)

    def init(self) -> ReplayState:
        shape = (self.capacity, self.steps)
        data = jax.tree.map(lambda s: jnp.zeros((*shape, *s.shape), s.dtype), self._example)
        return ReplayState(data=data, position=jnp.zeros((), jnp.int32), count=jnp.zeros((), jnp.int32))

    def insert(self, state: ReplayState, rows: Any) -> ReplayState:
        """`rows` (leaves [rows, steps, ...]) written at the ring's position, overwriting the oldest once full."""
        data = jax.tree.map(
            lambda buf, x: jax.lax.dynamic_update_slice_in_dim(buf, x.astype(buf.dtype), state.position, axis=0),
            state.data,
            rows,
        )
        return ReplayState(
            data=data,
            position=(state.position + self.rows) % self.capacity,
            count=jnp.minimum(state.count + self.rows, self.capacity),
        )

    def sample_index(self, state: ReplayState, key: jax.Array, size: int) -> tuple[jax.Array, jax.Array]:
        """(row, step) of `size` transitions drawn uniformly (with replacement) from the filled rows."""
        k_row, k_step = jax.random.split(key)
        row = jax.random.randint(k_row, (size,), 0, jnp.maximum(state.count, 1))
        return row, jax.random.randint(k_step, (size,), 0, self.steps)

    def at(self, state: ReplayState, row: jax.Array, step: jax.Array) -> Any:
        """The stored transitions at (row, step), each index [size]."""
        return jax.tree.map(lambda buf: buf[row, step], state.data)

    def sample(self, state: ReplayState, key: jax.Array, size: int) -> Any:
        """`size` transitions drawn uniformly (with replacement) from the filled rows."""
        return self.at(state, *self.sample_index(state, key, size))

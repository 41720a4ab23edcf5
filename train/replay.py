"""On-device FIFO replay buffer with uniform sampling.

The buffer is a pytree of ``(capacity, ...)`` arrays plus an insert position and a size.
Inserting ``n`` transitions writes them at ``position, ..., position + n - 1`` modulo
``capacity``, so once full the oldest transitions are evicted first, exactly (Experiment 3
needs a 20,000-transition FIFO).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Transition:
    """One step of experience; leading axes are batch axes.

    ``terminated`` is 1 where the episode ended by depletion or task success (no bootstrap);
    a time-limit truncation has ``terminated == 0`` and ``next_obs`` the true last
    observation, so the critic target bootstraps through it.
    """

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminated: jax.Array


@struct.dataclass
class ReplayBuffer:
    data: Any
    position: jax.Array
    size: jax.Array

    @property
    def capacity(self) -> int:
        return int(jax.tree.leaves(self.data)[0].shape[0])


def buffer_init(example: Any, capacity: int) -> ReplayBuffer:
    """An empty buffer for items shaped like ``example`` (one item, no batch axis)."""
    if capacity < 1:
        raise ValueError(f"replay buffer capacity must be >= 1, got {capacity}")
    data = jax.tree.map(lambda x: jnp.zeros((capacity, *jnp.shape(x)), jnp.result_type(x)), example)
    return ReplayBuffer(data, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))


def buffer_insert(buffer: ReplayBuffer, batch: Any) -> ReplayBuffer:
    """Insert a batch (leading axis ``n``) in FIFO order."""
    capacity = buffer.capacity
    n = jax.tree.leaves(batch)[0].shape[0]
    if n > capacity:
        raise ValueError(f"cannot insert {n} transitions into a buffer of capacity {capacity}")
    idx = (buffer.position + jnp.arange(n)) % capacity
    data = jax.tree.map(lambda d, x: d.at[idx].set(x.astype(d.dtype)), buffer.data, batch)
    return ReplayBuffer(
        data,
        (buffer.position + n) % capacity,
        jnp.minimum(buffer.size + n, capacity),
    )


def buffer_sample(buffer: ReplayBuffer, key: jax.Array, batch_size: int) -> Any:
    """``batch_size`` items drawn uniformly (with replacement) from the filled part."""
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1))
    return jax.tree.map(lambda d: d[idx], buffer.data)

"""On-device FIFO replay buffer with uniform sampling, and n-step returns read from it.

The buffer is a pytree of ``(capacity, ...)`` arrays plus an insert position and a size.
Inserting ``n`` transitions writes them at ``position, ..., position + n - 1`` modulo
``capacity``, so once full the oldest transitions are evicted first, exactly (Experiment 3
needs a 20,000-transition FIFO).

The training loop inserts all ``num_envs`` envs' transitions of an iteration as one block,
so with a capacity that is a multiple of ``num_envs`` an env's next transition always lies
``num_envs`` rows further on: :func:`buffer_sample_nstep` follows that stride.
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
    observation, so the critic target bootstraps through it. ``done`` is 1 where the episode
    ended for any reason (the next row of the same env starts a new one); n-step returns
    stop there. It may be None where nothing reads it.
    """

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminated: jax.Array
    done: jax.Array | None = None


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


def buffer_sample_nstep(
    buffer: ReplayBuffer, key: jax.Array, batch_size: int, n: int, gamma, stride: int
) -> tuple[Transition, jax.Array]:
    """``batch_size`` n-step transitions and their bootstrap discounts.

    A transition at row ``i`` is followed, in the same env, by the rows ``i + stride``,
    ``i + 2 stride``, ... (``stride``: envs per inserted block; the capacity must be a
    multiple of it). From a uniformly drawn row the return follows up to ``n`` steps of its
    env, stopping after the step whose ``done`` is set and before any row not yet written
    (the newest blocks have fewer successors)::

        R = sum_{k<m} gamma^k r_{t+k},   y = R + gamma^m (1 - terminated_{t+m-1}) q'(S_{t+m})

    Returns the transition ``(S_t, A_t, R, S_{t+m}, terminated_{t+m-1})`` and ``gamma^m``.
    With ``n == 1`` this is :func:`buffer_sample` and ``gamma``.
    """
    capacity = buffer.capacity
    if capacity % stride:
        raise ValueError(
            f"n-step sampling needs a buffer capacity ({capacity}) that is a multiple of "
            f"the envs per insert ({stride})"
        )
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1))
    first = jax.tree.map(lambda d: d[idx], buffer.data)
    # Blocks written after row idx's block: how many successors it has (0 for the newest).
    newer = ((buffer.position - 1 - idx) % capacity) // stride
    reward = first.reward
    next_obs, terminated = first.next_obs, first.terminated
    alive = 1.0 - first.done
    steps = jnp.ones_like(reward)
    for k in range(1, n):
        rows = (idx + k * stride) % capacity
        row = jax.tree.map(lambda d, rows=rows: d[rows], buffer.data)
        use = alive * (k <= newer)
        reward = reward + use * gamma**k * row.reward
        wide = jnp.reshape(use, use.shape + (1,) * (row.next_obs.ndim - 1))
        next_obs = jnp.where(wide > 0, row.next_obs, next_obs)
        terminated = jnp.where(use > 0, row.terminated, terminated)
        steps = steps + use
        alive = use * (1.0 - row.done)
    batch = Transition(first.obs, first.action, reward, next_obs, terminated, first.done)
    return batch, gamma**steps

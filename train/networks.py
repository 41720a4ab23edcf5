"""Actor and critic networks of DDPG (thesis Sec. 4.2.3, Fig. 4.5)."""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp


class Actor(nn.Module):
    """Deterministic policy ``pi(S) in [-1, 1]^A``: ReLU hidden layers, tanh output."""

    action_size: int
    hidden: Sequence[int] = (512, 256, 128)

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        x = obs
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        return jnp.tanh(nn.Dense(self.action_size)(x))


class Critic(nn.Module):
    """Action value ``q(S, A)``: ReLU hidden layers on the concatenated pair, linear output."""

    hidden: Sequence[int] = (400, 300)

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        x = jnp.concatenate([obs, action], axis=-1)
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        return nn.Dense(1)(x)[..., 0]

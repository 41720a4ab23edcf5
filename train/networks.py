"""Actor and critic networks of DDPG (thesis Sec. 4.2.3, Fig. 4.5)."""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp


def _hidden(
    x: jax.Array, widths: Sequence[int], layer_norm: bool, precision: str | None = None
) -> jax.Array:
    """Dense -> (LayerNorm) -> ReLU per width; ``precision``: the dots' (None: JAX's default)."""
    for width in widths:
        x = nn.Dense(width, precision=precision)(x)
        x = nn.LayerNorm()(x) if layer_norm else x
        x = nn.relu(x)
    return x


class Actor(nn.Module):
    """Deterministic policy ``pi(S) in [-1, 1]^A``: ReLU hidden layers, tanh output.

    ``layer_norm`` normalises each hidden layer before its ReLU; ``final_scale`` multiplies
    the output layer's initial weights (a small value starts the policy near zero action);
    ``precision`` is the dense layers' dot precision or algorithm (None: JAX's default).
    Defaults are the thesis's network.
    """

    action_size: int
    hidden: Sequence[int] = (512, 256, 128)
    layer_norm: bool = False
    final_scale: float = 1.0
    precision: str | None = None

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        x = _hidden(obs, self.hidden, self.layer_norm, self.precision)
        init = nn.linear.default_kernel_init  # LeCun normal
        if self.final_scale != 1.0:  # the same law, its standard deviation times final_scale
            init = nn.initializers.variance_scaling(
                self.final_scale**2, "fan_in", "truncated_normal"
            )
        out = nn.Dense(self.action_size, kernel_init=init, precision=self.precision)(x)
        return jnp.tanh(out)


class Critic(nn.Module):
    """Action value ``q(S, A)``: ReLU hidden layers on the concatenated pair, linear output;
    ``layer_norm`` normalises each hidden layer before its ReLU; ``precision`` as
    :class:`Actor`'s. With ``atoms`` > 0 the output is ``(..., atoms)`` logits of a
    categorical value distribution instead of one value (:class:`train.ddpg.DDPG`)."""

    hidden: Sequence[int] = (400, 300)
    layer_norm: bool = False
    precision: str | None = None
    atoms: int = 0

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        pair = jnp.concatenate([obs, action], axis=-1)
        x = _hidden(pair, self.hidden, self.layer_norm, self.precision)
        if self.atoms:
            return nn.Dense(self.atoms, precision=self.precision)(x)
        return nn.Dense(1, precision=self.precision)(x)[..., 0]


class TwinCritic(nn.Module):
    """Two independent :class:`Critic` s on the same input, ``(2, ...)`` values (clipped
    double Q: the target takes their minimum)."""

    hidden: Sequence[int] = (400, 300)
    layer_norm: bool = False
    precision: str | None = None
    atoms: int = 0

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        twins = nn.vmap(
            Critic,
            variable_axes={"params": 0},
            split_rngs={"params": True},
            in_axes=None,
            axis_size=2,
        )
        return twins(self.hidden, self.layer_norm, self.precision, self.atoms)(obs, action)

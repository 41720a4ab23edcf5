"""Reward terms of the NEB framework (Sec. 3.3.2, Eq. 4.6, 5.4, 6.3, 7.1-7.2)."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def tank_reward(energy: jax.Array, e_max: jax.Array | float) -> jax.Array:
    """``R_tank = E_t - Emax`` (Eq. 3.12): hunger, zero only for a full tank."""
    return energy - e_max


def level_penalty(
    energy: jax.Array, reference: jax.Array | float, weight: jax.Array | float
) -> jax.Array:
    """``-c (1 - E_t / E_ref)``, the experiments' form of ``R_tank`` (Eq. 4.6, 5.4, 6.3)."""
    return -weight * (1.0 - energy / reference)


def energy_reward(energy_in: jax.Array, energy_out: jax.Array) -> jax.Array:
    """``R_energy = E_in - E_out`` with ``E_out = sum_i E_out,i`` (Eq. 3.6, 4.6)."""
    return energy_in - jnp.sum(energy_out, axis=-1)


def drive(
    internal: jax.Array,
    setpoint: jax.Array,
    n: float | jax.Array = 1.0,
    m: float | jax.Array = 1.0,
) -> jax.Array:
    """Homeostatic drive ``D(H) = (sum_i |h*_i - h_i|^n)^(1/m)`` (Eq. 7.1).

    Args:
      internal: internal variables ``H``, ``(..., num_variables)``.
      setpoint: optimal state ``H*``, broadcastable to ``internal``.
    """
    return jnp.sum(jnp.abs(setpoint - internal) ** n, axis=-1) ** (1.0 / m)


def homeostatic_reward(
    internal: jax.Array,
    next_internal: jax.Array,
    setpoint: jax.Array,
    n: float | jax.Array = 1.0,
    m: float | jax.Array = 1.0,
) -> jax.Array:
    """``R_HRL = D(H_t) - D(H_{t+1})`` (Eq. 7.2): reward for reducing the drive.

    With ``H = E``, ``H* = Emax`` and ``n = m = 1`` this is ``E_{t+1} - E_t``.
    """
    return drive(internal, setpoint, n, m) - drive(next_internal, setpoint, n, m)

"""The passivity layer between controller and actuators (Eq. 3.10, Fig. 2.3)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from nebjax.tank import is_empty


def passivity_layer(action: jax.Array, energy: jax.Array) -> jax.Array:
    """``A*_t = A_t if E_t > 0 else 0`` (Eq. 3.10).

    Args:
      action: controller command ``A_t``, ``(..., num_actuators)``.
      energy: tank level ``E_t``, ``(...)``, broadcast over the last axis of ``action``.

    Returns:
      ``action`` unchanged where the tank holds energy and exact (positive) zeros where it
      is empty: the controller is decoupled. A NaN level counts as empty, and so does a
      subnormal one (see :func:`nebjax.tank.is_empty`).
    """
    action = jnp.asarray(action)
    coupled = ~is_empty(energy)[..., None]
    return jnp.where(coupled, action, jnp.zeros_like(action))

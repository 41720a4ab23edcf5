"""Reward terms of the NEB framework (Sec. 3.3.2, Eq. 4.6, 5.4, 6.3, 7.1-7.2)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

Axis = int | tuple[int, ...] | None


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


def _power(x: jax.Array, p: float | jax.Array) -> jax.Array:
    """``x ** p``, returning ``x`` itself when ``p`` is a concrete 1 (exact on every backend)."""
    if isinstance(p, (int, float, np.number)) and float(p) == 1.0:
        return x
    return x**p


def _check_exponent(name: str, p: float | jax.Array) -> None:
    if isinstance(p, (int, float, np.number)) and not float(p) > 0:
        raise ValueError(f"drive: {name} must be > 0, got {p}")


def drive(
    internal: jax.Array,
    setpoint: jax.Array,
    n: float | jax.Array = 1.0,
    m: float | jax.Array = 1.0,
    *,
    axis: Axis = -1,
) -> jax.Array:
    """Homeostatic drive ``D(H) = (sum_i |h*_i - h_i|^n)^(1/m)`` (Eq. 7.1).

    Shape convention: the internal variables ``h_i`` lie along ``axis`` (default: the last)
    of ``setpoint - internal`` after broadcasting, and that axis is summed away. A 0-d
    difference is one internal variable (``N = 1``): ``D = |h* - h|^(n/m)``, 0-d. So a
    1-D array is *one* state with ``N`` variables, never a batch of envs. For a batch of
    envs that each have one scalar variable (the NEB tank, ``H = E``), either

    - ``jax.vmap`` over envs (recommended; each call sees a 0-d level)::

        jax.vmap(lambda e: drive(e, e_max))(energies)          # (num_envs,)

    - or pass ``axis=()``: no axis holds variables, every element is its own
      one-variable state and the output has the input's shape.

    ``axis=None`` treats every axis as variables of one state.

    Args:
      internal: internal state ``H``; see the shape convention above.
      setpoint: optimal state ``H*``, broadcastable against ``internal``. Must be finite
        (with ``Emax = inf`` use another set point, e.g. ``E_0``).
      n, m: exponents of Eq. 7.1, ``> 0``.
      axis: the axis (or axes) of the internal variables; ignored for 0-d inputs.

    Returns:
      ``D(H) >= 0`` with the variable axes removed.
    """
    _check_exponent("n", n)
    _check_exponent("m", m)
    gap = jnp.abs(jnp.asarray(setpoint) - jnp.asarray(internal))
    if gap.ndim == 0:
        axis = ()
    return _power(jnp.sum(_power(gap, n), axis=axis), 1.0 / m)


def homeostatic_reward(
    internal: jax.Array,
    next_internal: jax.Array,
    setpoint: jax.Array,
    n: float | jax.Array = 1.0,
    m: float | jax.Array = 1.0,
    *,
    axis: Axis = -1,
) -> jax.Array:
    """``R_HRL = D(H_t) - D(H_{t+1})`` (Eq. 7.2): reward for reducing the drive.

    Same shape convention and ``axis`` as :func:`drive`; for a batch of NEB tanks::

        jax.vmap(lambda e, e1: homeostatic_reward(e, e1, e_max))(energy, next_energy)

    With ``H = E``, ``H* = Emax``, ``n = m = 1`` and ``E <= Emax`` (which the tank
    guarantees) this is ``(Emax - E_t) - (Emax - E_{t+1})``, i.e. ``E_{t+1} - E_t`` up
    to the rounding of the two subtractions (exact when they are exact).
    """
    return drive(internal, setpoint, n, m, axis=axis) - drive(
        next_internal, setpoint, n, m, axis=axis
    )

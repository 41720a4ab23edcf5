"""The passivity layer between controller and actuators (Eq. 3.10, Fig. 2.3).

Two layers: :func:`passivity_layer`, the thesis's threshold (decouple once ``E_t <= 0``), and
:func:`lookahead_passivity`, which simulates scaled copies of the action before applying one,
so that a single step never draws more than the tank holds.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from nebjax.tank import is_empty

# ``alpha = rho ** p`` for each exponent ``p`` (see lookahead_passivity), largest first.
LOOKAHEAD_EXPONENTS = (0.5, 1.0)
# ``rho = safety * E_t / E_out(A)``: the linear estimate, shrunk a little against rounding.
LOOKAHEAD_SAFETY = 0.99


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


def lookahead_scales(
    energy: jax.Array,
    energy_out_full: jax.Array,
    exponents: tuple[float, ...] = LOOKAHEAD_EXPONENTS,
    safety: float = LOOKAHEAD_SAFETY,
) -> jax.Array:
    """The intermediate candidate scalings ``rho ** p``, ``(len(exponents),)``, in ``[0, 1]``.

    ``rho = clip(safety * E_t / E_out(A), 0, 1)`` (1 when ``E_out(A) = 0``) is where a
    linear ``E_out(alpha) = alpha E_out(A)`` would meet the budget; ``rho ** 0.5`` is where
    a quadratic one would (a step from rest, or the braking cost ``m tau^2``). An
    ``E_out(alpha)`` that is convex with ``E_out(0) = 0`` admits ``rho`` itself.
    """
    e_full = jnp.asarray(energy_out_full)
    energy = jnp.asarray(energy, e_full.dtype)
    ratio = jnp.where(e_full > 0, safety * energy / jnp.where(e_full > 0, e_full, 1.0), 1.0)
    rho = jnp.clip(ratio, 0.0, 1.0)
    return jnp.stack([rho if p == 1.0 else rho**p for p in exponents]).astype(e_full.dtype)


def lookahead_passivity(
    simulate: Callable[[jax.Array], tuple[Any, jax.Array]],
    command: jax.Array,
    energy: jax.Array,
    scale_base: jax.Array | None = None,
    exponents: tuple[float, ...] = LOOKAHEAD_EXPONENTS,
    safety: float = LOOKAHEAD_SAFETY,
) -> tuple[jax.Array, Any]:
    """Strict passivity by lookahead: the largest admissible scaling of the action.

    ``simulate(ctrl) -> (outcome, e_out)`` must be a pure function returning the outcome of
    applying ``ctrl`` for one step (any pytree, e.g. the next env state and tank) and the
    energy that step draws, ``()``. Candidates, in order of decreasing scale ``alpha``:

    1. the full command: ``command`` where the tank holds energy, zeros where it is empty
       (Eq. 3.10; ``alpha = 1``, or 0 when decoupled);
    2. ``alpha_k * scale_base`` for ``alpha_k`` of :func:`lookahead_scales` (estimated from
       the full command's energy out);
    3. exact zeros (``alpha = 0``).

    Each is simulated once (the first alone, the others under one ``jax.vmap``) and the
    first whose energy out is ``<= E_t`` is returned, outcome and all, selected with
    ``jnp.where``: no Python branch on traced values, no re-simulation. When none is
    admissible the zero candidate is returned; it is admissible whenever zero control draws
    zero energy (motors: ``force = gain * ctrl``).

    Args:
      simulate: one step as a pure function of the control.
      command: the controller's action ``A_t``, finite, ``(num_actuators,)``.
      energy: the tank level ``E_t``, ``()``.
      scale_base: what ``alpha`` scales, ``command`` by default (the env wrapper passes the
        command clipped to the actuators' control range).
      exponents, safety: see :func:`lookahead_scales`.

    Returns:
      ``(alpha, outcome)``: the applied scale in ``[0, 1]``, ``()``, and the chosen outcome.
    """
    command = jnp.asarray(command)
    base = command if scale_base is None else jnp.asarray(scale_base, command.dtype)
    energy = jnp.asarray(energy)
    coupled = ~is_empty(energy)
    full = passivity_layer(command, energy)
    full_out, full_e = simulate(full)
    mids = lookahead_scales(energy, full_e, exponents, safety).astype(command.dtype)
    mids = jnp.where(coupled, mids, 0.0)  # decoupled: only zero control
    alphas = jnp.concatenate([mids, jnp.zeros((1,), command.dtype)])
    ctrls = jnp.concatenate([mids[:, None] * base, jnp.zeros((1,) + base.shape, base.dtype)])
    outs, es = jax.vmap(simulate)(ctrls)

    def pick(take, new, old):
        return jax.tree.map(lambda a, b: jnp.where(take, a, b), new, old)

    # From the least scale up, so a larger admissible candidate overrides a smaller one.
    last = len(mids)
    alpha, outcome = alphas[last], jax.tree.map(lambda x: x[last], outs)
    for k in reversed(range(last)):
        take = es[k] <= energy
        alpha = jnp.where(take, alphas[k], alpha)
        outcome = pick(take, jax.tree.map(lambda x, k=k: x[k], outs), outcome)
    take = full_e <= energy
    alpha = jnp.where(take, jnp.where(coupled, 1.0, 0.0).astype(alpha.dtype), alpha)
    return alpha, pick(take, full_out, outcome)

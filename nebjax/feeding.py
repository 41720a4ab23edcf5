"""Feeding functions F and potentials: how task progress refills the tank.

The energy entering the tank is ``F(K * P(S_t, S_{t+1}))`` (Eq. 3.8) where ``P`` is the
potential-based progress ``V(S_t) - V(S_{t+1})`` (Eq. 3.7). ``F`` must be monotone
non-decreasing with ``F(0) == 0``; then no energy enters while the robot moves away from
the target (Intelligent Selective Passivity, Eq. 3.15-3.17). ISP itself needs only
``F(x) <= 0`` for ``x <= 0``: the tank clips ``E_in`` to ``[0, Emax - E]`` afterwards.

Feeding functions are small frozen dataclasses so that they are hashable and can sit in the
static part of :class:`nebjax.tank.TankConfig`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, Protocol

import jax
import jax.numpy as jnp


class FeedingFn(Protocol):
    """A monotone non-decreasing map with ``F(0) == 0`` from scaled progress to energy."""

    def __call__(self, scaled_progress: jax.Array) -> jax.Array: ...


class PotentialFn(Protocol):
    """A task potential ``V(S)`` whose global minimum is the target state (Eq. 3.7)."""

    def __call__(self, state: Any) -> jax.Array: ...


@dataclasses.dataclass(frozen=True)
class LinearFeeding:
    """``F(x) = x``: the thesis's linear feeding, ``E_in = K * P`` (Eq. 3.8)."""

    def __call__(self, scaled_progress: jax.Array) -> jax.Array:
        return scaled_progress


@dataclasses.dataclass(frozen=True)
class SaturatingFeeding:
    """``F(x) = limit * tanh(x / limit)``: linear near 0, at most ``limit`` joules a step.

    Odd with ``F(0) == 0`` and slope 1 at 0, so ISP holds (``F(x) <= 0`` for ``x <= 0``);
    it bounds the power a single lucky step can buy, which the linear form does not
    (Sec. 7.3.1). In exact arithmetic ``F`` is strictly increasing with ``|F| < limit``; in
    float32 ``|F|`` reaches ``limit`` once ``tanh`` rounds to 1 (XLA's CPU ``tanh`` does
    from ``|x| = 8 limit``), and between about 4 and 8 limits it is monotone only to
    within a few ulps (dips of up to ~2.5 float32 eps relative to the limit). Neither
    affects ISP or the ``Emax`` bound, which the tank's clip enforces.

    ``limit`` is stored as a Python float (so the function stays hashable and static in a
    :class:`nebjax.tank.TankConfig`); it must be a finite number ``> 0``.
    """

    limit: float = 1.0

    def __post_init__(self):
        try:
            if isinstance(self.limit, (str, bytes)):
                raise TypeError("a string is not a number")
            limit = float(self.limit)
        except (TypeError, ValueError) as e:
            raise ValueError(
                f"SaturatingFeeding.limit must be a real number, got {self.limit!r}"
            ) from e
        if not 0 < limit < float("inf"):
            raise ValueError(f"SaturatingFeeding.limit must be finite and > 0, got {self.limit!r}")
        object.__setattr__(self, "limit", limit)

    def __call__(self, scaled_progress: jax.Array) -> jax.Array:
        return self.limit * jnp.tanh(scaled_progress / self.limit)


def progress(potential_prev: jax.Array, potential_next: jax.Array) -> jax.Array:
    """Potential-based progress ``P(S_t, S_{t+1}) = V(S_t) - V(S_{t+1})`` (Eq. 3.7)."""
    return potential_prev - potential_next


def critic_potential(value_fn: Callable[[Any], jax.Array]) -> PotentialFn:
    """A learned potential from a teacher critic (Sec. 7.4): ``V(S) = -value(S)``.

    With it, ``P(S_t, S_{t+1}) = value(S_{t+1}) - value(S_t)``: energy enters when the
    teacher judges the new state better. Any :class:`FeedingFn` then maps this to energy,
    and the tank update still clips it to ``[0, Emax - E]``, so a black-box teacher can never
    push the level above ``Emax``.
    """

    def potential(state: Any) -> jax.Array:
        return -value_fn(state)

    return potential

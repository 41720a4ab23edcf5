"""Jitted test programs whose tank numbers are arguments, not constants.

Two envs that differ only in their tank's numbers (:class:`nebjax.TankConfig`'s pytree
leaves: ``e0``, ``feeding_coefficient``, ...) then lower to the same program, and the
persistent compilation cache (``conftest.py``) compiles it once for the whole test run
instead of once per setting. This is the path a sweep takes (``with_tank`` with traced
values); the constant path is what the CLI's single runs and most other tests compile.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable

import jax

from nebjax.tank import STATIC_FIELDS
from nebjax.wrapper import NEBWrapper, with_tank


def tank_of(env):
    """The :class:`nebjax.TankConfig` of the :class:`NEBWrapper` inside ``env``."""
    inner = env
    while not isinstance(inner, NEBWrapper):
        inner = getattr(inner, "env", None)
        if inner is None:
            raise ValueError(f"no NEBWrapper inside {type(env).__name__}")
    return inner.tank


def jit_tank_traced(fn: Callable, env) -> Callable:
    """``jax.jit(lambda *args: fn(env, *args))``, with ``env``'s tank numbers traced."""
    tank = tank_of(env)
    names = [f.name for f in dataclasses.fields(tank) if f.name not in STATIC_FIELDS]

    def program(values, *args):
        return fn(with_tank(env, **{n: getattr(values, n) for n in names}), *args)

    return functools.partial(jax.jit(program), tank)

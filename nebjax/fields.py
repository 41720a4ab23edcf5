"""Which fields of a config may be traced: marked once, on the dataclass.

A field is traced (a value a ``jax.vmap`` can sweep, a pytree leaf) unless it is declared
with ``flax.struct.field(pytree_node=False)``: static, a setting that shapes the program
(sizes, names, schedules' lengths). :class:`nebjax.TankConfig` (a ``flax.struct``
dataclass) and :class:`train.ddpg.LearnerConfig` are marked this way, and ``--sweep`` takes
any traced field of either.
"""

from __future__ import annotations

import dataclasses


def traced_fields(cls) -> tuple[str, ...]:
    """The names of ``cls``'s fields not marked ``pytree_node=False``, in order."""
    return tuple(f.name for f in dataclasses.fields(cls) if f.metadata.get("pytree_node", True))


def static_fields(cls) -> tuple[str, ...]:
    """The names of ``cls``'s fields marked ``pytree_node=False``, in order."""
    return tuple(f.name for f in dataclasses.fields(cls) if not f.metadata.get("pytree_node", True))

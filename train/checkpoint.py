"""Orbax checkpoints of a whole run's state; writes are atomic (temporary dir + rename)."""

from __future__ import annotations

import os
from typing import Any

import jax
import orbax.checkpoint as ocp


def manager(run_dir: str, max_to_keep: int = 2) -> ocp.CheckpointManager:
    options = ocp.CheckpointManagerOptions(
        max_to_keep=max_to_keep, enable_async_checkpointing=False
    )
    return ocp.CheckpointManager(
        os.path.abspath(os.path.join(run_dir, "checkpoints")), options=options
    )


def _nonempty(state: Any) -> dict[str, Any]:
    # Orbax refuses zero-size arrays (mjx.Data has some); they carry no data anyway.
    leaves = jax.tree.leaves(state)
    return {f"leaf{i:05d}": x for i, x in enumerate(leaves) if x.size > 0}


def save(run_dir: str, step: int, state: Any) -> None:
    """Save ``state`` as checkpoint ``step``. Orbax writes to a temporary directory and
    renames it when complete, so an interrupted write leaves no checkpoint that loads."""
    with manager(run_dir) as mngr:
        mngr.save(step, args=ocp.args.StandardSave(_nonempty(state)))
        mngr.wait_until_finished()


def latest_step(run_dir: str) -> int | None:
    with manager(run_dir) as mngr:
        return mngr.latest_step()


def restore(run_dir: str, like: Any, step: int | None = None) -> tuple[int, Any]:
    """The latest (or given) checkpoint, restored into the structure and sharding of ``like``."""
    with manager(run_dir) as mngr:
        step = mngr.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no checkpoint under {run_dir}/checkpoints")
        abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, _nonempty(like))
        loaded = mngr.restore(step, args=ocp.args.StandardRestore(abstract))
    leaves, treedef = jax.tree.flatten(like)
    leaves = [loaded.get(f"leaf{i:05d}", x) for i, x in enumerate(leaves)]
    return step, jax.tree.unflatten(treedef, leaves)

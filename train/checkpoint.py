"""Orbax checkpoints of a run; writes are atomic (temporary dir + rename).

Each checkpoint holds two items: ``state``, the whole run state (what ``--resume`` needs),
and ``params``, the actor's and critic's parameters alone (what evaluation and a teacher
need). :func:`restore_params` reads only the latter, so a policy loads into an env whose
state has other shapes (more obstacles, another number of envs).
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING, Any

import jax

if TYPE_CHECKING:
    import orbax.checkpoint as ocp


def _ocp():
    """Orbax, imported on first use: about a second of import that a run's start-up (and a
    run that never checkpoints) does not wait for."""
    import orbax.checkpoint as ocp

    return ocp


def manager(run_dir: str, max_to_keep: int = 2) -> ocp.CheckpointManager:
    ocp = _ocp()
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


def _abstract(like: Any) -> Any:
    """Shapes, dtypes and shardings of ``like``: concrete arrays or ``jax.eval_shape`` output
    (placed on the first device)."""
    device = jax.sharding.SingleDeviceSharding(jax.devices()[0])

    def one(x):
        sharding = getattr(x, "sharding", None) or device
        return jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sharding)

    return jax.tree.map(one, like)


def save(run_dir: str, step: int, state: Any) -> bool:
    """Save ``state`` (a :class:`train.loop.LoopState`) as checkpoint ``step``. Orbax writes
    to a temporary directory and renames it when complete, so an interrupted write leaves no
    checkpoint that loads. False where nothing was written: Orbax keeps a checkpoint already
    there at ``step`` or later."""
    ocp = _ocp()
    params = {"actor": state.agent.actor, "critic": state.agent.critic}
    with manager(run_dir) as mngr:
        saved = mngr.save(
            step,
            args=ocp.args.Composite(
                state=ocp.args.StandardSave(_nonempty(state)),
                params=ocp.args.StandardSave(params),
            ),
        )
        mngr.wait_until_finished()
    return bool(saved)


def latest_step(run_dir: str) -> int | None:
    with manager(run_dir) as mngr:
        return mngr.latest_step()


def _step(mngr: ocp.CheckpointManager, run_dir: str, step: int | None) -> int:
    step = mngr.latest_step() if step is None else step
    if step is None:
        raise FileNotFoundError(f"no checkpoint under {run_dir}/checkpoints")
    return step


class DamagedCheckpoint(ValueError):
    """A checkpoint that cannot be read back: its files damaged (cut short, edited), or not
    of the state the run's settings describe."""


def _restore(mngr, run_dir: str, step: int, args):
    try:
        return mngr.restore(step, args=args)
    except Exception as e:  # orbax and tensorstore raise many kinds; each means the same here
        first = str(e).strip().splitlines()[0][:200] if str(e).strip() else type(e).__name__
        raise DamagedCheckpoint(
            f"{run_dir}/checkpoints/{step} cannot be read back as this run's state ({first}): "
            "its files are damaged (cut short, say) or do not fit the run's config.json"
        ) from None


def restore(run_dir: str, like: Any, step: int | None = None) -> tuple[int, Any]:
    """The latest (or given) checkpoint's whole state, in the structure and sharding of
    ``like``; :class:`DamagedCheckpoint` where its files cannot be read."""
    ocp = _ocp()
    with manager(run_dir) as mngr:
        step = _step(mngr, run_dir, step)
        abstract = ocp.args.StandardRestore(_abstract(_nonempty(like)))
        loaded = _restore(mngr, run_dir, step, ocp.args.Composite(state=abstract))["state"]
    leaves, treedef = jax.tree.flatten(like)
    leaves = [loaded.get(f"leaf{i:05d}", x) for i, x in enumerate(leaves)]
    return step, jax.tree.unflatten(treedef, leaves)


def restore_params(run_dir: str, like: dict, step: int | None = None) -> tuple[int, dict]:
    """The latest (or given) checkpoint's ``{"actor": ..., "critic": ...}`` parameters, in the
    structure of ``like`` (arrays or ``jax.eval_shape`` output)."""
    ocp = _ocp()
    with manager(run_dir) as mngr:
        step = _step(mngr, run_dir, step)
        abstract = ocp.args.StandardRestore(_abstract(like))
        return step, _restore(mngr, run_dir, step, ocp.args.Composite(params=abstract))["params"]

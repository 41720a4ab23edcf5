"""Saved actors outside orbax checkpoints: small flax-msgpack files that any machine reads
(a study's policies, a video's policy, each run's best actor), and the best-actor rule."""

from __future__ import annotations

import os

import numpy as np

# Beside a run's checkpoints: each run's actor at its best evaluation so far (see keep_best).
BEST = "best_actor.msgpack"


def write_params(path: str, tree) -> None:
    """Write a pytree of arrays (parameters, with any scalars beside them) atomically as
    flax msgpack; :func:`read_params` reads it back."""
    import jax
    from flax import serialization

    with open(path + ".tmp", "wb") as f:
        f.write(serialization.msgpack_serialize(jax.device_get(tree)))
    os.replace(path + ".tmp", path)


def read_params(path: str):
    from flax import serialization

    with open(path, "rb") as f:
        return serialization.msgpack_restore(f.read())


def shapes(tree):
    """The pytree of ``tree``'s array shapes (arrays or ``jax.eval_shape`` output), for
    checking that saved parameters fit a config before they are used."""
    import jax

    return jax.tree.map(lambda x: tuple(x.shape), tree)


def keep_best(best: dict | None, actor, success, step: int, runs: int) -> tuple[dict, np.ndarray]:
    """Each run's actor at its highest evaluation success so far, and which runs improved.

    ``best``: ``{"step", "success", "actor"}`` (``(runs,)`` arrays; the actor stacked over
    runs as in the loop state, unstacked when ``runs == 1``) or None before the first
    evaluation; ``actor``, ``success``: this evaluation's. A run keeps its earlier actor on a
    tie, so the best is the first actor to reach that success. Host arrays in and out.
    """
    import jax

    success = np.asarray(success, np.float64).reshape(runs)
    actor = jax.device_get(actor)
    if best is None:
        improved = np.ones(runs, bool)
        return {"step": np.full(runs, step), "success": success, "actor": actor}, improved
    improved = success > np.asarray(best["success"])

    def pick(new, old):
        new, old = np.asarray(new), np.asarray(old)
        if runs == 1:
            return new if improved[0] else old
        return np.where(improved.reshape((runs,) + (1,) * (new.ndim - 1)), new, old)

    return {
        "step": np.where(improved, step, np.asarray(best["step"])),
        "success": np.where(improved, success, np.asarray(best["success"])),
        "actor": jax.tree.map(pick, actor, best["actor"]),
    }, improved


def best_at(best: dict, step: int) -> tuple[dict, int]:
    """``best`` as it stood at checkpoint ``step``, for a run resumed there: an entry from a
    later evaluation (a sitting stopped between writing the file and its checkpoint) is of a
    trajectory the resume throws away, so its success is reset to -inf and the next
    evaluation replaces it. Returns the best and how many entries were reset."""
    later = np.asarray(best["step"]) > step
    success = np.where(later, -np.inf, np.asarray(best["success"], np.float64))
    return {**best, "success": success}, int(later.sum())

"""What moving the reacher's model to the accelerator costs, and cheaper ways to the same model.

``python -m benchmarks.put_model`` prints one JSON record: seconds for JAX's backend to
start, then for each way of making the MJX model on the default device (each twice, the
second on a started backend):

- ``put_model``: ``mjx.put_model(m)``, one host-to-device copy per array (about 250);
- ``via_cpu``: ``mjx.put_model(m, device=CPU)``, then one ``jax.device_put`` of the whole
  model to the default device;
- ``packed``: the model's arrays packed by dtype into one host buffer each, copied once, and
  cut into the fields on the device by one jitted program (its compile counted).

Each way's model is checked to equal ``put_model``'s, array by array.
"""

from __future__ import annotations

import json
import time

import jax
import numpy as np
from mujoco import mjx

from envs.reacher2d import Reacher2D


def _timed(fn):
    t = time.perf_counter()
    out = fn()
    jax.block_until_ready(jax.tree.leaves(out))
    return out, round(time.perf_counter() - t, 4)


def via_cpu(m):
    cpu = jax.devices("cpu")[0]
    return jax.device_put(mjx.put_model(m, device=cpu), jax.devices()[0])


def packed(m):
    host = mjx.put_model(m, device=jax.devices("cpu")[0])
    leaves, tree = jax.tree.flatten(host)
    arrays = [np.asarray(x) for x in leaves]
    groups: dict = {}
    for i, a in enumerate(arrays):
        groups.setdefault(a.dtype.str, []).append(i)
    buffers = {k: np.concatenate([arrays[i].ravel() for i in idx]) for k, idx in groups.items()}
    on_device = jax.device_put(buffers, jax.devices()[0])

    def cut(buffers):
        out = [None] * len(arrays)
        for k, idx in groups.items():
            start = 0
            for i in idx:
                n = arrays[i].size
                out[i] = buffers[k][start : start + n].reshape(arrays[i].shape)
                start += n
        return out

    return jax.tree.unflatten(tree, jax.jit(cut)(on_device))


def main() -> None:
    rec = {}
    t = time.perf_counter()
    rec["device"] = jax.devices()[0].device_kind
    rec["backend_s"] = round(time.perf_counter() - t, 4)
    m = Reacher2D().mj_model
    reference = None
    for name, fn in (
        ("put_model", lambda: mjx.put_model(m)),
        ("via_cpu", lambda: via_cpu(m)),
        ("packed", lambda: packed(m)),
    ):
        for attempt in (1, 2):
            model, rec[f"{name}_{attempt}_s"] = _timed(fn)
        if reference is None:
            reference = model
        same = all(
            np.array_equal(np.asarray(a), np.asarray(b))
            for a, b in zip(jax.tree.leaves(reference), jax.tree.leaves(model), strict=True)
        )
        rec[f"{name}_equal"] = bool(same)
        rec[f"{name}_device"] = str(jax.tree.leaves(model)[0].devices())
    rec["leaves"] = len(jax.tree.leaves(reference))
    print(json.dumps(rec))


if __name__ == "__main__":
    main()

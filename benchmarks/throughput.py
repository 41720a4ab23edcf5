"""Env throughput: bare ``mjx.step`` engine limit, task env without the tank, NEB env.

Usage: ``python -m benchmarks.throughput --out benchmarks/results/cpu-2core.json``
``--num_envs 1,64,1024`` ``--steps 100``. Each variant is one jitted ``lax.scan`` of random
actions; compile time (``.lower().compile()``) and steady state are timed separately. The JSON
is rewritten after every measurement, so a run cut short keeps what it measured.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import jax
import jax.numpy as jnp
from mujoco import mjx

import envs


def _variants(name: str):
    bare = envs.make(name, neb=False)
    neb_plain = envs.make(name, augment_obs=False, augment_reward=False)
    neb = envs.make(name)

    def engine_step(data, action):
        data = data.replace(ctrl=action)
        return jax.lax.fori_loop(0, bare.n_substeps, lambda _, d: mjx.step(bare.mjx_model, d), data)

    return {
        "engine": (lambda k: bare.reset(k).pipeline_state, engine_step),
        "task": (bare.reset, bare.step),
        "neb": (neb_plain.reset, neb_plain.step),
        "neb_augmented": (neb.reset, neb.step),
    }, bare.action_size


def measure(reset, step, action_size: int, num_envs: int, steps: int) -> dict:
    def run(key):
        state = jax.vmap(reset)(jax.random.split(key, num_envs))

        def body(state, k):
            a = jax.random.uniform(k, (num_envs, action_size), minval=-1, maxval=1)
            return jax.vmap(step)(state, a), ()

        state, _ = jax.lax.scan(body, state, jax.random.split(key, steps))
        # Reduce over every float leaf so XLA cannot drop any part of the step as dead code.
        leaves = [x for x in jax.tree.leaves(state) if jnp.issubdtype(x.dtype, jnp.floating)]
        return sum(jnp.sum(x) for x in leaves)

    key = jax.random.PRNGKey(0)
    t0 = time.perf_counter()
    compiled = jax.jit(run).lower(key).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(key))  # warm
    t0 = time.perf_counter()
    jax.block_until_ready(compiled(jax.random.PRNGKey(1)))
    run_s = time.perf_counter() - t0
    stats = jax.devices()[0].memory_stats() or {}
    return {
        "num_envs": num_envs,
        "steps": steps,
        "compile_seconds": compile_s,
        "run_seconds": run_s,
        "env_steps_per_second": num_envs * steps / run_s,
        "peak_bytes": stats.get("peak_bytes_in_use"),
    }


def device_name() -> str:
    d = jax.devices()[0]
    return (
        d.device_kind
        if d.platform != "cpu"
        else f"cpu ({os.cpu_count()} cores, {platform.processor() or platform.machine()})"
    )


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--env", default="reacher2d")
    p.add_argument("--num_envs", default="1,64,1024")
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--variants", default="engine,task,neb,neb_augmented")
    args = p.parse_args(argv)
    import importlib.metadata as md

    result = {
        "device": device_name(),
        "platform": jax.devices()[0].platform,
        "versions": {k: md.version(k) for k in ("jax", "jaxlib", "mujoco", "mujoco-mjx", "brax")},
        "env": args.env,
        "throughput": [],
    }
    variants, action_size = _variants(args.env)
    for n in (int(x) for x in args.num_envs.split(",")):
        row = {"num_envs": n}
        for v in args.variants.split(","):
            reset, step = variants[v]
            try:
                row[v] = measure(reset, step, action_size, n, args.steps)
            except Exception as e:  # out of memory at large sizes: record and go on
                row[v] = {"error": f"{type(e).__name__}: {str(e)[:200]}"}
            print(v, n, row[v].get("env_steps_per_second"), flush=True)
        for a, b in (("neb", "task"), ("neb", "engine"), ("neb_augmented", "task")):
            if "env_steps_per_second" in row.get(a, {}) and "env_steps_per_second" in row.get(
                b, {}
            ):
                row[f"ratio_{a}_over_{b}"] = (
                    row[a]["env_steps_per_second"] / row[b]["env_steps_per_second"]
                )
        result["throughput"].append(row)
        os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        with open(args.out + ".tmp", "w") as f:
            json.dump(result, f, indent=2)
        os.replace(args.out + ".tmp", args.out)


if __name__ == "__main__":
    main()

"""Env throughput: bare ``mjx.step`` engine limit, task env without the tank, NEB env.

Each variant is one jitted ``lax.scan`` of uniformly random actions over ``num_envs`` vmapped
envs. Compile time (``.lower().compile()``) and steady state are timed separately; the steady
state is the median of ``repeats`` runs after one warm-up run. The scan's result reduces every
float leaf of the final state, so XLA cannot drop any part of the step as dead code.

Variants: ``engine`` (``n_substeps`` calls of ``mjx.step`` on the task's model, nothing else),
``task`` (the task env, no tank), ``neb`` (NEB wrapper in learning mode, plain observation and
reward), ``neb_augmented`` (NEB wrapper with the tank in observation and reward), and
``neb_training`` (that env behind the time limit and nebjax's fresh-key auto-reset, which
computes a reset for every env on every step: exactly what the training loop steps).
On request (``--variants ...,neb_lookahead``, not in the suite's profiles):
``neb_lookahead``, ``neb_augmented`` with strict passivity by lookahead
(``TankConfig.passivity = "lookahead"``: candidate actions simulated before one is chosen).
Run alone: ``python -m benchmarks.throughput --out FILE.json``; ``benchmarks.suite`` runs it
as one section.
"""

from __future__ import annotations

import argparse
import functools
import time

import jax
import jax.numpy as jnp
from brax.envs.wrappers.training import EpisodeWrapper

import envs
from benchmarks.common import (
    compile_concurrently,
    device_info,
    median_time,
    peak_bytes,
    program_bytes,
    versions,
    write_json,
)
from nebjax.wrapper import AutoResetWrapper

VARIANTS = ("engine", "task", "neb", "neb_augmented", "neb_training")
OPTIONAL_VARIANTS = ("neb_lookahead",)
RATIOS = (
    ("neb_lookahead", "neb_augmented"),
    ("neb", "task"),
    ("neb_augmented", "task"),
    ("neb", "engine"),
    ("task", "engine"),
    ("neb_training", "neb_augmented"),
)


def variants(name: str, wanted: tuple[str, ...] = VARIANTS) -> tuple[dict, int]:
    """``{variant: (reset, step)}`` for one registered env (every default variant, and the
    optional ones in ``wanted``), and its action size."""
    bare = envs.make(name, neb=False)
    neb_plain = envs.make(name, augment_obs=False, augment_reward=False)
    neb = envs.make(name)

    def engine_step(data, action):  # the task's physics alone, at its matmul precision
        return bare.pipeline_step(data, action)

    # What the training loop steps: time limit and a fresh-key reset of every finished env.
    training = AutoResetWrapper(EpisodeWrapper(neb, envs.spec(name).episode_length, 1))
    table = {
        "engine": (lambda k: bare.reset(k).pipeline_state, engine_step),
        "task": (bare.reset, bare.step),
        "neb": (neb_plain.reset, neb_plain.step),
        "neb_augmented": (neb.reset, neb.step),
        "neb_training": (training.reset, training.step),
    }
    if "neb_lookahead" in wanted:
        lookahead = envs.make(name, tank={"passivity": "lookahead"})
        table["neb_lookahead"] = (lookahead.reset, lookahead.step)
    # Jitted once per variant, so a variant's Python is traced once for all sizes (vmap then
    # batches the traced function); XLA inlines the calls, the compiled program is the same.
    return {v: (jax.jit(r), jax.jit(s)) for v, (r, s) in table.items()}, bare.action_size


def rollout_fn(reset, step, action_size: int, num_envs: int, steps: int):
    """``key -> scalar``: reset ``num_envs`` envs, step them ``steps`` times, reduce the state."""

    def run(key):
        state = jax.vmap(reset)(jax.random.split(key, num_envs))

        def body(state, k):
            a = jax.random.uniform(k, (num_envs, action_size), minval=-1, maxval=1)
            return jax.vmap(step)(state, a), ()

        state, _ = jax.lax.scan(body, state, jax.random.split(key, steps))
        leaves = [x for x in jax.tree.leaves(state) if jnp.issubdtype(x.dtype, jnp.floating)]
        return sum(jnp.sum(x) for x in leaves)

    return run


def compile_program(run, key) -> tuple[object, float, float]:
    """``(compiled, lower_seconds, compile_seconds)`` of ``jax.jit(run)`` at ``key``."""
    t0 = time.perf_counter()
    lowered = jax.jit(run).lower(key)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    return compiled, t1 - t0, time.perf_counter() - t1


def time_program(compiled, num_envs: int, steps: int, repeats: int) -> dict:
    jax.block_until_ready(compiled(jax.random.PRNGKey(0)))  # warm-up
    keys = iter(jax.random.split(jax.random.PRNGKey(1), repeats))
    run_s, all_s = median_time(lambda: jax.block_until_ready(compiled(next(keys))), repeats)
    return {
        "num_envs": num_envs,
        "steps": steps,
        "run_seconds": run_s,
        "run_seconds_all": all_s,
        "env_steps_per_second": num_envs * steps / run_s,
        "program_bytes": program_bytes(compiled),
        "peak_bytes_so_far": peak_bytes(),
    }


def measure(reset, step, action_size: int, num_envs: int, steps: int, repeats: int = 3) -> dict:
    run = rollout_fn(reset, step, action_size, num_envs, steps)
    compiled, lower_s, compile_s = compile_program(run, jax.random.PRNGKey(0))
    out = time_program(compiled, num_envs, steps, repeats)
    return {**out, "compile_seconds": lower_s + compile_s, "lower_seconds": lower_s}


def add_ratios(row: dict) -> None:
    for a, b in RATIOS:
        ra, rb = row.get(a, {}), row.get(b, {})
        if "env_steps_per_second" in ra and "env_steps_per_second" in rb:
            row[f"ratio_{a}_over_{b}"] = ra["env_steps_per_second"] / rb["env_steps_per_second"]


def build(
    env: str,
    num_envs: list[int],
    steps: int | dict[int, int],
    names: tuple[str, ...] = VARIANTS,
    compile_workers: int = 1,
    pool=None,
) -> dict:
    """Every (size, variant) program of the section, compiled ahead of timing when
    ``compile_workers > 1``: traced one after the other, largest size first, and compiled that
    many at a time in threads while the next ones are traced (XLA compiles without the GIL;
    :func:`benchmarks.common.compile_concurrently`, in ``pool`` when one is given). Each
    program's ``compile_seconds`` is then its own trace + compile time under that concurrency.
    With one worker nothing is compiled here: :func:`time_built` compiles each program just
    before timing it."""
    table, action_size = variants(env, names)
    key = jax.random.PRNGKey(0)

    def n_steps(n):
        return steps[n] if isinstance(steps, dict) else steps

    built: dict = {}
    if compile_workers > 1:

        def lower(n, v):
            run = rollout_fn(*table[v], action_size, n, n_steps(n))
            return None, jax.jit(run).lower(key)

        # Largest first: the small programs compile fastest, so the last compile ends soonest.
        jobs = [(n, v) for n in sorted(num_envs, reverse=True) for v in names]
        lowerers = {job: functools.partial(lower, *job) for job in jobs}
        built = compile_concurrently(lowerers, compile_workers, pool)
        print(
            f"throughput: traced {len(jobs)} programs, {compile_workers} compiling at a time",
            flush=True,
        )
    return {
        "env": env,
        "num_envs": num_envs,
        "names": names,
        "n_steps": n_steps,
        "table": table,
        "action_size": action_size,
        "compile_workers": compile_workers,
        "built": built,
    }


def time_built(plan: dict, repeats: int = 3, on_row=None) -> list[dict]:
    """Time every program of :func:`build`'s plan; ``on_row(rows)`` after each size."""
    env, names, n_steps, built = plan["env"], plan["names"], plan["n_steps"], plan["built"]
    rows = []
    for n in plan["num_envs"]:
        row = {"num_envs": n}
        for v in names:
            try:
                if (n, v) in built:
                    _, compiled, lower_s, compile_s = built.pop((n, v))()
                    if isinstance(compiled, Exception):
                        raise compiled
                    m = time_program(compiled, n, n_steps(n), repeats)
                    m.update(
                        compile_seconds=lower_s + compile_s,
                        lower_seconds=lower_s,
                        compile_workers=plan["compile_workers"],
                    )
                    del compiled
                else:
                    m = measure(*plan["table"][v], plan["action_size"], n, n_steps(n), repeats)
                row[v] = m
            except Exception as e:  # out of memory at large sizes: record it and go on
                row[v] = {"error": f"{type(e).__name__}: {str(e)[:300]}"}
            print(
                f"throughput {env} {v:14s} {n:6d} envs: "
                f"{row[v].get('env_steps_per_second', float('nan')):12.0f} env-steps/s "
                f"(compile {row[v].get('compile_seconds', float('nan')):.1f}s)",
                flush=True,
            )
        add_ratios(row)
        rows.append(row)
        if on_row:
            on_row(rows)
    return rows


def run_section(
    env: str,
    num_envs: list[int],
    steps: int | dict[int, int],
    names: tuple[str, ...] = VARIANTS,
    repeats: int = 3,
    on_row=None,
    compile_workers: int = 1,
) -> list[dict]:
    """Measure every variant at every size (:func:`build`, then :func:`time_built`)."""
    return time_built(build(env, num_envs, steps, names, compile_workers), repeats, on_row)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True, help="JSON file to (re)write after every size")
    p.add_argument("--env", default="reacher2d")
    p.add_argument("--num_envs", default="1,64,1024")
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--variants", default=",".join(VARIANTS))
    p.add_argument("--compile_workers", type=int, default=1)
    p.add_argument(
        "--physics_precision",
        default="float32",
        choices=["float32", "default"],
        help="matmul precision the physics is traced at (envs.base.MjxEnv.matmul_precision); "
        "default: JAX's (TensorFloat32 dots on a GPU), to measure what float32 costs",
    )
    args = p.parse_args(argv)
    names = tuple(args.variants.split(","))
    known = VARIANTS + OPTIONAL_VARIANTS
    unknown = [v for v in names if v not in known]
    if unknown:
        p.error(f"--variants: unknown {unknown}; known: {list(known)}")
    from envs.base import MjxEnv

    kept = MjxEnv.matmul_precision
    MjxEnv.matmul_precision = None if args.physics_precision == "default" else "float32"
    result = {
        **device_info(),
        "versions": versions(),
        "env": args.env,
        "physics_precision": args.physics_precision,
    }

    def save(rows):
        result["throughput"] = rows
        write_json(args.out, result)

    try:
        run_section(
            args.env,
            [int(x) for x in args.num_envs.split(",")],
            args.steps,
            names,
            args.repeats,
            save,
            args.compile_workers,
        )
    finally:
        MjxEnv.matmul_precision = kept


if __name__ == "__main__":
    main()

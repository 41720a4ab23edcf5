"""Where a training run's start-up goes: imports, building the trainer, tracing and
compiling each program, the first chunk.

``python -m benchmarks.startup [nebjax train flags] --out FILE.json`` resolves the flags as
``nebjax train`` does (the env's recipe for the device JAX will use), then times, in this
process and one after another: the imports (from the interpreter's start), the trainer's
construction, the trace and the compile of the initialiser, the chunk and the evaluation,
running the initialiser, the first chunk and the first evaluation. Compiles run serially
here, so each program's own cost shows; ``nebjax train`` compiles them in background threads,
so its first row comes after the slowest compile, not their sum (``first_row_s``, measured
by the command, is in ``benchmarks/solve.py``'s output). ``--compile_cache DIR`` times the
same with JAX's persistent cache in ``DIR`` (a second run of the same command then loads).
"""

from __future__ import annotations

import time

T0 = time.perf_counter()

import argparse  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import sys  # noqa: E402


def main(argv=None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], add_help=True)
    p.add_argument("--out", required=True)
    p.add_argument("--compile_cache", default="", help="JAX persistent cache folder; '' off")
    p.add_argument("--label", default="")
    p.add_argument(
        "--recipe", default="auto", help="the recipe's form: auto (JAX's device) or a form"
    )
    args, rest = p.parse_known_args(argv)
    rec = {"label": args.label, "flags": rest, "xla_flags": os.environ.get("XLA_FLAGS", "")}

    def mark(name, t):
        rec[name] = round(time.perf_counter() - t, 3)
        print(f"{name}: {rec[name]:.2f} s", flush=True)

    t = time.perf_counter()
    import jax

    from train.flags import build_configs, resolve_train_flags
    from train.loop import Trainer
    from train.recipes import default_recipe_device

    if args.compile_cache:
        jax.config.update("jax_enable_compilation_cache", True)
        jax.config.update("jax_compilation_cache_dir", args.compile_cache)
    else:
        jax.config.update("jax_enable_compilation_cache", False)
    rec["imports_s"] = round(time.perf_counter() - T0, 3)
    print(f"imports_s (from the interpreter's start): {rec['imports_s']:.2f} s", flush=True)
    form = default_recipe_device() if args.recipe == "auto" else args.recipe
    train, learner, tank, env, _ = resolve_train_flags(rest, None, form)
    rec["recipe"] = form
    tc, lc = build_configs(train, learner, tank, env)
    t = time.perf_counter()
    jax.devices()
    mark("backend_s", t)
    t = time.perf_counter()
    trainer = Trainer(tc, lc, tank=tank or None, env_overrides=env)
    mark("trainer_s", t)

    t = time.perf_counter()
    init_fn, init_args = trainer._init_program()
    init = init_fn.trace(*init_args)
    mark("init_trace_s", t)
    t = time.perf_counter()
    init_c = init.lower().compile()
    mark("init_compile_s", t)
    state_spec = trainer.state_spec(init.out_info)
    t = time.perf_counter()
    chunk = trainer.chunk_fn().trace(state_spec)
    mark("chunk_trace_s", t)
    t = time.perf_counter()
    lowered = chunk.lower()
    mark("chunk_lower_s", t)
    t = time.perf_counter()
    chunk_c = lowered.compile()
    mark("chunk_compile_s", t)
    keys = trainer.eval_keys(jax.random.PRNGKey(tc.seed + 10_000))
    evaluate_c = None
    if tc.eval_every:
        t = time.perf_counter()
        ev = trainer.evaluate_fn().trace(state_spec.agent.actor, keys, state_spec.sweep)
        mark("eval_trace_s", t)
        t = time.perf_counter()
        evaluate_c = ev.lower().compile()
        mark("eval_compile_s", t)
    t = time.perf_counter()
    state = trainer.shard(init_c(*init_args))
    jax.block_until_ready(state)
    mark("init_run_s", t)
    t = time.perf_counter()
    state, stats = chunk_c(state)
    jax.block_until_ready(stats)
    mark("first_chunk_s", t)
    t = time.perf_counter()
    state, stats = chunk_c(state)
    jax.block_until_ready(stats)
    mark("second_chunk_s", t)
    rec["iterations_per_chunk"] = tc.iterations_per_chunk
    rec["ms_per_iteration"] = 1e3 * rec["second_chunk_s"] / tc.iterations_per_chunk
    if evaluate_c is not None:
        t = time.perf_counter()
        jax.block_until_ready(evaluate_c(state.agent.actor, keys, state.sweep))
        mark("eval_run_s", t)
    rec["total_s"] = round(time.perf_counter() - T0, 3)
    rec["device"] = jax.devices()[0].device_kind
    print(json.dumps(rec), flush=True)
    rows = []
    if os.path.exists(args.out):
        with open(args.out) as f:
            rows = json.load(f)["rows"]
    rows.append(rec)
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out + ".tmp", "w") as f:
        json.dump({"rows": rows}, f, indent=1)
    os.replace(args.out + ".tmp", args.out)


if __name__ == "__main__":
    main()

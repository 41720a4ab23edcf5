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
import contextlib  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import sys  # noqa: E402


class _Marks:
    """Seconds of each named part, printed as it ends."""

    def __init__(self, rec: dict):
        self.rec = rec

    @contextlib.contextmanager
    def __call__(self, name: str):
        t = time.perf_counter()
        yield
        self.rec[name] = round(time.perf_counter() - t, 3)
        print(f"{name}: {self.rec[name]:.2f} s", flush=True)


def _compile(trainer, tc, mark: _Marks):
    """The three programs traced and compiled one after another, each part timed."""
    import jax

    with mark("init_trace_s"):
        init_fn, init_args = trainer._init_program()
        init = init_fn.trace(*init_args)
    with mark("init_compile_s"):
        init_c = init.lower().compile()
    state_spec = trainer.state_spec(init.out_info)
    with mark("chunk_trace_s"):
        chunk = trainer.chunk_fn().trace(state_spec)
    with mark("chunk_lower_s"):
        lowered = chunk.lower()
    with mark("chunk_compile_s"):
        chunk_c = lowered.compile()
    keys = trainer.eval_keys(jax.random.PRNGKey(tc.seed + 10_000))
    evaluate_c = None
    if tc.eval_every:
        with mark("eval_trace_s"):
            ev = trainer.evaluate_fn().trace(state_spec.agent.actor, keys, state_spec.sweep)
        with mark("eval_compile_s"):
            evaluate_c = ev.lower().compile()
    return (lambda: init_c(*init_args)), chunk_c, evaluate_c, keys


def _append(path: str, rec: dict) -> None:
    """Add ``rec`` to the rows of ``path`` (written atomically)."""
    rows = []
    if os.path.exists(path):
        with open(path) as f:
            rows = json.load(f)["rows"]
    rows.append(rec)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path + ".tmp", "w") as f:
        json.dump({"rows": rows}, f, indent=1)
    os.replace(path + ".tmp", path)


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
    mark = _Marks(rec)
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
    with mark("backend_s"):
        jax.devices()
    with mark("trainer_s"):
        trainer = Trainer(tc, lc, tank=tank or None, env_overrides=env)
    init, chunk_c, evaluate_c, keys = _compile(trainer, tc, mark)
    with mark("init_run_s"):
        state = jax.block_until_ready(trainer.shard(init()))
    for name in ("first_chunk_s", "second_chunk_s"):
        with mark(name):
            state, stats = chunk_c(state)
            jax.block_until_ready(stats)
    rec["iterations_per_chunk"] = tc.iterations_per_chunk
    rec["ms_per_iteration"] = 1e3 * rec["second_chunk_s"] / tc.iterations_per_chunk
    if evaluate_c is not None:
        with mark("eval_run_s"):
            jax.block_until_ready(evaluate_c(state.agent.actor, keys, state.sweep))
    rec["total_s"] = round(time.perf_counter() - T0, 3)
    rec["device"] = jax.devices()[0].device_kind
    print(json.dumps(rec), flush=True)
    _append(args.out, rec)


if __name__ == "__main__":
    main()

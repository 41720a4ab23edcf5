"""Would an iteration split into two programs compile sooner than the chunk?

The chunk (``Trainer.chunk``: a scan of whole iterations) is one XLA module, and its compile
is the cold start's critical path. An iteration is two halves: ``Trainer.collect`` (explore,
one env step, the replay insert) and ``Trainer.learn`` (the gradient steps). Compiled as
two programs they could compile side by side, each on its own thread, at the price of two
dispatches per iteration from the host instead of one per chunk.

``python -m benchmarks.split_compile --mode chunk|halves [nebjax train flags] --out FILE``
adds one row to ``FILE`` (JSON), from a process of its own with the compilation cache off
(XLA's autotuner keeps what it measured for the rest of a process, so each mode needs a
fresh one): ``chunk`` times the chunk's trace, lowering and compile; ``halves`` the two
halves compiled in two threads at once (wall time until both are done, and each thread's
own time). Both then time an iteration: the chunk (one dispatch per
``iterations_per_chunk`` iterations), or the halves dispatched one after another.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time

from benchmarks import common


def chunk_setup(flags: list, recipe: str = "auto", state: bool = True):
    """The trainer of ``nebjax train FLAGS`` (``recipe``: auto or a recipe's name) with JAX's
    compilation cache off: ``(trainer, recipe, state shapes, state)``, the state initialised
    where ``state``, else None."""
    from nebjax.entry import prepare_process

    prepare_process()
    import jax

    from train.flags import build_configs, resolve_train_flags
    from train.loop import Trainer
    from train.recipes import default_recipe_device

    jax.config.update("jax_enable_compilation_cache", False)
    form = default_recipe_device() if recipe == "auto" else recipe
    train, learner, tank, env, _ = resolve_train_flags(flags, None, form)
    tc, lc = build_configs(train, learner, tank, env)
    trainer = Trainer(tc, lc, tank=tank or None, env_overrides=env)
    init_fn, init_args = trainer._init_program()
    init = init_fn.trace(*init_args)
    spec = trainer.state_spec(init.out_info)
    if not state:
        return trainer, form, spec, None
    return (
        trainer,
        form,
        spec,
        jax.block_until_ready(trainer.shard(init.lower().compile()(*init_args))),
    )


def main(argv=None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--mode", choices=("chunk", "halves"), required=True)
    p.add_argument("--recipe", default="auto")
    p.add_argument(
        "--solver_loop",
        default="auto",
        choices=("auto", "fixed", "while"),
        help="how the physics' solver loop is traced (envs.base.MjxEnv.solver_loop)",
    )
    p.add_argument(
        "--no_reset_kinematics",
        action="store_true",
        help="a what-if for timing only: resets skip their kinematics (their poses stay "
        "mjx.make_data's, so the reset's observation is wrong), to time the chunk without "
        "that copy of MJX's kinematics",
    )
    args, rest = p.parse_known_args(argv)

    from envs.base import MjxEnv

    if args.no_reset_kinematics:  # only resets call MjxEnv.kinematics
        MjxEnv.kinematics = lambda self, model, data: data

    MjxEnv.solver_loop = args.solver_loop
    trainer, form, spec, state = chunk_setup(rest, args.recipe)
    import jax

    tc = trainer.config
    rec = {
        "mode": args.mode,
        "flags": rest,
        "recipe": form,
        "device": jax.devices()[0].device_kind,
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "solver_loop": trainer.env.unwrapped.traced_solver_loop(),
        "reset_kinematics": not args.no_reset_kinematics,
    }

    def timed_compile(lo, res, name):
        t = time.perf_counter()
        res[name] = lo.compile()
        res[name + "_s"] = round(time.perf_counter() - t, 3)

    n = tc.iterations_per_chunk
    res: dict = {}
    t = time.perf_counter()
    if args.mode == "chunk":
        lo = jax.jit(trainer.over_runs(trainer.chunk), donate_argnums=0).trace(spec).lower()
        rec["trace_lower_s"] = round(time.perf_counter() - t, 3)
        timed_compile(lo, res, "chunk")
        rec["compile_s"] = res["chunk_s"]
        hundred = res["chunk"]  # iterations_per_chunk iterations in one dispatch
    else:
        collect = jax.jit(trainer.over_runs(trainer.collect), donate_argnums=0)
        learn = jax.jit(trainer.over_runs(trainer.learn), donate_argnums=0)
        lo_c = collect.trace(spec).lower()
        lo_l = learn.trace(*jax.eval_shape(trainer.over_runs(trainer.collect), spec)).lower()
        rec["trace_lower_s"] = round(time.perf_counter() - t, 3)
        t = time.perf_counter()
        threads = [
            threading.Thread(target=timed_compile, args=(lo_c, res, "collect")),
            threading.Thread(target=timed_compile, args=(lo_l, res, "learn")),
        ]
        for th in threads:
            th.start()
        for th in threads:
            th.join()
        rec["compile_s"] = round(time.perf_counter() - t, 3)
        rec["compile_each_s"] = {"collect": res["collect_s"], "learn": res["learn_s"]}
        collect_c, learn_c = res["collect"], res["learn"]

        def hundred(state):
            for _ in range(n):
                state, stats, key = collect_c(state)
                state, stats = learn_c(state, stats, key)
            return state, stats

    print(json.dumps(rec), flush=True)
    for _ in range(2):  # the second is timed
        t = time.perf_counter()
        state, stats = hundred(state)
        jax.block_until_ready(stats)
        rec["ms_per_iteration"] = round(1e3 * (time.perf_counter() - t) / n, 3)
    rec["iterations_per_chunk"] = n
    print(json.dumps(rec), flush=True)
    common.append_row(args.out, rec)


if __name__ == "__main__":
    main()

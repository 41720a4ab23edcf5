"""Would an iteration split into two programs compile sooner than the chunk?

The chunk (``Trainer.chunk``: a scan of whole iterations) is one XLA module, and its compile
is the cold start's critical path. An iteration is two halves: ``Trainer.collect`` (explore,
one env step, the replay insert) and ``Trainer.learn`` (the gradient steps). Compiled as
two programs they could compile side by side, each on its own thread, at the price of two
dispatches per iteration from the host instead of one per chunk. This times, in one process
with the compilation cache off (every program traced afresh):

1. the two halves compiled in two threads at once (wall time until both are done);
2. the chunk alone; then each half alone;
3. per iteration: the chunk (one dispatch per ``iterations_per_chunk`` iterations) against
   the halves dispatched one after another from the host.

``python -m benchmarks.split_compile [nebjax train flags] --out FILE.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time


def main(argv=None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--recipe", default="auto")
    args, rest = p.parse_known_args(argv)

    from nebjax.entry import prepare_process

    prepare_process()
    import jax

    from train.flags import build_configs, resolve_train_flags
    from train.loop import Trainer
    from train.recipes import default_recipe_device

    jax.config.update("jax_enable_compilation_cache", False)
    form = default_recipe_device() if args.recipe == "auto" else args.recipe
    train, learner, tank, env, _ = resolve_train_flags(rest, None, form)
    tc, lc = build_configs(train, learner, tank, env)
    trainer = Trainer(tc, lc, tank=tank or None, env_overrides=env)
    rec = {"flags": rest, "recipe": form, "device": jax.devices()[0].device_kind}
    init_fn, init_args = trainer._init_program()
    init = init_fn.trace(*init_args)
    spec = trainer.state_spec(init.out_info)
    state = jax.block_until_ready(trainer.shard(init.lower().compile()(*init_args)))

    def programs():  # fresh functions each time: nothing is answered from JAX's caches
        collect = jax.jit(trainer.over_runs(lambda ls: trainer.collect(ls)), donate_argnums=0)
        learn = jax.jit(
            trainer.over_runs(lambda ls, st, k: trainer.learn(ls, st, k)), donate_argnums=0
        )
        return collect, learn

    def lowered_halves():
        collect, learn = programs()
        t = time.perf_counter()
        lo_c = collect.trace(spec).lower()
        out = jax.eval_shape(trainer.over_runs(trainer.collect), spec)
        lo_l = learn.trace(*out).lower()
        return lo_c, lo_l, time.perf_counter() - t

    def timed_compile(lo, res, name):
        t = time.perf_counter()
        res[name] = lo.compile()
        res[name + "_s"] = round(time.perf_counter() - t, 3)

    lo_c, lo_l, took = lowered_halves()
    rec["halves_trace_lower_s"] = round(took, 3)
    res: dict = {}
    t = time.perf_counter()
    threads = [
        threading.Thread(target=timed_compile, args=(lo_c, res, "collect")),
        threading.Thread(target=timed_compile, args=(lo_l, res, "learn")),
    ]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    rec["halves_side_by_side_s"] = round(time.perf_counter() - t, 3)
    rec["side_by_side_each_s"] = {"collect": res["collect_s"], "learn": res["learn_s"]}
    print(json.dumps(rec), flush=True)
    collect_c, learn_c = res["collect"], res["learn"]

    t = time.perf_counter()
    chunk_lo = jax.jit(trainer.over_runs(lambda ls: trainer.chunk(ls)), donate_argnums=0)
    chunk_lo = chunk_lo.trace(spec).lower()
    rec["chunk_trace_lower_s"] = round(time.perf_counter() - t, 3)
    one: dict = {}
    timed_compile(chunk_lo, one, "chunk")
    rec["chunk_compile_s"] = one["chunk_s"]
    print(json.dumps(rec), flush=True)
    lo_c2, lo_l2, _ = lowered_halves()
    timed_compile(lo_c2, one, "collect")
    timed_compile(lo_l2, one, "learn")
    rec["alone_s"] = {"collect": one["collect_s"], "learn": one["learn_s"]}
    print(json.dumps(rec), flush=True)

    n = tc.iterations_per_chunk
    chunk_c = one["chunk"]
    timings = {}
    for name in ("chunk", "halves", "chunk", "halves"):  # the second of each is timed
        t = time.perf_counter()
        if name == "chunk":
            state, stats = chunk_c(state)
            jax.block_until_ready(stats)
        else:
            for _ in range(n):
                state, stats, key = collect_c(state)
                state, stats = learn_c(state, stats, key)
            jax.block_until_ready(stats)
        timings[name] = round(1e3 * (time.perf_counter() - t) / n, 3)
    rec["ms_per_iteration"] = timings
    rec["iterations_per_chunk"] = n
    print(json.dumps(rec), flush=True)
    with open(args.out, "w") as f:
        json.dump(rec, f, indent=1)


if __name__ == "__main__":
    main()

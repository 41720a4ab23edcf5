"""Where a training iteration's time goes, and the learner's own throughput.

Two measurements of the reacher's DDPG loop (its recipe, ``--recipe`` form, unless flags say
otherwise):

1. **Learner throughput.** For each minibatch size, a jitted scan of ``--updates`` gradient
   steps (minibatch from a full replay buffer, critic, actor and target updates:
   :meth:`train.loop.Trainer.update_step`), compiled, warmed up and timed (median of
   ``--repeats``): gradient steps/s and samples/s (gradient steps x minibatch).
2. **Iteration breakdown.** One chunk of the training loop (``--iterations`` iterations of:
   explore, step all envs, insert, ``updates_per_step`` gradient steps) runs under
   ``jax.profiler.trace``. Each XLA op the trace records is attributed to the phase whose
   ``jax.named_scope`` (set in :mod:`train.loop` and :mod:`train.ddpg`) its HLO metadata
   names, read from the compiled program's text; the op times are summed per phase. Ops
   outside every phase (stats, loop control, and the copies XLA adds, which carry no
   metadata) are ``other``; control-flow ops (``while``, ``conditional``, ``call``), which
   only contain others, are not counted. The profiler keeps a bounded number of events
   (about a million): when the counted ops span much less than the traced call, the run
   warns that the trace was cut (lower ``--iterations``).

::

    python -m benchmarks.iteration_profile --out benchmarks/results/iteration-profile-cpu.json

Writes one JSON with the device named, and keeps the trace (``--trace_dir``, viewable in
Perfetto or TensorBoard). On a CPU ops of one iteration can run on several threads at once,
so the op time summed can differ from the chunk's wall-clock; both are reported, with their
ratio (``attributed_over_wall``). On a GPU the program runs without XLA's command buffers
(CUDA graphs), whose kernels the trace would not attribute (``--keep_command_buffers``).
"""

from __future__ import annotations

import argparse
import glob
import gzip
import json
import os
import re
import sys
import time

import jax
import jax.numpy as jnp

from benchmarks.common import device_info, median_time, write_json
from train.recipes import RECIPE_DEVICES

# Named scopes of one iteration, innermost first where they nest.
PHASES = (
    "critic_update",
    "actor_update",
    "target_update",
    "replay_sample",
    "replay_insert",
    "env_step",
    "explore",
)
_CONTROL = ("while", "conditional", "call")
_INSTRUCTION = re.compile(r"^\s*(?:ROOT\s+)?%?([\w.\-]+)\s*=")
_OP_NAME = re.compile(r'metadata=\{[^}]*op_name="([^"]*)"')


def phase_of(op_name: str) -> str:
    """The phase a HLO op's ``op_name`` metadata (its scope path) belongs to."""
    parts = op_name.split("/")
    for phase in PHASES:
        if phase in parts:
            return phase
    return "other"


def op_phases(hlo_text: str) -> dict[str, str]:
    """HLO instruction name -> phase, from a compiled program's text. Instructions that XLA
    added without an ``op_name`` (copies between loop iterations, for one) are ``other``."""
    out = {}
    for line in hlo_text.splitlines():
        m = _INSTRUCTION.match(line)
        if m:
            name = _OP_NAME.search(line)
            out[m.group(1)] = phase_of(name.group(1)) if name else "other"
    return out


def _device_pids(events: list[dict]) -> set | None:
    """Trace processes of an accelerator's streams (None: use every process, as on a CPU)."""
    pids = {
        e["pid"]
        for e in events
        if e.get("ph") == "M"
        and e.get("name") == "process_name"
        and re.search(r"/device:(GPU|TPU)", str(e.get("args", {}).get("name", "")))
    }
    return pids or None


def phase_times(events: list[dict], phases: dict[str, str], module: str | None = None) -> dict:
    """Sum of op durations (s) per phase over trace events of the ops in ``phases``."""
    pids = _device_pids(events)
    totals: dict[str, float] = {}
    counted = 0
    first, last = float("inf"), float("-inf")
    for e in events:
        if e.get("ph") != "X" or (pids is not None and e.get("pid") not in pids):
            continue
        args = e.get("args") or {}
        op = args.get("hlo_op", e.get("name", ""))
        if op not in phases or op.split(".")[0] in _CONTROL:
            continue
        if module and args.get("hlo_module") not in (None, module):
            continue
        dur = float(e.get("dur", 0.0))
        totals[phases[op]] = totals.get(phases[op], 0.0) + dur * 1e-6
        counted += 1
        ts = float(e.get("ts", 0.0))
        first, last = min(first, ts), max(last, ts + dur)
    # From the first counted op's start to the last one's end: far below the traced call's
    # wall-clock, the trace lost events (the profiler keeps a bounded number).
    span = (last - first) * 1e-6 if counted else 0.0
    return {"seconds": totals, "ops_counted": counted, "span_seconds": span}


def load_trace(trace_dir: str) -> list[dict]:
    paths = sorted(
        glob.glob(os.path.join(trace_dir, "**", "perfetto_trace.json.gz"), recursive=True)
    )
    if not paths:
        raise FileNotFoundError(f"no perfetto_trace.json.gz under {trace_dir}")
    with gzip.open(paths[-1]) as f:
        data = json.load(f)
    return data["traceEvents"] if isinstance(data, dict) else data


def make_trainer(env: str, num_envs: int, iterations: int, device: str = "accelerator", **learner):
    from train.ddpg import LearnerConfig
    from train.loop import TrainConfig, Trainer
    from train.recipes import recipe

    steps = num_envs * iterations
    tc = TrainConfig(
        env=env,
        num_envs=num_envs,
        total_steps=steps,
        log_every=steps,
        eval_every=0,
        checkpoint_every=0,
    )
    lc = {**recipe(env, device)["learner"], "warmup_steps": 0, **learner}
    lc["buffer_capacity"] = max(lc.get("buffer_capacity", 1_000_000) // num_envs, 2) * num_envs
    return Trainer(tc, LearnerConfig(**lc))


def learner_throughput(trainer, batch_size: int, updates: int, repeats: int) -> dict:
    """Gradient steps/s and samples/s of ``updates`` steps at ``batch_size``, full buffer."""
    import dataclasses

    from train.loop import Trainer

    lc = dataclasses.replace(trainer.learner, batch_size=batch_size)
    t = Trainer(trainer.config, lc)
    state = t.init_runs()
    buffer = state.buffer.replace(size=jnp.asarray(state.buffer.capacity, jnp.int32))

    def steps(agent, key):
        keys = jax.random.split(key, updates)
        return jax.lax.scan(lambda a, k: t.update_step(a, buffer, k), agent, keys)[0]

    t0 = time.perf_counter()
    compiled = jax.jit(steps, donate_argnums=0).lower(state.agent, state.rng).compile()
    compile_s = time.perf_counter() - t0
    holder = {"agent": jax.block_until_ready(compiled(state.agent, state.rng))}

    def run():
        holder["agent"] = jax.block_until_ready(compiled(holder["agent"], state.rng))

    seconds, all_s = median_time(run, repeats)
    return {
        "batch_size": batch_size,
        "updates": updates,
        "compile_seconds": compile_s,
        "run_seconds": seconds,
        "run_seconds_all": all_s,
        "grad_steps_per_second": updates / seconds,
        "samples_per_second": updates * batch_size / seconds,
    }


def iteration_breakdown(trainer, trace_dir: str) -> dict:
    """Trace one warm chunk of the loop and sum its op times per phase."""
    state = trainer.init_runs()
    compiled = jax.jit(trainer.chunk, donate_argnums=0).lower(state).compile()
    phases = op_phases(compiled.as_text())
    state = jax.block_until_ready(compiled(state)[0])  # warm-up (fills part of the buffer)
    t0 = time.perf_counter()
    state = jax.block_until_ready(compiled(state)[0])
    wall = time.perf_counter() - t0  # untraced
    with jax.profiler.trace(trace_dir, create_perfetto_trace=True):
        t0 = time.perf_counter()
        state = jax.block_until_ready(compiled(state)[0])
        traced_wall = time.perf_counter() - t0
    found = phase_times(load_trace(trace_dir), phases)
    total = sum(found["seconds"].values())
    c, lc = trainer.config, trainer.learner
    return {
        "num_envs": c.num_envs,
        "iterations": c.iterations_per_chunk,
        "updates_per_step": lc.updates_per_step,
        "batch_size": lc.batch_size,
        "chunk_wall_seconds": wall,  # one warm chunk, not traced
        "op_seconds": total,
        "ops_counted": found["ops_counted"],
        "phase_seconds": found["seconds"],
        "phase_share": {k: v / total for k, v in found["seconds"].items()} if total else {},
        # Op time over wall time: far below 1 on a GPU means the trace missed kernels.
        "attributed_over_wall": total / wall,
        # The traced call (slower than the untraced one) and how much of it the ops span.
        "traced_wall_seconds": traced_wall,
        "trace_span_seconds": found["span_seconds"],
        "trace_dir": trace_dir,
    }


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, help="JSON file to write")
    p.add_argument("--env", default="reacher2d")
    p.add_argument("--num_envs", type=int, default=1024)
    p.add_argument("--iterations", type=int, default=20, help="iterations in the traced chunk")
    p.add_argument("--batch_sizes", default="512,4096,32768")
    p.add_argument("--updates", type=int, default=16, help="gradient steps per timed program")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--trace_dir", default="/tmp/nebjax-iteration-trace")
    p.add_argument("--learner", default="", help="learner overrides, e.g. updates_per_step=4")
    p.add_argument(
        "--recipe",
        default="accelerator",
        choices=RECIPE_DEVICES,
        help="which form of the env's recipe gives the learner values (train/recipes.py); "
        "--num_envs stays this flag's",
    )
    p.add_argument(
        "--keep_command_buffers",
        action="store_true",
        help="leave XLA's GPU command buffers on (their kernels are then not in the trace)",
    )
    return p


def _check(p: argparse.ArgumentParser, args: argparse.Namespace) -> tuple[list, dict]:
    """The batch sizes and learner overrides; ``p.error`` on any bad flag."""
    try:
        batches = [int(b) for b in args.batch_sizes.split(",") if b]
        overrides = {}
        for item in filter(None, args.learner.split(",")):
            k, v = item.split("=")
            overrides[k] = int(v) if v.lstrip("-").isdigit() else float(v)
    except ValueError as e:
        p.error(f"--batch_sizes / --learner: {e}")
    if not batches or min(batches) < 1:
        p.error("--batch_sizes needs positive integers")
    for name in ("num_envs", "iterations", "updates", "repeats"):
        if getattr(args, name) < 1:
            p.error(f"--{name} must be >= 1")
    return batches, overrides


def _print_breakdown(b: dict) -> None:
    """The phases' shares, with a warning where the trace does not cover the chunk."""
    print(
        f"iteration breakdown ({b['chunk_wall_seconds']:.2f} s wall, {b['op_seconds']:.2f} s ops):"
    )
    for k, v in sorted(b["phase_share"].items(), key=lambda kv: -kv[1]):
        print(f"  {k:14s} {100 * v:5.1f}%")
    if b["trace_span_seconds"] < 0.8 * b["traced_wall_seconds"]:
        print(
            f"warning: the trace's ops span {b['trace_span_seconds']:.2f} s of the traced "
            f"chunk's {b['traced_wall_seconds']:.2f} s: the profiler dropped events (it keeps "
            "a bounded number); the shares above describe only the start. Lower --iterations"
        )
    elif b["attributed_over_wall"] < 0.5:
        print(
            f"warning: the trace's ops cover {100 * b['attributed_over_wall']:.0f}% of the "
            "chunk's wall-clock; the shares above describe only those ops"
        )


def main(argv=None) -> int:
    p = _parser()
    args = p.parse_args(argv)
    if not args.keep_command_buffers:
        # On a GPU XLA replays loop bodies as CUDA graphs, whose kernels a trace does not
        # attribute to HLO ops (an H100 trace attributed 10% of a chunk's time). Set before JAX
        # starts its backend; the CPU ignores the flag.
        flags = os.environ.get("XLA_FLAGS", "")
        os.environ["XLA_FLAGS"] = f"{flags} --xla_gpu_enable_command_buffer=".strip()
    batches, overrides = _check(p, args)
    trainer = make_trainer(args.env, args.num_envs, args.iterations, args.recipe, **overrides)
    result = {
        "device": device_info(),
        "env": args.env,
        "recipe": args.recipe,
        "command": " ".join(["python -m benchmarks.iteration_profile", *(argv or sys.argv[1:])]),
        "learner": [],
    }
    for b in batches:
        row = learner_throughput(trainer, b, args.updates, args.repeats)
        print(
            f"learner batch {b}: {row['grad_steps_per_second']:.0f} grad-steps/s, "
            f"{row['samples_per_second']:.3g} samples/s",
            flush=True,
        )
        result["learner"].append(row)
        write_json(args.out, result)
    result["breakdown"] = iteration_breakdown(trainer, args.trace_dir)
    b = result["breakdown"]
    _print_breakdown(b)
    write_json(args.out, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Where the training chunk's operations come from: its jaxpr's equations counted per source.

The chunk's compile is the cold start's critical path, and its size is what a smaller program
would cut. ``python -m benchmarks.program_ops [nebjax train flags] [--top N] [--out FILE]``
traces the chunk of ``nebjax train FLAGS`` (the accelerator recipe unless ``--recipe``; on
any device, the trace is the same) and counts the equations of its jaxpr, every loop and
branch body included once, by where they were written:

- an equation inside MJX is counted under MJX's outermost function that the project called
  (``forward``, ``kinematics``, ...) and the innermost MJX function that is not one of its
  math helpers, e.g. ``forward > kinematics.<locals>.fn``;
- any other equation under the innermost frame of this project (``train/ddpg.py:...``) or,
  failing that, of a library;
- equations with no user frame at all (what JAX's own rules add, such as vmap's batching of
  loops and of indexing) under ``(no source)``, with their primitives listed apart.

Each count is of jaxpr equations, not of the StableHLO or HLO operations they lower to.
"""

from __future__ import annotations

import argparse
import collections
import json
import sys

from benchmarks.split_compile import chunk_setup

NO_SOURCE = "(no source)"
_MJX = "/mjx/_src/"
_MJX_HELPERS = ("math.py", "scan.py", "support.py")


def _subjaxprs(eqn):
    from jax.extend import core

    for value in eqn.params.values():
        for v in value if isinstance(value, (list, tuple)) else (value,):
            if isinstance(v, core.ClosedJaxpr):
                yield v.jaxpr
            elif isinstance(v, core.Jaxpr):
                yield v


def _key(eqn, root: str) -> str:
    tb = eqn.source_info.traceback
    frames = [(f.file_name, f.function_name) for f in tb.frames] if tb is not None else []
    user = [(f, fn) for f, fn in frames if "/jax/_src/" not in f and "/jax/" not in f]
    mjx = [(f, fn) for f, fn in user if _MJX in f]
    if mjx:
        inner = next((fn for f, fn in mjx if not f.endswith(_MJX_HELPERS)), mjx[0][1])
        outer = [fn for _, fn in mjx if not fn.endswith("wrapper")]  # not a decorator's
        return f"mjx: {(outer or [mjx[-1][1]])[-1]} > {inner}"
    own = [(f, fn) for f, fn in user if f.startswith(root) and "site-packages" not in f]
    if own:
        f, fn = own[0]
        return f"{f[len(root) :].lstrip('/')}:{fn}"
    if user:
        f, fn = user[0]
        return f"{f.split('site-packages/')[-1]}:{fn}"
    return NO_SOURCE


def count(closed, root: str) -> tuple[collections.Counter, collections.Counter]:
    """``(equations per source, primitives of the equations without one)`` of a jaxpr."""
    by_source, unsourced = collections.Counter(), collections.Counter()
    stack = [closed.jaxpr]
    while stack:
        for eqn in stack.pop().eqns:
            subs = list(_subjaxprs(eqn))
            if subs:  # a loop, branch or call: its bodies are counted, not the equation
                stack.extend(subs)
                continue
            key = _key(eqn, root)
            by_source[key] += 1
            if key == NO_SOURCE:
                unsourced[eqn.primitive.name] += 1
    return by_source, unsourced


def main(argv=None) -> int:
    import os

    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--recipe", default="accelerator")
    p.add_argument("--top", type=int, default=30, help="sources printed")
    p.add_argument("--out", default="", help="JSON file for every count")
    args, rest = p.parse_known_args(argv)

    trainer, form, spec, _ = chunk_setup(rest, args.recipe, state=False)
    import jax

    closed = jax.make_jaxpr(trainer.over_runs(trainer.chunk))(spec)
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    by_source, unsourced = count(closed, root)
    total = sum(by_source.values())
    print(f"{total} equations in the chunk of {' '.join(rest) or 'the defaults'} ({form})")
    for key, n in by_source.most_common(args.top):
        print(f"{n:7d} {100 * n / total:5.1f}%  {key}")
    print(f"{NO_SOURCE}: " + ", ".join(f"{k} {v}" for k, v in unsourced.most_common(12)))
    if args.out:
        rec = {
            "flags": rest,
            "recipe": form,
            "total": total,
            "by_source": dict(by_source.most_common()),
            "unsourced_primitives": dict(unsourced.most_common()),
        }
        with open(args.out, "w") as f:
            json.dump(rec, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())

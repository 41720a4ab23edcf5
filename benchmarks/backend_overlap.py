"""Whether JAX's backend can start while the rest of nebjax imports.

``nebjax train`` imports everything (JAX, MuJoCo, MJX, brax, flax, optax), then starts JAX's
backend (on a GPU: the CUDA plugin's libraries, the client, the device context) when the
trainer makes its first array. Each mode runs in a fresh interpreter, timed from the
process's start (``train.PROCESS_START``):

- ``after``: ``import train.cli``, then the backend (as ``nebjax train`` does now);
- ``thread``: ``import jax``, the backend started in a thread, then ``import train.cli``
  beside it; ready once both are done.

A gain needs the backend's start-up to release Python's lock. Usage:
``python -m benchmarks.backend_overlap --repeats 3 --out FILE.json``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

CHILD = r"""
import json, sys, threading, time
mode = sys.argv[1]
t = {}
import jax
def backend():
    jax.device_put(0.0).block_until_ready()
    t["backend_ready"] = time.time()
if mode == "thread":
    th = threading.Thread(target=backend)
    th.start()
import train.cli  # everything nebjax train imports
from train import PROCESS_START
t["imports_done"] = time.time()
if mode == "thread":
    th.join()
else:
    backend()
t["ready"] = time.time()
out = {k: round(v - PROCESS_START, 3) for k, v in t.items()}
out["mode"] = mode
out["device"] = str(jax.devices()[0].device_kind)
print(json.dumps(out))
"""


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    runs = []
    for _ in range(args.repeats):
        for mode in ("after", "thread"):
            r = subprocess.run(
                [sys.executable, "-c", CHILD, mode], capture_output=True, text=True, timeout=120
            )
            line = r.stdout.strip().splitlines()[-1] if r.stdout.strip() else ""
            rec = (
                json.loads(line)
                if line.startswith("{")
                else {"mode": mode, "error": r.stderr[-400:]}
            )
            print(json.dumps(rec), flush=True)
            runs.append(rec)
    summary = {}
    for mode in ("after", "thread"):
        ready = sorted(x["ready"] for x in runs if x.get("mode") == mode and "ready" in x)
        if ready:
            summary[mode] = {"ready_median_s": ready[len(ready) // 2], "ready_s": ready}
    with open(args.out, "w") as f:
        json.dump({"runs": runs, "summary": summary}, f, indent=1)
    print(json.dumps(summary))


if __name__ == "__main__":
    main()

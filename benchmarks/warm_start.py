"""A run's start-up on an empty compilation cache, then on the cache it filled.

``python -m benchmarks.warm_start --out FILE.json --label NAME [--runs 3] -- [nebjax train
flags]`` starts ``nebjax train`` with the flags ``--runs`` times, one after another, on one
new compilation cache folder: the first run compiles (and exports its programs,
:mod:`train.programs`), the later ones load. Each run's ``startup.json`` (seconds from the
process's start to the trainer, the traces, each compile, the first row) and its wall time
are added to ``FILE.json`` under ``NAME``, each as it ends, with the device JAX used.

``--alternate_early`` removes the record of the chunk the command compiled
(``nebjax-programs/early-*.json``, :func:`train.programs.note_early_chunk`) before every
second warm run (the second, fourth, ...), so that those runs read their chunk back only
once the trainer asks for it, as without the early read of :mod:`train.backend`, and the
others read it early: the two, alternating on one host. Each run's ``early_record`` says
which it was.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--label", required=True)
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--timeout", type=float, default=900.0, help="seconds per run")
    p.add_argument(
        "--alternate_early",
        action="store_true",
        help="remove the early chunk record before every second warm run",
    )
    args, flags = p.parse_known_args(argv)
    flags = [f for f in flags if f != "--"]
    if args.runs < 2:
        p.error("--runs must be at least 2 (one cold, then warm)")
    from train.api import atomic_json
    from train.programs import FOLDER, ProgramStore

    # The device, asked in a child process so that this one never holds the accelerator.
    probe = (
        "import json; from benchmarks.common import device_info; print(json.dumps(device_info()))"
    )
    info = json.loads(
        subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
        .stdout.strip()
        .splitlines()[-1]
    )
    data = {}
    if os.path.exists(args.out):
        with open(args.out) as f:
            data = json.load(f)
    data[args.label] = {**info, "flags": flags, "runs": []}
    root = tempfile.mkdtemp(prefix="nebjax-warm-")
    cache = os.path.join(root, "cache")
    try:
        for i in range(args.runs):
            out = os.path.join(root, f"run{i}")
            cmd = [sys.executable, "-m", "train.cli", "train", *flags]
            cmd += ["--compile_cache", cache, "--quiet", "--out", out]
            early = i > 0 and not (args.alternate_early and i % 2 == 0)
            if i > 0 and not early:
                store = ProgramStore(os.path.join(cache, FOLDER))
                for record in glob.glob(store.early_path("*")):
                    os.remove(record)
            t = time.perf_counter()
            done = subprocess.run(cmd, capture_output=True, text=True, timeout=args.timeout)
            wall = time.perf_counter() - t
            if done.returncode != 0:
                sys.exit(f"run {i} failed ({done.returncode}):\n{done.stderr[-3000:]}")
            with open(os.path.join(out, "startup.json")) as f:
                rec = {"run": i, "cache": "empty" if i == 0 else "filled", **json.load(f)}
            rec["wall_s"] = round(wall, 3)
            rec["early_record"] = early
            data[args.label]["runs"].append(rec)
            atomic_json(args.out, data)  # each run as it ends: a cut-off call keeps its runs
            print(json.dumps(rec), flush=True)
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()

"""Does a training command repeat bit for bit, and what does ``--deterministic`` cost?

``python -m benchmarks.determinism --out FILE.json [train flags]`` runs the same
``nebjax train`` command four times, each in its own process: twice as given and twice with
``--deterministic true``. It compares the final policies (actor and critic parameters) of
each pair bitwise and records each run's training speed (env steps/s over the chunks after
the first, which holds the compile). Default: the reacher's recipe for 1.2M env steps.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

import numpy as np

from train.result import read_rows

DEFAULT = ["--env", "reacher2d", "--total_steps", "1228800", "--eval_every", "0"]


def _run(out: str, flags: list[str]) -> dict:
    # Each run compiles its own programs (and autotunes them): a cached program would hide
    # a difference between compilations.
    cmd = [sys.executable, "-m", "train.cli", "train", "--out", out, "--quiet"]
    cmd += ["--compile_cache", "off", *flags]
    subprocess.run(cmd, check=True)
    rows = read_rows(out)
    later = rows[1:] or rows
    steps = sum(r["env_steps_per_second"] * r["chunk_seconds"] for r in later)
    return {"env_steps_per_second": steps / sum(r["chunk_seconds"] for r in later)}


def _params(run_dir: str) -> list[np.ndarray]:
    import jax

    from train import checkpoint
    from train.loop import Trainer

    trainer = Trainer.from_run(run_dir)
    _, params = checkpoint.restore_params(run_dir, trainer.params_like())
    return [np.asarray(x) for x in jax.tree.leaves(params)]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True)
    args, flags = p.parse_known_args(argv)
    flags = flags or DEFAULT
    from benchmarks.common import device_info, write_json

    result = {"device": device_info(), "flags": flags, "modes": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for mode, extra in (("default", []), ("deterministic", ["--deterministic", "true"])):
            runs = []
            for i in range(2):
                out = os.path.join(tmp, f"{mode}{i}")
                runs.append({**_run(out, [*flags, *extra]), "dir": out})
                print(mode, i, f"{runs[-1]['env_steps_per_second']:.0f} env steps/s", flush=True)
            a, b = (_params(r["dir"]) for r in runs)
            diff = max(float(np.max(np.abs(x - y))) for x, y in zip(a, b, strict=True))
            result["modes"][mode] = {
                "bitwise_equal": all(np.array_equal(x, y) for x, y in zip(a, b, strict=True)),
                "max_abs_param_difference": diff,
                "env_steps_per_second": [r["env_steps_per_second"] for r in runs],
            }
            write_json(args.out, result)
    d, s = (result["modes"][m]["env_steps_per_second"] for m in ("deterministic", "default"))
    result["deterministic_speed_ratio"] = float(np.mean(d) / np.mean(s))
    write_json(args.out, result)
    print(json.dumps(result["modes"], indent=1), result["deterministic_speed_ratio"])
    return 0


if __name__ == "__main__":
    sys.exit(main())

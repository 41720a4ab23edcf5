"""Learner ablation: time-to-solve of the reacher under learner settings, several seeds each.

Each setting is the reacher's recipe under a few ``nebjax train`` flags; it runs as its own
``nebjax train --seeds N`` command (one vmapped program; :mod:`benchmarks.solve`), alone on
the device, until every seed has solved or ``--max_seconds`` has passed. A seed's time is
the wall-clock from its command's start (imports and compilation included) to the first
evaluation at or above the success rate (90% over ``eval_envs`` episodes under the task's
rule)::

    python -m benchmarks.ablation --out benchmarks/results/ablation-h100 --only recipe,fast

Writes ``ablation.json`` (rewritten after every setting, so a cut-off run keeps what it
finished) with each setting's flags, seeds solved, median time and env steps, per-seed
times, evaluation curves and training rate, and one folder of logs per setting.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

from benchmarks import solve
from benchmarks.common import device_info, parse_only, write_json

# name -> flags on top of the reacher's recipe. "recipe" is the recipe itself.
# The recipe decays the noise over 10,000 iterations; a 2-minute run has about 3,000.
_FAST = (
    "--learner.n_step 3 --learner.twin_critic true --learner.tau 0.05 "
    "--learner.actor_lr 3e-4 --learner.critic_lr 3e-4 --learner.noise_spread 0.5 "
    "--learner.noise_decay_steps 2000"
)
# The CPU form at 256 envs: batch 1024 and the noise decay in iterations scaled so that the
# samples per env step and the noise schedule per env step stay the form's.
_CPU_FORM_256 = (
    "--recipe cpu --cpu_cores all --num_envs 256 --learner.batch_size 1024 "
    "--learner.noise_decay_steps 3750 --log_every 25600 --eval_every 102400"
)

SETTINGS: dict[str, str] = {
    "recipe": "",
    # LayerNorm alone: on the 2-core CPU the CPU form reached 39.5% success in 15 min with it, 2.5%
    # without (one seed each).
    "layer_norm": "--learner.layer_norm true",
    # Fewer, larger gradient steps: the update count per second is latency-bound.
    "batch4096x4": "--learner.batch_size 4096 --learner.updates_per_step 4",
    # The candidates of fast parallel off-policy learners, together.
    "fast": f"--learner.batch_size 4096 --learner.updates_per_step 4 {_FAST}",
    "fast+layer_norm": f"--learner.batch_size 4096 --learner.updates_per_step 4 {_FAST} "
    "--learner.layer_norm true",
    # What solved the CPU form (train/recipes.py): LayerNorm, learning rates 1e-3, gamma 0.97.
    "fast+ln+gamma0.97": f"--learner.batch_size 4096 --learner.updates_per_step 4 {_FAST} "
    "--learner.layer_norm true --learner.gamma 0.97 --learner.actor_lr 1e-3 "
    "--learner.critic_lr 1e-3",
    "fast-n_step": f"--learner.batch_size 4096 --learner.updates_per_step 4 {_FAST} "
    "--learner.n_step 1",
    "fast-twin": f"--learner.batch_size 4096 --learner.updates_per_step 4 {_FAST} "
    "--learner.twin_critic false",
    # Strict passivity (the tank can never be overdrawn): its effect on learning.
    "fast+lookahead": f"--learner.batch_size 4096 --learner.updates_per_step 4 {_FAST} "
    "--tank.passivity lookahead",
    # The CPU form (train/recipes.py: CPU_RECIPES), which solves 10 of 10 seeds on one CPU
    # core in 15 minutes at 64 samples per env step, run on the accelerator; all host cores
    # (the form keeps one by default, and compilation uses several).
    "cpu_form": "--recipe cpu --cpu_cores all --log_every 16000 --eval_every 96000",
    # The same samples per env step and noise schedule per env step over 8x the envs.
    "cpu_form@256envs": _CPU_FORM_256,
    "cpu_form@256envs+lookahead": f"{_CPU_FORM_256} --tank.passivity lookahead",
    # With the twin critics that the CPU form had until it dropped them (on the 2-core CPU
    # the form steps 1.64x faster without them).
    "cpu_form@256envs+twin": f"{_CPU_FORM_256} --learner.twin_critic true",
    "fast@4096envs": f"--num_envs 4096 --learner.batch_size 8192 --learner.updates_per_step 4 "
    f"{_FAST} --learner.buffer_capacity 4096000",
}


def _folder(name: str) -> str:
    """A setting's name as a portable folder name: ``fast+ln`` -> ``fast_ln``."""
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)


def run_setting(name: str, flags: str, out: str, seeds: int, max_seconds: float, eval_every: int):
    run = solve.start(
        out,
        env="reacher2d",
        seeds=seeds,
        eval_every=eval_every,
        max_seconds=max_seconds,
        extra=tuple(flags.split()),
        prefix=f"{_folder(name)}-",
        solved_seeds=0,  # all seeds: "N of N solved within the cap" is a target
    )
    result = solve.finish(run)
    result["setting"] = name
    result["flags"] = flags
    return result


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--only", default="", help=f"comma-separated settings of {list(SETTINGS)}")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--max_seconds", type=float, default=120.0)
    p.add_argument("--eval_every", type=int, default=409_600)
    p.add_argument("--extra", default="", help="flags added to every setting (smoke runs)")
    args = p.parse_args(argv)
    names = parse_only(p, args.only, SETTINGS, "settings")
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "ablation.json")
    doc = {
        "device": device_info(),
        "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "seeds": args.seeds,
        "max_seconds": args.max_seconds,
        "eval_every": args.eval_every,
        "settings": [],
    }
    for name in names:
        print(f"== {name}: {SETTINGS[name] or '(the recipe)'}", flush=True)
        flags = f"{SETTINGS[name]} {args.extra}".strip()
        result = run_setting(name, flags, args.out, args.seeds, args.max_seconds, args.eval_every)
        doc["settings"].append(result)
        write_json(path, doc)
        print(table_row(result), flush=True)
    print(table(doc))
    return 0


def table_row(r: dict) -> str:
    if r.get("returncode"):
        return f"| {r['setting']} | error | - | - | - | - |"
    times = ", ".join("-" if s["seconds"] is None else f"{s['seconds']:.0f}" for s in r["per_seed"])
    med = r["median_seconds"]
    steps = r["median_env_steps"]
    return (
        f"| {r['setting']} | {r['solved_seeds']} / {r['seeds']} | "
        f"{'-' if med is None else f'{med:.0f} s'} | "
        f"{'-' if steps is None else f'{steps / 1e6:.2f}M'} | {_share(r.get('depleted_fraction'))} "
        f"| {times} |"
    )


def _share(x) -> str:
    return "-" if x is None else f"{100 * x:.1f}%"


def table(doc: dict) -> str:
    """Markdown: setting, seeds solved within the cap, median time and env steps, per seed."""
    head = (
        f"| setting | solved within {doc['max_seconds']:.0f} s | median time | median env steps "
        "| training episodes depleted | per seed (s) |\n|---|---:|---:|---:|---:|---|"
    )
    return "\n".join([head, *(table_row(r) for r in doc["settings"])])


if __name__ == "__main__":
    sys.exit(main())

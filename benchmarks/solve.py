"""Time-to-solve: wall-clock from the command's start to the success criterion, per seed.

Runs ``nebjax train`` (the env's recipe) as a subprocess with ``--seeds N`` (one vmapped
program), evaluating every ``eval_every`` env steps and stopping once more than half of the
seeds have reached ``solve_rate`` inference success, which fixes the median (or at
``max_seconds``); a seed still unsolved then is reported as such. A seed's time is the
``wall_time`` of its first evaluation at or above the rate, read after that evaluation and
counted from the process start, so imports, compilation and evaluations are included.
Reported: each seed's time and env steps, their median (``None`` when fewer than half the
seeds solved), and the whole command's wall-clock.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time

from benchmarks.common import summarize_result, write_json
from train.result import reaches, read_config, read_outcome, read_rows


def start(
    out_dir: str,
    env: str = "reacher2d",
    seeds: int = 3,
    eval_every: int = 1_024_000,
    max_seconds: float = 300.0,
    extra: tuple[str, ...] = (),
    prefix: str = "",
    total_steps: int = 40_960_000,
    solved_seeds: int | None = None,
) -> dict:
    """Launch the ``nebjax train`` subprocess; :func:`finish` waits for it and copies its logs
    to ``out_dir/<prefix>solve-<env>``.

    ``total_steps`` (per seed) replaces the recipe's training budget and is set far beyond
    what ``max_seconds`` allows, so that the run ends when enough seeds have solved or at the
    cap, not at the end of a budget (the recipe's 12.3M steps would end it after about 330 s
    on an H100). It changes nothing else: no schedule of the recipe depends on it.

    The run stops once ``solved_seeds`` seeds have solved (default: more than half, which
    fixes the median)."""
    # The run (its checkpoints are large) goes to a scratch folder; its logs are copied out.
    run_dir = tempfile.mkdtemp(prefix=f"nebjax-solve-{env}-")
    # Stop once the median is known: more than half of the seeds solved.
    solved = seeds // 2 + 1 if solved_seeds is None else solved_seeds
    flags = {
        "--env": env,
        "--seeds": seeds,
        "--eval_every": eval_every,
        "--checkpoint_every": 0,
        "--stop_when_solved": "true",
        "--solved_seeds": solved,
        "--max_seconds": max_seconds,
        "--total_steps": total_steps,
        "--out": run_dir,
        "--compile_cache": "off",  # every program compiled: the time to solve of a first run
    }
    cmd = [sys.executable, "-m", "train.cli", "train", "--quiet"]
    cmd += [str(x) for pair in flags.items() for x in pair] + list(extra)
    log = tempfile.TemporaryFile("w+")
    t0 = time.time()
    # Its own process: the time counts from a command's start (imports, compiles included),
    # and the suite runs it beside its other parts, each with its share of the device.
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, text=True)
    ended = {}

    def watch():  # the exit time, even when :func:`finish` is called long after it
        proc.wait()
        ended["t"] = time.time()

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    return {
        "proc": proc,
        "watcher": watcher,
        "ended": ended,
        "log": log,
        "t0": t0,
        "cmd": cmd,
        "run_dir": run_dir,
        "keep": os.path.join(out_dir, f"{prefix}solve-{env}"),
        "seeds": seeds,
        "eval_every": eval_every,
        "max_seconds": max_seconds,
    }


def wait_first_chunk(run: dict, poll: float = 1.0) -> float:
    """Block until the run has logged its first chunk (compiled and running) or exited."""
    path = os.path.join(run["run_dir"], "metrics.jsonl")
    while run["proc"].poll() is None and not os.path.exists(path):
        time.sleep(poll)
    return time.time() - run["t0"]


def finish(run: dict) -> dict:
    """Wait for the subprocess, copy its logs next to the result file and summarise them."""
    proc, run_dir, keep, seeds = run["proc"], run["run_dir"], run["keep"], run["seeds"]
    run["watcher"].join()  # it waits for the process
    wall = run["ended"]["t"] - run["t0"]  # to the process's exit, not to this call
    run["log"].seek(0)
    output = run["log"].read()
    run["log"].close()
    os.makedirs(keep, exist_ok=True)
    for name in os.listdir(run_dir):
        if name.endswith((".json", ".jsonl", ".csv", ".png")):
            shutil.copy(os.path.join(run_dir, name), keep)
    with open(os.path.join(keep, "output.txt"), "w") as f:
        f.write(output[-40000:])
    shutil.rmtree(run_dir, ignore_errors=True)
    result = {
        "command": _shown(run["cmd"]),
        "seeds": seeds,
        "max_seconds": run["max_seconds"],
        "returncode": proc.returncode,
        # What ended it, as the command recorded it in metrics.jsonl ("error": it failed).
        "stopped_by": read_outcome(keep) if proc.returncode == 0 else "error",
        "command_wall_seconds": wall,
        "logs": f"{os.path.basename(keep)}/ (next to the result file)",
    }
    if proc.returncode != 0:
        result["error"] = output[-2000:]
        return result
    rows = read_rows(keep)
    config = read_config(keep)["train"]
    result.update(
        summarize(
            rows,
            seeds,
            config["solve_rate"],
            config["num_envs"],
            config["eval_every"],  # the run's own (a setting may set it)
            config["eval_envs"],
        )
    )
    return result


def _shown(cmd: list[str]) -> str:
    """The command as a user types it, without the scratch ``--out`` folder."""
    args = cmd[3:]
    i = args.index("--out")
    return " ".join(["nebjax", *args[:i], *args[i + 2 :]])


def summarize(rows, seeds, rate, num_envs, eval_every, eval_episodes) -> dict:
    """Per-seed time and env steps to ``rate`` success, from a run's ``metrics.jsonl`` rows."""
    evals = [r for r in rows if "eval/success_rate" in r]
    per_seed = []
    for i in range(seeds):
        hit = next((r for r in evals if reaches(_seed(r["eval/success_rate"], i), rate)), None)
        per_seed.append(
            {"seconds": hit["eval_wall_time"], "env_steps": hit["step"]}
            if hit
            else {"seconds": None, "env_steps": None}
        )
    return {
        "solve_rate": rate,
        "num_envs": num_envs,
        "eval_every": eval_every,
        "eval_episodes": eval_episodes,
        "per_seed": per_seed,
        "solved_seeds": sum(s["seconds"] is not None for s in per_seed),
        # The median of all seeds, counting an unsolved seed as slower than any solved one.
        "median_seconds": _median_with_unsolved(per_seed, "seconds"),
        "median_env_steps": _median_with_unsolved(per_seed, "env_steps"),
        "last_step": rows[-1]["step"] if rows else 0,
        "last_wall_time": rows[-1]["wall_time"] if rows else None,
        "eval_curve": [
            {"step": r["step"], "wall_time": r["eval_wall_time"], "success": r["eval/success_rate"]}
            for r in evals
        ],
        "env_steps_per_second": _mean_rate(rows),
        "max_tank_level": max(_max(r["max_energy"]) for r in rows) if rows else None,
        # Share of training episodes that ended by depletion, episode-weighted over the run.
        "depleted_fraction": _depleted_fraction(rows),
    }


def _seed(value, i):
    return value[i] if isinstance(value, list) else value


def _max(value):
    return max(value) if isinstance(value, list) else value


def _median_with_unsolved(per_seed, key):
    values = [s[key] for s in per_seed]
    order = sorted(values, key=lambda x: (x is None, x if x is not None else 0))
    mid = len(order) // 2
    if len(order) % 2:
        return order[mid]
    a, b = order[mid - 1], order[mid]
    return None if a is None or b is None else statistics.mean((a, b))


def _depleted_fraction(rows):
    pairs = [
        (e, d)
        for r in rows
        if "depleted_fraction" in r and "episodes" in r
        for e, d in zip(_as_list(r["episodes"]), _as_list(r["depleted_fraction"]), strict=True)
    ]
    episodes = sum(e for e, _ in pairs)
    return sum(e * d for e, d in pairs) / episodes if episodes else None


def _as_list(value):
    return value if isinstance(value, list) else [value]


def _mean_rate(rows):
    rates = [r["env_steps_per_second"] for r in rows[1:]]  # the first chunk includes compile
    return statistics.mean(rates) if rates else None


def main(argv=None) -> int:
    """Fill a result file's ``solve`` section from a run's metrics (e.g. a run cut short)."""
    p = argparse.ArgumentParser(description=main.__doc__)
    p.add_argument("--metrics", required=True, help="the run's metrics.jsonl")
    p.add_argument("--into", required=True, help="result JSON whose 'solve' section to set")
    p.add_argument("--command", required=True, help="the nebjax train command that was run")
    p.add_argument("--seeds", type=int, required=True)
    p.add_argument("--num_envs", type=int, required=True)
    p.add_argument("--eval_every", type=int, required=True)
    p.add_argument("--eval_episodes", type=int, required=True)
    p.add_argument("--solve_rate", type=float, default=0.9)
    p.add_argument("--max_seconds", type=float, required=True)
    p.add_argument("--note", default="", help="what happened to the run, in a sentence")
    args = p.parse_args(argv)
    rows = [json.loads(x) for x in open(args.metrics)]
    section = {
        "command": args.command,
        "seeds": args.seeds,
        "max_seconds": args.max_seconds,
        "metrics": args.metrics,
        "note": args.note,
        **summarize(
            rows, args.seeds, args.solve_rate, args.num_envs, args.eval_every, args.eval_episodes
        ),
    }
    result = json.load(open(args.into))
    result["solve"] = section
    result["summary"] = summarize_result(result)
    write_json(args.into, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())

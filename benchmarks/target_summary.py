"""The time-to-solve protocol's runs (``benchmarks/gpu_fast.sh OUT target``) as one summary.

``python -m benchmarks.target_summary OUT --card "NVIDIA H200" --out FILE.json`` reads each
``target-seedN.jsonl`` (the run's metrics) and ``target-seedN-startup.json`` (where its
start-up went) in OUT and writes, per seed, the time to the success rule from the command's
start, the env steps it took and the first row's time, with the median, the largest and a
95% t-interval of the mean over the seeds. ``--printed SEED=SECONDS`` adds a seed whose
metrics did not come back, from the time the command printed (marked as such).
``--seeds_run RUN_DIR`` summarises one ``nebjax train --seeds N`` run instead, and ``--learn
METRICS.jsonl --seeds N [--sweep FIELD=V1,V2,...]`` one run of part ``learn``: each run's env
steps to the first evaluation at or above ``--solve_rate``, grouped by swept value (runs are
value-major, ``seeds`` per value).
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import re

import numpy as np
from scipy import stats


def run_record(metrics_path: str) -> dict:
    """One run: seconds and env steps to the success rule (None if not solved), first row."""
    rows = [json.loads(line) for line in open(metrics_path)]
    solved = next((r for r in rows if "solved_wall_time" in r), None)
    rec = {
        "first_row_s": round(rows[0]["wall_time"], 2),
        "time_to_solve_s": round(solved["solved_wall_time"][0], 2) if solved else None,
        "steps_to_solve": solved["step"] if solved else None,
        "last_step": rows[-1]["step"],
        # seconds per logged row of ``steps_per_row`` env steps, training only (no evaluation)
        "row_seconds_median": round(float(np.median([r["chunk_seconds"] for r in rows[1:]])), 3),
        "steps_per_row": rows[0]["step"],
        # each evaluation's seconds after its row, a wait for the evaluation's compile included
        "eval_seconds": [
            round(r["eval_wall_time"] - r["wall_time"], 2) for r in rows if "eval_wall_time" in r
        ],
    }
    startup = metrics_path.replace(".jsonl", "-startup.json")
    if os.path.exists(startup):
        rec["startup"] = json.load(open(startup))
    return rec


def interval(values) -> list[float]:
    """The 95% t-interval of the mean (the value itself for one)."""
    x = np.asarray(values, float)
    if len(x) < 2:
        return [float(x.mean())] * 2
    half = stats.t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / np.sqrt(len(x))
    return [round(float(x.mean() - half), 2), round(float(x.mean() + half), 2)]


def summarise(folder: str, card: str, printed: dict[int, float], flags: str = "") -> dict:
    runs = {}
    for path in sorted(glob.glob(os.path.join(folder, "target-seed*.jsonl"))):
        seed = int(re.search(r"target-seed(\d+)\.jsonl$", path).group(1))
        runs[seed] = run_record(path)
    for seed, seconds in printed.items():
        if seed not in runs:
            runs[seed] = {"time_to_solve_s": seconds, "source": "printed line"}
            startup = os.path.join(folder, f"target-seed{seed}-startup.json")
            if os.path.exists(startup):
                runs[seed]["startup"] = json.load(open(startup))
    times = [r["time_to_solve_s"] for r in runs.values()]
    solved = [t for t in times if t is not None]
    return {
        "card": card,
        "protocol": "nebjax train --env reacher2d --seed N, one seed at a time, empty "
        "compilation cache; seconds from the process's start to the evaluation that passes "
        "the success rule",
        "flags": flags,
        "seeds": sorted(runs),
        "solved": f"{len(solved)} of {len(times)}",
        "median_s": float(np.median(solved)) if len(solved) == len(times) else None,
        "max_s": max(solved) if len(solved) == len(times) else None,
        "mean_95ci_s": interval(solved) if solved else None,
        "runs": {str(k): v for k, v in sorted(runs.items())},
    }


def seeds_summary(run_dir: str, card: str, flags: str) -> dict:
    """One ``nebjax train --seeds N`` run (its folder): each run's time to the rule from the
    command's start, when the last of them passed it, and where its start-up went."""
    rows = [json.loads(line) for line in open(os.path.join(run_dir, "metrics.jsonl"))]
    last = rows[-1]
    times = next((r["solved_wall_time"] for r in reversed(rows) if "solved_wall_time" in r), [])
    evals = [r for r in rows if "eval/success_rate" in r]
    solved = [t for t in times if t is not None]
    rec = {
        "card": card,
        "command": f"nebjax train {flags} (empty compilation cache)",
        "time_to_solve_s": [None if t is None else round(t, 2) for t in times],
        "solved": f"{len(solved)} of {len(evals[-1]['eval/success_rate']) if evals else 0}",
        "all_solved_at_s": max(solved) if solved and len(solved) == len(times) else None,
        "stopped_by": last.get("stopped_by"),
        "stopped_at_step": last["step"],
        "last_eval_success": evals[-1]["eval/success_rate"] if evals else None,
        "first_row_s": round(rows[0]["wall_time"], 2),
        "row_seconds_median": round(float(np.median([r["chunk_seconds"] for r in rows[1:]])), 3),
        "eval_seconds_median": round(
            float(np.median([r["eval_wall_time"] - r["wall_time"] for r in evals])), 3
        )
        if evals
        else None,
    }
    startup = os.path.join(run_dir, "startup.json")
    if os.path.exists(startup):
        rec["startup"] = json.load(open(startup))
    return rec


def learn_summary(
    metrics_path: str, seeds: int, sweep: str = "", solve_rate: float = 0.9, card: str = ""
) -> dict:
    """One ``learn`` run's env steps to the rule per run, grouped by swept value."""
    rows = [json.loads(line) for line in open(metrics_path)]
    evals = [r for r in rows if "eval/success_rate" in r]
    if not evals:
        raise ValueError(f"{metrics_path}: no evaluation rows")
    n = len(evals[0]["eval/success_rate"])
    field, _, values = sweep.partition("=")
    values = [float(v) for v in values.split(",")] if sweep else [None]
    if n != seeds * len(values):
        raise ValueError(f"{metrics_path}: {n} runs, not {seeds} seeds x {len(values)} values")
    steps = [
        next((r["step"] for r in evals if r["eval/success_rate"][i] >= solve_rate), None)
        for i in range(n)
    ]
    groups = []
    for j, value in enumerate(values):
        mine = steps[j * seeds : (j + 1) * seeds]
        done = [s for s in mine if s is not None]
        groups.append(
            {
                "value": value,
                "steps_to_solve": mine,
                "solved": f"{len(done)} of {seeds}",
                "mean_steps_solved": float(np.mean(done)) if done else None,
                # Over the runs that solved (all of them, where "solved" says so).
                "median_steps_solved": float(np.median(done)) if done else None,
                "mean_95ci_steps_solved": interval(done) if done else None,
            }
        )
    return {
        "card": card,
        "metrics": os.path.basename(metrics_path),
        "sweep_field": field or None,
        "solve_rate": solve_rate,
        "eval_steps": [r["step"] for r in evals],
        "last_step": rows[-1]["step"],
        "row_seconds_median": round(float(np.median([r["chunk_seconds"] for r in rows[1:]])), 3),
        "groups": groups,
    }


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("folder", nargs="?")
    p.add_argument(
        "--seeds_run", default="", help="a --seeds N run's folder, summarised instead of FOLDER"
    )
    p.add_argument("--learn", nargs="*", default=[], help="part learn's METRICS.jsonl files")
    p.add_argument("--sweep", nargs="*", default=[], help="each --learn file's sweep, or -")
    p.add_argument("--seeds", type=int, default=1, help="--learn: seeds per swept value")
    p.add_argument("--solve_rate", type=float, default=0.9)
    p.add_argument("--card", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--printed", nargs="*", default=[], help="SEED=SECONDS")
    p.add_argument("--flags", default="", help="the flags every run added to the protocol's")
    args = p.parse_args(argv)
    if args.learn:
        sweeps = args.sweep or ["-"] * len(args.learn)
        if len(sweeps) != len(args.learn):
            p.error("--sweep needs one value (or -) per --learn file")
        result = [
            learn_summary(m, args.seeds, "" if s == "-" else s, args.solve_rate, args.card)
            for m, s in zip(args.learn, sweeps, strict=True)
        ]
        for r in result:
            print(r["metrics"], [(g["value"], g["steps_to_solve"]) for g in r["groups"]])
        with open(args.out, "w") as f:
            json.dump(result, f, indent=1)
        return
    if args.seeds_run:
        result = seeds_summary(args.seeds_run, args.card, args.flags)
        print(json.dumps({k: v for k, v in result.items() if k != "startup"}))
        with open(args.out, "w") as f:
            json.dump(result, f, indent=1)
        return
    if not args.folder:
        p.error("FOLDER or --seeds_run is needed")
    printed = {int(k): float(v) for k, v in (x.split("=") for x in args.printed)}
    result = summarise(args.folder, args.card, printed, args.flags)
    print(json.dumps({k: v for k, v in result.items() if k != "runs"}))
    with open(args.out, "w") as f:
        json.dump(result, f, indent=1)


if __name__ == "__main__":
    main()

"""What each ``nebjax reproduce`` training would take to finish, from a short sitting's rows.

``python -m benchmarks.reproduce_timing WORK --card "NVIDIA H200" --out FILE.json`` reads the
trainings in a reproduce work folder (``WORK/ITEM/metrics.jsonl``, and Fig. 6.2's
``WORK/fig6.2/parts/SETTING/progress/SETTING/progress.json``) after a sitting stopped by
``--max_seconds``, and writes per item: the env steps done and asked for, the first row's
time from a cold start, the median seconds per row once compiled, the evaluations' seconds,
and a projection of the whole training's seconds from a cold start::

    first row + (rows left after the first) x median row + evaluations x median evaluation

The number of evaluations is projected at the rate the sitting ran them. Fig. 6.2's settings
train side by side, one process each: its projection is the slowest setting's. A training's
total steps come from its ``config.json`` (``--total ITEM=STEPS`` where the folder has none).
This times the trainings only, not the measurements made after them (Figs. 4.8-4.9's
evaluations, Table 5.2's soft limits).
"""

from __future__ import annotations

import argparse
import glob
import json
import os

import numpy as np

from benchmarks.common import write_json


def _rows(path: str) -> list[dict]:
    rows = [json.loads(line) for line in open(path)]
    out, seen = [], set()
    for r in rows:  # a resumed run may log its checkpoint's row again
        if r["step"] not in seen:
            seen.add(r["step"])
            out.append(r)
    return out


def training_timing(rows: list[dict], total_steps: int) -> dict:
    """One vmapped training's rows (``metrics.jsonl``) as done so far and projected."""
    if not rows:
        raise ValueError("no rows")
    per_row = rows[0]["step"]
    # A row's chunk_seconds include a compile where it is a sitting's first: the first row of
    # the run, and the first after a resume (its wall time jumps by more than its chunk).
    steady = [r["chunk_seconds"] for r in rows[1:]]
    evals = [r["eval_wall_time"] - r["wall_time"] for r in rows if "eval_wall_time" in r]
    row_s = float(np.median(steady)) if steady else None
    eval_s = float(np.median(evals)) if evals else 0.0
    done = rows[-1]["step"]
    rows_total = int(np.ceil(total_steps / per_row))
    evals_total = len(evals) * total_steps / done if evals else 0.0
    projected = None
    if row_s is not None:
        projected = rows[0]["wall_time"] + (rows_total - 1) * row_s + evals_total * eval_s
    return {
        "steps_done": done,
        "total_steps": total_steps,
        "steps_per_row": per_row,
        "first_row_s": round(rows[0]["wall_time"], 2),
        "row_seconds_median": None if row_s is None else round(row_s, 3),
        "evaluations_seen": len(evals),
        "evaluation_seconds_median": round(eval_s, 3),
        "projected_training_s": None if projected is None else round(projected, 1),
    }


def progress_timing(progress: dict) -> dict:
    """One Fig. 6.2 setting's ``progress.json`` (its chunks' steps and wall times)."""
    log = progress["log"]
    total = int(progress["config"]["total_steps"])
    per_chunk = log[0]["step"]
    gaps = np.diff([r["wall_time"] for r in log])
    chunk_s = float(np.median(gaps[1:] if gaps.size > 1 else gaps)) if gaps.size else None
    chunks_total = int(np.ceil(total / per_chunk))
    projected = None
    if chunk_s is not None:
        projected = log[0]["wall_time"] + (chunks_total - 1) * chunk_s
    return {
        "steps_done": log[-1]["step"],
        "total_steps": total,
        "steps_per_chunk": per_chunk,
        "first_chunk_s": round(log[0]["wall_time"], 2),
        "chunk_seconds_median": None if chunk_s is None else round(chunk_s, 3),
        "projected_training_s": None if projected is None else round(projected, 1),
        "seeds": progress["config"].get("seeds"),
    }


def summarise(work: str, totals: dict[str, int]) -> dict:
    """Every training found in ``work``, by item."""
    items: dict[str, dict] = {}
    for path in sorted(glob.glob(os.path.join(work, "*", "metrics.jsonl"))):
        item = os.path.basename(os.path.dirname(path))
        config = os.path.join(os.path.dirname(path), "config.json")
        train = json.load(open(config))["train"] if os.path.exists(config) else None
        if item not in totals and train is None:
            raise SystemExit(f"{item}: no config.json beside its metrics; give --total {item}=N")
        total = totals[item] if item in totals else int(train["total_steps"])
        rows = _rows(path)
        if not rows:  # stopped before its first row: nothing to project from
            items[item] = {"steps_done": 0, "total_steps": total, "projected_training_s": None}
            continue
        rec = training_timing(rows, total)
        if train is not None:
            rec["seeds"], rec["sweep"] = train.get("seeds"), train.get("sweep") or None
        items[item] = rec
    pattern = os.path.join(work, "fig6.2", "parts", "*", "progress", "*", "progress.json")
    parts = sorted(glob.glob(pattern))
    if parts:
        settings = {p.split(os.sep)[-2]: progress_timing(json.load(open(p))) for p in parts}
        slowest = [s["projected_training_s"] for s in settings.values()]
        items["fig6.2"] = {
            "settings": settings,
            "projected_training_s": None if None in slowest else max(slowest),
        }
    known = [r["projected_training_s"] for r in items.values()]
    return {
        "items": items,
        "projected_trainings_total_s": None if None in known else round(sum(known), 1),
    }


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("work", help="a reproduce work folder (nebjax reproduce --work)")
    p.add_argument("--card", required=True, help="the device the sitting ran on")
    p.add_argument("--total", action="append", default=[], metavar="ITEM=STEPS")
    p.add_argument("--note", default="", help="what the sitting was (its command)")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    totals = {}
    for t in args.total:
        item, _, steps = t.partition("=")
        if not steps.isdigit():
            p.error(f"--total {t!r}: ITEM=STEPS, STEPS a whole number")
        totals[item] = int(steps)
    rec = {"card": args.card, "note": args.note, **summarise(args.work, totals)}
    write_json(args.out, rec)
    for item, r in rec["items"].items():
        print(f"{item}: {r['projected_training_s']} s projected")
    print(f"trainings: {rec['projected_trainings_total_s']} s projected")


if __name__ == "__main__":
    main()

"""The whole benchmark suite in one command: env throughput, training, time-to-solve, peers.

``python -m benchmarks.suite --profile gpu --out DIR`` (or ``nebjax bench ...``) writes
``DIR/<device>.json`` (e.g. ``h100.json``, ``cpu-2core.json``) after every measurement, so a
run cut short keeps what it measured, then ``DIR/<device>-throughput.png``. Profiles:

- ``gpu``: 1 to 65536 envs and four training settings (programs compiled 8 at a time), peers
  that are installed, and time-to-solve of 3 vmapped seeds (capped at ``--solve_seconds``).
  Time-to-solve trains first, alone on the device, while the host compiles the other
  programs; with ``--no_overlap`` it runs last, within what is left of ``--budget_seconds``.
- ``cpu``: 1 to 4096 envs, three training settings, peers; time-to-solve is not run, the file
  records an estimate from the measured training rate instead.
- ``smoke``: tiny sizes, every section's code path in about a minute (the tests run it).

Compile times are only meaningful without a warm persistent compilation cache; the file
records whether one was configured.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import time
from concurrent.futures import ThreadPoolExecutor

from benchmarks import peers, solve, throughput, training
from benchmarks.common import SECTIONS, device_info, summarize_result, versions, write_json
from benchmarks.training import Setting

PROFILES = {
    "gpu": {
        "num_envs": [1, 64, 1024, 4096, 16384, 65536],
        # Runs of about 0.2-0.9 s on an H100: twice these steps gave runs of 1.2-1.8 s whose
        # 3 repeats agreed within 1% at >= 64 envs, and 143 s of timing for 30 programs.
        "steps": {1: 25, 64: 50, 1024: 50, 4096: 50, 16384: 50, 65536: 25},
        "repeats": 3,
        "compile_workers": 8,
        "variants": throughput.VARIANTS,
        "training": [
            Setting(1024, 16, 512),
            Setting(4096, 16, 512),
            Setting(16384, 4, 1024),
            Setting(64, 64, 256),
        ],
        "training_iterations": 50,
        # Started first; the other sections compile on the host while it trains (see main).
        "solve": {"seeds": 3, "max_seconds": 330.0, "overlap": True},
        "peers": {"mujoco_c": 20_000, "gymnasium": 20_000, "sb3_ddpg": 2_000},
    },
    "cpu": {
        "num_envs": [1, 64, 1024, 4096],
        "steps": {1: 200, 64: 100, 1024: 20, 4096: 10},
        "repeats": 3,
        "variants": throughput.VARIANTS,
        "training": [Setting(1024, 16, 512), Setting(256, 4, 256), Setting(64, 64, 256)],
        "training_iterations": 4,
        "solve": None,
        "peers": {"mujoco_c": 20_000, "gymnasium": 20_000, "sb3_ddpg": 2_000},
    },
    "smoke": {
        "num_envs": [2],
        "steps": 3,
        "repeats": 1,
        "compile_workers": 2,
        "variants": ("engine", "neb_augmented", "neb_training"),
        "training": [Setting(4, 2, 8)],
        "training_iterations": 2,
        "buffer": 1_024,
        "solve": None,
        "peers": {"mujoco_c": 20, "gymnasium": 20, "sb3_ddpg": 0},
    },
}
# Env steps after which the recipe's single-seed H100 run first evaluated above 90% success
# (benchmarks/results/reacher2d-train-h100/metrics.jsonl, eval every 4.1M steps); seeds vary
# (benchmarks/results/h100.json: 6.1M to over 9.6M). Used only for the CPU estimate.
RECIPE_STEPS_TO_SOLVE = 8_192_000


def start_solve(out: str, env: str, solve_prof: dict, cap: float, slug: str) -> dict:
    """Launch the profile's time-to-solve run (:func:`benchmarks.solve.start`); its logs go to
    ``out/<slug>-solve-<env>``, next to ``<slug>.json``."""
    return solve.start(
        out,
        env,
        seeds=solve_prof["seeds"],
        eval_every=solve_prof.get("eval_every", 1_024_000),
        max_seconds=cap,
        extra=tuple(solve_prof.get("extra", ())),
        prefix=f"{slug}-",
    )


def cpu_solve_estimate(result: dict, profile: str) -> dict:
    """The ``solve`` section of a profile that does not run it: an estimate from the
    recipe-setting training rate measured in this run."""
    rate = next(
        (
            r["env_steps_per_second"]
            for r in result.get("training", [])
            if (r["num_envs"], r["updates_per_step"], r["batch_size"]) == (1024, 16, 512)
            and "env_steps_per_second" in r
        ),
        None,
    )
    return {
        "skipped": f"not run in the {profile!r} profile",
        "estimated_hours_per_seed": RECIPE_STEPS_TO_SOLVE / rate / 3600 if rate else None,
        "estimate_from": f"{RECIPE_STEPS_TO_SOLVE} env steps at the measured "
        "recipe-setting training rate (1024 envs, 16 x 512)",
    }


def keep_previous(path: str) -> str:
    """Move an earlier result file aside, to ``previous/<name>-<its start>.json`` beside it,
    so that a new run of the suite does not erase it; returns where it went."""
    try:
        with open(path) as f:
            started = json.load(f).get("started") or ""
    except (OSError, ValueError):
        started = ""
    stamp = started[:16].replace(":", "-") or time.strftime(
        "%Y-%m-%dT%H-%M", time.gmtime(os.path.getmtime(path))
    )
    folder = os.path.join(os.path.dirname(path), "previous")
    os.makedirs(folder, exist_ok=True)
    name = os.path.splitext(os.path.basename(path))[0]
    target, i = os.path.join(folder, f"{name}-{stamp}.json"), 1
    while os.path.exists(target):
        target, i = os.path.join(folder, f"{name}-{stamp}-{i}.json"), i + 1
    os.replace(path, target)
    return target


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="nebjax bench", description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True, help="folder for <device>.json and the plot")
    p.add_argument("--profile", choices=sorted(PROFILES), default="cpu")
    p.add_argument("--env", default="reacher2d")
    p.add_argument(
        "--sections",
        default=",".join(SECTIONS),
        help=f"comma-separated subset of {','.join(SECTIONS)}",
    )
    p.add_argument(
        "--budget_seconds",
        type=float,
        default=530.0,
        help="time-to-solve gets what is left of this after the other sections",
    )
    p.add_argument("--solve_seconds", type=float, default=None, help="cap of the time-to-solve run")
    p.add_argument(
        "--no_overlap",
        action="store_true",
        help="run time-to-solve after the other sections instead of during their compilation",
    )
    p.add_argument(
        "--update",
        action="store_true",
        help="start from DIR/<device>.json and replace only the sections run now",
    )
    return p


def _check(p: argparse.ArgumentParser, args: argparse.Namespace) -> list[str]:
    """The sections to run; ``p.error`` (before JAX starts) on any bad flag."""
    sections = args.sections.split(",")
    if bad := [s for s in sections if s not in SECTIONS]:
        p.error(f"--sections: unknown {bad}; known: {list(SECTIONS)}")
    if os.path.exists(args.out) and not os.path.isdir(args.out):
        p.error(f"--out {args.out} is a file, not a folder")
    if not args.budget_seconds > 0:
        p.error(f"--budget_seconds must be > 0, got {args.budget_seconds}")
    if args.solve_seconds is not None and not args.solve_seconds > 0:
        p.error(f"--solve_seconds must be > 0, got {args.solve_seconds}")
    return sections


class _Report:
    """``<device>.json``: written after every section, so a cut-short run keeps what it
    measured; ``--update`` starts from the earlier file."""

    def __init__(self, p, args, sections, argv, t_start):
        import jax

        self.t_start = t_start
        self.info = info = device_info()
        if args.profile == "gpu" and info["platform"] == "cpu":
            p.error("--profile gpu: no accelerator is visible to JAX here; use --profile cpu")
        self.path = path = os.path.join(args.out, f"{info['slug']}.json")
        previous = {}
        if not args.update and os.path.exists(path):
            print(f"the earlier {path} is kept as {keep_previous(path)}", flush=True)
        if args.update and os.path.exists(path):
            previous = json.load(open(path))
            if "command" in previous:  # a file from before per-command records
                previous["commands"] = [{"command": previous.pop("command"), "sections": "all"}]
            if previous.get("profile") != args.profile:
                p.error(
                    f"--update: {path} is profile {previous.get('profile')!r}, not {args.profile!r}"
                )
        command = "python -m benchmarks.suite " + " ".join(
            argv if argv is not None else sys.argv[1:]
        )
        self.result = {
            **previous,
            **info,
            "profile": args.profile,
            "env": args.env,
            "versions": versions(),
            "commands": [*previous.get("commands", []), {"command": command, "sections": sections}],
            "compilation_cache": jax.config.jax_compilation_cache_dir,
            "xla_python_client_preallocate": os.environ["XLA_PYTHON_CLIENT_PREALLOCATE"],
            "started": previous.get("started")
            or time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t_start)),
        }
        self.t_prev = previous.get("elapsed_seconds", 0.0)  # --update: the earlier commands'
        self.result["section_seconds"] = dict(previous.get("section_seconds", {}))
        self.save()

    def save(self, key=None, value=None):
        if key:
            self.result[key] = value
        self.result["summary"] = summarize_result(self.result)
        self.result["elapsed_seconds"] = self.t_prev + time.time() - self.t_start
        write_json(self.path, self.result)

    @contextlib.contextmanager
    def timed(self, name):  # wall-clock of one section, compile included, kept in the file
        t0 = time.time()
        yield
        self.result["section_seconds"][name] = time.time() - t0
        self.save()


def _compile_ahead(args, prof: dict, sections: list[str], workers: int) -> dict:
    """The training and throughput sections' programs, compiled before any is timed. One pool
    for both, so the throughput programs are traced while the training programs (traced
    first: they take longest to compile) compile."""
    plans = {}
    with ThreadPoolExecutor(workers) as pool:
        if "training" in sections:
            plans["training"] = training.build(
                args.env,
                prof["training"],
                prof["training_iterations"],
                prof.get("buffer", 1_000_000),
                workers,
                pool,
            )
        if "throughput" in sections:
            plans["throughput"] = throughput.build(
                args.env, prof["num_envs"], prof["steps"], tuple(prof["variants"]), workers, pool
            )
    return plans


def _solve_after(args, prof: dict, report: _Report) -> None:
    """The time-to-solve section on its own, with what is left of ``--budget_seconds``."""
    if prof["solve"] is None:
        report.save("solve", cpu_solve_estimate(report.result, args.profile))
        return
    left = args.budget_seconds - (time.time() - report.t_start)
    cap = min(args.solve_seconds or prof["solve"]["max_seconds"], left - 20)
    if cap < 60:
        report.save("solve", {"skipped": f"only {left:.0f} s of --budget_seconds left"})
        return
    print(f"time-to-solve: {prof['solve']['seeds']} seeds, cap {cap:.0f} s", flush=True)
    running = start_solve(args.out, args.env, prof["solve"], cap, report.info["slug"])
    report.save("solve", solve.finish(running))
    print(f"time-to-solve: {report.result['solve'].get('per_seed')}", flush=True)


def main(argv=None) -> int:
    p = _parser()
    args = p.parse_args(argv)
    sections = _check(p, args)
    t_start = time.time()
    # Grow device memory on demand: the time-to-solve subprocess needs its share of the device.
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    import envs

    try:
        envs.spec(args.env)
    except ValueError as e:
        p.error(f"--env: {e}")
    prof = PROFILES[args.profile]
    report = _Report(p, args, sections, argv, t_start)
    workers = prof.get("compile_workers", 1)
    solve_prof = prof["solve"] if "solve" in sections else None
    overlap = bool(
        solve_prof
        and solve_prof.get("overlap")
        and not args.no_overlap
        and workers > 1
        and {"throughput", "training"} & set(sections)
    )
    running = None
    if overlap:
        # No other measurement uses the GPU while the time-to-solve run trains; meanwhile the
        # host traces and compiles the other sections' programs (CPU work, apart from XLA's
        # short autotuning runs), which are timed after it ends.
        cap = args.solve_seconds or solve_prof["max_seconds"]
        print(f"time-to-solve: {solve_prof['seeds']} seeds, cap {cap:.0f} s", flush=True)
        running = start_solve(args.out, args.env, solve_prof, cap, report.info["slug"])
        first = solve.wait_first_chunk(running)  # its own compile runs with the host idle
        print(f"time-to-solve: first chunk after {first:.0f} s; compiling the rest", flush=True)
    try:
        with report.timed("compile_ahead" if workers > 1 else "build"):
            plans = _compile_ahead(args, prof, sections, workers)
        if workers > 1:
            print("compiled every program ahead of timing", flush=True)
    except BaseException:
        if running:  # do not leave the training subprocess behind
            running["proc"].kill()
        raise
    if running:
        solved = solve.finish(running)
        solved["overlapped_with"] = (
            "tracing and compiling the throughput and training programs on the host CPU, "
            "after this run's first chunk (XLA's compile-time autotuning may run short "
            "kernels on the device; no other measurement ran)"
        )
        report.result["section_seconds"]["solve"] = solved["command_wall_seconds"]
        report.save("solve", solved)
        print(f"time-to-solve: {solved.get('per_seed')}", flush=True)
    _timed_sections(args, prof, sections, plans, report)
    if "solve" in sections and not overlap:
        with report.timed("solve"):
            _solve_after(args, prof, report)
    report.save()
    if report.result.get("throughput"):
        from benchmarks.plot import throughput_plot

        throughput_plot(
            report.result, os.path.join(args.out, f"{report.info['slug']}-throughput.png")
        )
    print(f"wrote {report.path} ({time.time() - t_start:.0f} s)", flush=True)
    return 0


def _timed_sections(args, prof, sections, plans, report: _Report) -> None:
    """Throughput, training and the peers, each timed after everything has compiled."""
    if "throughput" in sections:
        with report.timed("throughput"):
            throughput.time_built(
                plans.pop("throughput"),
                prof["repeats"],
                lambda rows: report.save("throughput", rows),
            )
    if "training" in sections:
        with report.timed("training"):
            training.time_built(
                plans.pop("training"),
                prof["repeats"],
                report.result.get("throughput", []),
                lambda rows: report.save("training", rows),
            )
    if "peers" in sections:
        with report.timed("peers"):
            peers.run_section(args.env, prof["peers"], lambda out: report.save("peers", dict(out)))


if __name__ == "__main__":
    sys.exit(main())

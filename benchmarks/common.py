"""What every benchmark records: the device, versions, timing helpers and atomic JSON writes."""

from __future__ import annotations

import importlib.metadata as md
import json
import os
import platform
import statistics
import time
from collections.abc import Callable

# The suite's sections, in the order a full run records them.
SECTIONS = ("throughput", "training", "solve", "peers")

PACKAGES = (
    "jax",
    "jaxlib",
    "mujoco",
    "mujoco-mjx",
    "brax",
    "flax",
    "optax",
    "gymnasium",
    "stable-baselines3",
    "torch",
)


def versions() -> dict[str, str | None]:
    out = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = None
    return out


def cpu_name() -> str:
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def device_info() -> dict:
    """The first JAX device, named the way result files are (``h100``, ``cpu-2core``)."""
    import jax

    d = jax.devices()[0]
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    if d.platform == "cpu":
        name, slug = f"CPU: {cpu_name()} ({cores} cores)", f"cpu-{cores}core"
    else:
        name = d.device_kind
        slug = next(
            (k.lower() for k in ("H100", "H200", "A100", "B200", "L4", "T4") if k in name),
            name.lower().replace(" ", "-"),
        )
    return {
        "device": name,
        "slug": slug,
        "platform": d.platform,
        "device_count": jax.device_count(),
        "host_cpu": f"{cpu_name()} ({cores} cores)",
    }


def median_time(fn: Callable[[], object], repeats: int) -> tuple[float, list[float]]:
    """Median wall-clock of ``repeats`` calls of ``fn`` (which must block until done)."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times


def compile_concurrently(lowerers: dict, workers: int = 1, pool=None) -> dict:
    """``{key: lower}`` -> ``{key: result}``; ``result()`` gives ``(value, compiled or the
    exception, lower_s, compile_s)``.

    Each ``lower()`` returns ``(value, lowered)``. The calls run here, one after the other
    (tracing holds the GIL), and each program's compile starts in a thread pool as soon as it is
    traced (XLA compiles without the GIL), so tracing the next program overlaps compiling the
    earlier ones. Without ``pool`` the pool is this call's own, of ``workers`` threads, and every
    compile has finished when it returns. With ``pool`` (an executor several callers share, so
    that one caller's programs are traced while another's compile) it returns once everything
    is traced; ``result()`` waits for that program, and leaving the pool's ``with`` block waits
    for all. ``compile_s`` is a program's own compile call under that concurrency; an exception
    (e.g. out of memory) is returned in place of its program.
    """
    if pool is None:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(workers) as own:  # leaving it waits for every compile
            return compile_concurrently(lowerers, workers, own)

    def compile_one(lowered):
        t0 = time.perf_counter()
        try:
            program = lowered.compile()
        except Exception as e:  # the caller records it per program
            program = e
        return program, time.perf_counter() - t0

    pending = {}
    for key, lower in lowerers.items():
        t0 = time.perf_counter()
        try:
            value, lowered = lower()
        except Exception as e:
            pending[key] = _done(None, e, time.perf_counter() - t0, 0.0)
            continue
        lower_s = time.perf_counter() - t0
        future = pool.submit(compile_one, lowered)
        del lowered
        pending[key] = _compiled(value, lower_s, future)
    return pending


def _done(*result):
    return lambda: result


def _compiled(value, lower_s, future):
    def result():
        program, compile_s = future.result()
        return value, program, lower_s, compile_s

    return result


def program_bytes(compiled) -> int | None:
    """Device memory one compiled program needs: arguments, outputs and temporaries."""
    try:
        m = compiled.memory_analysis()
        return int(
            m.argument_size_in_bytes
            + m.output_size_in_bytes
            + m.temp_size_in_bytes
            - m.alias_size_in_bytes
        )
    except Exception:  # not every backend reports it
        return None


def peak_bytes() -> int | None:
    """The device's peak bytes in use so far in this process (None on CPU)."""
    import jax

    stats = jax.devices()[0].memory_stats() or {}
    return stats.get("peak_bytes_in_use")


def write_json(path: str, obj: dict) -> None:
    """Write ``obj`` atomically (a reader never sees half a file)."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path + ".tmp", "w") as f:
        json.dump(obj, f, indent=2)
    os.replace(path + ".tmp", path)


def append_row(path: str, row: dict) -> None:
    """Add ``row`` to the ``{"rows": [...]}`` file at ``path`` (created if absent), atomically."""
    rows = json.load(open(path))["rows"] if os.path.exists(path) else []
    write_json(path, {"rows": rows + [row]})


def summarize_result(result: dict) -> dict:
    """Overhead ratios against the target, and nebjax / peer ratios, from the measured rows."""
    out = {}
    rows = result.get("throughput", [])
    big = [r for r in rows if r["num_envs"] >= 4096 and "ratio_neb_over_task" in r]
    if big:
        worst = min(big, key=lambda r: r["ratio_neb_over_task"])
        worst_aug = min(big, key=lambda r: r.get("ratio_neb_augmented_over_task", 1.0))
        out["overhead_target"] = "neb / task >= 0.97 at >= 4096 envs"
        out["overhead_worst_neb_over_task"] = worst["ratio_neb_over_task"]
        out["overhead_worst_num_envs"] = worst["num_envs"]
        out["overhead_worst_neb_augmented_over_task"] = worst_aug.get(
            "ratio_neb_augmented_over_task"
        )
        out["overhead_target_met"] = worst["ratio_neb_over_task"] >= 0.97
    rates = [
        r["neb_augmented"]["env_steps_per_second"]
        for r in rows
        if "env_steps_per_second" in r.get("neb_augmented", {})
    ]
    p = result.get("peers", {})
    if rates:
        best = max(rates)
        out["neb_env_steps_per_second_best"] = best
        for name in ("mujoco_c", "gymnasium"):
            if "env_steps_per_second" in p.get(name, {}):
                out[f"neb_best_over_{name}"] = best / p[name]["env_steps_per_second"]
    train = [r for r in result.get("training", []) if "env_steps_per_second" in r]
    sb3 = p.get("sb3_ddpg", {})
    if train and "env_steps_per_second" in sb3:
        # Same ratio of gradient steps to env steps as SB3's (1:1), and the fastest setting.
        same = [r for r in train if r["updates_per_step"] == r["num_envs"]]
        if same:
            out["train_1to1_over_sb3_env_steps"] = (
                same[0]["env_steps_per_second"] / sb3["env_steps_per_second"]
            )
        fastest = max(train, key=lambda r: r["env_steps_per_second"])
        out["train_fastest_over_sb3_env_steps"] = (
            fastest["env_steps_per_second"] / sb3["env_steps_per_second"]
        )
        out["train_max_grad_steps_over_sb3"] = (
            max(r["grad_steps_per_second"] for r in train) / sb3["grad_steps_per_second"]
        )
    return out


def mean_interval(values) -> dict:
    """Mean and two-sided 95% Student-t interval of ``values`` (n, mean, low, high)."""
    import numpy as np
    from scipy import stats

    v = np.asarray([x for x in values if np.isfinite(x)], np.float64)
    if v.size == 0:
        return {"n": 0, "mean": None, "low": None, "high": None}
    mean = float(v.mean())
    if v.size == 1:
        return {"n": 1, "mean": mean, "low": None, "high": None}
    half = float(stats.t.ppf(0.975, v.size - 1) * v.std(ddof=1) / np.sqrt(v.size))
    return {"n": int(v.size), "mean": mean, "low": mean - half, "high": mean + half}


def welch_interval(a, b) -> dict:
    """Difference of means ``mean(a) - mean(b)`` with a 95% Welch t-interval."""
    import numpy as np
    from scipy import stats

    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    va, vb = a.var(ddof=1) / a.size, b.var(ddof=1) / b.size
    diff = float(a.mean() - b.mean())
    se = float(np.sqrt(va + vb))
    dof = (va + vb) ** 2 / (va**2 / (a.size - 1) + vb**2 / (b.size - 1)) if se > 0 else 1.0
    half = float(stats.t.ppf(0.975, dof) * se)
    return {"difference": diff, "low": diff - half, "high": diff + half, "dof": float(dof)}


def parse_only(parser, text: str, known, what: str = "settings") -> list[str]:
    """The comma-separated names of an ``--only`` flag (all of ``known`` when empty); an
    unknown name is a parser error naming the known ones."""
    names = [n for n in text.split(",") if n] or list(known)
    unknown = [n for n in names if n not in known]
    if unknown:
        parser.error(f"--only: unknown {what} {unknown}; known: {list(known)}")
    return names

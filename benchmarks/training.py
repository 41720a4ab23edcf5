"""Training throughput of the DDPG loop: env-steps/s and gradient-steps/s.

One measurement compiles the loop's jitted chunk (``iterations`` iterations: step all envs,
insert, ``updates_per_step`` gradient steps of ``batch_size``) with ``.lower().compile()``,
runs it once to warm up and times the median of ``repeats`` further chunks. The learner is the
env's CLI recipe with ``num_envs``, ``updates_per_step`` and ``batch_size`` replaced and no
warm-up (the gradient steps are computed in every iteration either way). Learning mode, NEB
env with observation and reward augmentation, as ``nebjax train`` runs it.
"""

from __future__ import annotations

import dataclasses
import functools
import time

import jax

from benchmarks.common import compile_concurrently, median_time, peak_bytes, program_bytes


@dataclasses.dataclass(frozen=True)
class Setting:
    num_envs: int
    updates_per_step: int
    batch_size: int

    @property
    def label(self) -> str:
        return f"{self.num_envs} envs, {self.updates_per_step} x {self.batch_size}"


def prepare(env: str, s: Setting, iterations: int, buffer: int = 1_000_000) -> dict:
    """Build one setting's run state and trace its jitted chunk (``lowered``)."""
    from train.ddpg import LearnerConfig
    from train.loop import TrainConfig, Trainer
    from train.recipes import recipe as env_recipe

    steps = s.num_envs * iterations
    tc = TrainConfig(
        env=env,
        num_envs=s.num_envs,
        total_steps=steps,
        log_every=steps,
        eval_every=0,
        checkpoint_every=0,
    )
    recipe = env_recipe(env)["learner"]
    recipe.update(
        updates_per_step=s.updates_per_step,
        batch_size=s.batch_size,
        warmup_steps=0,
        buffer_capacity=max(buffer // s.num_envs, 2) * s.num_envs,
    )
    trainer = Trainer(tc, LearnerConfig(**recipe))
    state = trainer.init_runs()
    t0 = time.perf_counter()
    lowered = jax.jit(trainer.chunk, donate_argnums=0).lower(state)
    return {
        "setting": s,
        "iterations": iterations,
        "state": state,
        "lowered": lowered,
        "lower_seconds": time.perf_counter() - t0,
        "buffer_capacity": recipe["buffer_capacity"],
    }


def time_chunks(job: dict, compiled, compile_s: float, repeats: int) -> dict:
    """Warm up once, then the median of ``repeats`` chunks of the compiled loop."""
    s, iterations = job["setting"], job["iterations"]
    holder = {"state": jax.block_until_ready(compiled(job.pop("state"))[0])}  # warm-up

    def one_chunk():
        holder["state"], stats = compiled(holder["state"])
        jax.block_until_ready((holder["state"], stats))

    run_s, all_s = median_time(one_chunk, repeats)
    steps = s.num_envs * iterations
    return {
        **dataclasses.asdict(s),
        "iterations": iterations,
        "compile_seconds": job["lower_seconds"] + compile_s,
        "lower_seconds": job["lower_seconds"],
        "run_seconds": run_s,
        "run_seconds_all": all_s,
        "env_steps_per_second": steps / run_s,
        "grad_steps_per_second": s.updates_per_step * iterations / run_s,
        "samples_per_second": s.updates_per_step * s.batch_size * iterations / run_s,
        "buffer_capacity": job["buffer_capacity"],
        "program_bytes": program_bytes(compiled),
        "peak_bytes_so_far": peak_bytes(),
    }


def measure(env: str, s: Setting, iterations: int, repeats: int = 3, buffer: int = 1_000_000):
    job = prepare(env, s, iterations, buffer)
    t0 = time.perf_counter()
    compiled = job["lowered"].compile()
    return time_chunks(job, compiled, time.perf_counter() - t0, repeats)


def build(env: str, settings, iterations, buffer: int, compile_workers: int = 1, pool=None) -> dict:
    """Each setting's run state and program, compiled ahead of timing when
    ``compile_workers > 1`` (compiled in a thread pool of that size, or in ``pool``, while the
    next one is traced: :func:`benchmarks.common.compile_concurrently`). ``iterations`` is an
    int or a function of the setting (to keep each chunk a few seconds)."""

    def n_iterations(s):
        return iterations(s) if callable(iterations) else iterations

    compiled = {}
    if compile_workers > 1:

        def lower(s):
            job = prepare(env, s, n_iterations(s), buffer)
            return job, job.pop("lowered")

        lowerers = {i: functools.partial(lower, s) for i, s in enumerate(settings)}
        compiled = compile_concurrently(lowerers, compile_workers, pool)
    return {
        "env": env,
        "settings": list(settings),
        "n_iterations": n_iterations,
        "buffer": buffer,
        "compile_workers": compile_workers,
        "compiled": compiled,
    }


def time_built(plan: dict, repeats: int, env_rows=(), on_row=None) -> list[dict]:
    """Time each setting of :func:`build`'s plan; add the ratio to the env-only throughput at
    the same num_envs (``env_rows``: the throughput section's rows)."""
    env_rate = {
        r["num_envs"]: r["neb_augmented"]["env_steps_per_second"]
        for r in env_rows
        if "env_steps_per_second" in r.get("neb_augmented", {})
    }
    env, compiled = plan["env"], plan["compiled"]
    rows = []
    for i, s in enumerate(plan["settings"]):
        try:
            if i in compiled:
                job, program, _, seconds = compiled.pop(i)()
                if isinstance(program, Exception):
                    raise program
                row = time_chunks(job, program, seconds, repeats)
                row["compile_workers"] = plan["compile_workers"]
                del job, program
            else:
                row = measure(env, s, plan["n_iterations"](s), repeats, plan["buffer"])
        except Exception as e:  # out of memory: record it and go on
            row = {**dataclasses.asdict(s), "error": f"{type(e).__name__}: {str(e)[:300]}"}
        if s.num_envs in env_rate and "env_steps_per_second" in row:
            row["ratio_to_env_throughput"] = row["env_steps_per_second"] / env_rate[s.num_envs]
        print(
            f"training {s.label}: {row.get('env_steps_per_second', float('nan')):.0f} env-steps/s,"
            f" {row.get('grad_steps_per_second', float('nan')):.0f} grad-steps/s "
            f"(compile {row.get('compile_seconds', float('nan')):.1f}s)",
            flush=True,
        )
        rows.append(row)
        if on_row:
            on_row(rows)
    return rows


def run_section(
    env: str,
    settings,
    iterations,
    repeats: int,
    buffer: int,
    env_rows=(),
    on_row=None,
    compile_workers: int = 1,
):
    """Measure each setting (:func:`build`, then :func:`time_built`)."""
    plan = build(env, settings, iterations, buffer, compile_workers)
    return time_built(plan, repeats, env_rows, on_row)

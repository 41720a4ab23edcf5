"""Training as a library call: :func:`config` builds a run's settings, :func:`run` trains.

::

    import train

    cfg = train.config("reacher2d", recipe="cpu", train={"total_steps": 20_000})
    result = train.run(cfg, out="runs/first")
    act = result.policy()            # observation -> action, jitted
    print(result.metrics[-1]["return"], result.stopped_by)

``config`` starts from the task's recipe (``"auto"``: the form for the device JAX will use)
and applies the given overrides (``train`` for :class:`train.loop.TrainConfig`, ``learner``
for :class:`train.ddpg.LearnerConfig`, ``tank`` for the task's :class:`nebjax.TankConfig`,
``task`` for its settings), checks everything before JAX compiles anything and raises
``ValueError`` naming what is wrong. ``run`` trains in this process and returns a
:class:`Result`. With ``out`` it writes what ``nebjax train --out`` writes (``config.json``,
metrics, TensorBoard, checkpoints, the best actor, ``startup.json``, plots) and
``resume=True`` continues the run there. ``callbacks`` are called on every logged row (and,
where they have them, on start and end): :class:`ProgressBar` is the command line's bar; a
plain function gets each row. The command line (:mod:`train.cli`) is a client of this module.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import json
import os
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from train.backend import default_compile_cache  # noqa: F401 (part of this module's API)
from train.ddpg import LearnerConfig
from train.loop import TrainConfig
from train.result import SolveTracker, read_rows


class ConfigError(ValueError):
    """A setting or a run folder that :func:`run` refuses before it trains."""


# What a run folder holds; a new run refuses a folder that has any of them.
RUN_OUTPUTS = (
    "config.json",
    "metrics.jsonl",
    "metrics.csv",
    "checkpoints",
    "best_actor.msgpack",
    "tb",
    "startup.json",
    "return.png",
    "tank.png",
    "eval.json",
    "eval_obstacles.json",
    "eval_rollout.png",
    "eval_obstacles_rollout.png",
)


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """One run's settings: the loop's, the learner's, the tank's overrides over the task's
    own, the task's settings, and the recipe form they started from (``config.json``)."""

    train: TrainConfig
    learner: LearnerConfig
    tank: dict = dataclasses.field(default_factory=dict)
    env: dict = dataclasses.field(default_factory=dict)
    recipe: str = "accelerator"
    notes: tuple[str, ...] = ()  # how the step intervals were fitted to the run

    def record(self) -> dict:
        """What ``config.json`` holds. Its ``physics`` group holds the written-out options
        (``envs.written_physics``) that the run's training and evaluation physics stood for
        when it was written, so that a preset whose meaning changes later still resumes and
        evaluates the run on the physics it was trained on (:func:`train.result.read_config`)."""
        out = {
            "train": dataclasses.asdict(self.train),
            "learner": dataclasses.asdict(self.learner),
            "tank": self.tank,
            "env": self.env,
            "recipe": self.recipe,
        }
        physics = recorded_physics(self.train.env, self.env, self.train.eval_physics)
        if physics:
            out["physics"] = physics
        return out


def recorded_physics(env_name: str, env: dict, eval_physics: str = "") -> dict:
    """``config.json``'s ``physics`` group: the written-out options of the training physics
    (``env``) and, where set, of the evaluation's (``eval``); empty for a task without the
    setting or whose presets are not nebjax's table (a task of one's own may keep its
    own)."""
    import envs

    try:
        physics = getattr(envs.task_config(env_name, **env), "physics", None)
        if physics is None:
            return {}
        out = {"env": envs.written_physics(env_name, physics)}
        if eval_physics:
            out["eval"] = envs.written_physics(env_name, eval_physics)
    except ValueError:
        return {}
    return out


def config(
    env: str = "reacher2d",
    recipe: str = "auto",
    *,
    train: dict | None = None,
    learner: dict | None = None,
    tank: dict | None = None,
    task: dict | None = None,
) -> RunConfig:
    """The run's settings: ``env``'s recipe in form ``recipe`` (``auto``, ``accelerator``,
    ``cpu``, ``thesis``) under the given overrides, with the step intervals fitted to the
    run as ``nebjax train`` fits them. A bad name or value raises ``ValueError``."""
    from train.flags import check_configs, resolve_settings
    from train.recipes import RECIPE_FORMS, default_recipe_device

    if recipe != "auto" and recipe not in RECIPE_FORMS:
        raise ValueError(f"recipe must be auto or one of {RECIPE_FORMS}, got {recipe!r}")
    form = default_recipe_device() if recipe == "auto" else recipe
    given = {"env": env, **(train or {})}
    t, lr, tk, e, notes = resolve_settings(given, learner or {}, tank or {}, task or {}, None, form)
    tc, lc = check_configs(t, lr, tk, e)
    return RunConfig(tc, lc, tk, e, form, tuple(notes))


@dataclasses.dataclass
class Result:
    """What :func:`run` returns: the settings, the run folder (None without ``out``), the
    final training state, every logged row, each run's time to the success rule (None where
    it did not reach it) and what stopped the run."""

    config: RunConfig
    run_dir: str | None
    state: Any
    metrics: list[dict]
    solved_wall_time: list
    stopped_by: str
    trainer: Any

    @property
    def params(self):
        """The actor's parameters (with a leading run axis where the run has several)."""
        return self.state.agent.actor

    def policy(self, run: int = 0) -> Callable:
        """Run ``run``'s deterministic policy: a jitted ``observation -> action`` (one
        observation or a batch)."""
        import jax

        params = self.params
        if self.config.train.runs > 1:
            params = jax.tree.map(lambda x: x[run], params)
        elif run != 0:
            raise ValueError(f"run must be 0 for a single run, got {run}")
        act = self.trainer.ddpg.act
        return jax.jit(lambda obs: act(params, obs))


class ProgressBar:
    """A tqdm bar over the run's env steps, with the latest return, maximum energy, speed
    and evaluation success."""

    def on_start(self, info: dict) -> None:
        from tqdm import tqdm

        tc = info["config"].train
        self.bar = tqdm(
            total=tc.total_steps,
            initial=info["start_step"],
            unit="step",
            unit_scale=True,
            dynamic_ncols=True,
            mininterval=1.0,
        )
        self.log_every = tc.log_every

    def __call__(self, row: dict) -> None:
        ret = float(np.mean(row["return"]))
        post = {
            "ret": f"{ret:.1f}",
            "maxE": f"{np.max(row['max_energy']):.2f}",
            "sps": f"{row['env_steps_per_second']:.3g}",
        }
        if "eval/success_rate" in row:
            post["eval"] = f"{np.mean(row['eval/success_rate']):.2f}"
        self.bar.set_postfix(post)
        self.bar.update(self.log_every)

    def on_end(self, result: Result) -> None:
        self.bar.close()


class MetricsFiles:
    """``metrics.jsonl`` (one JSON row per chunk, appended) and ``metrics.csv`` (rewritten
    whole); the rows are read once and kept here, not re-read for every row."""

    def __init__(self, run_dir: str):
        self.run_dir = run_dir
        self.rows = read_rows(run_dir) if os.path.exists(self._jsonl) else []

    @property
    def _jsonl(self) -> str:
        return os.path.join(self.run_dir, "metrics.jsonl")

    def cut_to(self, step: int) -> float:
        """Keep the rows up to ``step`` (a resumed run's checkpoint), so that the rows an
        interrupted sitting logged after it are not there twice; returns the last kept row's
        ``wall_time`` (0 where none is kept)."""
        if not os.path.exists(self._jsonl):
            return 0.0
        self.rows = [r for r in self.rows if r["step"] <= step]
        with open(self._jsonl + ".tmp", "w") as f:
            f.writelines(json.dumps(r) + "\n" for r in self.rows)
        os.replace(self._jsonl + ".tmp", self._jsonl)
        self._write_csv()
        return float(self.rows[-1]["wall_time"]) if self.rows else 0.0

    def __call__(self, row: dict) -> None:
        with open(self._jsonl, "a") as f:
            f.write(json.dumps(row) + "\n")
        self.rows.append(json.loads(json.dumps(row)))  # as read back: lists, floats
        self._write_csv()

    def _write_csv(self) -> None:
        keys = sorted({k for r in self.rows for k in r})
        tmp = os.path.join(self.run_dir, "metrics.csv.tmp")
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=keys)
            w.writeheader()
            for r in self.rows:
                w.writerow({k: r.get(k, "") for k in keys})
        os.replace(tmp, os.path.join(self.run_dir, "metrics.csv"))


def atomic_json(path: str, value) -> None:
    """Write ``value`` as JSON to ``path`` through a temporary file (never half written)."""
    with open(path + ".tmp", "w") as f:
        json.dump(value, f, indent=2, default=str)
    os.replace(path + ".tmp", path)


LOCK = ".nebjax.lock"


class RunLock:
    """An OS file lock on ``out/.nebjax.lock`` while a process writes the run there (released
    on exit and when the process dies). A second writer is refused, naming the holder's pid."""

    def __init__(self, out: str):
        self.path = os.path.join(out, LOCK)
        self.file = None

    def acquire(self) -> RunLock:
        try:
            import fcntl
        except ImportError:  # no fcntl (Windows): runs are not locked there
            return self
        try:
            os.makedirs(os.path.dirname(self.path), exist_ok=True)
            f = open(self.path, "a+")
        except OSError as e:
            folder = os.path.dirname(self.path)
            raise ConfigError(f"cannot make the run folder {folder} ({e.strerror})") from None
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or "unknown"
            f.close()
            raise ConfigError(
                f"{os.path.dirname(self.path)} is being written by another process (pid "
                f"{holder}); wait for it to finish or stop it first"
            ) from None
        f.seek(0)
        f.truncate()
        f.write(str(os.getpid()))
        f.flush()
        self.file = f
        return self

    def release(self) -> None:
        if self.file is not None:
            self.file.close()  # closing drops the lock
            self.file = None


def check_out(out: str) -> None:
    """``out`` can be a run folder: a folder, or a path a folder can be made at (its
    nearest existing parent a folder this process may write in). ``ConfigError`` if not."""
    if os.path.exists(out) and not os.path.isdir(out):
        raise ConfigError(f"{out} is a file, not a folder")
    parent = os.path.abspath(out)
    while not os.path.exists(parent):
        parent = os.path.dirname(parent)
    if not os.path.isdir(parent):
        raise ConfigError(f"{out}: {parent} is a file, so no folder can be made there")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ConfigError(f"{out}: this process may not write in {parent}")


def prepare_out(out: str, resume: bool, overwrite: bool, dry_run: bool = False) -> None:
    """``out`` ready for the run: a new run refuses a folder holding one unless
    ``overwrite`` clears it; ``resume`` needs its ``config.json``. ``dry_run``: the
    refusals only, nothing changed."""
    if os.path.exists(out) and not os.path.isdir(out):
        raise ConfigError(f"out {out} is a file, not a folder")
    found = [n for n in RUN_OUTPUTS if os.path.exists(os.path.join(out, n))]
    if resume:
        if "config.json" not in found:
            raise ConfigError(f"{out}: no config.json there (not a run dir)")
        return
    if found and not overwrite:
        raise ConfigError(
            f"{out} already holds a run ({', '.join(found)}): resume it, choose another "
            "folder, or overwrite it"
        )
    if dry_run:
        return
    import shutil

    for name in found:
        path = os.path.join(out, name)
        shutil.rmtree(path) if os.path.isdir(path) else os.remove(path)
    os.makedirs(out, exist_ok=True)


def run(
    cfg: RunConfig,
    out: str | None = None,
    *,
    resume: bool = False,
    overwrite: bool = False,
    callbacks: Sequence[Any] = (),
    mesh=None,
    verbose: bool = False,
    start_time: float | None = None,
) -> Result:
    """Train ``cfg`` in this process and return the :class:`Result`.

    ``out``: the run folder (nothing is written without it); ``resume`` continues the run
    saved there from its latest checkpoint, ``overwrite`` replaces a run there. Each callback
    is a function of the row, or an object with ``__call__(row)`` and optional
    ``on_start(info)`` and ``on_end(result)``. ``mesh``: the devices to shard over
    (:func:`train.loop.make_mesh`; default every visible device). ``verbose`` prints the run
    folder, its start-up, the step a resume starts from, why it stopped and its times.
    ``start_time`` (``time.time()``) is when the run's wall clock starts; default now.

    Refusals raise :class:`ConfigError` before anything is written: settings the trainer
    refuses, a folder that holds a run (without ``resume`` or ``overwrite``), one another
    process is writing (its lock), one that cannot be made, a resume to fewer steps than
    taken. A checkpoint that cannot be read back raises it too, after the compile.
    """
    from train.loop import Trainer, make_mesh

    t_start = time.time() if start_time is None else start_time
    if out is not None:
        check_out(out)
    # The trainer's own checks (buffer layout, devices, teacher) come before the run folder
    # is touched: a refused run leaves ``out`` as it was.
    try:
        trainer = Trainer(
            cfg.train,
            cfg.learner,
            tank=cfg.tank or None,
            env_overrides=cfg.env,
            mesh=mesh if mesh is not None else make_mesh(None),
        )
    except ValueError as e:
        raise ConfigError(str(e)) from None
    if out is not None:  # refusals before the lock, so that a refused run writes nothing
        prepare_out(out, resume, overwrite, dry_run=True)
    lock = RunLock(out).acquire() if out is not None else None
    try:
        if out is not None:
            _prepare(cfg, out, resume, overwrite)
        return _Loop(cfg, trainer, out, resume, list(callbacks), verbose, t_start).run()
    finally:
        if lock is not None:
            lock.release()


def _prepare(cfg: RunConfig, out: str, resume: bool, overwrite: bool) -> None:
    """The run folder ready, under the run's lock: refusals first, then ``config.json``."""
    prepare_out(out, resume, overwrite)
    if resume:
        from train import checkpoint

        step = checkpoint.latest_step(out)
        if step is not None and step > cfg.train.total_steps:
            raise ConfigError(
                f"--total_steps ({cfg.train.total_steps}) is below the {step} steps the "
                f"run in {out} has already taken: a resumed run can only go on"
            )
    # A resumed run's record takes the stop and evaluation settings it continues with.
    atomic_json(os.path.join(out, "config.json"), cfg.record())


class _Loop:
    """:func:`run`'s host loop: compile, restore, then one chunk per logged row."""

    def __init__(self, cfg, trainer, out, resume, callbacks, verbose, t_start):
        self.cfg, self.trainer, self.out, self.resume = cfg, trainer, out, resume
        self.verbose, self.t_start, self.t_built = verbose, t_start, time.time()
        # Rows' wall_time: from this sitting's start, plus a resumed run's time before it.
        self.t_clock = t_start
        self.callbacks = callbacks

    def _writers(self, start_step: int) -> None:
        """The run folder's writers. A resumed run first cuts its metrics back to the
        checkpoint's step (TensorBoard drops later events itself) and its clock continues
        from the last row kept."""
        from train.tensorboard import TensorBoardLog, run_names

        tc = self.cfg.train
        sweep = None if not tc.sweep else tc.sweep.split("=", 1)[0].strip()
        names = run_names(
            tc.seeds,
            tc.runs,
            sweep and sweep.removeprefix("tank."),
            self.trainer.run_sweep_values(),
        )
        metrics = MetricsFiles(self.out)
        if self.resume:
            self.t_clock = self.t_start - metrics.cut_to(start_step)
        self.tb = TensorBoardLog(
            self.out, names, purge_step=start_step + 1 if self.resume else None
        )
        self.callbacks = [metrics, self.tb.write, *self.callbacks]

    def _each(self, hook: str, *args) -> None:
        for cb in self.callbacks:
            fn = getattr(cb, hook, None) if hook != "__call__" else cb
            if fn is not None:
                fn(*args)

    def _restore(self, state):
        """The state to start from and its chunk; the best actors so far (``out`` only)."""
        from train import checkpoint, params

        tc, best = self.cfg.train, None
        if self.out is None:
            return state, 0, None
        best_path = os.path.join(self.out, params.BEST)
        if self.resume and checkpoint.latest_step(self.out) is not None:
            try:
                step, state = checkpoint.restore(self.out, state)
            except checkpoint.DamagedCheckpoint as e:
                raise ConfigError(str(e)) from None
            if self.verbose:
                print(f"nebjax: resuming {self.out} from its checkpoint at step {step}")
            if os.path.exists(best_path):
                best, reset = params.best_at(params.read_params(best_path), step)
                if reset and self.verbose:
                    print(f"nebjax: {reset} best actors were from after step {step}: reset")
                if int(best.get("eval_envs", tc.eval_envs)) != tc.eval_envs and self.verbose:
                    print(
                        f"nebjax: warning: the best actors so far were evaluated on "
                        f"{int(best['eval_envs'])} episodes, now {tc.eval_envs}"
                    )
            return state, step // tc.log_every, best
        if os.path.exists(best_path):  # a resume with no checkpoint starts afresh
            os.remove(best_path)
        return state, 0, None

    def run(self) -> Result:
        import jax

        tc = self.cfg.train
        programs = self.trainer.compile_programs(
            jax.random.PRNGKey(tc.seed + 10_000), evaluate=tc.eval_every > 0
        )
        state, start_chunk, self.best = self._restore(programs.init())
        marks = {"state_ready": time.time()}  # the initial state dispatched, or restored
        self._marks, record = marks, None  # the first evaluation adds its call to the marks
        if self.out is not None:
            self._writers(start_chunk * tc.log_every)
        self.programs, self.tracker = (
            programs,
            SolveTracker(tc.runs, tc.solve_rate, tc.solved_seeds),
        )
        self._each(
            "on_start",
            {"config": self.cfg, "run_dir": self.out, "start_step": start_chunk * tc.log_every},
        )
        if self.verbose and self.out is not None:
            print(f"run dir: {self.out}")
        marks["loop_ready"] = time.time()  # the run folder's writers and callbacks started
        rows, stopped_by = [], "total_steps"
        for i in range(start_chunk, tc.num_chunks):
            t0 = time.time()
            state, row = self._chunk(state, i)
            if i == start_chunk and self.out is not None:
                first_row = time.time() - self.t_start
                record = functools.partial(
                    write_startup,
                    self.out, self.t_start, self.t_built, programs.timing, t0, first_row, marks,
                )  # fmt: skip
                rec = record()
                if self.verbose:
                    print(startup_line(rec))
            if record and "first_eval_done" in marks:  # again, with the first evaluation
                record()
                record = None
            stopped_by = self._stop(i, row)
            if stopped_by:
                row["stopped_by"] = stopped_by
            self._each("__call__", row)
            self._checkpoint(state, row["step"], bool(stopped_by))
            rows.append(row)
            if stopped_by and stopped_by != "total_steps":
                self._say_stop(stopped_by, row["step"])
                break
        return self._finish(state, rows, stopped_by or "total_steps")

    def _chunk(self, state, i: int):
        """One chunk, its row, and the evaluation where one is due."""
        import jax

        from train import params
        from train.loop import host_stats

        tc, t0 = self.cfg.train, time.time()
        state, stats = self.programs.chunk(state)
        row = host_stats(stats)
        dt = time.time() - t0
        steps = (i + 1) * tc.log_every
        row.update(
            step=steps,
            wall_time=time.time() - self.t_clock,
            chunk_seconds=dt,
            env_steps_per_second=tc.log_every * tc.runs / dt,
        )
        if tc.evaluates_at(steps):
            t_eval = time.time()
            ev = self.programs.evaluate(state.agent.actor, self.programs.eval_keys, state.sweep)
            ev = jax.device_get(ev)
            if "first_eval_done" not in self._marks:  # this sitting's first, for startup.json
                self._marks.update(first_eval_started=t_eval, first_eval_done=time.time())
            row.update(
                {k: (float(v) if np.ndim(v) == 0 else [float(x) for x in v]) for k, v in ev.items()}
            )
            row["eval_wall_time"] = time.time() - self.t_clock  # this evaluation included
            if "eval/success_rate" in ev:
                success = ev["eval/success_rate"]
                # Each run's best actor so far, for studies of it.
                self.best, _ = params.keep_best(
                    self.best, state.agent.actor, success, steps, tc.runs
                )
                if self.tracker.update(success, row["eval_wall_time"]):
                    row["solved_wall_time"] = self.tracker.times()
        return state, row

    def _stop(self, i: int, row: dict) -> str | None:
        """Why the run stops after chunk ``i``, or None."""
        tc = self.cfg.train
        if tc.stop_when_solved and self.tracker.done:
            return "solved"
        if i == tc.num_chunks - 1:  # --max_seconds passed in the last chunk stops nothing
            return "total_steps"
        if tc.max_seconds and time.time() - self.t_start > tc.max_seconds:
            return "max_seconds"
        return None

    def _checkpoint(self, state, steps: int, last: bool) -> None:
        from train import checkpoint, params

        tc = self.cfg.train
        if self.out is None or not (
            tc.checkpoint_every and steps % tc.checkpoint_every == 0 or last
        ):
            return
        if self.best is not None:  # never ahead of a checkpoint, but for a stop in between
            best_path = os.path.join(self.out, params.BEST)
            params.write_params(best_path, {**self.best, "eval_envs": tc.eval_envs})
        checkpoint.save(self.out, steps, state)

    def _say_stop(self, stopped_by: str, steps: int) -> None:
        tc = self.cfg.train
        if not self.verbose:
            return
        if stopped_by == "max_seconds":
            print(f"stopping: --max_seconds {tc.max_seconds} reached at step {steps}")
        else:
            enough = tc.solved_seeds or tc.runs
            who = "every run" if enough == tc.runs else f"{enough} of {tc.runs} runs"
            print(f"stopping: {who} reached {tc.solve_rate:.0%} eval success (step {steps})")

    def _finish(self, state, rows, stopped_by) -> Result:
        from train import plots

        tc = self.cfg.train
        result = Result(
            self.cfg, self.out, state, rows, self.tracker.times(), stopped_by, self.trainer
        )
        self._each("on_end", result)
        if self.out is not None:
            self.tb.close()
            emax = max(float(self.trainer.tank_for(v).e_max) for v in tc.sweep_values or (None,))
            plots.training_plots(self.out, emax=emax)
        if self.verbose:
            times = [
                f"{x:.1f}s" if x is not None else "not solved" for x in result.solved_wall_time
            ]
            where = f"run dir: {self.out}  " if self.out is not None else ""
            print(
                f"{where}wall time {time.time() - self.t_start:.1f}s  "
                f"time to {tc.solve_rate:.0%} eval success: {', '.join(times)}"
            )
        return result


def write_startup(
    run_dir, t_start, t_built, timing, t_chunk, first_row: float, marks: dict | None = None
) -> dict:
    """``startup.json`` in the run folder: where the time before the first row went, in
    seconds from the run's start. The three programs compile in background threads, so
    their compiles overlap; the first chunk waits for its own. ``marks``: further clock
    times (``time.time()``) by name: the host loop's ``state_ready`` (the initial state
    dispatched, or a checkpoint's restored) and ``loop_ready`` (the run folder's writers
    and the callbacks started), before ``first_chunk_started``. ``nebjax train`` writes it
    at the first row, then once more after the run's first evaluation, with that
    evaluation's compile (``eval_compile_started``, ``eval_compiled``) and its call
    (``first_eval_started``, ``first_eval_done``): a compile that ends after the call is a
    wait of the training loop."""
    rec = {"trainer_built": t_built - t_start, "traced": timing.get("traced_at", t_built) - t_start}
    for name in ("init", "chunk", "eval"):
        for part in ("trace", "load", "shapes", "lower", "compile"):
            if f"{name}_{part}_s" in timing:
                rec[f"{name}_{part}_s"] = timing[f"{name}_{part}_s"]
        if f"{name}_compiled_at" in timing:
            done = timing[f"{name}_compiled_at"]
            rec[f"{name}_compile_started"] = done - timing[f"{name}_compile_s"] - t_start
            rec[f"{name}_compiled"] = done - t_start
    for name, t in (marks or {}).items():
        rec[name] = t - t_start
    rec["first_chunk_started"] = t_chunk - t_start
    rec["first_row"] = first_row
    from train.backend import EARLY  # the backend started beside the imports (nebjax train)

    if "ready" in EARLY:
        rec["backend_ready"] = EARLY["ready"] - t_start
    if "read" in EARLY:  # the chunk's early read from the cache began (train.programs)
        rec["early_read_started"] = EARLY["read"] - t_start
    rec = {k: round(v, 3) for k, v in rec.items()}
    for name in ("init", "chunk", "eval"):  # exported now, or read back from the store
        if f"{name}_program" in timing:
            rec[f"{name}_program"] = timing[f"{name}_program"]
    atomic_json(os.path.join(run_dir, "startup.json"), rec)
    return rec


def startup_line(rec: dict) -> str:
    """One line of :func:`write_startup`'s record."""
    compiles = ", ".join(
        f"{n} {rec[f'{n}_compile_s']:.1f}"
        for n in ("init", "chunk", "eval")
        if f"{n}_compile_s" in rec
    )
    return (
        f"nebjax: first row at {rec['first_row']:.1f} s: trainer built at "
        f"{rec['trainer_built']:.1f} s, traced at {rec['traced']:.1f} s, compiles "
        f"({compiles} s) done at {rec.get('chunk_compiled', 0):.1f} s"
    )


def use_compile_cache(folder: str | None) -> None:
    """Turn JAX's persistent compilation cache on in ``folder``, or off (None). An entry
    point's choice (the command line's ``--compile_cache``, a study's), never done on import."""
    import jax

    if folder is None:
        jax.config.update("jax_enable_compilation_cache", False)
    else:
        jax.config.update("jax_enable_compilation_cache", True)
        jax.config.update("jax_compilation_cache_dir", folder)


def run_flags(
    flags: Sequence[str], out: str, *, resume: bool = False, overwrite: bool = False
) -> Result:
    """``nebjax train FLAGS --out OUT`` (``resume``: ``--resume OUT``, FLAGS the stop and
    evaluation settings it may change) in this process: the command line's flags, resolved
    and checked as it resolves them, then :func:`run`. The studies' way in."""
    from train.flags import build_configs, check_saved, resolve_train_flags
    from train.recipes import default_recipe_device
    from train.result import read_config

    saved = read_config(out) if resume else None
    if saved:
        check_saved(out, saved)
    form = saved.get("recipe", "accelerator") if saved else default_recipe_device()
    t, lr, tk, e, notes = resolve_train_flags(list(flags), saved, form)
    tc, lc = build_configs(t, lr, tk, e)
    cfg = RunConfig(tc, lc, tk, e, form, tuple(notes))
    return run(cfg, out, resume=resume, overwrite=overwrite, verbose=True)

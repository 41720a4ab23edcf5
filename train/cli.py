"""The ``nebjax`` command line: ``train``, ``eval``, ``envs``, ``bench``, ``reproduce``.

Flags parse straight into the config dataclasses (:mod:`train.flags`): ``--num_envs`` etc.
into :class:`train.loop.TrainConfig`, ``--learner.X`` into :class:`train.ddpg.LearnerConfig`,
``--tank.X`` into the env's :class:`nebjax.TankConfig` (aliases ``k``, ``m``, ``emax``) and
``--env.X`` into the task's settings. Everything is validated before anything compiles.
"""

from __future__ import annotations

# An entry point: the process is set up (MuJoCo's OpenGL backend, MJX's quiet import) before
# the imports below bring MuJoCo in; on an accelerator, `nebjax train` starts JAX's backend
# beside those imports where nothing must come first (train.backend).
from nebjax.entry import prepare_process
from train.backend import compile_cache_folder, start_backend_early

start_backend_early()
prepare_process()

# isort: split
import argparse
import contextlib
import dataclasses
import inspect
import json
import os
import re
import sys
import time

import numpy as np

import envs
from envs.registry import TANK_ALIASES
from nebjax.tank import TankConfig
from train import PROCESS_START
from train.api import (
    RUN_OUTPUTS,
    ConfigError,
    ProgressBar,
    RunConfig,
    atomic_json,
    check_out,
    run,
    use_compile_cache,
)
from train.ddpg import LearnerConfig
from train.flags import (
    TANK_NOT_FLAGS,
    build_configs,
    check_saved,
    flag_pairs,
    learner_tuples,
    resolve_train_flags,
)
from train.loop import TrainConfig
from train.recipes import (
    CPU_RECIPES,
    RECIPE_FORMS,
    default_recipe_device,
    recipe,
)
from train.result import read_config

_started_runs = []


def _run_start() -> float:
    """When this run's wall-clock starts: the first run of a process counts from the
    process's start (``train.PROCESS_START``: the interpreter and the imports included), a
    later run in the same process (a notebook, the tests) from its own start."""
    start = time.time() if _started_runs else PROCESS_START
    _started_runs.append(start)
    return start


def _attribute_docs(cls) -> dict[str, str]:
    """First sentence of each field's entry in the class docstring's ``Attributes:`` section."""
    docs, current, inside = {}, [], False
    for line in (inspect.getdoc(cls) or "").splitlines():
        if line.strip() == "Attributes:":
            inside = True
            continue
        if not inside:
            continue
        entry = re.match(r"^  (\w+(?:, \w+)*): (.*)$", line)
        if entry:
            current = entry.group(1).split(", ")
            for name in current:
                docs[name] = entry.group(2).strip()
        elif line.startswith("    ") and current:
            for name in current:
                docs[name] += " " + line.strip()
        elif line.strip():
            break
    return {k: _first_sentence(v) for k, v in docs.items()}


def _first_sentence(text: str) -> str:
    """Up to the first ``;`` or sentence end ("Eq. 3.1" is not one), without reST markup."""
    text = re.sub(r":\w+:`~?(?:[\w.]+\.)?(\w+)`", r"\1", text).replace("``", "")
    return re.split(r";\s|(?<=[\w)\]])\.\s+(?=[A-Z(])", text, maxsplit=1)[0].rstrip(".")


def _help_group(title: str, prefix: str, cls, defaults: dict, marks: dict | None = None) -> str:
    docs = _attribute_docs(cls)
    lines = [f"{title}:"]
    for f in dataclasses.fields(cls):
        if f.name in TANK_NOT_FLAGS and cls is TankConfig:
            continue
        value = defaults.get(f.name)
        shown = ",".join(map(str, value)) if isinstance(value, tuple) else value
        mark = (marks or {}).get(f.name, "")
        flag = f"  --{prefix}{f.name} {shown!s}{mark}"
        lines.append(f"{flag:<44s}  {docs.get(f.name, '')}".rstrip())
    return "\n".join(lines)


def train_help(env_name: str, device: str = "accelerator") -> str:
    """``nebjax train --help``: every flag with its default for this env (its recipe for
    ``device``) and a description."""
    spec = envs.spec(env_name)
    r = recipe(env_name, device)
    marks = lambda d: {k: " (recipe)" for k in d}
    run_defaults = {f.name: f.default for f in dataclasses.fields(TrainConfig)}
    run_defaults.update(r["train"], env=env_name)
    learner_defaults = {f.name: f.default for f in dataclasses.fields(LearnerConfig)}
    learner_defaults.update(r["learner"])
    tank_defaults = {f.name: getattr(spec.tank, f.name) for f in dataclasses.fields(TankConfig)}
    env_defaults = {f.name: f.default for f in dataclasses.fields(spec.task_config)}
    env_defaults.update(r["env"])
    aliases = ", ".join(f"--tank.{a} = --tank.{n}" for a, n in TANK_ALIASES.items())
    parts = [
        "usage: nebjax train [--env NAME] [--out DIR | --resume DIR] [--FLAG VALUE ...]",
        "",
        f"Train DDPG on an NEB env. Defaults below are those of --env {env_name} (its "
        f"{device} recipe where marked); `nebjax train --env NAME --help` shows another "
        "env's. Values are "
        "given as --flag value or --flag=value; every value is checked before anything "
        "compiles. Intervals you do not set shrink to fit a shorter run.",
        "",
        "command:",
        f"  {'--out DIR':<44s}run directory (default: a new runs/<date-time>, linked from "
        "runs/latest)",
        f"  {'--resume DIR':<44s}continue the run in DIR (it may change only when it stops, "
        "evaluates and checkpoints)",
        f"  {'--overwrite':<44s}replace the run already in --out DIR",
        f"  {'--devices N':<44s}use only the first N devices",
        f"  {'--recipe auto|accelerator|cpu|thesis':<44s}the recipe's form (auto: the "
        "device JAX will use; thesis: one env and Table 4.2's learner, the thesis's run)",
        f"  {'--cpu_cores auto|all|N':<44s}CPU cores the process may use (auto: 1 with a "
        "task's cpu recipe form, else all; see README)",
        f"  {'--compile_cache auto|off|DIR':<44s}JAX's persistent compilation cache (auto: "
        "JAX's own folder if set, else ~/.cache/nebjax/jax; off: compile every program)",
        f"  {'--quiet':<44s}no progress bar",
        "",
        _help_group("run", "", TrainConfig, run_defaults, marks(r["train"])),
        "",
        _help_group("learner", "learner.", LearnerConfig, learner_defaults, marks(r["learner"])),
        "",
        _help_group(f"tank (preset of {env_name}; {aliases})", "tank.", TankConfig, tank_defaults),
        "",
        _help_group(f"env {env_name}", "env.", spec.task_config, env_defaults, marks(r["env"])),
    ]
    return "\n".join(parts)


def _has_run(path: str) -> list[str]:
    """The nebjax outputs already in ``path``."""
    return [n for n in RUN_OUTPUTS if os.path.exists(os.path.join(path, n))]


def _new_run_dir(root: str = "runs") -> str:
    """A fresh ``runs/<date-time>`` directory, and ``runs/latest`` pointing at it."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    path, i = os.path.join(root, stamp), 1
    while os.path.exists(path):
        path, i = os.path.join(root, f"{stamp}-{i}"), i + 1
    os.makedirs(path)
    latest = os.path.join(root, "latest")
    if os.path.islink(latest) or not os.path.exists(latest):
        tmp = f"{latest}.tmp{os.getpid()}"
        os.symlink(os.path.basename(path), tmp)
        os.replace(tmp, latest)
    return path


def _check_out_folder(path: str | None, flag: str = "--out") -> None:
    """A folder to write into (:func:`train.api.check_out`), before anything else runs."""
    if path is not None:
        try:
            check_out(path)
        except ConfigError as e:
            raise SystemExit(f"nebjax: error: {flag} {e}") from None


# What ``--resume`` may change: when and how the run stops, evaluates and checkpoints. Every
# other value shapes the saved state or what it means (env, envs, seeds, sweep, networks,
# buffer, learning rates, tank, ...), so a resumed run keeps the values it was started with.
RESUMABLE = (
    "total_steps",
    "max_seconds",
    "stop_when_solved",
    "solve_rate",
    "solved_seeds",
    "eval_every",
    "eval_from",
    "eval_envs",
    "checkpoint_every",
    "deterministic",
    "solver_loop",
)


def _check_resume_flags(saved: dict, train: dict, learner: dict, tank: dict, env: dict) -> None:
    """Refuse, naming them, the flags that would change a resumed run's fixed settings."""
    changed = [
        f"--{k}" for k, v in train.items() if k not in RESUMABLE and saved["train"].get(k) != v
    ]
    for group, given in (("learner", learner), ("tank", tank), ("env", env)):
        old = learner_tuples(saved[group])
        changed += [
            f"--{group}.{k}" for k, v in given.items() if old.get(k, v) != v or k not in old
        ]
    if changed:
        raise SystemExit(
            f"nebjax: error: --resume continues a run with the settings it was started with; "
            f"{', '.join(changed)} cannot change (a resumed run may change only "
            f"{', '.join('--' + k for k in RESUMABLE)}). Start a new run with --out instead"
        )


def _load_config(run_dir: str, flag: str) -> dict:
    path = os.path.join(run_dir, "config.json")
    if not os.path.exists(path):
        raise SystemExit(f"nebjax: error: {flag}{run_dir}: no config.json there (not a run dir)")
    try:
        saved = read_config(run_dir)
        check_saved(run_dir, saved)
        return saved
    except ValueError as e:
        raise SystemExit(f"nebjax: error: {flag}{e}") from None


def _recipe_device(choice: str) -> str:
    """``--recipe``: ``auto`` is the device JAX will use (:func:`default_recipe_device`)."""
    if choice == "auto":
        return default_recipe_device()
    if choice not in RECIPE_FORMS:
        forms = ", ".join(RECIPE_FORMS[:-1]) + f" or {RECIPE_FORMS[-1]}"
        raise SystemExit(f"nebjax: error: --recipe must be auto, {forms}, got {choice!r}")
    return choice


def _cpu_cores(choice: str, cpu_form: bool) -> int | None:
    """``--cpu_cores``: how many CPU cores to keep (None: leave the affinity as it is).

    ``auto`` keeps one where the run takes a task's CPU recipe form (``cpu_form``): its small
    programs run XLA's many tiny ops one after another, and spreading their threads over two
    cores made the reacher's CPU form about 1.2x slower on a 2-core CPU than keeping them on
    one (README, "The recipe adapts")."""
    if choice == "auto":
        return 1 if cpu_form else None
    if choice == "all":
        return None
    if not choice.isdigit() or int(choice) < 1:
        raise SystemExit(
            f"nebjax: error: --cpu_cores must be auto, all or a positive integer, got {choice!r}"
        )
    return int(choice)


def _compile_cache(choice: str) -> str | None:
    """``--compile_cache``: the folder of JAX's persistent compilation cache, or None (off).

    ``auto`` keeps a folder JAX was already given (``JAX_COMPILATION_CACHE_DIR`` or
    ``jax.config``), else ``$XDG_CACHE_HOME/nebjax/jax`` (``~/.cache/nebjax/jax``): a second
    run of one configuration loads its programs instead of compiling them. ``off``: no cache,
    every program compiled (what the time-to-solve benchmarks measure)."""
    if choice not in ("off", "auto") and os.path.exists(choice) and not os.path.isdir(choice):
        raise SystemExit(f"nebjax: error: --compile_cache {choice!r} is a file, not a folder")
    return compile_cache_folder(choice)


def _current_cpu() -> int | None:
    """The core this process is running on now (``/proc/self/stat``), or None."""
    try:
        with open("/proc/self/stat") as f:
            return int(f.read().rsplit(")", 1)[1].split()[36])
    except (OSError, IndexError, ValueError):
        return None


def _limit_cpu_cores(n: int | None) -> str | None:
    """Restrict this process (and the threads it starts later, JAX's among them) to ``n`` of
    the cores it may run on, starting from the one it runs on now (the scheduler's choice, so
    two runs started side by side tend to keep different cores), then the next ones in order;
    returns the cores kept, or None where nothing changed."""
    if n is None or not hasattr(os, "sched_setaffinity"):
        return None
    allowed = sorted(os.sched_getaffinity(0))
    if n >= len(allowed):
        return None
    now = _current_cpu()
    start = allowed.index(now) if now in allowed else 0
    keep = sorted((allowed[start:] + allowed[:start])[:n])
    os.sched_setaffinity(0, keep)
    return ",".join(map(str, keep))


@contextlib.contextmanager
def _cpu_cores_kept(n: int | None):
    """:func:`_limit_cpu_cores` for the ``with`` block, which gets the cores kept (or None);
    afterwards the process runs on the cores it had, so a caller in the same process (a
    notebook, a test) gets them back."""
    before = os.sched_getaffinity(0) if n is not None and hasattr(os, "sched_getaffinity") else None
    kept = _limit_cpu_cores(n)
    try:
        yield kept
    finally:
        if kept is not None:
            os.sched_setaffinity(0, before)


def cmd_train(args: argparse.Namespace, rest: list[str]) -> int:
    if args.resume and args.out and os.path.abspath(args.out) != os.path.abspath(args.resume):
        raise SystemExit(
            f"nebjax: error: --resume {args.resume} continues the run there and --out "
            f"{args.out} names a new run's folder: give one of them"
        )
    saved = _load_config(args.resume, "--resume ") if args.resume else None
    if args.help:
        env_name = dict(flag_pairs(rest)).get("--env", saved["train"]["env"] if saved else None)
        try:
            text = train_help(env_name or "reacher2d", _recipe_device(args.recipe))
        except ValueError as e:
            raise SystemExit(f"nebjax: error: --env: {e}") from None
        print(text)
        return 0
    if args.devices is not None and args.devices < 1:
        raise SystemExit(f"nebjax: error: --devices must be >= 1, got {args.devices}")
    _check_out_folder(args.out)
    device = _recipe_device(args.recipe)
    _cpu_cores(args.cpu_cores, False)  # a bad value is named before anything else
    cache = _compile_cache(args.compile_cache)
    train, learner, tank, env, notes = resolve_train_flags(rest, saved, device)
    if saved:
        _check_resume_flags(saved, train, learner, tank, env)
    tc, lc = build_configs(train, learner, tank, env)
    if tc.eval_every > tc.total_steps:  # the user's value: fit_intervals shortens a default
        raise SystemExit(
            f"nebjax: error: --eval_every ({tc.eval_every}) is longer than the run "
            f"(--total_steps {tc.total_steps}), so it would never evaluate; --eval_every 0 "
            "turns evaluation off"
        )
    if tc.eval_every and tc.eval_from > tc.total_steps:
        raise SystemExit(
            f"nebjax: error: --eval_from ({tc.eval_from}) is after the run's end "
            f"(--total_steps {tc.total_steps}), so it would never evaluate"
        )
    has_cpu_form = tc.env in CPU_RECIPES
    recipe_used = saved.get("recipe") if saved else device
    cores = _cpu_cores(args.cpu_cores, has_cpu_form and recipe_used == "cpu")
    if args.out is not None and not args.overwrite and _has_run(args.out):
        raise SystemExit(
            f"nebjax: error: --out {args.out} already holds a run "
            f"({', '.join(_has_run(args.out))}). Continue it with --resume {args.out}, choose "
            "another --out, or pass --overwrite to replace it"
        )
    cfg = RunConfig(tc, lc, tank, env, recipe_used, tuple(notes))
    with _cpu_cores_kept(cores) as kept:  # before JAX starts its threads
        t_start = _run_start()
        use_compile_cache(cache)
        mesh = _mesh(args, tc)
        out = args.resume or args.out or _new_run_dir()
        _say_run(args, saved, device, tc, notes, has_cpu_form, kept)
        try:
            run(
                cfg,
                out,
                resume=bool(args.resume),
                overwrite=args.overwrite,
                callbacks=[] if args.quiet else [ProgressBar()],
                mesh=mesh,
                verbose=True,
                start_time=t_start,
            )
        except ConfigError as e:
            raise SystemExit(f"nebjax: error: {e}") from None
        return 0


def _mesh(args, tc):
    """The devices the run shards over (JAX starts here); its errors name the flag."""
    from train.loop import make_mesh, maybe_initialize_distributed, use_deterministic_ops

    if tc.deterministic and not use_deterministic_ops():
        print("nebjax: warning: JAX had already started; --deterministic may not take effect")
    maybe_initialize_distributed()
    try:
        return make_mesh(args.devices)
    except ValueError as e:
        raise SystemExit(f"nebjax: error: {e}") from None


def _say_run(args, saved, device, tc, notes, has_cpu_form, kept) -> None:
    """The lines a run starts with: what was fitted, which recipe, which cores."""
    import jax

    if notes:
        print(f"nebjax: fitted to this run's {tc.total_steps} steps: {'; '.join(notes)}")
    if not saved and device == "thesis":
        print(f"nebjax: {tc.env}'s thesis recipe (one env, Table 4.2's learner)")
    elif not saved and has_cpu_form:
        other = "accelerator" if device == "cpu" else "cpu"
        print(f"nebjax: {tc.env}'s {device} recipe (--recipe {other} for the other form)")
    if kept is not None:
        print(f"nebjax: running on CPU core(s) {kept} (--cpu_cores all for every core)")
    runs_on = "cpu" if jax.default_backend() == "cpu" else "accelerator"
    if not saved and has_cpu_form and args.recipe == "auto" and runs_on != device:
        print(
            f"nebjax: warning: the {device} recipe was chosen but JAX runs on "
            f"{jax.default_backend()}; pass --recipe {runs_on} for the recipe of this device"
        )


def cmd_eval(args: argparse.Namespace, rest: list[str]) -> int:
    saved = _load_config(args.run_dir, "")
    if args.episodes < 1:
        raise SystemExit(f"nebjax: error: --episodes must be >= 1, got {args.episodes}")
    env = dict(saved["env"])
    if args.obstacles:
        env["num_obstacles"] = args.obstacles
    train = {**saved["train"], "eval_envs": args.episodes}
    tc, lc = build_configs(train, learner_tuples(saved["learner"]), saved["tank"], env)
    seeds = tc.runs  # every vmapped run: seeds x swept values
    if not 0 <= args.plot_seed < seeds:
        raise SystemExit(f"nebjax: error: --plot_seed {args.plot_seed}: the run has {seeds} runs")
    if args.video:
        if not args.video.endswith(".mp4"):
            raise SystemExit(f"nebjax: error: --video {args.video}: the file must end in .mp4")
        from train.video import check_rendering

        reason = check_rendering()
        if reason:
            raise SystemExit(f"nebjax: error: --video: {reason}")

    import jax

    from train import checkpoint, plots
    from train.loop import Trainer

    trainer = Trainer(tc, lc, tank=saved["tank"] or None, env_overrides=env)
    if checkpoint.latest_step(args.run_dir) is None:
        raise SystemExit(f"nebjax: error: {args.run_dir}: no checkpoint to evaluate")
    # Only the policy: the training state's shapes depend on the env settings changed here.
    try:
        step, params = checkpoint.restore_params(args.run_dir, trainer.params_like())
    except (checkpoint.DamagedCheckpoint, FileNotFoundError) as e:
        raise SystemExit(f"nebjax: error: {e}") from None
    actor = params["actor"]
    sweep = trainer.sweep_argument()
    keys = trainer.eval_keys(jax.random.PRNGKey(args.seed))
    ev = jax.device_get(trainer.evaluate_fn()(actor, keys, sweep))
    out = {k: float(v) if seeds == 1 else [float(x) for x in v] for k, v in ev.items()}
    if seeds > 1:  # one value per seed, and their mean
        out.update({f"{k}/mean": float(np.mean(v)) for k, v in ev.items()})
    if not getattr(trainer.success_rule, "reports_success", trainer.success_rule is not None):
        out["note"] = f"{tc.env} has no success rule: no success rate"
    out.update(step=step, episodes=args.episodes, obstacles=args.obstacles, seeds=seeds)
    if tc.sweep:
        name = f"learner.{tc.sweep_field}" if tc.sweep_group == "learner" else tc.sweep_field
        out["sweep"] = {name: [float(v) for v in trainer.run_sweep_values()]}
    name = f"eval{'_obstacles' if args.obstacles else ''}.json"
    atomic_json(os.path.join(args.run_dir, name), out)
    if seeds > 1:
        actor = jax.tree.map(lambda x: x[args.plot_seed], actor)
    value = None if sweep is None else float(np.atleast_1d(sweep)[args.plot_seed])
    plots.rollout_plot(
        trainer,
        actor,
        os.path.join(args.run_dir, name.replace(".json", "_rollout.png")),
        seed=args.seed,
        sweep=value,
    )
    if args.video:
        from train import video

        out["video"] = video.rollout_video(trainer, actor, args.video, seed=args.seed, sweep=value)
        atomic_json(os.path.join(args.run_dir, name), out)
    print(json.dumps(out, indent=2))
    return 0


def cmd_envs(args: argparse.Namespace, rest: list[str]) -> int:
    for name in envs.names():
        s = envs.spec(name)
        print(
            f"{name:12s} {s.description}  (episode {s.episode_length} steps; tank e0={s.tank.e0}, "
            f"e_max={s.tank.e_max}, k={s.tank.feeding_coefficient})"
        )
    return 0


# `nebjax bench` and `nebjax reproduce` live in the layer above (benchmarks); the `nebjax`
# script (benchmarks.cli) dispatches them, so train never imports benchmarks.
STUDY_COMMANDS = ("bench", "reproduce")


def cmd_study(args: argparse.Namespace, rest: list[str]) -> int:
    raise SystemExit(
        f"nebjax: error: `{args.command}` is a study of the benchmarks package: run "
        f"`nebjax {args.command}` or `python -m benchmarks.cli {args.command}`"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="nebjax", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p_train = sub.add_parser(
        "train",
        add_help=False,
        help="train DDPG on an NEB env (nebjax train --help lists every flag)",
    )
    p_train.add_argument("-h", "--help", action="store_true")
    p_train.add_argument("--out", default=None)
    p_train.add_argument("--resume", default=None)
    p_train.add_argument("--overwrite", action="store_true")
    p_train.add_argument("--devices", type=int, default=None)
    p_train.add_argument("--quiet", action="store_true")
    p_train.add_argument("--recipe", default="auto")
    p_train.add_argument("--cpu_cores", default="auto")
    p_train.add_argument("--compile_cache", default="auto")
    p_eval = sub.add_parser("eval", help="roll out a trained policy in inference mode")
    p_eval.add_argument("run_dir")
    p_eval.add_argument("--episodes", type=int, default=1000)
    p_eval.add_argument("--obstacles", type=int, default=0)
    p_eval.add_argument(
        "--video", default=None, help="also render one episode (of --plot_seed) to this MP4"
    )
    p_eval.add_argument("--seed", type=int, default=123)
    p_eval.add_argument(
        "--plot_seed", type=int, default=0, help="which run of a --seeds N run to plot"
    )
    sub.add_parser("envs", help="list the registered envs")
    sub.add_parser(
        "bench",
        add_help=False,
        help="run the benchmark suite (nebjax bench --help: benchmarks.suite's flags)",
    )
    sub.add_parser(
        "reproduce",
        add_help=False,
        help="regenerate the thesis's results beside the thesis's values (--help: its flags)",
    )
    args, rest = parser.parse_known_args(argv)
    if args.command not in ("train", "bench", "reproduce") and rest:
        parser.error(f"unrecognized arguments: {' '.join(rest)}")
    commands = {
        "train": cmd_train,
        "eval": cmd_eval,
        "envs": cmd_envs,
        "bench": cmd_study,
        "reproduce": cmd_study,
    }
    return commands[args.command](args, rest)


if __name__ == "__main__":
    sys.exit(main())

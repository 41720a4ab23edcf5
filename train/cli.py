"""The ``nebjax`` command line: ``train``, ``eval``, ``envs``, ``bench``.

Flags parse straight into the config dataclasses: ``--num_envs`` etc. into
:class:`train.loop.TrainConfig`, ``--learner.X`` into :class:`train.ddpg.LearnerConfig`,
``--tank.X`` into the env's :class:`nebjax.TankConfig` (aliases ``k``, ``m``, ``emax``) and
``--env.X`` into the task's settings. Everything is validated before anything compiles.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import os
import sys
import time
import typing

import numpy as np

import envs
from envs.registry import TANK_ALIASES, resolve_tank
from nebjax.tank import TankConfig
from train import PROCESS_START
from train.ddpg import LearnerConfig
from train.loop import TrainConfig

# Per-env training recipes applied under the user's flags. The reacher's is Table 4.2 with
# two changes measured on an H100 (benchmarks/results/reacher2d-train-h100*): at 1024 envs and
# 16 updates per step, actor lr 1e-3 saturates the tanh actor at +-1 (every episode depletes),
# 1e-4 learns; rewards are scaled by 0.1 and tau is 0.005.
RECIPES = {
    "reacher2d": {
        "train": {
            "num_envs": 1024,
            "total_steps": 12_288_000,
            "log_every": 204_800,
            "eval_every": 4_096_000,
            "checkpoint_every": 4_096_000,
        },
        "learner": {
            "actor_lr": 1e-4,
            "batch_size": 512,
            "updates_per_step": 16,
            "tau": 0.005,
            "reward_scale": 0.1,
            "noise_scale": 0.2,
            "noise_final_scale": 0.05,
            "noise_decay_steps": 20_000,
            "buffer_capacity": 2_048_000,
        },
    }
}


def _parse_value(text: str, kind: type, flag: str):
    try:
        if kind is bool:
            if text.lower() in ("1", "true", "yes"):
                return True
            if text.lower() in ("0", "false", "no"):
                return False
            raise ValueError(text)
        if kind is int:
            return int(float(text)) if float(text).is_integer() else int(text)
        if kind is float:
            return float(text)
        if typing.get_origin(kind) is tuple:
            return tuple(int(x) for x in text.split(","))
        return text
    except ValueError:
        raise SystemExit(
            f"nebjax: error: {flag}: cannot parse {text!r} as {getattr(kind, '__name__', kind)}"
        ) from None


def _field_types(cls) -> dict[str, type]:
    hints = typing.get_type_hints(cls)
    out = {}
    for f in dataclasses.fields(cls):
        t = hints[f.name]
        if typing.get_origin(t) is typing.Union or type(t).__name__ == "UnionType":
            t = float  # numeric tank leaves: float | jax.Array
        if typing.get_origin(t) is typing.Literal:
            t = str
        out[f.name] = t
    return out


def parse_overrides(pairs: list[tuple[str, str]], env_name: str) -> tuple[dict, dict, dict, dict]:
    """Split ``(--flag, value)`` pairs into train, learner, tank and env overrides."""
    train_types = _field_types(TrainConfig)
    learner_types = _field_types(LearnerConfig)
    tank_types = _field_types(TankConfig)
    spec = envs.spec(env_name)
    env_types = _field_types(spec.task_config)
    train, learner, tank, env = {}, {}, {}, {}
    # Dotted groups that map one to one onto a config's fields: (values, types, label).
    groups = {
        "learner": (learner, learner_types, "learner"),
        "env": (env, env_types, env_name),
    }
    for flag, value in pairs:
        name = flag[2:].replace("-", "_")
        group, _, key = name.partition(".")
        if key and group in groups:
            values, types, label = groups[group]
            if key not in types:
                raise SystemExit(
                    f"nebjax: error: unknown flag {flag}; {label} flags: {sorted(types)}"
                )
            values[key] = _parse_value(value, types[key], flag)
        elif name.startswith("tank."):
            key = TANK_ALIASES.get(name.split(".", 1)[1], name.split(".", 1)[1])
            if key not in tank_types or key in ("feeding",):
                known = sorted(k for k in tank_types if k != "feeding") + sorted(TANK_ALIASES)
                raise SystemExit(f"nebjax: error: unknown flag {flag}; tank flags: {known}")
            tank[key] = _parse_value(value, tank_types[key], flag)
        elif name in train_types:
            train[name] = _parse_value(value, train_types[name], flag)
        else:
            raise SystemExit(
                f"nebjax: error: unknown flag {flag}; run flags: {sorted(train_types)}, plus "
                "--learner.*, --tank.*, --env.*, --out, --resume, --devices"
            )
    return train, learner, tank, env


def _pairs(rest: list[str]) -> list[tuple[str, str]]:
    pairs, i = [], 0
    while i < len(rest):
        arg = rest[i]
        if not arg.startswith("--"):
            raise SystemExit(f"nebjax: error: unexpected argument {arg!r}")
        if "=" in arg:
            flag, value = arg.split("=", 1)
            i += 1
        else:
            if i + 1 >= len(rest):
                raise SystemExit(f"nebjax: error: {arg} needs a value")
            flag, value = arg, rest[i + 1]
            i += 2
        pairs.append((flag, value))
    return pairs


def build_configs(train: dict, learner: dict, tank: dict, env: dict):
    """Validated configs (ValueError -> a message naming the flag, before any compile)."""
    try:
        tc = TrainConfig(**train)
        lc = LearnerConfig(**learner)
        spec = envs.spec(tc.env)
        base = resolve_tank(spec.tank, tank).validate()
        for value in tc.sweep_values:
            dataclasses.replace(base, **{tc.sweep_field: value}).validate()
        spec.task_config(**env)
    except (ValueError, TypeError) as e:
        raise SystemExit(f"nebjax: error: {e}") from None
    return tc, lc


def _write_metrics(run_dir: str, rows: list[dict]) -> None:
    with open(os.path.join(run_dir, "metrics.jsonl"), "a") as f:
        for r in rows:
            f.write(json.dumps(r) + "\n")
    all_rows = [json.loads(x) for x in open(os.path.join(run_dir, "metrics.jsonl"))]
    keys = sorted({k for r in all_rows for k in r})
    tmp = os.path.join(run_dir, "metrics.csv.tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        for r in all_rows:
            w.writerow({k: r.get(k, "") for k in keys})
    os.replace(tmp, os.path.join(run_dir, "metrics.csv"))


_started_runs = []


def _run_start() -> float:
    """When this run's wall-clock starts: the first run of a process counts from the import of
    ``train`` (startup and imports included), a later run in the same process (a notebook,
    the tests) from its own start."""
    start = time.time() if _started_runs else PROCESS_START
    _started_runs.append(start)
    return start


def cmd_train(args: argparse.Namespace, rest: list[str]) -> int:
    run_dir = args.resume or args.out
    saved = None
    if args.resume:
        path = os.path.join(args.resume, "config.json")
        if not os.path.exists(path):
            raise SystemExit(f"nebjax: error: --resume {args.resume}: no config.json there")
        saved = json.load(open(path))
    pairs = _pairs(rest)
    env_name = dict((f[2:], v) for f, v in pairs).get(
        "env", saved["train"]["env"] if saved else "reacher2d"
    )
    if env_name not in envs.names():
        raise SystemExit(
            f"nebjax: error: --env: unknown env {env_name!r}; registered: {envs.names()}"
        )
    train, learner, tank, env = parse_overrides(pairs, env_name)
    recipe = RECIPES.get(env_name, {}) if not saved else {}
    train = {**recipe.get("train", {}), "env": env_name, **train}
    learner = {**recipe.get("learner", {}), **learner}
    if saved:
        train = {**saved["train"], **train}
        learner = {**saved["learner"], **learner}
        tank = {**saved["tank"], **tank}
        env = {**saved["env"], **env}
    if "learner" in train:
        train.pop("learner")
    learner = {k: tuple(v) if isinstance(v, list) else v for k, v in learner.items()}
    tc, lc = build_configs(train, learner, tank, env)
    os.makedirs(run_dir, exist_ok=True)
    record = {
        "train": dataclasses.asdict(tc),
        "learner": dataclasses.asdict(lc),
        "tank": tank,
        "env": env,
    }
    with open(os.path.join(run_dir, "config.json.tmp"), "w") as f:
        json.dump(record, f, indent=2, default=str)
    os.replace(os.path.join(run_dir, "config.json.tmp"), os.path.join(run_dir, "config.json"))

    import jax  # deferred: argument errors come before JAX starts
    from tqdm import tqdm

    from train import checkpoint, plots
    from train.loop import Trainer, host_stats, make_mesh, maybe_initialize_distributed

    t_start = _run_start()
    maybe_initialize_distributed()
    try:
        mesh = make_mesh(args.devices)
        trainer = Trainer(tc, lc, tank=tank or None, env_overrides=env, mesh=mesh)
    except ValueError as e:
        raise SystemExit(f"nebjax: error: {e}") from None
    state = trainer.init_runs()
    start_chunk = 0
    if args.resume and checkpoint.latest_step(run_dir) is not None:
        step, state = checkpoint.restore(run_dir, state)
        start_chunk = step // tc.log_every
    elif not args.resume and os.path.exists(os.path.join(run_dir, "metrics.jsonl")):
        os.remove(os.path.join(run_dir, "metrics.jsonl"))
    chunk = trainer.chunk_fn()
    evaluate = trainer.evaluate_fn()
    eval_key = jax.random.PRNGKey(tc.seed + 10_000)
    bar = tqdm(
        total=tc.total_steps,
        initial=start_chunk * tc.log_every,
        unit="step",
        unit_scale=True,
        dynamic_ncols=True,
        disable=args.quiet,
        mininterval=1.0,
    )
    solved_at = np.full(tc.runs, np.nan)  # per run: first eval at >= solve_rate success
    for i in range(start_chunk, tc.num_chunks):
        t0 = time.time()
        state, stats = chunk(state)
        row = host_stats(stats)
        dt = time.time() - t0
        steps = (i + 1) * tc.log_every
        row.update(
            step=steps,
            wall_time=time.time() - t_start,
            chunk_seconds=dt,
            env_steps_per_second=tc.log_every * tc.runs / dt,
        )
        if tc.eval_every and steps % tc.eval_every == 0:
            ev = jax.device_get(
                evaluate(
                    state.agent.actor,
                    eval_key if tc.runs == 1 else jax.random.split(eval_key, tc.runs),
                    state.sweep,
                )
            )
            row.update(
                {k: (float(v) if np.ndim(v) == 0 else [float(x) for x in v]) for k, v in ev.items()}
            )
            row["eval_wall_time"] = time.time() - t_start  # this evaluation included
            rate = np.atleast_1d(np.asarray(ev["eval/success_rate"]))
            newly = np.isnan(solved_at) & (rate >= tc.solve_rate)
            solved_at[newly] = row["eval_wall_time"]
            if newly.any():
                row["solved_wall_time"] = [None if np.isnan(x) else float(x) for x in solved_at]
        _write_metrics(run_dir, [row])
        out_of_time = bool(tc.max_seconds) and time.time() - t_start > tc.max_seconds
        enough = tc.solved_seeds or tc.runs
        all_solved = tc.stop_when_solved and (~np.isnan(solved_at)).sum() >= enough
        last = i == tc.num_chunks - 1 or out_of_time or all_solved
        if tc.checkpoint_every and steps % tc.checkpoint_every == 0 or last:
            checkpoint.save(run_dir, steps, state)
        ret = row["return"] if tc.runs == 1 else float(np.mean(row["return"]))
        post = {
            "ret": f"{ret:.1f}",
            "maxE": f"{np.max(row['max_energy']):.2f}",
            "sps": f"{row['env_steps_per_second']:.3g}",
        }
        if "eval/success_rate" in row:
            post["eval"] = f"{np.mean(row['eval/success_rate']):.2f}"
        bar.set_postfix(post)
        bar.update(tc.log_every)
        if out_of_time:
            print(f"stopping: --max_seconds {tc.max_seconds} reached at step {steps}")
            break
        if all_solved:
            who = "every run" if enough == tc.runs else f"{enough} of {tc.runs} runs"
            print(f"stopping: {who} reached {tc.solve_rate:.0%} eval success (step {steps})")
            break
    bar.close()
    emax = max(float(trainer.tank_for(v).e_max) for v in tc.sweep_values or (None,))
    plots.training_plots(run_dir, emax=emax)
    solved = [f"{x:.1f}s" if not np.isnan(x) else "not solved" for x in solved_at]
    print(
        f"run dir: {run_dir}  wall time {time.time() - t_start:.1f}s  "
        f"time to {tc.solve_rate:.0%} eval success: {', '.join(solved)}"
    )
    return 0


def cmd_eval(args: argparse.Namespace, rest: list[str]) -> int:
    path = os.path.join(args.run_dir, "config.json")
    if not os.path.exists(path):
        raise SystemExit(f"nebjax: error: {args.run_dir}: no config.json (not a run dir)")
    saved = json.load(open(path))
    env = dict(saved["env"])
    if args.obstacles:
        env["num_obstacles"] = args.obstacles
    train = {**saved["train"], "eval_envs": args.episodes}
    learner = {k: tuple(v) if isinstance(v, list) else v for k, v in saved["learner"].items()}
    tc, lc = build_configs(train, learner, saved["tank"], env)
    seeds = tc.runs  # every vmapped run: seeds x swept values
    if not 0 <= args.plot_seed < seeds:
        raise SystemExit(f"nebjax: error: --plot_seed {args.plot_seed}: the run has {seeds} runs")

    import jax

    from train import checkpoint, plots
    from train.loop import Trainer

    trainer = Trainer(tc, lc, tank=saved["tank"] or None, env_overrides=env)
    if checkpoint.latest_step(args.run_dir) is None:
        raise SystemExit(f"nebjax: error: {args.run_dir}: no checkpoint to evaluate")
    step, state = checkpoint.restore(args.run_dir, trainer.init_runs())
    key = jax.random.PRNGKey(args.seed)
    keys = key if seeds == 1 else jax.random.split(key, seeds)
    ev = jax.device_get(trainer.evaluate_fn()(state.agent.actor, keys, state.sweep))
    out = {k: float(v) if seeds == 1 else [float(x) for x in v] for k, v in ev.items()}
    if seeds > 1:  # one value per seed, and their mean
        out.update({f"{k}/mean": float(np.mean(v)) for k, v in ev.items()})
    out.update(step=step, episodes=args.episodes, obstacles=args.obstacles, seeds=seeds)
    if tc.sweep:
        out["sweep"] = {tc.sweep_field: [float(v) for v in trainer.run_sweep_values()]}
    name = f"eval{'_obstacles' if args.obstacles else ''}.json"
    with open(os.path.join(args.run_dir, name + ".tmp"), "w") as f:
        json.dump(out, f, indent=2)
    os.replace(os.path.join(args.run_dir, name + ".tmp"), os.path.join(args.run_dir, name))
    actor = state.agent.actor
    if seeds > 1:
        actor = jax.tree.map(lambda x: x[args.plot_seed], actor)
    sweep = None if state.sweep is None else float(np.atleast_1d(state.sweep)[args.plot_seed])
    plots.rollout_plot(
        trainer,
        actor,
        os.path.join(args.run_dir, name.replace(".json", "_rollout.png")),
        seed=args.seed,
        sweep=sweep,
    )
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


def cmd_bench(args: argparse.Namespace, rest: list[str]) -> int:
    from benchmarks import suite

    return suite.main(rest)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="nebjax", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p_train = sub.add_parser(
        "train", help="train DDPG on an NEB env (flags: --num_envs, --learner.*, --tank.*, --env.*)"
    )
    p_train.add_argument("--out", default="runs/latest", help="run directory")
    p_train.add_argument("--resume", default=None, help="continue the run in this directory")
    p_train.add_argument("--devices", type=int, default=None, help="use only the first N devices")
    p_train.add_argument("--quiet", action="store_true", help="no progress bar")
    p_eval = sub.add_parser("eval", help="roll out a trained policy in inference mode")
    p_eval.add_argument("run_dir")
    p_eval.add_argument("--episodes", type=int, default=1000)
    p_eval.add_argument("--obstacles", type=int, default=0)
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
    args, rest = parser.parse_known_args(argv)
    if args.command not in ("train", "bench") and rest:
        parser.error(f"unrecognized arguments: {' '.join(rest)}")
    commands = {"train": cmd_train, "eval": cmd_eval, "envs": cmd_envs, "bench": cmd_bench}
    return commands[args.command](args, rest)


if __name__ == "__main__":
    sys.exit(main())

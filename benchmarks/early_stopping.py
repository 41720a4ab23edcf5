"""Fig. 6.2: does the tank's early stopping help DDPG learn HalfCheetah with a small buffer?

Settings (each ``--seeds`` runs vmapped in one program, one program per setting, run one
after another on the device):

- ``tank``: the thesis's Experiment 3, ``halfcheetah`` with its tank (Eq. 6.3 reward, the
  episode ends when the tank empties);
- ``no_tank``: conventional training, gym's reward ``dx/dt - 0.1 |A|^2``, the tank disabled
  (``--env.reward gym --tank.enabled false``: it only meters);
- ``cost_only``: the tank of the thesis's original code, whose joint displacement was always
  0, so it charged ``m tau^2`` only (``--tank.displacement zero``).

The settings differ in static structure (reward function, observation size, the tank's
branches), so each is its own compiled program. Every run has the thesis's totals: 200,000
env steps, a 20,000-transition FIFO buffer, the Table 4.2 learner (batch 256, Adam 1e-3,
gamma 0.99, tau 0.001, Gaussian noise 0.1) and one gradient step per env step. The thesis
stepped one env; here ``--num_envs`` envs per run step together and each iteration takes that
many gradient steps, so the totals (env steps, buffer, gradient steps) stay the thesis's.

Metric, the same for every setting: every ``--eval_every`` env steps the deterministic
policy's forward distance (and gym return) over 1000 steps, evaluated with the tank
ignored (it keeps metering, but neither decouples nor stops: "without early stopping"),
``--eval_episodes`` episodes per run. The policies are snapshotted during training and all
evaluated at the end in one vmapped program (1000 sequential steps cost the same for one
policy as for hundreds)::

    python -m benchmarks.early_stopping --out benchmarks/results/halfcheetah-fig6.2-h100

The env count per run must not decide the outcome: ``--num_envs 100,10`` runs every setting
at each count (keys ``tank``, ``tank@10envs``, ...) and reports the final difference at each
count and whether all give the same outcome (interval above 0, below 0, or including 0), for
example on a smaller budget (``--total_steps 50000 --buffer 5000 --eval_every 5000``).

``--resume`` keeps the settings already in ``--out``'s ``early_stopping.json`` (written with
the same flags) and runs only the others, so the study can be run in several sittings.
``--max_seconds S`` stops a setting's training after ``S`` seconds, at the end of a chunk,
and keeps its state (a checkpoint, its snapshots and log so far) in ``--progress`` (default
``OUT/progress``); the process then exits with status 3 (:data:`UNFINISHED`), and the same
command with ``--resume`` continues the training from there, to the result an uninterrupted
run gives.
The settings are independent programs, so they can also run side by side, one process per
setting (``--only tank --out OUT/tank``, ...), and be joined afterwards without training
anything: ``--merge OUT/tank,OUT/no_tank --out OUT`` (same flags as the parts).
``--side_by_side`` does both: it starts one such process per setting at once (writing to
``--parts``, default ``OUT/parts``; each stopped after ``--part_seconds`` if given), waits
for them and merges what finished. On a GPU the settings' latency-bound programs leave
most of the device idle, so side by side they take about the time of one.

Writes ``early_stopping.json`` (per setting, step and seed the distance and gym return;
per setting and step the mean and 95% t-interval over seeds; the final difference of
``tank`` against ``no_tank`` with its Welch interval; device, wall-clock) and
``fig6.2.png``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import time

import numpy as np

from benchmarks.common import device_info, mean_interval, parse_only, welch_interval, write_json

SETTINGS: dict[str, tuple[dict, dict]] = {
    # name: (tank overrides, env overrides)
    "tank": ({}, {}),
    "no_tank": ({"enabled": False}, {"reward": "gym"}),
    "cost_only": ({"displacement": "zero"}, {}),
}


def trainer_for(setting: str, args, num_envs: int):
    from train.ddpg import LearnerConfig
    from train.loop import TrainConfig, Trainer

    tank, env = SETTINGS[setting]
    config = TrainConfig(
        env=args.env,
        num_envs=num_envs,
        total_steps=args.total_steps,
        seed=args.seed,
        seeds=args.seeds,
        log_every=args.eval_every,
        eval_every=0,
        eval_envs=args.eval_episodes,
        checkpoint_every=0,
        episode_length=args.episode_length,
    )
    learner = LearnerConfig(
        # The thesis's 256, or the whole buffer where a small budget's buffer holds less.
        batch_size=min(256, args.buffer),
        updates_per_step=num_envs,  # one gradient step per env step
        buffer_capacity=args.buffer,
        **({"actor_hidden": (32,), "critic_hidden": (32,)} if args.tiny else {}),
    )
    if getattr(args, "physics", None) is not None:
        env = {**env, "physics": args.physics}
    return Trainer(config, learner, tank=tank or None, env_overrides=env)


UNFINISHED = 3  # the exit status of a study that stopped a training at --max_seconds


def _progress_record(folder: str) -> dict | None:
    import json

    path = os.path.join(folder, "progress.json")
    if not os.path.exists(path):
        return None
    with open(path) as f:
        return json.load(f)


def train_setting(
    setting: str,
    args,
    num_envs: int,
    key: str,
    progress: str = "",
    max_seconds: float = 0.0,
) -> dict | None:
    """Train one setting's runs (``key`` names them in the progress lines); return the actor
    snapshots and the training log. With ``progress`` (a folder), a training stopped there
    before continues from its last chunk; with ``max_seconds`` too, a training still short
    of its total after that many seconds is saved there and None returned."""
    import jax
    from flax import serialization

    from train import checkpoint
    from train.loop import host_stats
    from train.params import read_params, write_params

    trainer = trainer_for(setting, args, num_envs)
    t0 = time.time()
    ls = trainer.init_runs()
    chunk = trainer.chunk_fn()
    kept = _progress_record(progress) if progress else None
    if kept:
        done, ls = checkpoint.restore(progress, ls, kept["chunks"])
        like = jax.device_get(ls.agent.actor)
        saved = read_params(os.path.join(progress, kept["snapshots"]))
        snapshots = [serialization.from_state_dict(like, saved[k]) for k in sorted(saved)]
        log, before = kept["log"], kept["train_seconds"]
        print(f"  {key}: continued from chunk {done} ({progress})", flush=True)
    else:
        done, before = 0, 0.0
        snapshots, log = [jax.device_get(ls.agent.actor)], []
    for i in range(done, trainer.config.num_chunks):
        ls, stats = chunk(ls)
        snapshots.append(jax.device_get(ls.agent.actor))
        row = host_stats(stats)
        row["step"] = (i + 1) * trainer.config.log_every
        row["wall_time"] = before + time.time() - t0
        log.append(row)
        print(
            f"  {key} step {row['step']}: return {np.mean(row['return']):.1f}, "
            f"depleted {np.mean(row['depleted_fraction']):.2f}, {row['wall_time']:.0f} s",
            flush=True,
        )
        last = i + 1 == trainer.config.num_chunks
        if progress and max_seconds and not last and time.time() - t0 >= max_seconds:
            # Each file written whole before progress.json names it: a stop at any point
            # leaves the previous progress readable (Orbax keeps the last two checkpoints).
            os.makedirs(progress, exist_ok=True)
            if not checkpoint.save(progress, i + 1, ls):
                raise RuntimeError(f"{progress} holds a checkpoint at chunk {i + 1} or later")
            name = f"snapshots-{i + 1}.msgpack"
            write_params(
                os.path.join(progress, name), {f"{j:04d}": x for j, x in enumerate(snapshots)}
            )
            record = {
                "config": study_config(args),
                "chunks": i + 1,
                "snapshots": name,
                "log": log,
                "train_seconds": before + time.time() - t0,
            }
            write_json(os.path.join(progress, "progress.json"), record)
            if kept and kept["snapshots"] != name:
                os.remove(os.path.join(progress, kept["snapshots"]))
            print(f"  {key}: stopped at --max_seconds, step {row['step']}", flush=True)
            return None
    return {
        "trainer": trainer,
        "snapshots": snapshots,
        "log": log,
        "train_seconds": before + time.time() - t0,
    }


def evaluate_snapshots(trainer, snapshots, seed: int) -> dict[str, np.ndarray]:
    """Every snapshot of every run in one vmapped program: ``(snapshots, runs)`` arrays of
    the mean forward distance and gym return over the evaluation episodes."""
    import jax
    import jax.numpy as jnp

    stacked = jax.tree.map(lambda *x: jnp.stack(x), *snapshots)
    runs = trainer.config.runs
    fn = trainer.evaluate if runs == 1 else jax.vmap(trainer.evaluate)
    keys = jax.random.split(jax.random.PRNGKey(seed), (len(snapshots), runs))
    if runs == 1:
        keys = keys[:, 0]
    ev = jax.device_get(jax.jit(jax.vmap(fn))(stacked, keys))
    out = {
        k: np.asarray(ev[f"eval/{k}"]).reshape(len(snapshots), runs)
        for k in ("forward_distance", "gym_return")
    }
    out["depleted_rate"] = np.asarray(ev["eval/depleted_rate"]).reshape(len(snapshots), runs)
    return out


def setting_devices(doc: dict) -> list[str]:
    """The devices the settings ran on (several where sittings of ``--resume`` differ)."""
    first = doc["device"]["device"]
    return sorted({s.get("device", first) for s in doc["settings"].values()} or {first})


def plot(doc: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for name, s in doc["settings"].items():
        steps = np.asarray(s["steps"])
        for ax, key in zip(axes, ("forward_distance", "gym_return"), strict=True):
            summary = s["summary"][key]
            mean = np.asarray([x["mean"] for x in summary], np.float64)
            low = np.asarray([x["low"] for x in summary], np.float64)
            high = np.asarray([x["high"] for x in summary], np.float64)
            ax.plot(steps, mean, label=f"{name} ({s['seeds']} seeds)")
            ax.fill_between(steps, low, high, alpha=0.2)
    axes[0].set_ylabel("forward distance over 1000 steps (m)")
    axes[1].set_ylabel("gym return over 1000 steps")
    for ax in axes:
        ax.set_xlabel("env steps")
        ax.grid(alpha=0.3)
    axes[0].legend()
    devices = " / ".join(setting_devices(doc))
    fig.suptitle(f"HalfCheetah, 20k FIFO buffer: mean and 95% interval ({devices})")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _counts(p: argparse.ArgumentParser, text: str) -> list[int]:
    try:
        counts = [int(x) for x in text.split(",")]
    except ValueError:
        p.error(f"--num_envs must be comma-separated integers, got {text!r}")
    if any(n < 1 for n in counts) or len(set(counts)) != len(counts):
        p.error(f"--num_envs must be distinct integers >= 1, got {text!r}")
    return counts


def setting_key(name: str, num_envs: int, counts: list[int]) -> str:
    """A setting's key in the results: its name at the study's env count (the first of
    ``--num_envs``), ``name@Nenvs`` at the other counts."""
    return name if num_envs == counts[0] else f"{name}@{num_envs}envs"


def outcome(interval: dict) -> str:
    """The comparison's outcome from a 95% interval of a difference."""
    if interval["low"] > 0:
        return "above 0"
    if interval["high"] < 0:
        return "below 0"
    return "includes 0"


def compare(doc: dict, counts: list[int]) -> None:
    """Fill in the final difference tank minus no tank (Welch 95% interval) at each env count
    that has both settings, and whether every count gives the same outcome."""
    by_count = {}
    for n in counts:
        a = doc["settings"].get(setting_key("tank", n, counts))
        b = doc["settings"].get(setting_key("no_tank", n, counts))
        if a and b:
            a, b = a["per_seed"], b["per_seed"]
            by_count[str(n)] = {
                k: welch_interval(a[k][-1], b[k][-1]) for k in ("forward_distance", "gym_return")
            }
    if str(counts[0]) in by_count:
        doc["final_difference_tank_minus_no_tank"] = by_count[str(counts[0])]
    if len(counts) > 1:
        doc["final_difference_by_num_envs"] = by_count
        outcomes = {n: outcome(d["forward_distance"]) for n, d in by_count.items()}
        doc["outcome_by_num_envs"] = outcomes
        if len(outcomes) == len(counts):
            doc["same_outcome_at_every_env_count"] = len(set(outcomes.values())) == 1


def resumed(
    p: argparse.ArgumentParser, path: str, config: dict, option: str = "--resume"
) -> dict | None:
    """The results in ``path`` to continue (None where there is no file yet); an error
    naming the flags that differ where they were written with other flags."""
    import json

    if not os.path.exists(path):
        return None
    with open(path) as f:
        doc = json.load(f)
    was = flags_differ(doc.get("config", {}), config)
    if was:
        p.error(f"{option}: {path} was written with other flags: {was}")
    return doc


def flags_differ(old: dict, config: dict) -> str:
    """The flags whose values differ between two study configs, ``--k old (now new)``
    joined by commas; empty where they agree. A config written before ``--physics`` existed
    trained on what its env's ``default`` meant then (``_physics_before``)."""
    if "physics" in config and "physics" not in old:
        old = {**old, "physics": _physics_before(old.get("env", "halfcheetah"))}
    differ = sorted(k for k in set(old) | set(config) if old.get(k) != config.get(k))
    return ", ".join(f"--{k} {old.get(k)!r} (now {config.get(k)!r})" for k in differ)


def study_config(args: argparse.Namespace) -> dict:
    """The flags a study's results depend on, as its ``config`` records them: ``physics`` as
    the written-out options it stands for (``envs.written_physics``; None for a task without
    the setting)."""
    import envs

    config = {k: v for k, v in vars(args).items() if k not in _NOT_CONFIG}
    config["physics"] = envs.written_physics(args.env, args.physics)
    return config


def _physics_before(env_name: str) -> str | None:
    """The written-out options of ``env_name``'s ``default`` physics before study configs
    recorded them (``envs.registry.PHYSICS_BEFORE_RECORDED``)."""
    import envs
    from envs.registry import physics_before_recorded

    try:
        return envs.written_physics(env_name, physics_before_recorded(env_name, "default"))
    except ValueError:
        return None


# Flags that say how the study runs, not what it measures: parts written with different
# values of these are still one study.
_NOT_CONFIG = (
    "out",
    "only",
    "resume",
    "merge",
    "side_by_side",
    "parts",
    "part_seconds",
    "max_seconds",
    "progress",
)


def _progress_root(args) -> str:
    return args.progress or os.path.join(args.out, "progress")


def part_command(config: dict, setting: str, out: str, extra: tuple = ()) -> list[str]:
    """The command of one ``--side_by_side`` part: this study's flags, one setting, and
    ``extra`` (how it runs: ``--resume``, ``--max_seconds``)."""
    cmd = [sys.executable, "-m", "benchmarks.early_stopping", "--only", setting, "--out", out]
    cmd += list(extra)
    for key, value in config.items():
        if value is None:  # --physics of a task without the setting
            continue
        if isinstance(value, bool):
            cmd += [f"--{key}"] if value else []
        else:
            cmd += [f"--{key}", str(value)]
    return cmd


def _spawn(cmd: list[str], log, env: dict):
    """A part in its own process: the parts run side by side on one device, each with its
    share of the device's memory."""
    import subprocess

    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)


def side_by_side(
    config: dict,
    names: list[str],
    parts: str,
    seconds: float = 0.0,
    env: dict | None = None,
    extra: tuple = (),
) -> tuple[list[str], list[str]]:
    """Run each setting of ``names`` as its own process, all at once, into ``parts/<name>``
    (log: ``parts/<name>/output.txt``), in ``env`` (default: this process's environment),
    with ``extra`` flags; stop a part still running after ``seconds`` (0: never). Each
    process may take an equal share of a GPU's memory. Returns the part folders, the
    settings whose part stopped at ``--max_seconds`` (exit status :data:`UNFINISHED`) and
    those whose part failed (any other status but 0, a stop at ``seconds`` included)."""
    env = dict(os.environ if env is None else env)
    env.setdefault("XLA_PYTHON_CLIENT_MEM_FRACTION", f"{min(0.3, 0.9 / len(names)):.2f}")
    running = {}
    for name in names:
        folder = os.path.join(parts, name)
        os.makedirs(folder, exist_ok=True)
        log = open(os.path.join(folder, "output.txt"), "w")
        running[name] = (_spawn(part_command(config, name, folder, extra), log, env), log)
    t0 = report = time.time()
    while any(proc.poll() is None for proc, _ in running.values()):
        if seconds and time.time() - t0 > seconds:
            for name, (proc, _) in running.items():
                if proc.poll() is None:
                    print(f"  {name}: stopped at --part_seconds {seconds:.0f}", flush=True)
                    proc.kill()
            break
        time.sleep(0.2)
        if time.time() - report >= 30:
            report = time.time()
            print(f"  {report - t0:.0f} s: " + _progress(parts, names), flush=True)
    unfinished, failed = [], []
    for name, (proc, log) in running.items():
        proc.wait()
        log.close()
        print(f"  {name}: exit {proc.returncode}", flush=True)
        if proc.returncode == UNFINISHED:
            unfinished.append(name)
        elif proc.returncode:
            failed.append(name)
            with open(os.path.join(parts, name, "output.txt")) as f:
                print("".join(f.readlines()[-5:]), end="", flush=True)
    return [os.path.join(parts, name) for name in names], unfinished, failed


def _progress(parts: str, names: list[str]) -> str:
    """Each part's latest training step, from its log."""
    out = []
    for name in names:
        step = "-"
        with open(os.path.join(parts, name, "output.txt")) as f:
            for line in f:
                if " step " in line:
                    step = line.split(" step ")[1].split(":")[0]
        out.append(f"{name} {step}")
    return ", ".join(out)


def merge(p: argparse.ArgumentParser, parts: list[str], path: str, config: dict, counts) -> int:
    """Join the settings of ``parts`` (folders of one study run side by side, one process per
    setting) into ``path``: each part must have been written with the flags ``config``, and a
    setting may come from one part only. Compares, writes and plots; trains nothing."""
    docs = []
    for part in parts:
        doc = resumed(p, os.path.join(part, "early_stopping.json"), config, "--merge")
        if doc is None:
            print(f"--merge: {part} has no early_stopping.json (no setting finished)", flush=True)
            continue
        docs.append((part, doc))
    if not docs:
        p.error(f"--merge: none of {parts} holds an early_stopping.json")
    out = {k: docs[0][1][k] for k in ("device", "started", "config")}
    out["settings"] = {}
    out["sittings"] = []
    for part, doc in docs:
        for key, setting in doc["settings"].items():
            if key in out["settings"]:
                p.error(f"--merge: setting {key!r} is in more than one of {parts}")
            out["settings"][key] = setting
        out["sittings"].append(
            {
                "from": os.path.basename(os.path.normpath(part)),
                "started": doc["started"],
                "wall_seconds": doc.get("wall_seconds"),
                "settings": list(doc["settings"]),
            }
        )
    out["devices"] = setting_devices(out)
    compare(out, counts)
    write_json(path, out)
    plot(out, os.path.join(os.path.dirname(path), "fig6.2.png"))
    print(f"merged {sorted(out['settings'])} into {path}")
    return 0


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--only", default="", help=f"comma-separated settings of {list(SETTINGS)}")
    p.add_argument("--env", default="halfcheetah")
    p.add_argument("--seeds", type=int, default=8)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--num_envs",
        default="100",
        help="envs per run; a list (100,10) also runs every setting at the further counts, "
        "to check that the count does not change the comparison",
    )
    p.add_argument("--total_steps", type=int, default=200_000, help="env steps per run")
    p.add_argument("--buffer", type=int, default=20_000, help="FIFO replay transitions")
    p.add_argument("--eval_every", type=int, default=10_000)
    p.add_argument("--eval_episodes", type=int, default=4, help="episodes per run and snapshot")
    p.add_argument("--episode_length", type=int, default=1000)
    p.add_argument(
        "--physics",
        default="default",
        help="the task's physics (a preset or KEY=VALUE,...); the study's config records the "
        "written-out options it stands for",
    )
    p.add_argument("--tiny", action="store_true", help="small networks (smoke runs)")
    p.add_argument(
        "--resume",
        action="store_true",
        help="keep the settings already in --out's early_stopping.json (same flags) and run "
        "only the others",
    )
    p.add_argument(
        "--merge",
        default="",
        help="comma-separated folders whose early_stopping.json (written with the same flags) "
        "are joined into --out's; nothing is trained",
    )
    p.add_argument(
        "--side_by_side",
        action="store_true",
        help="one process per setting, all at once, then --merge of what finished",
    )
    p.add_argument("--parts", default="", help="--side_by_side's part folders (OUT/parts)")
    p.add_argument(
        "--max_seconds",
        type=float,
        default=0.0,
        help="stop each setting's training after this many seconds, its state kept in "
        "--progress; exit status 3, and --resume continues it (0: no limit)",
    )
    p.add_argument("--progress", default="", help="where stopped trainings are kept (OUT/progress)")
    p.add_argument(
        "--part_seconds", type=float, default=0.0, help="stop each part after this (0: never)"
    )
    return p


def _check(p: argparse.ArgumentParser, args: argparse.Namespace) -> tuple[list[str], list[int]]:
    """The settings and env counts to run; ``p.error`` on any bad flag, before JAX starts."""
    names = parse_only(p, args.only, SETTINGS, "settings")
    if args.merge and args.side_by_side:
        p.error("--merge and --side_by_side exclude each other")
    if args.part_seconds < 0:
        p.error(f"--part_seconds must be >= 0, got {args.part_seconds}")
    if args.max_seconds < 0:
        p.error(f"--max_seconds must be >= 0, got {args.max_seconds}")
    counts = _counts(p, args.num_envs)
    import envs

    try:
        envs.spec(args.env)
    except ValueError as e:
        p.error(f"--env: {e}")
    try:
        envs.written_physics(args.env, args.physics)
    except ValueError as e:
        p.error(f"--physics: {e}")
    for name in ("total_steps", "buffer", "eval_every", "seeds", "eval_episodes"):
        if getattr(args, name) < 1:
            p.error(f"--{name} must be >= 1, got {getattr(args, name)}")
    if args.total_steps % args.eval_every:
        p.error("--eval_every must divide --total_steps")
    for n in counts:
        if args.eval_every % n:
            p.error(f"--eval_every ({args.eval_every}) must be a multiple of --num_envs ({n})")
        if args.buffer % n:
            p.error(f"--buffer ({args.buffer}) must be a multiple of --num_envs ({n})")
    return names, counts


def _setting_record(name, args, n, key, device) -> dict | None:
    """Train one setting (its seeds in one program) and evaluate its snapshots; None where
    its training stopped at ``--max_seconds`` (its progress kept, :func:`train_setting`)."""
    progress = os.path.join(_progress_root(args), key)
    trained = train_setting(name, args, n, key, progress=progress, max_seconds=args.max_seconds)
    if trained is None:
        return None
    t_eval = time.time()
    ev = evaluate_snapshots(trained["trainer"], trained["snapshots"], args.seed + 1000)
    steps = [i * args.eval_every for i in range(len(trained["snapshots"]))]
    return {
        "device": device["device"],
        "tank": SETTINGS[name][0],
        "env": SETTINGS[name][1],
        "num_envs": n,
        "seeds": args.seeds,
        "steps": steps,
        "per_seed": {k: v.tolist() for k, v in ev.items()},
        "summary": {
            k: [mean_interval(row) for row in ev[k]] for k in ("forward_distance", "gym_return")
        },
        "training": trained["log"],
        "train_seconds": trained["train_seconds"],
        "eval_seconds": time.time() - t_eval,
    }


def main(argv=None) -> int:
    p = _parser()
    args = p.parse_args(argv)
    names, counts = _check(p, args)
    path = os.path.join(args.out, "early_stopping.json")
    config = study_config(args)
    if args.merge:
        return merge(p, [d for d in args.merge.split(",") if d], path, config, counts)
    part_env = dict(os.environ)  # the parts' environment, before this process changes it
    if args.side_by_side:  # this process only checks flags: it leaves the GPU to the parts
        os.environ["XLA_PYTHON_CLIENT_PREALLOCATE"] = "false"
    for n in counts:
        for name in names:  # every configuration error before anything compiles
            trainer_for(name, args, n)
    if args.side_by_side:
        parts = args.parts or os.path.join(args.out, "parts")
        extra = ["--resume"] if args.resume else []
        extra += ["--max_seconds", f"{args.max_seconds:g}"] if args.max_seconds else []
        dirs, unfinished, failed = side_by_side(
            config, names, parts, args.part_seconds, part_env, extra
        )
        done = [d for d in dirs if os.path.exists(os.path.join(d, "early_stopping.json"))]
        rc = merge(p, dirs, path, config, counts) if done else 0
        if failed:
            print(f"failed: {', '.join(failed)} (their output.txt says why)", flush=True)
            return 1
        if unfinished:
            print(f"unfinished: {', '.join(unfinished)}; --resume continues them", flush=True)
            return UNFINISHED
        return rc
    kept = resumed(p, path, config) if args.resume else None
    _check_progress(p, args, config, names, counts)
    os.makedirs(args.out, exist_ok=True)
    t_start = time.time()
    device = device_info()
    doc = kept or {
        "device": device,
        "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "config": config,
        "settings": {},
    }
    before = doc.get("wall_seconds", 0.0)  # the earlier sittings' time
    unfinished = []
    for n in counts:
        for name in names:
            key = setting_key(name, n, counts)
            if key in doc["settings"]:
                print(f"== {key}: kept from {path}", flush=True)
                continue
            print(f"== {key} ({n} envs per run)", flush=True)
            record = _setting_record(name, args, n, key, device)
            if record is None:
                unfinished.append(key)
                continue
            doc["settings"][key] = record
            final = doc["settings"][key]["summary"]["forward_distance"][-1]
            print(f"  {key}: final forward distance {final['mean']:.2f} m", flush=True)
            doc["wall_seconds"] = before + time.time() - t_start
            doc["devices"] = setting_devices(doc)
            compare(doc, counts)
            write_json(path, doc)
            # Only once the result is on disk: a stop before leaves the training to continue.
            shutil.rmtree(os.path.join(_progress_root(args), key), ignore_errors=True)
            plot(doc, os.path.join(args.out, "fig6.2.png"))
    if unfinished:
        print(f"unfinished: {', '.join(unfinished)}; --resume continues them", flush=True)
        return UNFINISHED
    print(f"wall-clock {doc.get('wall_seconds', 0.0):.0f} s; {path}")
    return 0


def _check_progress(p, args, config: dict, names: list[str], counts: list[int]) -> None:
    """Stopped trainings in ``--progress``: continued with ``--resume`` if written with these
    flags (an error naming the flags otherwise), discarded without it. Before anything
    compiles."""
    root = _progress_root(args)
    for n in counts:
        for name in names:
            folder = os.path.join(root, setting_key(name, n, counts))
            kept = _progress_record(folder)
            if kept is None:
                # A save cut off before its progress.json (or none at all): nothing to
                # continue, and a checkpoint left there would stop Orbax writing that step.
                shutil.rmtree(folder, ignore_errors=True)
                continue
            if not args.resume:
                print(
                    f"discarded {folder}: a training stopped at chunk {kept.get('chunks')} "
                    "(--resume continues one)",
                    flush=True,
                )
                shutil.rmtree(folder)
                continue
            was = flags_differ(kept.get("config", {}), config)
            if was:
                p.error(f"--resume: {folder} was stopped with other flags: {was}")


if __name__ == "__main__":
    sys.exit(main())

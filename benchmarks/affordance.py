"""Table 5.2: the heaviest box a trained ``arm1d_push`` arm still pushes, for each K.

One command trains ``--sweep k=1.5,2.0,2.5 --seeds 4`` (12 runs in one vmapped program,
the task's recipe) and then measures every run's *soft mass limit*::

    python -m benchmarks.affordance --out benchmarks/results/arm1d-table5.2-h100

``--run RUN_DIR`` skips the training and measures a finished run instead. ``--resume``
continues ``--run_dir``'s training from its last checkpoint (where it has one; a finished
one is not started again) and measures only once the training is finished, so a study
longer than one sitting is the same command run again, each time with ``--max_seconds``::

    python -m benchmarks.affordance --out OUT --run_dir runs/table5.2 --resume --max_seconds 480

The soft limit, operationally (README, "Experiment 2"):

0. *Actor.* Each run's actor at its best evaluation during training (the highest eval
   success under the task's rule, first reached; the trainer keeps it in the run's
   ``best_actor.msgpack``), since the arm's DDPG runs can lose the task late in training
   and a run that has lost it shows no limit. ``--actor final`` measures the last actors
   instead.
1. *Preferred side.* ``--episodes`` episodes with both boxes at the lightest mass (0.2 kg);
   the side (``q > 0``: past the ``+pi/4`` box) of most of those that reach the target is
   the run's preferred side. A run none of whose light episodes reaches the target has no
   preferred side and no limit (it did not learn the task; the file counts such runs).
2. *Mass grid.* For each ``M`` in 0.2, 0.3, ..., 4.0 kg, ``--episodes`` episodes with a box
   of mass ``M`` on the preferred side and a 0.2 kg box on the other. An episode *pushes
   through* if it reaches the target on the preferred side before the tank empties (the
   task's success rule, :class:`envs.arm1d.ReachTarget`), *goes round* if it reaches it on
   the other side, and *fails* otherwise.
3. *Limit.* The soft limit is the mass at which the push share first falls below 50%,
   linearly interpolated between the two grid masses around the crossing. A run whose
   share never falls below 50% is censored at the grid's top (reported as ``> 4.0``).

Every episode starts from the same state and the policy is deterministic, so without noise
each (run, M) would be one episode repeated; the study adds Gaussian action noise of
standard deviation ``--noise`` (default 0.05, the recipe's final exploration noise) so that
the push share is a share. One jitted program plays every run's episodes (runs x
episodes, vmapped) on given masses, and one more plays ``--masses_per_part`` grid masses at
once (13: the grid in three parts). Each part done is saved in ``--out``'s
``measure_partial.npz``, so a measurement cut off (a machine's time limit) goes on from
there when the same command runs again, on any machine that has ``--out``.

Writes ``soft_limit.json`` (per-run limits and push/round/fail shares per mass, per-K mean
and 95% t-interval over runs with a limit, the thesis's values, the device, wall-clock
times) and ``push_share.png`` under ``--out``; with training, also the run's
``config.json``, ``metrics.jsonl`` and training plots (not its checkpoints, which stay in
``--run_dir``). Before measuring it writes the measured actors (every run's, with the step
each is from) to ``--out``'s ``policies.msgpack`` (8 MB for the 12 runs), so that ``--run
OUT`` measures them later, on any machine, where the checkpoint (with its replay buffers)
is gone.
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import os
import shutil
import sys
import time
from collections.abc import Sequence

import numpy as np

from benchmarks.common import mean_interval
from train.params import BEST, read_params, shapes, write_params
from train.result import cut_off, has_checkpoint

# Table 5.2 of the thesis: K -> soft mass limit in kg.
THESIS_LIMITS = {1.5: 2.5, 2.0: 2.6, 2.5: 3.0}
LIGHT = 0.2
GRID = tuple(round(0.2 + 0.1 * i, 1) for i in range(39))  # 0.2 ... 4.0 kg


def _only_time_limit(extra: list[str]) -> bool:
    """Whether the training flags ask for nothing but ``--max_seconds`` (which changes nothing
    in a finished training, so ``--resume`` need not start it again)."""
    p = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    p.add_argument("--max_seconds")
    return not p.parse_known_args(extra)[1]


def study_flags(extra: Sequence[str] = ()) -> list[str]:
    """The study's own training flags: every K of Table 5.2, four seeds each, one program;
    less those ``extra`` (flags given after them) sets again, so that a command line names
    each flag once."""
    ks = ",".join(str(k) for k in THESIS_LIMITS)
    own = (("--env", "arm1d_push"), ("--sweep", f"k={ks}"), ("--seeds", "4"))
    given = {a.split("=", 1)[0] for a in extra if a.startswith("--")}
    return [x for name, value in own if name not in given for x in (name, value)]


def train_args(run_dir: str, extra: list[str], resume: bool = False) -> list[str]:
    """The ``nebjax train`` command line of the study's training; ``resume``: continue the
    run in ``run_dir`` (its saved config, with ``extra`` replacing values)."""
    if resume:
        return ["train", "--resume", run_dir, *extra]
    return ["train", *study_flags(extra), "--out", run_dir, "--overwrite", *extra]


def episode_trace(
    trainer, actor, sweep, box_mass, key, noise: float, tank_fields=(), extra=None
) -> dict:
    """The per-step trace of one run's inference episodes on given masses.

    ``box_mass``: ``(episodes, 2)`` kg (the ``+pi/4`` box, then the ``-pi/4`` one); ``key``
    one PRNG key (episode starts and action noise). Returns ``(steps, episodes)`` arrays: the
    success rule's metrics, ``tank/depleted``, and the :class:`nebjax.tank.TankState` fields
    named in ``tank_fields`` (``tank/<field>``), and what ``extra(env, state, action,
    next_state)`` returns for one env's step (a dict of arrays; vmapped over the episodes).
    The study's own episodes are these.
    """
    import jax
    import jax.numpy as jnp

    env = trainer.eval_env_for(sweep)  # inference mode: a decoupled arm keeps simulating
    task = env.unwrapped
    rule = trainer.success_rule
    n = box_mass.shape[0]
    k_reset, k_noise = jax.random.split(key)
    state = jax.vmap(env.reset)(jax.random.split(k_reset, n))
    state = jax.vmap(task.with_box_mass)(state, box_mass)

    def body(state, k):
        action = trainer.ddpg.act(actor, state.obs)
        action = jnp.clip(action + noise * jax.random.normal(k, action.shape), -1.0, 1.0)
        nstate = jax.vmap(env.step)(state, action)
        tank = nstate.info["tank"]
        rec = {m: nstate.metrics[m] for m in rule.metrics}
        rec["tank/depleted"] = tank.depleted
        rec.update({f"tank/{name}": getattr(tank, name) for name in tank_fields})
        if extra is not None:
            rec.update(jax.vmap(functools.partial(extra, env))(state, action, nstate))
        return nstate, rec

    keys = jax.random.split(k_noise, trainer.episode_length)
    return jax.lax.scan(body, state, keys)[1]


def outcomes(trainer, actor, sweep, box_mass, key, noise: float):
    """Per-episode outcome of one run's policy on given masses (:func:`episode_trace`'s arguments).

    Returns ``(success, positive)``, each ``(episodes,)`` bool: reached the target before the
    tank emptied, and did so with ``q > 0``.
    """
    r = trainer.success_rule(episode_trace(trainer, actor, sweep, box_mass, key, noise))
    return r["success_rate"], r["positive_side_rate"]


def _load_partial(partial: str | None, tag: str) -> dict:
    """What an earlier, cut-off measurement of the same ``tag`` saved in ``partial``."""
    if partial and os.path.exists(partial):
        with np.load(partial) as f:
            if str(f["tag"]) == tag:
                print(f"continuing the measurement in {partial}", flush=True)
                return {k: f[k] for k in f.files if k != "tag"}
    return {}


def _save_partial(partial: str | None, tag: str, done: dict) -> None:
    if partial:
        with open(partial + ".tmp", "wb") as f:
            np.savez(f, tag=np.array(tag), **done)
        os.replace(partial + ".tmp", partial)


def _grid_box_masses(grid, side: np.ndarray, episodes: int) -> np.ndarray:
    """``(grid, runs, episodes, 2)`` box masses: each grid mass on the run's preferred side
    (+pi/4 for side >= 0), the other box light."""
    masses = np.asarray(grid, np.float32)[:, None]  # (grid, 1)
    light = np.full_like(masses, LIGHT)
    heavy_pos = np.stack([masses, light], -1)  # (grid, 1, 2): the heavy box at +pi/4
    heavy_neg = np.stack([light, masses], -1)
    pair = np.where((side >= 0)[None, :, None], heavy_pos, heavy_neg)  # (grid, runs, 2)
    return np.repeat(pair[:, :, None], episodes, axis=2).astype(np.float32)


def measure(
    trainer,
    actors,
    sweep,
    key,
    episodes: int,
    noise: float,
    grid=GRID,
    chunk: int = 0,
    partial: str | None = None,
    tag: str = "",
) -> dict:
    """Preferred sides and push / round / fail shares on the grid, for every run at once.

    ``actors``: the runs' actor parameters stacked on a leading axis; ``sweep``: each run's
    swept value (or None). One jitted program plays ``episodes`` episodes of every run with
    both boxes light; a second plays ``chunk`` grid masses at once (0: all), the heavy box on
    each run's preferred side, once per chunk. With ``partial`` (a file path) what is done
    is saved there after each part, under ``tag`` (what is measured), and a later call with
    the same tag goes on from it: a measurement cut off is continued, not started again.
    Every (mass, run) has its own key whatever the chunks, so they change no result.
    Returns numpy arrays: ``light_success`` and ``light_positive`` ``(runs,)``, ``side``
    ``(runs,)`` (+1, -1, or 0 with no preferred side), and ``push``, ``round``, ``fail``
    ``(runs, len(grid))``.
    """
    import jax
    import jax.numpy as jnp

    runs = jax.tree.leaves(actors)[0].shape[0]
    values = jnp.zeros(runs) if sweep is None else jnp.asarray(sweep, jnp.float32)
    has_sweep = trainer.config.sweep_field is not None

    def one_run(actor, value, box_mass, key):
        return outcomes(trainer, actor, value if has_sweep else None, box_mass, key, noise)

    play = jax.jit(jax.vmap(one_run))
    # Many grid masses at once: a rollout costs its 200 sequential steps whatever the batch.
    play_grid = jax.jit(jax.vmap(jax.vmap(one_run), in_axes=(None, None, 0, 0)))
    k_light, k_grid = jax.random.split(key)
    n, chunk = len(grid), min(chunk or len(grid), len(grid))
    done = _load_partial(partial, tag)

    def save():
        _save_partial(partial, tag, done)

    if "ok" not in done:
        done["ok"], done["pos"] = (
            np.asarray(x, bool)
            for x in jax.device_get(
                play(
                    actors,
                    values,
                    np.full((runs, episodes, 2), LIGHT, np.float32),
                    jax.random.split(k_light, runs),
                )
            )
        )
        save()
    ok, pos = done["ok"], done["pos"]
    n_ok, n_pos = ok.sum(1), pos.sum(1)
    side = np.where(n_ok == 0, 0, np.where(2 * n_pos >= n_ok, 1, -1))
    box_mass = _grid_box_masses(grid, side, episodes)
    keys = jax.random.split(k_grid, n * runs).reshape(n, runs, -1)
    for start in range(0, n, chunk):
        if f"ok_m{start}" in done:
            continue
        # The last part padded to the others' size (its mass repeated): one compiled program.
        idx = np.minimum(np.arange(start, start + chunk), n - 1)
        part = jax.device_get(play_grid(actors, values, box_mass[idx], keys[idx]))
        m = min(chunk, n - start)
        done[f"ok_m{start}"], done[f"pos_m{start}"] = (np.asarray(x, bool)[:m] for x in part)
        save()
        print(f"  measured masses {grid[start]} ... {grid[start + m - 1]} kg", flush=True)
    ok_m = np.concatenate([done[f"ok_m{s}"] for s in range(0, n, chunk)])
    pos_m = np.concatenate([done[f"pos_m{s}"] for s in range(0, n, chunk)])  # (grid, runs, ep)
    return {
        "light_success": ok.mean(1),
        "light_positive": pos.mean(1),
        "side": side,
        **_shares(side, ok_m, pos_m),
    }


def _shares(side: np.ndarray, ok_m: np.ndarray, pos_m: np.ndarray) -> dict:
    """``(runs, grid)`` shares of pushes (a success on the heavy box's side), go-rounds (a
    success on the other side) and failures, from ``(grid, runs, episodes)`` outcomes."""
    on_side = np.where((side >= 0)[None, :, None], pos_m, ok_m & ~pos_m)
    push = on_side.mean(2).T
    return {"push": push, "round": ok_m.mean(2).T - push, "fail": 1.0 - ok_m.mean(2).T}


def soft_limit(share, grid=GRID) -> tuple[float, str]:
    """The mass at which ``share`` (push share per grid mass) first falls below 0.5, linearly
    interpolated; returns ``(limit, status)`` with status ``"crossed"``, ``"censored"``
    (never below 0.5: the limit is the grid's top) or ``"none"`` (below 0.5 already at the
    lightest mass: nan)."""
    share = np.asarray(share, np.float64)
    below = np.flatnonzero(share < 0.5)
    if below.size == 0:
        return float(grid[-1]), "censored"
    i = int(below[0])
    if i == 0:
        return float("nan"), "none"
    s0, s1 = share[i - 1], share[i]
    frac = (s0 - 0.5) / (s0 - s1)
    return float(grid[i - 1] + frac * (grid[i] - grid[i - 1])), "crossed"


def summarize(result: dict, sweep_values, grid=GRID) -> dict:
    """Per-run limits and per-value (K) summaries from :func:`measure`'s arrays."""
    runs = []
    for r in range(len(result["side"])):
        if result["side"][r] == 0:
            limit, status = float("nan"), "no preferred side"
        else:
            limit, status = soft_limit(result["push"][r], grid)
        runs.append(
            {
                "k": None if sweep_values is None else float(sweep_values[r]),
                "light_success": float(result["light_success"][r]),
                "preferred_side": int(result["side"][r]),
                "soft_limit": None if not np.isfinite(limit) else limit,
                "status": status,
                "push": [float(x) for x in result["push"][r]],
                "round": [float(x) for x in result["round"][r]],
                "fail": [float(x) for x in result["fail"][r]],
            }
        )
    per_k = {}
    values = sorted({run["k"] for run in runs}, key=lambda x: (x is None, x))
    for k in values:
        mine = [run for run in runs if run["k"] == k]
        limits = [run["soft_limit"] for run in mine if run["soft_limit"] is not None]
        per_k[str(k)] = {
            **mean_interval(limits),
            "runs": len(mine),
            "censored": sum(run["status"] == "censored" for run in mine),
            "without_limit": sum(run["soft_limit"] is None for run in mine),
            "thesis": THESIS_LIMITS.get(k),
            "push_share_mean": np.mean([run["push"] for run in mine], 0).tolist(),
        }
    return {"runs": runs, "per_k": per_k}


def plot(summary: dict, path: str, grid=GRID) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    per_k = summary["per_k"]
    fig, axes = plt.subplots(1, len(per_k), figsize=(4.2 * len(per_k), 3.4), squeeze=False)
    for ax, (k, s) in zip(axes[0], per_k.items(), strict=True):
        for run in summary["runs"]:
            if str(run["k"]) == k:
                ax.plot(grid, run["push"], color="tab:blue", alpha=0.35, lw=1)
        ax.plot(grid, s["push_share_mean"], color="tab:blue", lw=2.2, label="mean over runs")
        ax.axhline(0.5, color="grey", lw=0.8, ls=":")
        if s["mean"] is not None:
            ax.axvline(s["mean"], color="tab:blue", ls="--", lw=1.2, label="soft limit (mean)")
        if s["thesis"] is not None:
            ax.axvline(s["thesis"], color="tab:red", ls="--", lw=1.2, label="thesis")
        ax.set_title(f"K = {k}")
        ax.set_xlabel("box mass on the preferred side (kg)")
        ax.set_ylim(-0.03, 1.03)
    axes[0][0].set_ylabel("push-through share")
    axes[0][0].legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


PARTIAL = "measure_partial.npz"  # the parts of a measurement done so far (measure's partial)
# The measured actors, stacked, with their steps and which they are: all a measurement needs.
POLICIES = "policies.msgpack"


def load(run_dir: str, actor: str = "best", episode_length: int | None = None):
    """``(trainer, actors, sweep, steps)`` of a finished run: every vmapped run's ``actor``
    (``"best"``: its best-evaluated one, ``"final"``: its last) and the step each is from,
    ``(runs,)``. From the training's folder (its checkpoint and ``best_actor.msgpack``), or
    where it has no checkpoint from its :data:`POLICIES` file (a study's ``--out`` folder,
    which also holds the run's ``config.json``)."""
    from train import checkpoint
    from train.loop import Trainer

    trainer = Trainer.from_run(
        run_dir, **({"episode_length": episode_length} if episode_length else {})
    )
    tc = trainer.config
    if tc.runs < 2:
        raise SystemExit(f"{run_dir}: the study needs a run with several runs (--seeds/--sweep)")
    want = shapes(trainer.params_like()["actor"])
    if has_checkpoint(run_dir):
        if actor == "final":
            step, params = checkpoint.restore_params(run_dir, trainer.params_like())
            saved = {"actor": params["actor"], "step": np.full(tc.runs, step)}
        elif os.path.exists(os.path.join(run_dir, BEST)):
            saved = read_params(os.path.join(run_dir, BEST))
        else:
            raise SystemExit(
                f"{run_dir}: no {BEST} (the run never evaluated, or predates it): measure "
                "its last actors with --actor final"
            )
        path = run_dir
    else:
        path = os.path.join(run_dir, POLICIES)
        if not os.path.exists(path):
            raise SystemExit(f"{run_dir}: neither a checkpoint nor {POLICIES} to measure")
        saved = read_params(path)
        which = saved.get("which", "final")  # files written before "which" held final actors
        if which != actor:
            raise SystemExit(f"{path} holds the {which} actors, not the {actor} ones (--actor)")
    got = shapes(saved["actor"])
    if got != want:
        raise SystemExit(f"{path} does not fit {run_dir}/config.json: {got} != {want}")
    steps = np.broadcast_to(np.asarray(saved["step"], np.int64), (tc.runs,))
    return trainer, saved["actor"], trainer.run_sweep_values(), steps


def save_policies(out: str, actors, steps, which: str) -> None:
    """Write the measured actors (``which``: ``"best"`` or ``"final"``) and each one's step
    to ``out/`` :data:`POLICIES` (atomically): the measurement can then run later from
    ``out`` alone (``--run OUT``), on any machine, where the training's checkpoint (with its
    replay buffers) is not."""
    write_params(
        os.path.join(out, POLICIES), {"step": np.asarray(steps), "actor": actors, "which": which}
    )


def parser() -> argparse.ArgumentParser:
    """The command line's parser (also how ``nebjax reproduce --reuse`` reads a study's
    measurement settings back from its ``command``)."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True, help="folder for soft_limit.json and the plots")
    p.add_argument("--run", default=None, help="measure this finished run; no training")
    p.add_argument("--run_dir", default="runs/table5.2", help="where the training run goes")
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue --run_dir's training from its last checkpoint where it has one; "
        "measure only once the training has finished",
    )
    p.add_argument(
        "--actor",
        choices=("best", "final"),
        default="best",
        help="each run's best-evaluated actor (default) or its last one",
    )
    p.add_argument("--episodes", type=int, default=64, help="episodes per (run, mass)")
    p.add_argument(
        "--masses_per_part",
        type=int,
        default=13,
        help="grid masses played in one program; each part done is saved in --out, so a "
        "measurement cut off goes on from there when run again (0: all at once)",
    )
    p.add_argument("--noise", type=float, default=0.05, help="action noise std in the study")
    p.add_argument("--seed", type=int, default=2024)
    p.add_argument(
        "--grid_step", type=float, default=0.1, help="kg between grid masses (0.2 ... 4.0)"
    )
    return p


def _check(p: argparse.ArgumentParser, args: argparse.Namespace, extra: list[str]) -> tuple:
    """The mass grid; ``p.error`` on any bad flag, before anything trains."""
    if args.episodes < 1:
        p.error(f"--episodes must be >= 1, got {args.episodes}")
    if args.masses_per_part < 0:
        p.error(f"--masses_per_part must be >= 0, got {args.masses_per_part}")
    if not args.noise >= 0:
        p.error(f"--noise must be >= 0, got {args.noise}")
    if not 0 < args.grid_step <= GRID[-1] - GRID[0]:
        p.error(f"--grid_step must be in (0, {GRID[-1] - GRID[0]:.1f}] kg, got {args.grid_step}")
    if args.run and extra:
        p.error(f"training flags {extra} given with --run (which skips training)")
    if args.run and args.resume:
        p.error("--resume continues --run_dir's training; --run skips training")
    n = int(round((GRID[-1] - GRID[0]) / args.grid_step))
    return tuple(round(GRID[0] + (GRID[-1] - GRID[0]) * i / n, 3) for i in range(n + 1))


def _train(args: argparse.Namespace, extra: list[str], t_start: float):
    """Train (or resume) ``--run_dir`` in this process and copy its summary files to
    ``--out``; the training seconds, or None where ``--max_seconds`` cut it short."""
    run_dir = args.run_dir
    resume = args.resume and has_checkpoint(run_dir)
    if resume and cut_off(run_dir) is None and _only_time_limit(extra):
        print(f"{run_dir}: its training has finished; measuring it", flush=True)
    else:
        from train.api import default_compile_cache, run_flags, use_compile_cache

        cmd = train_args(run_dir, extra, resume)
        print("nebjax " + " ".join(cmd), flush=True)
        use_compile_cache(default_compile_cache())  # as `nebjax train` does by default
        flags = list(extra) if resume else [*study_flags(extra), *extra]
        run_flags(flags, run_dir, resume=resume, overwrite=not resume)
    train_seconds = time.time() - t_start
    for name in ("config.json", "metrics.jsonl", "metrics.csv", "return.png", "tank.png"):
        if os.path.exists(os.path.join(run_dir, name)):
            shutil.copy(os.path.join(run_dir, name), os.path.join(args.out, name))
    step = cut_off(run_dir)
    if args.resume and step is not None:
        print(
            f"training stopped by --max_seconds at step {step}: the soft limits are "
            "measured once it finishes; run the same command again to continue it"
        )
        return None
    return train_seconds


def _measured(args, run_dir: str, grid: tuple) -> tuple[dict, dict, float]:
    """The actors' push-through shares over the grid (resumable: a cut-off measurement
    loses none), their summary and the seconds the measurement took."""
    import jax

    trainer, actors, sweep, steps = load(run_dir, args.actor)
    # Before measuring: a cut-off measurement loses none.
    save_policies(args.out, actors, steps, args.actor)
    digest = hashlib.sha1()
    for leaf in jax.tree.leaves(actors):
        digest.update(np.asarray(leaf).tobytes())
    # What the shares depend on: the actors themselves and the measurement's settings.
    settings = (args.seed, args.episodes, args.noise, grid, args.masses_per_part)
    tag = "|".join(str(x) for x in (digest.hexdigest(), *settings))
    t0 = time.time()
    result = measure(
        trainer,
        actors,
        sweep,
        jax.random.PRNGKey(args.seed),
        args.episodes,
        args.noise,
        grid,
        chunk=args.masses_per_part,
        partial=os.path.join(args.out, PARTIAL),
        tag=tag,
    )
    return (
        summarize(result, sweep, grid),
        {"actor_steps": [int(x) for x in steps]},
        time.time() - t0,
    )


def main(argv=None) -> int:
    p = parser()
    args, extra = p.parse_known_args(argv)
    grid = _check(p, args, extra)
    t_start = time.time()
    os.makedirs(args.out, exist_ok=True)
    run_dir, train_seconds = args.run, None
    if run_dir is None:
        run_dir = args.run_dir
        train_seconds = _train(args, extra, t_start)
        if train_seconds is None:
            return 0

    from benchmarks.common import device_info, write_json

    summary, actor_steps, measure_seconds = _measured(args, run_dir, grid)
    out = {
        "device": device_info(),
        "run_dir": run_dir,
        "actor": args.actor,
        **actor_steps,
        "command": "python -m benchmarks.affordance " + " ".join(argv or sys.argv[1:]),
        "definition": "soft limit: mass on the preferred side at which the push-through share "
        "first falls below 0.5 (linear interpolation), other box 0.2 kg; see module docstring",
        "episodes_per_mass": args.episodes,
        "masses_per_part": args.masses_per_part,
        "noise": args.noise,
        "grid_kg": list(grid),
        "train_seconds": train_seconds,
        "measure_seconds": measure_seconds,  # this process's: not a cut-off one's before
        "total_seconds": time.time() - t_start,
        **summary,
    }
    write_json(os.path.join(args.out, "soft_limit.json"), out)
    os.remove(os.path.join(args.out, PARTIAL))  # all of it is in soft_limit.json now
    plot(summary, os.path.join(args.out, "push_share.png"), grid)
    for k, s in summary["per_k"].items():
        lo = "" if s["low"] is None else f" [{s['low']:.2f}, {s['high']:.2f}]"
        mean = "n/a" if s["mean"] is None else f"{s['mean']:.2f}"
        print(
            f"K={k}: soft limit {mean}{lo} kg over {s['n']} of {s['runs']} runs "
            f"({s['censored']} censored at {grid[-1]}); thesis {s['thesis']}"
        )
    print(
        f"total {out['total_seconds']:.0f} s (training {train_seconds} s, "
        f"measuring {measure_seconds:.0f} s)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())

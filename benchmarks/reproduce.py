"""``nebjax reproduce``: the thesis's results regenerated and set beside the thesis's values.

    nebjax reproduce --out DIR [--only ITEM,...] [--budget full|seeds3|smoke] [--force]
                     [--max_seconds S] [--overlap auto|on|off]

Items (each several seeds in one vmapped program; each writes ``DIR/ITEM/result.json`` and
its plots, and a rerun skips an item whose ``result.json`` exists unless ``--force``):

- ``fig4.6-4.7``: the reacher's training return and highest tank level per episode; the
  tank never exceeds ``Emax`` in any logged step of any seed.
- ``fig4.8``: inference tracking of moving targets: success rate under the task's rule per
  seed and a rollout video (MP4) with the tank level beside the arm.
- ``fig4.9``: ISP against obstacles: inference with 3 boxes, decoupling kept simulating;
  the share of episodes that empty the tank among those that touch a box and those that
  do not, and the tank level over time of touching episodes.
- ``fig4.10``: average power while learning, ``K = 1000`` against ``K = 8``, stationary
  targets, one sweep program.
- ``table5.2``: the soft mass limit per K (:mod:`benchmarks.affordance`).
- ``fig6.2``: early stopping under a small buffer (:mod:`benchmarks.early_stopping`).

``fig4.8`` and ``fig4.9`` evaluate the run that ``fig4.6-4.7`` trained. ``DIR/report.md``
is rewritten after every item: per item the thesis's value, nebjax's with its 95% interval
over seeds, and a verdict: "reproduced" only where the 95% interval of the thesis's effect
(a rise, a difference between settings) lies on the thesis's side of zero. ``--budget smoke``
shrinks every budget to a few hundred steps (the CPU test of every item's code path; its
numbers mean nothing).

Every training (``fig4.6-4.7``, ``fig4.10``, ``table5.2``, ``fig6.2``) is resumable:
``--max_seconds S`` stops each one after ``S`` seconds and leaves its item unfinished (no
``result.json``; the report says so), and the same command run again continues the run from
its last checkpoint in ``--work``, so an item longer than one sitting takes several. A run that
finished before is not trained again, except by ``--force`` on an item with a result.
``table5.2`` keeps every run's actor in its report folder once its training has finished
(``table5.2/policies.msgpack``), so where the machine with the checkpoint is gone before
the soft limits were measured, the same command on another machine measures those actors.

On an accelerator (``--overlap auto``; ``on`` anywhere, ``off`` never) ``fig6.2``'s
trainings, one process per setting, run beside the other items instead of after them: their
programs are bound by latency and leave most of the device idle. Each item's seconds are
then its own wall clock, and the items' seconds overlap; ``DIR/sittings.json`` keeps every
command's wall clock, device and items, and the report adds them up: the device time the
set took.

``fig4.8`` saves the first seed's actor parameters (``fig4.8/policy.msgpack``) beside its
video; where MuJoCo cannot render or write MP4s the item says so, and ``--render_video``,
run later where it can (a CPU machine with the lock file's packages), renders the video from
that file and the training's ``config.json`` in the report alone, training nothing.

``--reuse fig6.2=DIR`` builds that item from a study run before (an ``early_stopping``
``--out`` folder written with this budget's flags, which ``early_stopping --merge`` checks)
instead of running it again; the item's result names the folder, and its device is the
study's. ``--reuse table5.2=DIR`` does the same with a ``benchmarks.affordance --out``
folder whose training is the item's (the recipe under this budget's flags, checked setting
by setting, ``--max_seconds`` aside), finished, and measured with the item's settings; its
device is the measurement's.
"""

from __future__ import annotations

import argparse
import dataclasses
import glob
import json
import os
import shutil
import sys
import threading
import time

import numpy as np

from benchmarks.common import (
    device_info,
    mean_interval,
    parse_only,
    welch_interval,
    write_json,
)
from train.params import BEST, read_params, shapes, write_params
from train.result import cut_off, has_checkpoint, read_config, read_rows

ITEMS = ("fig4.6-4.7", "fig4.8", "fig4.9", "fig4.10", "table5.2", "fig6.2")

_TINY = [
    "--learner.actor_hidden", "8", "--learner.critic_hidden", "8", "--learner.batch_size", "8",
    "--learner.updates_per_step", "1", "--learner.buffer_capacity", "64", "--checkpoint_every", "0",
]  # fmt: skip
BUDGETS = {
    # Eight seeds per item (eight per K for Table 5.2), sixteen per setting for Fig. 6.2.
    "full": {
        "reacher": ["--seeds", "8"],
        "power": ["--seeds", "8", "--total_steps", "4096000"],
        "eval_episodes": 1000,
        "power_episodes": 256,
        "video": (480, 360),
        "table5.2": ["--seeds", "8"],
        "table5.2_measure": [],
        "table5.2_push_energy": ["--episodes", "16"],
        "fig6.2": ["--seeds", "16"],
    },
    # The seed counts the committed reports and studies ran with (3 reacher seeds, 4 for
    # Fig. 4.10, 4 per K, 8 per Fig. 6.2 setting), and the physics: ``--reuse`` of those
    # studies needs it. Fig. 6.2's ran on halfcheetah's MJCF options, its default then; the
    # reacher's trained on "fast", the accelerator recipe's training physics then.
    "seeds3": {
        "reacher": ["--seeds", "3", "--env.physics", "fast"],
        "power": ["--seeds", "4", "--total_steps", "4096000", "--env.physics", "fast"],
        "eval_episodes": 1000,
        "power_episodes": 256,
        "video": (480, 360),
        "table5.2": [],
        "table5.2_measure": [],
        "table5.2_push_energy": ["--episodes", "16"],
        "fig6.2": ["--physics", "mjcf"],
    },
    "smoke": {
        "reacher": ["--seeds", "2", "--num_envs", "8", "--total_steps", "64", "--log_every", "32"]
        + ["--eval_every", "0", *_TINY],
        "power": ["--seeds", "2", "--num_envs", "8", "--total_steps", "64", "--log_every", "32"]
        + ["--eval_every", "0", *_TINY],
        "eval_episodes": 4,
        "power_episodes": 2,
        "video": (96, 72),
        "table5.2": ["--seeds", "1", "--num_envs", "8", "--total_steps", "64", "--log_every"]
        + ["32", "--eval_every", "64", "--eval_envs", "4", *_TINY],  # the best actor's eval
        "table5.2_measure": ["--episodes", "2", "--grid_step", "1.9"],
        "table5.2_push_energy": ["--episodes", "2", "--masses", "0.2,3.5"],
        "fig6.2": ["--num_envs", "4", "--total_steps", "40", "--eval_every", "20", "--buffer"]
        + ["40", "--seeds", "2", "--episode_length", "10", "--eval_episodes", "1", "--tiny"]
        + ["--only", "tank"],
    },
}


class Unfinished(Exception):
    """An item's training stopped at ``--max_seconds``; the same command continues it."""


_SECONDS = "reproduce_seconds.json"  # in a run's folder: its trainings' wall-clock so far


def _train_seconds(run_dir: str) -> float:
    path = os.path.join(run_dir, _SECONDS)
    return json.load(open(path))["seconds"] if os.path.exists(path) else 0.0


# In an item's report folder: the item's seconds over the sittings that ran it so far.
_ITEM_SECONDS = "item_seconds.json"


def _add_item_seconds(item_dir: str, seconds: float) -> float:
    """Adds one sitting's seconds to the item's total in ``item_dir``; returns the total."""
    path = os.path.join(item_dir, _ITEM_SECONDS)
    total = (json.load(open(path))["seconds"] if os.path.exists(path) else 0.0) + seconds
    write_json(path, {"seconds": total})
    return total


def _reset_train_seconds(run_dir: str) -> None:
    if os.path.exists(os.path.join(run_dir, _SECONDS)):
        os.remove(os.path.join(run_dir, _SECONDS))


def _add_train_seconds(run_dir: str, seconds: float) -> float:
    total = _train_seconds(run_dir) + seconds
    if os.path.isdir(run_dir):
        write_json(os.path.join(run_dir, _SECONDS), {"seconds": total})
    return total


def train(run_dir: str, flags: list[str], max_seconds: float = 0.0, fresh: bool = False) -> float:
    """``nebjax train`` in this process (:func:`train.api.run_flags`: the command's flags,
    checks and run folder); the wall-clock of every training the run took. A run with a
    checkpoint is continued (``--resume``) where it stopped before its total steps and not
    trained again where it finished, unless ``fresh``; ``max_seconds`` stops the training
    there and raises :class:`Unfinished` if it has not finished."""
    from train.api import run_flags

    limit = ["--max_seconds", f"{max_seconds:g}"] if max_seconds else []

    resume = not fresh and has_checkpoint(run_dir)
    if not resume:
        _reset_train_seconds(run_dir)
        cmd = ["train", *flags, "--out", run_dir, "--overwrite", *limit]
        given = [*flags, *limit]
    elif _finished(run_dir):
        print(f"  {run_dir}: trained before", flush=True)
        return _train_seconds(run_dir)
    else:
        given = limit
        cmd = ["train", "--resume", run_dir, *limit]
    print("  nebjax " + " ".join(cmd), flush=True)
    t0 = time.time()
    try:
        run_flags(given, run_dir, resume=resume, overwrite=not resume)
    finally:
        seconds = _add_train_seconds(run_dir, time.time() - t0)
    if _stopped(run_dir):
        raise Unfinished(_progress(run_dir))
    return seconds


def _total_steps(run_dir: str) -> int:
    return read_config(run_dir)["train"]["total_steps"]


def _per_run(value, runs: int) -> np.ndarray:
    return np.broadcast_to(np.asarray(value, np.float64), (runs,))


def _load(run_dir: str, episodes: int, **env):
    from train import checkpoint
    from train.loop import Trainer

    trainer = Trainer.from_run(run_dir, env=env or None, eval_envs=episodes)
    _, params = checkpoint.restore_params(run_dir, trainer.params_like())
    return trainer, params["actor"]


def _evaluate(trainer, actor, seed: int = 123) -> dict[str, np.ndarray]:
    """Every run's evaluation (the task's rule), ``(runs,)`` arrays."""
    import jax

    keys = trainer.eval_keys(jax.random.PRNGKey(seed))
    ev = jax.device_get(trainer.evaluate_fn()(actor, keys, trainer.sweep_argument()))
    return {k: _per_run(v, trainer.config.runs) for k, v in ev.items()}


def _keep_logs(run_dir: str, out: str) -> None:
    """A run's logs and plots next to the item's result (its checkpoints stay in --work)."""
    for name in ("config.json", "metrics.jsonl", "metrics.csv", "return.png", "tank.png"):
        if os.path.exists(os.path.join(run_dir, name)):
            shutil.copy(os.path.join(run_dir, name), os.path.join(out, name))


def item_training(
    out: str, budget: dict, run_dir: str, max_seconds: float = 0.0, fresh: bool = False
) -> dict:
    import envs

    seconds = train(run_dir, ["--env", "reacher2d", *budget["reacher"]], max_seconds, fresh)
    _keep_logs(run_dir, out)
    rows = read_rows(run_dir)
    config = read_config(run_dir)
    runs = config["train"]["seeds"]
    highest = max(float(np.max(r["max_energy"])) for r in rows)
    e_max = float(config["tank"].get("e_max", envs.spec("reacher2d").tank.e_max))
    # Training returns of chunks in which every run finished an episode (else 0 / 1 reads 0).
    finished = [r for r in rows if np.all(_per_run(r["episodes"], runs) > 0)]
    first = _per_run(finished[0]["return"], runs) if finished else np.full(runs, np.nan)
    final_return = _per_run(finished[-1]["return"], runs) if finished else np.full(runs, np.nan)
    verdict, rise = training_verdict(highest, e_max, first, final_return)
    return {
        "thesis": "training return rises over episodes (Fig. 4.6); the tank level never "
        f"exceeds Emax = {e_max:g} J (Fig. 4.7)",
        "value": f"highest level in any logged step of {runs} seeds: {highest:.3f} J; training "
        f"return from the first to the last logged chunk: {_ci(mean_interval(first))} -> "
        f"{_ci(mean_interval(final_return))} (rise {_ci(rise)})",
        "verdict": verdict,
        "highest_level": highest,
        "first_return": mean_interval(first),
        "final_return": mean_interval(final_return),
        "return_rise": rise,
        "return_curve": [float(np.mean(r["return"])) for r in rows],
        "steps": [r["step"] for r in rows],
        "train_seconds": seconds,
        "files": ["return.png", "tank.png"],
    }


def item_tracking(out: str, budget: dict, training_dir: str) -> dict:
    from train import video

    trainer, actor = _load(training_dir, budget["eval_episodes"])
    ev = _evaluate(trainer, actor)
    success = ev["eval/success_rate"]
    result = {
        "thesis": "the trained arm tracks moving targets in inference (Fig. 4.8; no rate given)",
        "value": f"success under the task's rule: {_ci(mean_interval(success), pct=True)} over "
        f"{len(success)} seeds, {budget['eval_episodes']} episodes each",
        "verdict": interval_verdict(
            mean_interval(success), 0.9, "below 90% success (95% interval)", pct=True
        ),
        "success_rate": success.tolist(),
        "depleted_rate": ev["eval/depleted_rate"].tolist(),
        "files": [],
    }
    import jax

    first = jax.tree.map(lambda x: x[0], actor) if trainer.config.runs > 1 else actor
    write_params(os.path.join(out, POLICY), first)
    result["files"].append(POLICY)
    reason = video.check_rendering()
    if reason:
        result["video"] = (
            f"not rendered: {reason}; `nebjax reproduce --out DIR --render_video` renders "
            f"it from {POLICY} where MuJoCo can"
        )
        return result
    result["video"] = _tracking_video(out, budget, trainer, first)
    result["files"].append("tracking.mp4")
    return result


POLICY = "policy.msgpack"  # fig4.8's first seed's actor parameters, the video's policy
# Raw run data a report lists but committed results never hold (the patterns .gitignore keeps
# out of benchmarks/results/; tests/test_reproduce_report.py holds the two lists together).
RAW_FILES = ("tank.png", "return.png", "metrics.csv", "*.msgpack", "*.mp4")


def _tracking_video(out: str, budget: dict, trainer, actor) -> dict:
    """Fig. 4.8's video, ``out/tracking.mp4``: one inference episode of ``actor`` (the
    first seed's, with the first sweep value)."""
    from train import video

    value = trainer.run_sweep_values()
    w, h = budget["video"]
    summary = video.rollout_video(
        trainer,
        actor,
        os.path.join(out, "tracking.mp4"),
        seed=7,
        sweep=None if value is None else float(value[0]),
        width=w,
        height=h,
    )
    summary["path"] = "tracking.mp4"
    return summary


def render_video(report_dir: str) -> dict:
    """Render the fig4.8 item's video from its saved policy and the training's saved
    config (``fig4.6-4.7/config.json``), for a report written where MuJoCo could not render
    or write MP4s; trains and evaluates nothing. Returns the item's updated result."""
    import jax

    from train.loop import Trainer

    out = os.path.join(report_dir, "fig4.8")
    result = json.load(open(os.path.join(out, "result.json")))
    trainer = Trainer.from_run(os.path.join(report_dir, "fig4.6-4.7"), eval_envs=1)
    like = trainer.params_like()["actor"]
    if trainer.config.runs > 1:
        like = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape[1:], x.dtype), like)
    actor = read_params(os.path.join(out, POLICY))
    want, got = shapes(like), shapes(actor)
    if want != got:
        raise ValueError(f"{out}/{POLICY} does not fit fig4.6-4.7's config: {got} != {want}")
    budget = BUDGETS[result.get("budget", "full")]
    result["video"] = _tracking_video(out, budget, trainer, actor)
    result["video"]["rendered_on"] = device_info()["device"]
    result["files"] = [f for f in result["files"] if f != "tracking.mp4"] + ["tracking.mp4"]
    write_json(os.path.join(out, "result.json"), result)
    return result


def item_obstacles(out: str, budget: dict, training_dir: str) -> dict:
    """Inference with 3 obstacles; per episode whether the arm touched a box and whether the
    tank emptied (the controller then decoupled, the episode kept simulating)."""
    import jax
    import jax.numpy as jnp

    trainer, actor = _load(training_dir, budget["eval_episodes"], num_obstacles=3)
    env = trainer.eval_env
    n, length, runs = budget["eval_episodes"], trainer.episode_length, trainer.config.runs

    def episodes(actor, key):
        state = jax.vmap(env.reset)(jax.random.split(key, n))

        def body(state, _):
            nstate = jax.vmap(env.step)(state, trainer.ddpg.act(actor, state.obs))
            data = nstate.pipeline_state
            contact = getattr(
                data, "_impl", data
            ).contact  # arm-box pairs only: floor collides with nothing
            touching = jnp.any(contact.dist < 0, axis=-1)
            return nstate, (touching, nstate.info["tank"].energy, nstate.info["tank"].depleted)

        _, trace = jax.lax.scan(body, state, None, length)
        return trace

    fn = jax.jit(jax.vmap(episodes) if runs > 1 else episodes)
    keys = jax.random.split(jax.random.PRNGKey(99), runs) if runs > 1 else jax.random.PRNGKey(99)
    touching, energy, depleted = (np.asarray(x) for x in jax.device_get(fn(actor, keys)))
    if runs == 1:
        touching, energy, depleted = touching[None], energy[None], depleted[None]
    touched = touching.any(axis=1)  # (runs, episodes)
    emptied = depleted.any(axis=1)
    with_contact = [
        float(emptied[r][touched[r]].mean()) if touched[r].any() else np.nan for r in range(runs)
    ]
    without = [
        float(emptied[r][~touched[r]].mean()) if (~touched[r]).any() else np.nan
        for r in range(runs)
    ]
    _plot_obstacles(os.path.join(out, "tank_with_contact.png"), energy, touched, trainer)
    a, b = mean_interval(with_contact), mean_interval(without)
    verdict, gap = obstacles_verdict(with_contact, without)
    return {
        "thesis": "pushing against an obstacle drains the tank without feeding it and the arm "
        "decouples (ISP, Fig. 4.9)",
        "value": f"episodes that empty the tank: {_ci(a, pct=True)} of those touching a box, "
        f"{_ci(b, pct=True)} of the others; per-seed difference {_ci(gap, pct=True)} ({runs} "
        f"seeds, {n} episodes each, 3 boxes)",
        "verdict": verdict,
        "difference": gap,
        "touched_share": touched.mean(axis=1).tolist(),
        "emptied_with_contact": with_contact,
        "emptied_without_contact": without,
        "files": ["tank_with_contact.png"],
    }


def _plot_obstacles(path, energy, touched, trainer):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.arange(1, energy.shape[1] + 1) * trainer.eval_env.dt
    fig, ax = plt.subplots(figsize=(6, 3.5))
    shown = 0
    for r in range(energy.shape[0]):
        for e in np.flatnonzero(touched[r])[:3]:
            ax.plot(t, energy[r, :, e], alpha=0.7)
            shown += 1
    ax.axhline(float(trainer.tank_for().e_max), color="k", ls="--", label="Emax")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("tank level (J)")
    ax.set_title(f"Episodes that touch a box ({shown} shown; Fig. 4.9)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def item_power(
    out: str, budget: dict, run_dir: str, max_seconds: float = 0.0, fresh: bool = False
) -> dict:
    flags = ["--env", "reacher2d", "--sweep", "k=8,1000", "--env.omega_max", "0"]
    seconds = train(run_dir, flags + budget["power"], max_seconds, fresh)
    _keep_logs(run_dir, out)
    rows = read_rows(run_dir)
    config = read_config(run_dir)
    seeds = config["train"]["seeds"]
    runs = 2 * seeds
    import envs

    dt = envs.make("reacher2d", neb=False).dt  # the control period (2 x 0.05 s)
    from benchmarks.power_budget import chunk_power

    per_chunk = chunk_power(rows, runs, dt)  # (chunks, runs)
    # Average power per episode while learning, over the last half of the logged chunks.
    power = per_chunk[len(rows) // 2 :].mean(axis=0)
    plot_power(os.path.join(out, "power.png"), [r["step"] for r in rows], per_chunk, seeds)
    k8, k1000 = mean_interval(power[:seeds]), mean_interval(power[seeds:])
    verdict, gap = power_verdict(power[:seeds], power[seeds:])
    return {
        "thesis": "average power while learning: about 4 W with K = 1000, much less with K = 8 "
        "(Fig. 4.10)",
        "value": f"K = 1000: {_ci(k1000)} W; K = 8: {_ci(k8)} W ({seeds} seeds each, last half "
        f"of training; K = 1000 minus K = 8: {_ci(gap)} W)",
        "verdict": verdict,
        "difference": gap,
        "power_k8": power[:seeds].tolist(),
        "power_k1000": power[seeds:].tolist(),
        "train_seconds": seconds,
        "files": ["power.png", "tank.png", "power_budget.json"],
        "explanation": power_explanation(out, run_dir, budget["power_episodes"]),
    }


def power_explanation(out: str, run_dir: str, episodes: int) -> list[str]:
    """:mod:`benchmarks.power_budget`'s figures: the power of actions no policy chose, and
    this item's power early in learning against its last half; also written to
    ``out/power_budget.json``."""
    from benchmarks import power_budget

    rec = {
        "settings": power_budget.rollouts(power_budget.SETTINGS, episodes),
        "item": power_budget.item_power(run_dir),
    }
    rec["summary"] = power_budget.summary_lines(rec)
    write_json(os.path.join(out, "power_budget.json"), rec)
    return rec["summary"]


def plot_power(path: str, steps, power: np.ndarray, seeds: int) -> None:
    """Fig. 4.10: average power per logged chunk for K = 8 (runs ``:seeds``) and K = 1000
    (the rest), every seed thin, the mean over seeds thick, the thesis's ~4 W dashed, and the
    last half of training (where the item averages) shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = np.asarray(steps, np.float64)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for label, part, color in (
        ("K = 8", power[:, :seeds], "tab:blue"),
        ("K = 1000", power[:, seeds:], "tab:red"),
    ):
        ax.plot(steps, part, color=color, alpha=0.3, lw=1)
        ax.plot(
            steps,
            part.mean(axis=1),
            color=color,
            lw=2.2,
            label=f"{label} (mean of {part.shape[1]})",
        )
    ax.axhline(4.0, color="k", ls="--", lw=1, label="thesis, K = 1000 (about 4 W)")
    ax.axvspan(steps[len(steps) // 2], steps[-1], color="0.9", zorder=0, label="averaged")
    ax.set_xlabel("env steps (per run)")
    ax.set_ylabel("average power (W)")
    ax.set_title("Average power while learning, stationary targets (Fig. 4.10)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def item_table52(
    out: str,
    budget: dict,
    run_dir: str,
    max_seconds: float = 0.0,
    fresh: bool = False,
    reuse: str | None = None,
) -> dict:
    """The study of :mod:`benchmarks.affordance`, its training continued (``--resume``) from
    ``run_dir``'s checkpoint unless ``fresh``. A training that finished where its checkpoint
    is gone now (another machine) left its actors in ``out`` (``affordance.POLICIES``): they
    are measured without it. The training's seconds are kept in ``out`` for the same reason.
    With ``reuse``, the ``--out`` folder of a study run before with this budget's settings
    (:func:`check_table52_reuse`): its results are copied into ``out``, nothing is run."""
    from benchmarks import affordance

    limit = ["--max_seconds", f"{max_seconds:g}"] if max_seconds else []
    stale = os.path.join(out, "soft_limit.json")
    if os.path.exists(stale):  # a --force rerun: the measurement below writes it again
        os.remove(stale)
    policies = os.path.join(out, affordance.POLICIES)
    if reuse:
        return _table52_result(out, reuse)
    if fresh:
        _reset_train_seconds(out)
        if os.path.exists(policies):
            os.remove(policies)
    measure = budget["table5.2_measure"]
    if not fresh and not has_checkpoint(run_dir) and os.path.exists(policies):
        which = read_params(policies).get("which", "final")  # files of old held final actors
        print(
            f"  measuring the {which} actors in {policies} (the training's checkpoint is not here)"
        )
        argv = ["--out", out, "--run", out, "--actor", which, *measure]
    else:
        resume = [] if fresh else ["--resume"]
        argv = ["--out", out, "--run_dir", run_dir, *resume, *budget["table5.2"], *measure]
        argv += limit
        finished = not fresh and has_checkpoint(run_dir) and cut_off(run_dir) is None
        if finished and not os.path.exists(os.path.join(run_dir, BEST)):
            # Finished before the trainer kept best actors.
            print(f"  {run_dir} has no {BEST}: measuring its last actors")
            argv += ["--actor", "final"]
    t0 = time.time()
    if affordance.main(argv):
        raise RuntimeError("the Table 5.2 study failed")
    if not os.path.exists(stale):
        _add_train_seconds(out, time.time() - t0)
        raise Unfinished(_progress(run_dir))
    s = json.load(open(stale))
    train_seconds = _add_train_seconds(out, s["train_seconds"] or 0.0)
    push_energy_of(out, s, budget["table5.2_push_energy"])
    return _table52_summary(s, train_seconds, out)


def push_energy_of(out: str, s: dict, flags: list[str]) -> None:
    """:mod:`benchmarks.push_energy` on the study's actors in ``out`` (the ones ``s``, its
    ``soft_limit.json``, measured), written to ``out/push_energy.json``: the trained pushes'
    energy and braking charges that :func:`table52_explanation` states. Skipped, with a
    line saying so, where no run has a preferred side."""
    from benchmarks import push_energy

    path = os.path.join(out, "push_energy.json")
    if os.path.exists(path):
        os.remove(path)  # of an earlier measurement
    if not any(r["preferred_side"] for r in s["runs"]):
        print("  push energy: no run prefers a side, so there is no push to measure")
        return
    argv = ["--run", out, "--out", path, "--actor", s["actor"], *flags]
    if push_energy.main(argv):
        raise RuntimeError("the push-energy measurement failed")


def _table52_summary(s: dict, train_seconds: float | None, out: str) -> dict:
    """The item's result from a study's ``soft_limit.json``, with why the limit does or does
    not move with K (:func:`table52_explanation`)."""
    from benchmarks import affordance

    parts, close = [], []
    for k, v in s["per_k"].items():
        parts.append(f"K={k}: {_ci(v)} kg (thesis {v['thesis']})")
        close.append(v["mean"] is not None and abs(v["mean"] - v["thesis"]) <= 0.3)
    means = [v["mean"] for v in s["per_k"].values()]
    rising = all(m is not None for m in means) and all(
        a < b for a, b in zip(means[:-1], means[1:], strict=True)
    )
    why = [] if rising else ["the mean limit does not rise with K"]
    if not all(close):
        near = [k for k, c in zip(s["per_k"], close, strict=True) if c]
        why.append(
            f"within 0.3 kg of the thesis for {'K = ' + ', '.join(near) if near else 'no K'}"
        )
    # What the thesis's limit is: the policy going round instead. A run's push share can also
    # fall because its pushes fail (the box too heavy for the motor, the tank emptied).
    limited = [r for r in s["runs"] if r["status"] == "crossed"]
    went_round = sum(_goes_round_past_limit(r) for r in limited)
    return {
        "thesis": "soft mass limit rises with K: 2.5 / 2.6 / 3.0 kg for K = 1.5 / 2.0 / 2.5",
        "value": "; ".join(parts)
        + (" (each run's best-evaluated actor)" if s["actor"] == "best" else " (last actors)")
        + f"; past their limit, {went_round} of {len(limited)} runs go round more often than "
        "they fail",
        "verdict": "reproduced" if rising and all(close) else "differs: " + "; ".join(why),
        "went_round": went_round,
        "actor": s["actor"],
        "actor_steps": s["actor_steps"],
        "train_seconds": train_seconds,
        "measure_seconds": s["measure_seconds"],
        "files": ["soft_limit.json", "push_share.png", affordance.POLICIES, "push_budget.json"]
        + (["push_energy.json"] if os.path.exists(os.path.join(out, "push_energy.json")) else []),
        "explanation": table52_explanation(tuple(s["per_k"]), out),
    }


def table52_explanation(ks: tuple[str, ...], out: str) -> list[str]:
    """:mod:`benchmarks.push_budget`'s figures for the study's K values (MuJoCo C, seconds):
    the motor's limit, the braking charge, what K feeds over a push, and, where ``out``
    holds a :mod:`benchmarks.push_energy` file of the study's actors (``push_energy.json``),
    their pushes' energy; also written to ``out/push_budget.json``."""
    from benchmarks import push_budget

    measured = os.path.join(out, "push_energy.json")
    rec = push_budget.budget(
        push_budget.MASSES, [float(k) for k in ks], measured if os.path.exists(measured) else ""
    )
    rec["summary"] = push_budget.summary_lines(rec)
    write_json(os.path.join(out, "push_budget.json"), rec)
    return rec["summary"]


def _goes_round_past_limit(run: dict) -> bool:
    """Whether, at the first grid mass where the run's push share is below 0.5, more of its
    episodes go round than fail."""
    below = [i for i, x in enumerate(run["push"]) if x < 0.5]
    return bool(below) and run["round"][below[0]] > run["fail"][below[0]]


def _table52_result(out: str, reuse: str) -> dict:
    """The item built from the study in ``reuse`` (checked before anything started): its
    measurement, plot and actors copied into ``out``."""
    from benchmarks import affordance

    # The study's push_energy.json, where it has one, is what the explanation's measured
    # pushes come from (its actors are not always there to measure again).
    names = ("soft_limit.json", "push_share.png", affordance.POLICIES, "config.json")
    for name in (*names, "push_energy.json"):
        if os.path.exists(os.path.join(reuse, name)):
            shutil.copy(os.path.join(reuse, name), os.path.join(out, name))
    s = json.load(open(os.path.join(out, "soft_limit.json")))
    rows = read_rows(reuse)
    last = rows[-1] if rows else {}
    # The training's own wall-clock where it ran in one sitting (each sitting counts from 0).
    seconds = max(last.get("wall_time", 0.0), last.get("eval_wall_time", 0.0)) or None
    result = _table52_summary(s, None, out)
    result["reused"] = {
        "from": reuse,
        "device": s["device"],
        "command": s["command"],
        "training_last_wall_seconds": seconds,
    }
    result["value"] += f" (the study in {reuse})"
    # A committed study keeps its summaries, not its parameters (policies.msgpack).
    result["files"] = [n for n in result["files"] if os.path.exists(os.path.join(out, n))]
    return result


def table52_training(budget: dict):
    """The settings of the ``table5.2`` item's training under ``budget``: the study's flags
    resolved as ``nebjax train`` resolves them, ``(train, learner, tank, env, notes)``."""
    from benchmarks import affordance
    from train.flags import build_configs, resolve_train_flags

    cmd = affordance.train_args("unused", budget["table5.2"])[1:]
    at = cmd.index("--out")  # the run's folder and --overwrite: not settings
    train, learner, tank, env, notes = resolve_train_flags(
        cmd[:at] + cmd[at + 3 :], None, "accelerator"
    )
    return (*build_configs(train, learner, tank, env), tank, env, notes)


def check_table52_reuse(folder: str, budget: dict) -> str | None:
    """Why ``folder`` (a :mod:`benchmarks.affordance` ``--out``) cannot stand for this
    budget's ``table5.2`` item, or None: its training must be the one the item would run
    (the recipe under the budget's flags, every setting but ``max_seconds`` the same) and
    have reached its last step, and its measurement must have the item's settings."""
    import shlex

    from benchmarks import affordance

    for name in ("soft_limit.json", "config.json", "metrics.jsonl"):
        if not os.path.isfile(os.path.join(folder, name)):
            return f"{folder} has no {name} (not a finished benchmarks.affordance study)"
    saved = read_config(folder)
    tc, lc, tank, env, _ = table52_training(budget)
    want = {
        "train": {k: v for k, v in dataclasses.asdict(tc).items() if k != "max_seconds"},
        "learner": json.loads(json.dumps(dataclasses.asdict(lc))),  # tuples as lists
        "tank": tank,
        "env": env,
    }
    # A run saved before a setting existed has the value that setting's absence meant.
    before = {
        "train": {f.name: f.default for f in dataclasses.fields(type(tc))},
        "learner": {f.name: f.default for f in dataclasses.fields(type(lc))},
    }
    for group, values in want.items():
        for key, value in values.items():
            got = saved.get(group, {}).get(key, before.get(group, {}).get(key))
            if group == "env" and key == "physics" and _same_physics(tc.env, got, value):
                continue
            if got != value:
                return f"{folder}'s training has {group}.{key} = {got!r}, the item's is {value!r}"
        extra = set(saved.get(group, {})) - set(values) - {"max_seconds"}
        if extra:
            return f"{folder}'s training has {group} settings the item has not: {sorted(extra)}"
    rows = read_rows(folder)
    if not rows or rows[-1].get("step") != tc.total_steps:
        step = rows[-1].get("step") if rows else None
        return f"{folder}'s training stopped at step {step} of {tc.total_steps}"
    s = json.load(open(os.path.join(folder, "soft_limit.json")))
    p = affordance.parser()
    theirs = vars(p.parse_known_args(shlex.split(s["command"])[3:])[0])
    mine = vars(p.parse_known_args(["--out", folder, *budget["table5.2_measure"]])[0])
    for key in ("actor", "episodes", "noise", "seed", "grid_step"):
        if theirs[key] != mine[key]:
            return f"{folder} was measured with --{key} {theirs[key]}, the item's is {mine[key]}"
    return None


def _same_physics(env_name: str, a: str, b: str) -> bool:
    """Whether two physics settings of a task (preset names or options) are the same options."""
    import envs
    from envs.physics import resolve

    presets = envs.physics_presets(env_name) or {}
    try:
        return resolve(a, presets) == resolve(b, presets)
    except ValueError:
        return False


def item_fig62(
    out: str,
    budget: dict,
    reuse: str | None = None,
    work: str = "",
    max_seconds: float = 0.0,
    fresh: bool = False,
) -> dict:
    """The study of :mod:`benchmarks.early_stopping`; with ``reuse``, the folder of one run
    before with this budget's flags (``early_stopping --merge`` checks them), nothing trained.
    Its trainings stop at ``max_seconds`` (:class:`Unfinished`) with their state in ``work``,
    and continue there on the next command unless ``fresh``."""
    import jax

    from benchmarks import early_stopping

    if reuse:
        how = ["--merge", reuse]
    else:
        # On an accelerator the settings run side by side, one process each (their programs
        # are latency-bound and leave most of the device idle); on a CPU they would share its
        # cores. Stopped trainings wait in ``work`` (the parts, or the study's progress).
        if fresh:
            shutil.rmtree(work, ignore_errors=True)
            stale = os.path.join(out, "early_stopping.json")
            if os.path.exists(stale):
                os.remove(stale)
        if jax.default_backend() != "cpu":
            how = ["--side_by_side", "--parts", os.path.join(work, "parts")]
        else:
            how = ["--progress", os.path.join(work, "progress")]
        how += ["--resume"]  # keeps what an earlier command finished or left stopped
        how += ["--max_seconds", f"{max_seconds:g}"] if max_seconds else []
    try:
        rc = early_stopping.main(["--out", out, *budget["fig6.2"], *how])
    except SystemExit as e:  # the study refused its flags, as printed above
        if not e.code or reuse:  # --merge's refusal of the study is the command's own error
            raise
        raise RuntimeError(
            f"the Fig. 6.2 study refused to continue (above): remove {work} and {out} to "
            "start it afresh with this command's flags"
        ) from None
    if rc == early_stopping.UNFINISHED:
        raise Unfinished("its trainings stopped at --max_seconds (the same command continues)")
    if rc:
        raise RuntimeError("the Fig. 6.2 study failed")
    s = json.load(open(os.path.join(out, "early_stopping.json")))
    d = s.get("final_difference_tank_minus_no_tank", {}).get("forward_distance")
    if d is None:
        value, verdict = "no comparison (a setting is missing)", "differs: not compared"
    else:
        value = (
            f"final forward distance, tank minus no tank: {d['difference']:.2f} m "
            f"[{d['low']:.2f}, {d['high']:.2f}]"
        )
        seeds = s.get("config", {}).get("seeds")
        verdict = interval_verdict(
            {"n": seeds, "low": d["low"], "high": d["high"], "mean": d["difference"]},
            0.0,
            "the tank's runs go less far (95% interval)",
        )
    result = {
        "thesis": "with a 20k-transition buffer the tank's early stopping makes DDPG learn "
        "better (Fig. 6.2)",
        "value": value,
        "verdict": verdict,
        "files": ["early_stopping.json", "fig6.2.png"],
    }
    if reuse:
        result["reused"] = {"from": reuse, "started": s["started"], "device": s["device"]}
        result["value"] += f" (the study in {reuse}, started {s['started']})"
    return result


def _above_zero(s: dict) -> bool:
    """Whether a 95% interval lies above zero (never without an interval: under 2 runs)."""
    return s.get("low") is not None and np.isfinite(s["low"]) and s["low"] > 0


def interval_verdict(s: dict, threshold: float, differs: str, pct: bool = False) -> str:
    """The verdict on a claim that a value lies above ``threshold``, from its 95% interval
    ``s`` (:func:`benchmarks.common.mean_interval`'s keys): "reproduced" where the interval
    lies above it, ``"differs: " + differs`` where it lies below, and "inconclusive at N
    seeds" where it includes the threshold or there is no interval (under two seeds)."""
    n = s.get("n") or 0
    low, high = s.get("low"), s.get("high")
    if low is None or high is None or not (np.isfinite(low) and np.isfinite(high)):
        return f"inconclusive at {n} seeds: no 95% interval"
    if low > threshold:
        return "reproduced"
    if high < threshold:
        return f"differs: {differs}"
    shown = f"{100 * threshold:g}%" if pct else f"{threshold:g}"
    return f"inconclusive at {n} seeds: the 95% interval {_ci(s, pct)} includes {shown}"


def training_verdict(highest: float, e_max: float, first, last) -> tuple[str, dict]:
    """Fig. 4.6-4.7: the level never above Emax, and the training return's rise from the first
    to the last chunk (per run) has a 95% interval above zero."""
    rise = mean_interval(np.asarray(last, np.float64) - np.asarray(first, np.float64))
    if highest > e_max:  # a broken safety rule: no interval makes that inconclusive
        return f"differs: the level exceeded Emax ({highest:.3f} > {e_max:g} J)", rise
    return interval_verdict(rise, 0.0, "the training return fell (95% interval)"), rise


def obstacles_verdict(with_contact, without) -> tuple[str, dict]:
    """Fig. 4.9: per seed, the share of episodes that empty the tank among those touching a box
    minus the share among the others; reproduced when its 95% interval lies above zero."""
    gap = mean_interval(np.asarray(with_contact, np.float64) - np.asarray(without, np.float64))
    return interval_verdict(gap, 0.0, "touching a box empties the tank less often", True), gap


def power_verdict(k8, k1000) -> tuple[str, dict]:
    """Fig. 4.10: K = 1000's average power minus K = 8's, Welch 95% interval above zero."""
    k8, k1000 = np.asarray(k8, np.float64), np.asarray(k1000, np.float64)
    if min(k8.size, k1000.size) < 2 or not (np.all(np.isfinite(k8)) and np.all(np.isfinite(k1000))):
        gap = {"n": 0, "mean": None, "low": None, "high": None}
    else:
        w = welch_interval(k1000, k8)
        gap = {"n": int(k8.size), "mean": w["difference"], "low": w["low"], "high": w["high"]}
    return interval_verdict(gap, 0.0, "K = 8 uses more power (Welch 95% interval)"), gap


def _ci(s: dict, pct: bool = False) -> str:
    if s.get("mean") is None:
        return "n/a"
    f = (lambda x: f"{100 * x:.1f}%") if pct else (lambda x: f"{x:.3g}")
    if s.get("low") is None:
        return f(s["mean"])
    return f"{f(s['mean'])} [{f(s['low'])}, {f(s['high'])}]"


def sitting_lines(sittings: list[dict]) -> list[str]:
    """The report's account of the commands' wall clock (``SITTINGS``): what the set cost in
    device time, where items ran beside one another and their own seconds overlap."""
    total = sum(x["seconds"] for x in sittings)
    devices = sorted({x["device"] for x in sittings})
    lines = [
        f"Wall clock of the {len(sittings)} sitting{'s' * (len(sittings) != 1)} so far: "
        f"{total:.0f} s on {', '.join(devices)}:"
    ]
    for x in sittings:
        beside = f"; {x['beside']} beside the others" if x.get("beside") else ""
        items = ", ".join(x["items"]) or "nothing run"
        lines.append(f"- {x['started']}, {x['seconds']:.0f} s: {items}{beside}")
    return lines


def report(
    out: str,
    results: dict,
    device: dict,
    budget: str,
    unfinished: dict | None = None,
    compare: dict | None = None,
    sittings: list | None = None,
) -> str:
    """``out/report.md``: every item's row, with the device that produced it (items done by
    earlier commands may come from other devices). ``compare``: another report folder's
    results (``--compare``), set beside these item by item (:func:`seed_sets`)."""
    unfinished = unfinished or {}
    seeds = sorted({r.get("seed", 0) for r in results.values()})
    lines = [
        "# nebjax reproduce",
        "",
        f"This page last written on {device['device']}, "
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; budget `{budget}`"
        + (f"; runs seeded from `--seed {', '.join(map(str, seeds))}`" if seeds else "")
        + ". Each item's device and seconds (the command's, in the sittings that ran it) are "
        "in its row.",
        "Values: mean with a 95% Student-t interval over seeds in brackets.",
        "",
        "| item | thesis | nebjax | verdict | device | s |",
        "|---|---|---|---|---|---:|",
    ]
    total, reused = 0.0, []
    for item in ITEMS:
        r = results.get(item)
        if r:
            where = r.get("device", {}).get("device", "")
            sec = r.get("seconds")
            if "reused" in r:  # built from a study run before: its seconds are not the study's
                reused.append(item)
                shown = "reused"
            else:
                total += sec or 0.0
                shown = "" if sec is None else f"{sec:.0f}"
            lines.append(
                f"| {item} | {r['thesis']} | {r['value']} | {r['verdict']} | {where} | {shown} |"
            )
        elif item in unfinished:
            lines.append(f"| {item} | | unfinished: {unfinished[item]} | | | |")
        else:
            lines.append(f"| {item} | | not run | | | |")
    if results:
        timed = len([i for i in results if i in ITEMS]) - len(reused)
        note = f"; not counted, built from studies run before: {', '.join(reused)}"
        lines += [
            "",
            f"Total of the items' seconds: {total:.0f} s ({timed} item{'s' * (timed != 1)}"
            f"{note if reused else ''}).",
        ]
    if sittings is None and os.path.exists(os.path.join(out, SITTINGS)):
        sittings = json.load(open(os.path.join(out, SITTINGS)))["sittings"]
    if sittings:
        lines += ["", *sitting_lines(sittings)]
    if compare:
        lines += ["", *seed_sets(results, compare)]
    for item in ITEMS:
        r = results.get(item)
        if not r:
            continue
        lines += ["", f"## {item}", "", r["value"] + ".", ""]
        if r.get("explanation"):
            lines += [f"- {x}" for x in r["explanation"]] + [""]
        lines += [_file_line(out, item, name) for name in r.get("files", [])]
        if isinstance(r.get("video"), str):
            lines.append(f"Video: {r['video']}")
        elif isinstance(r.get("video"), dict) and "rendered_on" in r["video"]:
            lines.append(f"Video rendered on {r['video']['rendered_on']} from {POLICY}.")
    text = "\n".join(lines) + "\n"
    with open(os.path.join(out, "report.md.tmp"), "w") as f:
        f.write(text)
    os.replace(os.path.join(out, "report.md.tmp"), os.path.join(out, "report.md"))
    return text


def _file_line(out: str, item: str, name: str) -> str:
    """The report's line for one of an item's files: a link (a plot shown) where the file is
    in the item's folder, a note where it is raw run data (:data:`RAW_FILES`) or absent."""
    import fnmatch

    if not os.path.exists(os.path.join(out, item, name)):
        return f"- {name} (not in this folder)"
    if any(fnmatch.fnmatch(name, pattern) for pattern in RAW_FILES):
        return f"- [{name}]({item}/{name}) (raw run data: never committed with the results)"
    if name.endswith(".png"):
        return f"![{name}]({item}/{name})"
    return f"- [{name}]({item}/{name})"


def verdict_kind(verdict: str) -> str:
    """A verdict without its reasons: ``reproduced``, ``differs`` or ``inconclusive``."""
    for kind in ("reproduced", "inconclusive", "differs"):
        if verdict.startswith(kind):
            return kind
    return verdict


def seed_sets(results: dict, other: dict) -> list[str]:
    """The report's lines setting these results beside another seed set's (``--compare``),
    for the items both have: each set's seeds, value and verdict, and whether the verdicts
    agree (their kind: reproduced, differs or inconclusive)."""
    both = [i for i in ITEMS if i in results and i in other]
    lines = [
        "## Against another seed set",
        "",
        "| item | seeds from | nebjax | verdict | other set's seeds from | nebjax | verdict "
        "| same |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for item in both:
        a, b = results[item], other[item]
        same = verdict_kind(a["verdict"]) == verdict_kind(b["verdict"])
        lines.append(
            f"| {item} | {a.get('seed', 0)} | {a['value']} | {a['verdict']} | "
            f"{b.get('seed', 0)} | {b['value']} | {b['verdict']} | {'yes' if same else 'no'} |"
        )
    if not both:
        lines.append("| (no item in both) | | | | | | | |")
    return lines


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="nebjax reproduce", description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--only", default="", help=f"comma-separated items of {list(ITEMS)}")
    p.add_argument("--budget", default="full", choices=list(BUDGETS))
    p.add_argument("--force", action="store_true", help="rerun items that have a result")
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        help="the first seed of every item's runs (seeds SEED, SEED+1, ...): another set of "
        "seeds goes into another --out and --work",
    )
    p.add_argument(
        "--compare",
        default="",
        help="another report folder (another --seed's): the report sets its items' verdicts "
        "beside these",
    )
    p.add_argument(
        "--max_seconds",
        type=float,
        default=0.0,
        help="stop each item's training after this many seconds, the item left unfinished; "
        "the same command again continues it (0: no limit)",
    )
    p.add_argument(
        "--reuse",
        default="",
        help="ITEM=DIR,...: build these items from a study run before with the same flags "
        "instead of running it (fig6.2: an early_stopping --out folder; table5.2: a "
        "benchmarks.affordance --out folder)",
    )
    p.add_argument(
        "--work",
        default=os.path.join("runs", "reproduce"),
        help="where the training runs and their checkpoints go (not in the report folder)",
    )
    p.add_argument(
        "--overlap",
        default="auto",
        choices=("auto", "on", "off"),
        help="run fig6.2's trainings (their own processes) beside the other items; auto: on "
        "an accelerator, where they leave most of the device idle",
    )
    p.add_argument(
        "--render_video",
        action="store_true",
        help=f"only render fig4.8's video in --out from its saved {POLICY} (for a report "
        "written where MuJoCo could not render); trains nothing",
    )
    return p


def _check(p: argparse.ArgumentParser, args: argparse.Namespace) -> tuple[list, dict, dict]:
    """The items to run, the studies to reuse and the budget; ``p.error`` on any bad flag
    (and on an item that waits for a training that is not there), before anything runs."""
    items = parse_only(p, args.only, ITEMS, "items")
    if not args.max_seconds >= 0:
        p.error(f"--max_seconds must be >= 0, got {args.max_seconds}")
    if args.seed < 0:
        p.error(f"--seed must be >= 0, got {args.seed}")
    reuse = _parse_reuse(p, args.reuse)
    if reuse and args.seed:
        p.error("--reuse builds items from studies run before with their own seeds; drop --seed")
    if args.seed and "table5.2" in items:
        p.error(
            "--seed: table5.2's study seeds its runs itself (benchmarks.affordance); leave it "
            "out of --only for another seed set"
        )
    _check_seed(p, args)
    if args.compare:
        if os.path.abspath(args.compare) == os.path.abspath(args.out):
            p.error("--compare names --out itself: give another seed set's report folder")
        if not any(os.path.exists(os.path.join(args.compare, i, "result.json")) for i in ITEMS):
            p.error(f"--compare {args.compare}: no item's result.json there (not a report folder)")
    budget = with_seed(BUDGETS[args.budget], args.seed)
    if "table5.2" in reuse:
        problem = check_table52_reuse(reuse["table5.2"], budget)
        if problem:
            p.error(f"--reuse table5.2: {problem}")
    for flag, folder in (("--out", args.out), ("--work", args.work)):
        if os.path.exists(folder) and not os.path.isdir(folder):
            p.error(f"{flag} {folder} is a file, not a folder")
    training = os.path.join(args.work, "fig4.6-4.7")
    for item in ("fig4.8", "fig4.9"):
        done = os.path.exists(os.path.join(args.out, item, "result.json")) and not args.force
        if item in items and not done and "fig4.6-4.7" not in items and not _finished(training):
            p.error(
                f"{item} evaluates the fig4.6-4.7 run in --work {args.work}: "
                "run (or finish) that first"
            )
    return items, reuse, budget


def with_seed(budget: dict, seed: int) -> dict:
    """``budget`` with the runs of the reacher items and Fig. 6.2 starting from ``seed`` (the
    trainings' ``--seed``, Fig. 6.2's study's ``--seed``); unchanged for seed 0, every
    command's default. Table 5.2's study keeps its own seeds."""
    if not seed:
        return budget
    flag = ["--seed", str(seed)]
    out = dict(budget)
    for key in ("reacher", "power", "fig6.2"):
        out[key] = [*budget[key], *flag]
    return out


def _check_seed(p: argparse.ArgumentParser, args) -> None:
    """An ``--out`` or ``--work`` that holds another seed set's results or trainings is named
    before anything runs (their items would mix two sets)."""
    for item in ITEMS:
        path = os.path.join(args.out, item, "result.json")
        if os.path.exists(path):
            seed = json.load(open(path)).get("seed", 0)
            if seed != args.seed:
                p.error(
                    f"--out {args.out} holds {item} from --seed {seed}, not {args.seed}: give "
                    "another --out (and --work) for another seed set"
                )
    for item in ("fig4.6-4.7", "fig4.10"):
        run_dir = os.path.join(args.work, item)
        if has_checkpoint(run_dir):
            seed = read_config(run_dir)["train"].get("seed", 0)
            if seed != args.seed:
                p.error(
                    f"--work {args.work} holds {item}'s training from --seed {seed}, not "
                    f"{args.seed}: give another --work for another seed set"
                )
    for path, record in _fig62_records(args.out, args.work):
        seed = record.get("config", {}).get("seed", 0)
        if seed != args.seed:
            p.error(
                f"{path} holds fig6.2's study from --seed {seed}, not {args.seed}: give "
                "another --out and --work for another seed set"
            )


def _fig62_records(out: str, work: str) -> list[tuple[str, dict]]:
    """Fig. 6.2's files an earlier command left: the study's result, its parts' results and
    the progress of its stopped trainings (``early_stopping --progress``, on a CPU, and each
    part's, side by side), as ``(path, contents)``."""
    found = [os.path.join(out, "fig6.2", "early_stopping.json")]
    for pattern in (
        ("parts", "*", "early_stopping.json"),
        ("progress", "*", "progress.json"),
        ("parts", "*", "progress", "*", "progress.json"),
    ):
        found += sorted(glob.glob(os.path.join(work, "fig6.2", *pattern)))
    return [(f, json.load(open(f))) for f in found if os.path.exists(f)]


def _run_item(item: str, args, budget: dict, reuse: dict, training: str, fresh: bool) -> dict:
    """One item's result (its training resumes where an earlier command left it)."""
    out = os.path.join(args.out, item)
    os.makedirs(out, exist_ok=True)
    run_dir = os.path.join(args.work, item)
    if item == "fig4.6-4.7":
        return item_training(out, budget, run_dir, args.max_seconds, fresh)
    if item == "fig4.8":
        return item_tracking(out, budget, training)
    if item == "fig4.9":
        return item_obstacles(out, budget, training)
    if item == "fig4.10":
        return item_power(out, budget, run_dir, args.max_seconds, fresh)
    if item == "table5.2":
        return item_table52(out, budget, run_dir, args.max_seconds, fresh, reuse.get(item))
    return item_fig62(out, budget, reuse.get(item), run_dir, args.max_seconds, fresh)


def main(argv=None) -> int:
    p = _parser()
    args = p.parse_args(argv)
    if args.render_video:
        return _main_render(p, args)
    items, reuse, budget = _check(p, args)
    os.makedirs(args.out, exist_ok=True)
    results, unfinished = _earlier(args.out, args.work)
    compare = _earlier(args.compare, args.work)[0] if args.compare else None
    # Device memory grows on demand, in this process (trainings, evaluations) and in the
    # study processes it starts, which need their share of the device beside it.
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    from train.api import default_compile_cache, use_compile_cache

    use_compile_cache(default_compile_cache())  # as `nebjax train` does by default
    import jax

    sitting = _Sitting(args, budget, reuse, results, unfinished, compare, device_info())
    todo = [i for i in ITEMS if i in items]
    beside = None
    if "fig6.2" in todo and _overlap(args.overlap, jax.default_backend(), reuse):
        todo.remove("fig6.2")
        beside = threading.Thread(target=sitting.run, args=("fig6.2",), name="fig6.2")
        sitting.beside = "fig6.2"
        print("== fig6.2: its trainings run beside the other items", flush=True)
        beside.start()
    try:
        for item in todo:
            sitting.run(item)
    finally:  # an item that failed here leaves Fig. 6.2's trainings to finish and be kept
        if beside is not None:
            beside.join()
    print(sitting.write_report())
    return 0 if not sitting.failed else 1


def _overlap(setting: str, backend: str, reuse: dict) -> bool:
    """Whether Fig. 6.2's trainings run beside the other items (``--overlap``): ``auto`` on
    an accelerator, where its processes are bound by latency and leave most of the device
    idle; never where the item is built from a study run before."""
    if "fig6.2" in reuse:
        return False
    return setting == "on" or (setting == "auto" and backend != "cpu")


# In the report folder: every sitting's wall clock (the command's), device and items.
SITTINGS = "sittings.json"


class _Sitting:
    """One ``nebjax reproduce`` command: its items run one after another, and Fig. 6.2's
    possibly beside them in a thread (:func:`_overlap`); the results, the report and the
    sitting's record in ``SITTINGS`` are written under one lock."""

    def __init__(self, args, budget, reuse, results, unfinished, compare, device):
        self.args, self.budget, self.reuse = args, budget, reuse
        self.results, self.unfinished, self.compare = results, unfinished, compare
        self.device = device
        self.training = os.path.join(args.work, "fig4.6-4.7")
        self.lock = threading.Lock()
        self.failed: list[str] = []
        self.beside = ""
        self.started = time.time()
        path = os.path.join(args.out, SITTINGS)
        self.sittings = json.load(open(path))["sittings"] if os.path.exists(path) else []
        self.record = {
            "device": device["device"],
            "started": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime(self.started)),
            "seconds": 0.0,
            "items": [],
        }

    def _save_sittings(self) -> list[dict]:
        """``SITTINGS`` with this sitting's seconds so far (call under the lock)."""
        self.record["seconds"] = round(time.time() - self.started, 1)
        self.record["beside"] = self.beside or None
        # A command that ran no item (every one done before) adds no sitting.
        sittings = [*self.sittings, *([self.record] if self.record["items"] else [])]
        if sittings:
            write_json(os.path.join(self.args.out, SITTINGS), {"sittings": sittings})
        return sittings

    def write_report(self) -> str:
        with self.lock:
            sittings = self._save_sittings()
            return report(
                self.args.out,
                self.results,
                self.device,
                self.args.budget,
                self.unfinished,
                self.compare,
                sittings,
            )

    def run(self, item: str) -> None:
        """One item, its result or its unfinished state recorded (an error in the item
        running beside the others is printed and makes the command fail, not lost)."""
        try:
            self._run(item)
        except BaseException:  # SystemExit too, which a thread would end on unseen
            if threading.current_thread() is threading.main_thread():
                raise
            import traceback

            traceback.print_exc()
            with self.lock:
                self.failed.append(item)

    def _run(self, item: str) -> None:
        args = self.args
        path = os.path.join(args.out, item, "result.json")
        if os.path.exists(path) and not args.force:
            print(f"== {item}: done before ({path}); --force reruns it", flush=True)
            return
        if item in ("fig4.8", "fig4.9") and not _finished(self.training):
            self.unfinished[item] = "waits for fig4.6-4.7's training"
            print(f"== {item}: {self.unfinished[item]}", flush=True)
            return
        print(f"== {item}", flush=True)
        with self.lock:  # a command cut off mid-item keeps its sitting up to here
            self.record["items"].append(item)
            self._save_sittings()
        t0 = time.time()
        fresh = os.path.exists(path)  # --force: its training starts again too
        item_dir = os.path.join(args.out, item)
        if fresh and os.path.exists(os.path.join(item_dir, _ITEM_SECONDS)):
            os.remove(os.path.join(item_dir, _ITEM_SECONDS))
        try:
            r = _run_item(item, args, self.budget, self.reuse, self.training, fresh)
        except Unfinished as e:  # its training, stopped at --max_seconds
            _add_item_seconds(item_dir, time.time() - t0)
            self.unfinished[item] = str(e)
            self.write_report()
            print(f"  {item}: unfinished, {e}; the same command continues it", flush=True)
            return
        r["last_sitting_seconds"] = time.time() - t0
        r["seconds"] = _add_item_seconds(item_dir, r["last_sitting_seconds"])
        r["device"] = r["reused"]["device"] if "reused" in r else self.device
        r["budget"] = args.budget
        r["seed"] = args.seed
        if self.beside == item:
            r["beside_other_items"] = True
        write_json(path, r)
        with self.lock:
            self.results[item] = r
            self.unfinished.pop(item, None)
        self.write_report()
        print(f"  {item}: {r['value']} -> {r['verdict']} ({r['seconds']:.0f} s)", flush=True)


def _earlier(out: str, work: str) -> tuple[dict, dict]:
    """The report's earlier results (they stay in it), and the trainings an earlier command
    left unfinished in ``work``, also where not rerun now."""
    results = {}
    for item in ITEMS:
        path = os.path.join(out, item, "result.json")
        if os.path.exists(path):
            results[item] = json.load(open(path))
    unfinished = {
        item: _progress(os.path.join(work, item))
        for item in ("fig4.6-4.7", "fig4.10", "table5.2")
        if item not in results and _stopped(os.path.join(work, item))
    }
    stopped = [
        f"{os.path.basename(os.path.dirname(path))} at chunk {record['chunks']}"
        for path, record in _fig62_records(out, work)
        if path.endswith("progress.json")
    ]
    if stopped and "fig6.2" not in results:
        unfinished["fig6.2"] = f"trainings stopped at --max_seconds: {', '.join(stopped)}"
    from benchmarks.affordance import POLICIES

    trained = os.path.exists(os.path.join(out, "table5.2", POLICIES))
    if trained and "table5.2" not in results and "table5.2" not in unfinished:
        unfinished["table5.2"] = f"trained, not measured yet (table5.2/{POLICIES})"
    return results, unfinished


def _main_render(p: argparse.ArgumentParser, args) -> int:
    for name in ("fig4.8/result.json", f"fig4.8/{POLICY}", "fig4.6-4.7/config.json"):
        if not os.path.exists(os.path.join(args.out, name)):
            p.error(f"--render_video: {args.out}/{name} is missing (run fig4.6-4.7 and fig4.8)")
    for flag in ("only", "force", "max_seconds", "reuse"):
        if getattr(args, flag):
            p.error(f"--render_video renders fig4.8's video only; drop --{flag}")
    from train import video

    reason = video.check_rendering()
    if reason:
        p.error(f"--render_video: cannot render here: {reason}")
    r = render_video(args.out)
    results, unfinished = _earlier(args.out, args.work)
    report(args.out, results, device_info(), r.get("budget", args.budget), unfinished)
    print(f"fig4.8: {r['video']['frames']} frames -> {args.out}/fig4.8/tracking.mp4", flush=True)
    return 0


# item -> the file its study folder holds
REUSABLE = {"fig6.2": "early_stopping.json", "table5.2": "soft_limit.json"}


def _parse_reuse(p: argparse.ArgumentParser, text: str) -> dict[str, str]:
    """``--reuse fig6.2=DIR``: item -> study folder, each checked before anything starts."""
    out = {}
    for part in [x for x in text.split(",") if x]:
        item, sep, folder = part.partition("=")
        if not sep or not folder:
            p.error(f"--reuse: {part!r} is not ITEM=DIR")
        if item not in REUSABLE:
            p.error(f"--reuse: {item!r} cannot be reused; reusable: {list(REUSABLE)}")
        if item in out:
            p.error(f"--reuse: {item} given twice")
        if not os.path.isfile(os.path.join(folder, REUSABLE[item])):
            p.error(f"--reuse: {folder} has no {REUSABLE[item]}")
        out[item] = folder
    return out


def _stopped(run_dir: str) -> bool:
    """Whether ``run_dir`` holds a checkpoint of a training stopped before its end."""
    return has_checkpoint(run_dir) and cut_off(run_dir) is not None


def _progress(run_dir: str) -> str:
    return f"training stopped at step {cut_off(run_dir)} of {_total_steps(run_dir)}"


def _finished(run_dir: str) -> bool:
    """Whether ``run_dir`` holds a checkpoint of a training that reached its end."""
    return has_checkpoint(run_dir) and cut_off(run_dir) is None


if __name__ == "__main__":
    sys.exit(main())

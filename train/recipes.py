"""Per-task training recipes, and how a recipe's intervals adapt to the run a user asks for.

A recipe is applied under the user's flags: ``nebjax train --env reacher2d`` trains with the
reacher's recipe, ``--learner.actor_lr 3e-4`` replaces one of its values. Its log, evaluation
and checkpoint intervals are defaults like any other, so when a run is shorter than they are
(``--num_envs 8 --total_steps 2000``) they shrink to fit it (:func:`fit_intervals`); only
values the user set can contradict each other.

A recipe has an accelerator form and, for some tasks, CPU values that replace part of it
(:data:`CPU_RECIPES`): ``nebjax train`` takes the one for the device JAX will use
(:func:`default_recipe_device`), or the one ``--recipe accelerator|cpu`` names.
"""

from __future__ import annotations

import os

# The reacher's accelerator recipe: eight gradient steps of 8,192 per iteration of 1024 envs
# (64 samples per env step), 256-256 networks with LayerNorm, Adam 1e-3, gamma 0.97, 3-step
# returns, tau 0.05, rewards x0.1, noise 0.2 -> 0.05 over 1,000 iterations and spread over
# the envs; trained on the "fast" physics and evaluated on the budgeted "default" physics.
# Measured on one H100 with 3 seeds per setting (benchmarks/results/fast-h100/, docs/fast.md):
# all three solved within 4.1M steps, where two steps of 32,768 had not passed 43% at 4.6M.
RECIPES: dict[str, dict[str, dict]] = {
    "reacher2d": {
        "train": {
            "num_envs": 1024,
            "total_steps": 12_288_000,
            "log_every": 102_400,
            "eval_every": 512_000,
            "checkpoint_every": 4_096_000,
            "eval_physics": "default",
        },
        "learner": {
            "actor_lr": 1e-3,
            "critic_lr": 1e-3,
            "gamma": 0.97,
            "batch_size": 8_192,
            "updates_per_step": 8,
            "actor_hidden": (256, 256),
            "critic_hidden": (256, 256),
            "layer_norm": True,
            "n_step": 3,
            "tau": 0.05,
            "reward_scale": 0.1,
            "noise_scale": 0.2,
            "noise_final_scale": 0.05,
            "noise_decay_steps": 1_000,
            "noise_spread": 0.5,
            "buffer_capacity": 1_024_000,
        },
        "env": {"physics": "fast"},
    },
    # Experiment 2: Table 4.2 with batch 512 (Ch. 5), adapted for many envs as the reacher's
    # was: actor lr 1e-4, tau 0.005, rewards x0.1 (the +-500 end rewards become +-50), noise
    # 0.2 -> 0.05 over the first half of the run (1,000 of 2,000 iterations). 512 envs per
    # run and 32 updates per step: 2,000 iterations of 32 gradient steps of 512, 1/16 gradient
    # step per env step. The Table 5.2 study (3 K x 4 seeds, one program) then trains in 440 s
    # on one H100, evaluations and compile included, and its 12 runs had 67% [46%, 88%] eval
    # success at the end (benchmarks/results/table5.2-fast-h100/). The form before it, 2048
    # envs and 4.096M steps (the same gradient steps on four times the env steps), had 53%
    # [27%, 79%] and took 18 minutes on an H200 in two sittings
    # (benchmarks/results/reproduce-h200/table5.2-training/).
    "arm1d_push": {
        "train": {
            "num_envs": 512,
            "total_steps": 1_024_000,
            "log_every": 25_600,
            "eval_every": 512_000,
            "eval_envs": 500,
            "checkpoint_every": 1_024_000,
        },
        "learner": {
            "actor_lr": 1e-4,
            "batch_size": 512,
            "updates_per_step": 32,
            "tau": 0.005,
            "reward_scale": 0.1,
            "noise_scale": 0.2,
            "noise_final_scale": 0.05,
            "noise_decay_steps": 1_000,
            "buffer_capacity": 1_024_000,
        },
    },
}


# Where JAX runs on a CPU, these replace some of a recipe's values (``recipe(env, "cpu")``).
# The reacher's accelerator recipe spends its time on 1024 envs and 16 x 512 gradient steps
# of 512-256-128 / 400-300 networks; on a 2-core CPU that is 0.5 s an iteration
# (benchmarks/results/iteration-profile/cpu-2core.json) and did not solve in 55 minutes.
# The CPU variant trades parallel envs for updates per sample: 32 envs, 16 gradient steps of
# 128 per iteration (half an update per env step), 128-128 networks, one critic and 3-step
# returns, LayerNorm in both networks, learning rates of 1e-3 and gamma 0.97, 1.92M steps
# (about 15 minutes on one core of a 2-core CPU). With twin critics it solved 8 of 10 seeds
# within 15 minutes there; without them an iteration takes 0.6 times as long and every seed
# of ten solved (README's tables give every run,
# benchmarks/results/reacher2d-train-cpu-2core-*). ``nebjax train`` also keeps the CPU form
# on one core (``--cpu_cores``).
CPU_RECIPES: dict[str, dict[str, dict]] = {
    "reacher2d": {
        "env": {"physics": "mjcf"},
        "train": {
            "eval_physics": "",
            "num_envs": 32,
            "total_steps": 1_920_000,
            "log_every": 16_000,
            "eval_every": 96_000,
            "eval_envs": 200,
            "checkpoint_every": 384_000,
        },
        "learner": {
            "actor_lr": 1e-3,
            "critic_lr": 1e-3,
            "gamma": 0.97,
            "batch_size": 128,
            "updates_per_step": 16,
            "actor_hidden": (128, 128),
            "critic_hidden": (128, 128),
            "layer_norm": True,
            "twin_critic": False,
            "n_step": 3,
            "tau": 0.005,
            "noise_spread": 0.0,
            "noise_decay_steps": 30_000,
            "buffer_capacity": 1_024_000,
        },
    },
}

# The thesis's own training (``--recipe thesis``): one env, one gradient step per env step,
# and the learner of Table 4.2, which is :class:`train.ddpg.LearnerConfig`'s defaults
# (Adam 1e-3 for both networks, gamma 0.99, tau 0.001, batch 256, 512-256-128 / 400-300),
# with each experiment's batch and run length (thesis-models.md): the reacher 5000 episodes
# of 200 steps; the arm batch 512 and 10000 episodes of 200 steps; HalfCheetah 200,000 env
# steps into a 20,000-transition FIFO buffer (the Fig. 6.2 study). No decaying noise and no
# reward scaling: neither is in the thesis.
THESIS_RECIPES: dict[str, dict[str, dict]] = {
    "reacher2d": {
        "train": {
            "num_envs": 1,
            "total_steps": 1_000_000,
            "log_every": 10_000,
            "eval_every": 100_000,
            "checkpoint_every": 100_000,
        },
        "learner": {},
    },
    "arm1d_push": {
        "train": {
            "num_envs": 1,
            "total_steps": 2_000_000,
            "log_every": 10_000,
            "eval_every": 200_000,
            "checkpoint_every": 200_000,
        },
        "learner": {"batch_size": 512},
    },
    "halfcheetah": {
        "train": {
            "num_envs": 1,
            "total_steps": 200_000,
            "log_every": 10_000,
            "eval_every": 20_000,
            "checkpoint_every": 100_000,
        },
        "learner": {"buffer_capacity": 20_000},
    },
}

RECIPE_DEVICES = ("accelerator", "cpu")
# Every form ``--recipe`` accepts: a device's, and the thesis's own.
RECIPE_FORMS = (*RECIPE_DEVICES, "thesis")


def recipe(env: str, device: str = "accelerator") -> dict[str, dict]:
    """The env's recipe, ``{"train": {...}, "learner": {...}, "env": {...}}`` (empty dicts
    where it has none; ``env`` holds task settings such as the training physics),
    for an ``"accelerator"`` (GPU, TPU), with its ``"cpu"`` values (:data:`CPU_RECIPES`), or
    the ``"thesis"``'s own training (:data:`THESIS_RECIPES`, in place of the recipe)."""
    if device not in RECIPE_FORMS:
        raise ValueError(f"recipe device must be one of {RECIPE_FORMS}, got {device!r}")
    r = (THESIS_RECIPES if device == "thesis" else RECIPES).get(env, {})
    out = {group: dict(r.get(group, {})) for group in ("train", "learner", "env")}
    if device == "cpu":
        for group, values in CPU_RECIPES.get(env, {}).items():
            out[group].update(values)
    return out


def default_recipe_device() -> str:
    """``"cpu"`` where JAX will run on a CPU, else ``"accelerator"``, found without starting
    JAX (so that flag errors still come first): ``JAX_PLATFORMS``' first entry where it is
    set, else whether an accelerator plugin (``jax_plugins`` entry point, e.g.
    ``jax-cuda12-plugin``) is installed. ``nebjax train`` warns when JAX then runs elsewhere."""
    import importlib.metadata

    platforms = os.environ.get("JAX_PLATFORMS", "").strip()
    if platforms:
        return "cpu" if platforms.split(",")[0].strip().lower() == "cpu" else "accelerator"
    try:
        plugins = list(importlib.metadata.entry_points(group="jax_plugins"))
    except Exception:  # a broken install's metadata: look for the namespace package alone
        plugins = []
    return "accelerator" if plugins or _has_module("jax_plugins") else "cpu"


def _has_module(name: str) -> bool:
    import importlib.util

    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):
        return False


def _largest_divisor_at_most(n: int, limit: int) -> int:
    """The largest divisor of ``n`` that is ``<= limit`` (at least 1)."""
    best = 1
    i = 1
    while i * i <= n:
        if n % i == 0:
            for d in (i, n // i):
                if best < d <= limit:
                    best = d
        i += 1
    return best


def fit_intervals(values: dict, explicit: set[str]) -> tuple[dict, list[str]]:
    """Make the run's step counts consistent, changing only what the user did not set.

    ``values`` holds ``num_envs``, ``total_steps`` and the intervals (a recipe's or the
    defaults, under the user's flags); ``explicit`` names the flags the user set. Rules:
    ``total_steps`` becomes a multiple of ``num_envs`` and of ``log_every``; ``log_every``
    becomes the largest whole number of iterations (``num_envs`` env steps each) that is at
    most its value and divides the run; ``eval_every`` and ``checkpoint_every`` become
    multiples of ``log_every`` no longer than the run (0 stays off). Where only explicit
    values disagree nothing changes, and :class:`train.loop.TrainConfig` names the conflict.

    Returns the new values and one ``"name old -> new"`` note per change.
    """
    out = dict(values)
    notes = []

    def set_(name, value):
        if out[name] != value:
            notes.append(f"{name} {out[name]} -> {value}")
            out[name] = value

    n = out["num_envs"]
    if n < 1 or out["total_steps"] < 1 or out["log_every"] < 1:
        return out, notes  # TrainConfig names the bad value
    if "total_steps" not in explicit and out["total_steps"] % n:
        set_("total_steps", max(n, out["total_steps"] // n * n))
    log = out["log_every"]
    if "log_every" not in explicit and (log % n or out["total_steps"] % log):
        if out["total_steps"] % n == 0:
            iterations = out["total_steps"] // n
            set_("log_every", n * _largest_divisor_at_most(iterations, max(1, log // n)))
    log = out["log_every"]
    if "total_steps" not in explicit and log % n == 0 and out["total_steps"] % log:
        set_("total_steps", max(log, out["total_steps"] // log * log))
    total = out["total_steps"]
    for name in ("eval_every", "checkpoint_every"):
        value = out[name]
        if name in explicit or value <= 0 or log % n:
            continue
        set_(name, max(log, min(value, total) // log * log))
    return out, notes

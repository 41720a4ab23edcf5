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

import dataclasses
import os
from collections.abc import Mapping
from types import MappingProxyType
from typing import Any, ClassVar


@dataclasses.dataclass(frozen=True)
class Recipe:
    """One task's training settings in one form, applied under the user's flags: values of
    :class:`train.loop.TrainConfig` (``train``), :class:`train.ddpg.LearnerConfig`
    (``learner``) and the task's config (``env``, such as its training physics). Each group is
    read-only; ``recipe["train"]`` gives a copy as a dict. ``tests/test_cli.py`` checks every
    name and value type against those dataclasses."""

    train: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    learner: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    env: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    GROUPS: ClassVar[tuple[str, ...]] = ("train", "learner", "env")

    def __post_init__(self):
        for group in self.GROUPS:
            object.__setattr__(self, group, MappingProxyType(dict(getattr(self, group))))

    def __getitem__(self, group: str) -> dict[str, Any]:
        if group not in self.GROUPS:
            raise KeyError(group)
        return dict(getattr(self, group))

    def replaced_by(self, other: Recipe) -> Recipe:
        """This recipe with ``other``'s values in place of its own, group by group."""
        return Recipe(**{g: {**self[g], **other[g]} for g in self.GROUPS})


# One line each on why; the measurements: docs/fast.md ("The reacher's learner") for the
# reacher's accelerator form, docs/environments.md (Experiment 2) for the arm's, and
# docs/training.md for the reacher's CPU form and the thesis's own training.
RECIPES: dict[str, Recipe] = {
    # 8 x 8,192 gradient steps per iteration of 1024 envs, judged on the budgeted "default":
    # 3 of 3 seeds by 4.1M steps on an H100, where 2 x 32,768 had not. Trained on "fastest"
    # (one solver iteration): 5 of 5 seeds in one program by 3.58M steps, its rows 10% cheaper
    # than on "fast" (22% in a one-seed run), which had solved none of 5 by 3.28M on the same
    # H100 (docs/fast.md).
    # Evaluations (about 1.3 s each) start at 2.56M steps: no recorded run passed the rule at
    # 2.048M (at most 63% there), the earliest passed at 2.56M; and the evaluation's compile,
    # beside the training, ends about 16 s after the first row, so that an evaluation at
    # 2.048M waited 3.5-4.2 s for it on an H100 (docs/fast.md).
    "reacher2d": Recipe(
        train={
            "num_envs": 1024,
            "total_steps": 12_288_000,
            "log_every": 102_400,
            "eval_every": 512_000,
            "eval_from": 2_560_000,
            "checkpoint_every": 4_096_000,
            "eval_physics": "default",
        },
        learner={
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
        env={"physics": "fastest"},
    ),
    # Table 4.2 with batch 512 adapted to many envs (2,000 iterations of 32 x 512): the Table
    # 5.2 study trains in 440 s on an H100, 67% [46%, 88%] eval success at the end.
    "arm1d_push": Recipe(
        train={
            "num_envs": 512,
            "total_steps": 1_024_000,
            "log_every": 25_600,
            "eval_every": 512_000,
            "eval_envs": 500,
            "checkpoint_every": 1_024_000,
        },
        learner={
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
    ),
}


# Where JAX runs on a CPU, these replace some of a recipe's values (``recipe(env, "cpu")``).
CPU_RECIPES: dict[str, Recipe] = {
    # 32 envs and half an update per env step (16 x 128), small networks, one critic: 10 of
    # 10 seeds within 15 minutes on one core of a 2-core CPU (``--cpu_cores`` keeps it there).
    # The budgeted "default" physics: the MJCF's parity at a cheaper row, 10 of 10 seeds
    # within 15 minutes on it too (docs/fast.md, "The CPU recipe's physics").
    "reacher2d": Recipe(
        env={"physics": "default"},
        train={
            "eval_physics": "",
            "num_envs": 32,
            "total_steps": 1_920_000,
            "log_every": 16_000,
            "eval_every": 96_000,
            "eval_from": 0,
            "eval_envs": 200,
            "checkpoint_every": 384_000,
        },
        learner={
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
    ),
}

# The thesis's own training (``--recipe thesis``): one env, one gradient step per env step,
# Table 4.2's learner (LearnerConfig's defaults) with each experiment's batch and length;
# no decaying noise and no reward scaling, as in the thesis.
THESIS_RECIPES: dict[str, Recipe] = {
    "reacher2d": Recipe(
        train={
            "num_envs": 1,
            "total_steps": 1_000_000,
            "log_every": 10_000,
            "eval_every": 100_000,
            "checkpoint_every": 100_000,
        },
    ),
    "arm1d_push": Recipe(
        train={
            "num_envs": 1,
            "total_steps": 2_000_000,
            "log_every": 10_000,
            "eval_every": 200_000,
            "checkpoint_every": 200_000,
        },
        learner={"batch_size": 512},
    ),
    "halfcheetah": Recipe(
        train={
            "num_envs": 1,
            "total_steps": 200_000,
            "log_every": 10_000,
            "eval_every": 20_000,
            "checkpoint_every": 100_000,
        },
        learner={"buffer_capacity": 20_000},
    ),
}

RECIPE_DEVICES = ("accelerator", "cpu")
# Every form ``--recipe`` accepts: a device's, and the thesis's own.
RECIPE_FORMS = (*RECIPE_DEVICES, "thesis")


def recipe(env: str, device: str = "accelerator") -> dict[str, dict]:
    """The env's recipe as dicts, ``{"train": {...}, "learner": {...}, "env": {...}}`` (empty
    where it has none), for an ``"accelerator"`` (GPU, TPU), with its ``"cpu"`` values
    (:data:`CPU_RECIPES`), or the ``"thesis"``'s own training (:data:`THESIS_RECIPES`, in
    place of the recipe)."""
    if device not in RECIPE_FORMS:
        raise ValueError(f"recipe device must be one of {RECIPE_FORMS}, got {device!r}")
    r = (THESIS_RECIPES if device == "thesis" else RECIPES).get(env, Recipe())
    if device == "cpu" and env in CPU_RECIPES:
        r = r.replaced_by(CPU_RECIPES[env])
    return {group: r[group] for group in Recipe.GROUPS}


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
    multiples of ``log_every`` no longer than the run (0 stays off), and so does
    ``eval_from`` (0 where evaluation is off). Where only explicit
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
    start = out.get("eval_from", 0)
    if "eval_from" not in explicit and start > 0 and log % n == 0:
        set_("eval_from", max(log, min(start, total) // log * log) if out["eval_every"] else 0)
    return out, notes

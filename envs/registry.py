"""Registry of NEB tasks: ``envs.make(name, **overrides)`` and ``envs.names()``.

``make`` returns the task wrapped in :class:`nebjax.wrapper.NEBWrapper` with the experiment's
tank, or the bare task with ``neb=False``. Overrides are task settings (fields of the task's
config dataclass), ``tank`` (a dict of :class:`nebjax.TankConfig` fields, short aliases
allowed: ``k``, ``m``, ``emax``) and wrapper settings (``mode``, ``on_depletion``,
``augment_obs``, ``augment_reward``, ``potential``: another ``V(state)`` than the task's).
Unknown names raise a ``ValueError`` listing what exists.

A task's entry also owns its success rule (:mod:`envs.rules`), the one evaluation uses.
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable
from typing import Any

from brax.envs.base import Env

from envs.rules import ReachAndHold, SuccessRule
from nebjax.tank import TankConfig
from nebjax.wrapper import NEBWrapper

TANK_ALIASES = {"k": "feeding_coefficient", "m": "braking_coefficient", "emax": "e_max"}
WRAPPER_KEYS = ("mode", "on_depletion", "augment_obs", "augment_reward", "potential")


@dataclasses.dataclass(frozen=True)
class EnvSpec:
    """How to build one registered task and its experiment's tank."""

    name: str
    description: str
    task: Callable[..., Env]
    task_config: type
    tank: TankConfig
    episode_length: int
    obs_slots: tuple[str, ...]
    success_terminates: bool = False
    # (task config, episode length) -> the rule that decides a solved episode; None: no rule,
    # so evaluation reports no success rate and --stop_when_solved is refused.
    success_rule: Callable[[Any, int], SuccessRule] | None = None
    # How inference evaluation treats an empty tank (NEBWrapper's on_depletion): "continue"
    # decouples the controller for the rest of the episode; "ignore" keeps it coupled.
    eval_on_depletion: str = "continue"


_REGISTRY: dict[str, EnvSpec] = {}


def register(spec: EnvSpec) -> None:
    if spec.name in _REGISTRY:
        raise ValueError(f"env {spec.name!r} is already registered")
    _REGISTRY[spec.name] = spec


def names() -> list[str]:
    """Names of the registered tasks."""
    return sorted(_REGISTRY)


def _task_name(name: str) -> str:
    """The registered name ``name`` refers to. ``MODULE:TASK`` (gymnasium's form) imports
    ``MODULE`` first, whose import registers ``TASK``: a task of your own is then an env name
    like any other (``nebjax train --env my_tasks:pusher``), in every process that reads it."""
    module, colon, task = name.rpartition(":")
    if not colon:
        return name
    try:
        importlib.import_module(module)  # once per process: Python keeps imported modules
    except ImportError as e:
        raise ValueError(f"env {name!r}: cannot import module {module!r}: {e}") from e
    return task


def spec(name: str) -> EnvSpec:
    """The registered task ``name`` (or ``MODULE:TASK``); a ``ValueError`` listing the
    registered tasks if there is none."""
    task = _task_name(name)
    if task not in _REGISTRY:
        raise ValueError(
            f"unknown env {name!r}; registered envs: {', '.join(names())} (a task of your "
            "own: MODULE:TASK, where importing MODULE registers TASK)"
        )
    return _REGISTRY[task]


def success_rule(name: str, task_config: Any, episode_length: int) -> SuccessRule | None:
    """The task's success rule for these settings, or None when it has none."""
    s = spec(name)
    return None if s.success_rule is None else s.success_rule(task_config, episode_length)


def reports_success(name: str) -> bool:
    """Whether the task's evaluation reports a success rate (``--stop_when_solved`` needs one)."""
    s = spec(name)
    if s.success_rule is None:
        return False
    return getattr(s.success_rule(s.task_config(), s.episode_length), "reports_success", True)


def tank_fields() -> list[str]:
    return [f.name for f in dataclasses.fields(TankConfig)]


def resolve_tank(base: TankConfig, overrides: dict[str, Any] | TankConfig | None) -> TankConfig:
    """``base`` with ``overrides`` applied (aliases resolved); a clear error on unknown keys."""
    if overrides is None:
        return base
    if isinstance(overrides, TankConfig):
        return overrides
    fields = tank_fields()
    resolved = {}
    for key, value in overrides.items():
        name = TANK_ALIASES.get(key, key)
        if name not in fields:
            known = ", ".join(fields + [f"{a} (= {n})" for a, n in TANK_ALIASES.items()])
            raise ValueError(f"unknown tank setting {key!r}; known: {known}")
        resolved[name] = value
    return dataclasses.replace(base, **resolved)


def task_config(name: str, **overrides) -> Any:
    """The task's config with ``overrides`` (task settings; wrapper settings are allowed and
    left out), checked as :func:`make` checks it but without building the task: a
    ``ValueError`` names an unknown or bad setting."""
    s = spec(name)
    task_keys = [f.name for f in dataclasses.fields(s.task_config)]
    settings = {k: v for k, v in overrides.items() if k not in WRAPPER_KEYS}
    unknown = [k for k in settings if k not in task_keys]
    if unknown:
        raise ValueError(
            f"unknown setting(s) {unknown} for env {name!r}; task settings: {task_keys}; "
            f"wrapper settings: {list(WRAPPER_KEYS)}; tank settings go in tank={{...}}"
        )
    return s.task_config(**settings)


# Presets whose meaning changed before a run's config recorded the options its presets stood
# for (train.api.RunConfig.record): an unrecorded config's preset name is read as what it
# meant then. halfcheetah's "default" was its MJCF's own options (4 / 8) until 2026-12-24.
PHYSICS_BEFORE_RECORDED: dict[str, dict[str, str]] = {"halfcheetah": {"default": "mjcf"}}


def physics_before_recorded(name: str, physics: str) -> str:
    """The preset that ``physics``, saved before configs recorded options, stands for now."""
    return PHYSICS_BEFORE_RECORDED.get(name, {}).get(physics, physics)


def physics_presets(name: str) -> dict[str, str] | None:
    """The task's physics presets (name -> written-out options, ``""`` the MJCF's own), ``{}``
    for a task whose ``physics`` setting has no preset table, None for one without it."""
    s = spec(name)
    if not any(f.name == "physics" for f in dataclasses.fields(s.task_config)):
        return None
    return dict(getattr(importlib.import_module(s.task.__module__), "PHYSICS", {}))


def written_physics(name: str, physics: str) -> str | None:
    """The written-out options (``KEY=VALUE,...``; ``""``: the MJCF's own) that the task's
    ``physics`` setting stands for now: a preset's from the task's table, written-out options
    as given; None for a task without the setting. A bad setting raises ``ValueError``."""
    from envs import physics as envs_physics

    presets = physics_presets(name)
    if presets is None:
        return None
    envs_physics.resolve(physics, presets)
    return presets.get(physics, physics)


def physics_setting(name: str, physics: str, options: str) -> str:
    """``physics`` where it still stands for ``options`` (written-out), else the first preset
    that does, else ``options`` itself: how a saved run keeps the physics it was trained on
    after a preset's meaning changed. ``options`` that are not options raise ``ValueError``."""
    from envs import physics as envs_physics

    presets = physics_presets(name) or {}
    want = envs_physics.parse(options)  # a ValueError names what is not an option
    try:
        if envs_physics.resolve(physics, presets) == want:
            return physics
    except ValueError:
        pass
    return next((k for k, v in presets.items() if envs_physics.parse(v) == want), options)


def make(name: str, *, neb: bool = True, tank: Any = None, **overrides) -> Env:
    """Build a registered task, NEB-wrapped unless ``neb=False``."""
    s = spec(name)
    wrapper_kwargs = {k: overrides.pop(k) for k in WRAPPER_KEYS if k in overrides}
    env = s.task(task_config(name, **overrides))
    if not neb:
        if tank is not None or wrapper_kwargs:
            raise ValueError("tank and wrapper settings need neb=True")
        return env
    config = resolve_tank(s.tank, tank)
    if "mode" in wrapper_kwargs:
        config = dataclasses.replace(config, mode=wrapper_kwargs.pop("mode"))
    return NEBWrapper(
        env,
        config,
        potential=wrapper_kwargs.pop("potential", env.potential),
        obs_slots=s.obs_slots,
        success_terminates=s.success_terminates,
        **wrapper_kwargs,
    )


def _reacher_spec() -> EnvSpec:
    from envs.reacher2d import Reacher2D, Reacher2DConfig

    return EnvSpec(
        name="reacher2d",
        description="Experiment 1: 2-DOF planar reacher tracking a moving target (Ch. 4)",
        task=Reacher2D,
        task_config=Reacher2DConfig,
        tank=TankConfig(
            e0=7.0,
            e_max=10.0,
            feeding_coefficient=15.0,
            braking_coefficient=1.0,
            depletion_penalty=500.0,
            energy_reward_weight=1.0,
            level_reward_weight=5.0,
            level_reference="e_max",
        ),
        episode_length=200,
        obs_slots=("energy", "energy_out", "energy_in"),
        # Near the target by mid-episode (step 100 of 200), then within 0.1 m on average.
        success_rule=lambda c, length: ReachAndHold(
            reach_distance=c.success_distance, reach_by=length // 2, hold_distance=0.1
        ),
    )


def _arm_spec() -> EnvSpec:
    from envs.arm1d import OBS_SLOTS as ARM1D_OBS_SLOTS
    from envs.arm1d import Arm1D, Arm1DConfig, ReachTarget

    return EnvSpec(
        name="arm1d_push",
        description="Experiment 2: 1-DOF arm, push a box of unknown mass or go round (Ch. 5)",
        task=Arm1D,
        task_config=Arm1DConfig,
        # Eq. 5.4: E_in - E_out - 0.2 D - 2 (1 - E/Emax); +500 and the end on D < 0.01.
        tank=TankConfig(
            e0=5.0,
            e_max=8.0,
            feeding_coefficient=1.5,
            braking_coefficient=1.0,
            depletion_penalty=500.0,
            success_bonus=500.0,
            energy_reward_weight=1.0,
            level_reward_weight=2.0,
            level_reference="e_max",
        ),
        episode_length=200,
        obs_slots=ARM1D_OBS_SLOTS,
        success_terminates=True,
        # D below success_distance before the tank ever empties.
        success_rule=lambda c, length: ReachTarget(success_distance=c.success_distance),
    )


def _cheetah_specs() -> list[EnvSpec]:
    """HalfCheetah in the thesis's units and in SI."""
    from envs.halfcheetah import OBS_SLOTS as CHEETAH_OBS_SLOTS
    from envs.halfcheetah import HalfCheetah, HalfCheetahConfig
    from envs.rules import ForwardProgress

    # Eq. 6.3: E_in - E_out - 30 (1 - E/E0) + 0.5 per step; -35 and the end on depletion.
    # Thesis units: the tank charges tau' = gear ctrl / 100 (torque_scale 0.01), m = 1.
    cheetah_tank = TankConfig(
        e0=40.0,
        e_max=float("inf"),
        feeding_coefficient=30.0,
        braking_coefficient=1.0,
        torque_scale=0.01,
        depletion_penalty=35.0,
        energy_reward_weight=1.0,
        level_reward_weight=30.0,
        level_reference="e0",
    )
    # The same tank in SI: joules and N m (100 x the thesis's energies), m = 0.01 per (N m)^2;
    # the energy terms weighted 0.01 so that every reward equals the thesis preset's.
    cheetah_si = dataclasses.replace(
        cheetah_tank,
        e0=4000.0,
        feeding_coefficient=3000.0,
        braking_coefficient=0.01,
        torque_scale=1.0,
        energy_reward_weight=0.01,
    )
    return [
        EnvSpec(
            name=name,
            description=f"Experiment 3: HalfCheetah, tank early stopping ({units}, Ch. 6)",
            task=HalfCheetah,
            task_config=HalfCheetahConfig,
            tank=tank,
            episode_length=1000,
            obs_slots=CHEETAH_OBS_SLOTS,
            success_rule=lambda c, length: ForwardProgress(),
            eval_on_depletion="ignore",
        )
        for name, tank, units in (
            ("halfcheetah", cheetah_tank, "thesis units"),
            ("halfcheetah_si", cheetah_si, "SI units"),
        )
    ]


def _register_builtin() -> None:
    for spec_ in (_reacher_spec(), _arm_spec(), *_cheetah_specs()):
        register(spec_)


_register_builtin()

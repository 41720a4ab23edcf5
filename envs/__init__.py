"""MJX tasks of the NEB experiments behind a registry."""

from envs.registry import (
    EnvSpec,
    make,
    names,
    physics_presets,
    physics_setting,
    register,
    reports_success,
    spec,
    success_rule,
    task_config,
    written_physics,
)

__all__ = [
    "EnvSpec",
    "make",
    "names",
    "physics_presets",
    "physics_setting",
    "register",
    "reports_success",
    "spec",
    "success_rule",
    "task_config",
    "written_physics",
]

"""MJX tasks of the NEB experiments behind a registry."""

from envs.registry import (
    EnvSpec,
    make,
    names,
    register,
    reports_success,
    spec,
    success_rule,
    task_config,
)

__all__ = [
    "EnvSpec",
    "make",
    "names",
    "register",
    "reports_success",
    "spec",
    "success_rule",
    "task_config",
]

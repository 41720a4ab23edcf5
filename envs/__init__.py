"""MJX tasks of the NEB experiments behind a registry."""

# First: MuJoCo's OpenGL backend (nebjax.gl) is set before the tasks import MuJoCo.
import nebjax  # noqa: F401

# isort: split
from envs.registry import EnvSpec, make, names, register, reports_success, spec, success_rule

__all__ = ["EnvSpec", "make", "names", "register", "reports_success", "spec", "success_rule"]

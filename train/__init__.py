"""DDPG learner, training loop and the ``nebjax`` command line."""

import os
import time


def _process_start() -> float:
    """When this process started (clock time), from Linux's ``/proc``: the interpreter's own
    start-up and every import count. Elsewhere, the first import of this package."""
    now = time.time()
    try:
        with open("/proc/self/stat") as f:
            ticks = int(f.read().rsplit(")", 1)[1].split()[19])  # field 22: starttime
        with open("/proc/uptime") as f:
            uptime = float(f.read().split()[0])
        age = uptime - ticks / os.sysconf("SC_CLK_TCK")  # both since boot, 10 ms steps
    except (OSError, ValueError, IndexError):
        return now
    return now - age if 0 <= age < 600 else now


# Run wall-clock (``wall_time`` in metrics, time-to-solve) counts from the process's start, so
# the interpreter, imports, compilation and evaluations are included.
PROCESS_START = _process_start()

# Rollout videos (train.video) use MuJoCo's OpenGL backend; nebjax's default (nebjax.gl).
from nebjax.gl import default_gl  # noqa: E402, F401

# The library's entry points (train.api), imported on first use: ``train.run(train.config(...))``.
_API = ("run", "config", "Result", "RunConfig", "ProgressBar", "MetricsFiles", "ConfigError")


def __getattr__(name: str):
    if name in _API:
        from train import api

        return getattr(api, name)
    raise AttributeError(f"module 'train' has no attribute {name!r}")

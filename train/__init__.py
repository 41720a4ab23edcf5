"""DDPG learner, training loop and the ``nebjax`` command line."""

import os
import time


def default_gl() -> str:
    """``egl`` where libEGL is installed, else ``disable``: MuJoCo imports its OpenGL backend
    with itself, and ``egl`` without libEGL fails that import (so every nebjax command would);
    ``disable`` only turns rendering off (train.video then says why it cannot render)."""
    import ctypes.util

    return "egl" if ctypes.util.find_library("EGL") else "disable"


# MuJoCo picks its OpenGL backend when it is first imported: rollout videos (train.video) use
# EGL unless the user chose another (osmesa, glfw).
os.environ.setdefault("MUJOCO_GL", default_gl())

# Run wall-clock (``wall_time`` in metrics, time-to-solve) counts from the first import of this
# package, so imports, compilation and evaluations are included.
PROCESS_START = time.time()

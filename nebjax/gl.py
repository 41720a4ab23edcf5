"""MuJoCo's OpenGL backend, chosen before MuJoCo is first imported.

MuJoCo reads ``MUJOCO_GL`` once, when it is first imported (brax and MJX import it), so the
default is set on the first import of any nebjax package (``nebjax``, ``envs``, ``train``),
whichever comes first. A backend the user set (``osmesa``, ``glfw``) is kept.
"""

from __future__ import annotations

import ctypes.util
import os


def default_gl() -> str:
    """``egl`` where libEGL is installed, else ``disable``: ``egl`` without libEGL fails
    MuJoCo's import (so every nebjax command would); ``disable`` only turns rendering off
    (``train.video`` then says why it cannot render)."""
    return "egl" if ctypes.util.find_library("EGL") else "disable"


def set_default_gl() -> str:
    """Set ``MUJOCO_GL`` to :func:`default_gl` unless it is set; return the backend."""
    return os.environ.setdefault("MUJOCO_GL", default_gl())


set_default_gl()

"""MuJoCo's OpenGL backend, chosen before MuJoCo is first imported.

MuJoCo reads ``MUJOCO_GL`` once, when it is first imported (brax and MJX import it). The
entry points (``nebjax``, ``python -m benchmarks...``, the tests) call
:func:`nebjax.entry.prepare_process` before anything imports MuJoCo, which sets the default
here; importing a nebjax package changes nothing. A backend the user set (``osmesa``,
``glfw``) is kept. A script of your own that renders sets ``MUJOCO_GL`` itself, or calls
:func:`set_default_gl` before its first MuJoCo import.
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

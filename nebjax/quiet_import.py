"""MJX's first import, without its notice about the optional Warp backend.

mujoco-mjx prints ``Failed to import warp: No module named 'warp'`` (and the same line for
``mujoco_warp``) to standard output when it is imported without NVIDIA Warp, an optional
backend that nebjax does not use, so every nebjax command and test run began with two lines
that look like errors. The entry points (:func:`nebjax.entry.prepare_process`) make the first
import of ``mujoco.mjx`` go through :func:`import_mjx`: those two lines are dropped, and
anything else it prints (Warp installed but failing to load, for example) is printed as
before. Importing nebjax as a library leaves MJX's import as it is.
"""

from __future__ import annotations

import contextlib
import io
import sys

ABSENT_WARP = (
    "Failed to import warp: No module named 'warp'",
    "Failed to import mujoco_warp: No module named 'warp'",
)


def kept_lines(text: str) -> list[str]:
    """The lines of an import's output that are not the absent-Warp notice."""
    return [line for line in text.splitlines() if line.strip() not in ABSENT_WARP]


def import_mjx() -> None:
    """Import ``mujoco.mjx`` once, printing what it prints except the absent-Warp notice."""
    if "mujoco.mjx" in sys.modules:
        return
    out = io.StringIO()
    try:
        with contextlib.redirect_stdout(out):
            import mujoco.mjx  # noqa: F401
    finally:  # what it printed before a failing import is shown too
        for line in kept_lines(out.getvalue()):
            print(line)

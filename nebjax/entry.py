"""What an entry point does to its process before anything imports MuJoCo.

The command lines (``nebjax``, ``python -m train.cli``, the ``benchmarks`` studies) and the
test suite call :func:`prepare_process` first; the library itself (``import nebjax``,
``envs``, ``train``) changes nothing in the process it is imported into.
"""

from __future__ import annotations


def prepare_process() -> None:
    """MuJoCo's OpenGL backend (:func:`nebjax.gl.set_default_gl`: ``egl`` where libEGL
    exists, unless ``MUJOCO_GL`` is set), then MJX's first import without its notice that the
    optional Warp backend is absent (:func:`nebjax.quiet_import.import_mjx`)."""
    from nebjax.gl import set_default_gl
    from nebjax.quiet_import import import_mjx

    set_default_gl()
    import_mjx()

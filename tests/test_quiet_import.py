"""MJX's absent-Warp notice is dropped at import; anything else it prints is kept."""

import os
import subprocess
import sys

from nebjax import quiet_import


def test_only_the_absent_warp_notice_is_dropped():
    text = (
        "Failed to import warp: No module named 'warp'\n"
        "Failed to import mujoco_warp: No module named 'warp'\n"
        "Failed to import warp: CUDA driver version is insufficient\n"
        "something else\n"
    )
    assert quiet_import.kept_lines(text) == [
        "Failed to import warp: CUDA driver version is insufficient",
        "something else",
    ]


def test_a_nebjax_command_does_not_start_with_the_notice():
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    out = subprocess.run(
        [sys.executable, "-c", "import benchmarks.throughput, train.cli, mujoco.mjx"],
        capture_output=True,
        text=True,
        env=env,
        check=True,
    )
    assert "No module named 'warp'" not in out.stdout + out.stderr

"""Throughput, time-to-solve and the thesis's studies."""

# The studies are entry points (``nebjax bench``, ``python -m benchmarks.X``): the process is
# set up (MuJoCo's OpenGL backend, MJX imported quietly) before any of them imports MuJoCo.
from nebjax.entry import prepare_process

prepare_process()

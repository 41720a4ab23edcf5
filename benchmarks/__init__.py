"""Throughput, time-to-solve and the thesis's studies."""

# First: nebjax sets MuJoCo's OpenGL backend and imports MJX quietly (nebjax.quiet_import)
# before any benchmark imports brax or MuJoCo.
import nebjax  # noqa: F401

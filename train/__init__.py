"""DDPG learner, training loop and the ``nebjax`` command line."""

import time

# MuJoCo's OpenGL backend is set (nebjax.gl) before anything here imports MuJoCo: rollout
# videos (train.video) use EGL where libEGL exists, unless the user chose another backend.
from nebjax.gl import default_gl  # noqa: F401

# Run wall-clock (``wall_time`` in metrics, time-to-solve) counts from the first import of this
# package, so imports, compilation and evaluations are included.
PROCESS_START = time.time()

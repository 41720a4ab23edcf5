"""DDPG learner, training loop and the ``nebjax`` command line."""

import os
import time

# MuJoCo picks its OpenGL backend when it is first imported: rollout videos (train.video) use
# EGL unless the user chose another (osmesa, glfw).
os.environ.setdefault("MUJOCO_GL", "egl")

# Run wall-clock (``wall_time`` in metrics, time-to-solve) counts from the first import of this
# package, so imports, compilation and evaluations are included.
PROCESS_START = time.time()

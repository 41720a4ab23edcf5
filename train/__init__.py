"""DDPG learner, training loop and the ``nebjax`` command line."""

import time

# Run wall-clock (``wall_time`` in metrics, time-to-solve) counts from the first import of this
# package, so imports, compilation and evaluations are included.
PROCESS_START = time.time()

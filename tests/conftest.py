"""Shared test set-up: a persistent compilation cache so repeated compiles are skipped.

The cache is set through the environment as well as ``jax.config``, so the subprocesses
that some tests start (``nebjax train`` in its own process, the four-device program) read
and fill the same cache as the test processes: a program compiled once in the run is
loaded, not compiled, by every later test or subprocess that builds it again.
"""

import os

import jax

# Before anything imports MuJoCo (the toy task below imports it directly), the test process is
# set up as the command lines set theirs up: MuJoCo's OpenGL backend (MUJOCO_GL, nebjax.gl),
# which MuJoCo reads once, when it is first imported, and MJX's quiet import.
from nebjax.entry import prepare_process

prepare_process()

_CACHE = os.path.abspath(
    os.environ.get("NEBJAX_TEST_CACHE", os.path.join(os.path.dirname(__file__), "..", ".jax_cache"))
)
_SETTINGS = {
    "jax_compilation_cache_dir": _CACHE,
    "jax_persistent_cache_min_compile_time_secs": 0.5,
    "jax_persistent_cache_min_entry_size_bytes": 0,
}
for _name, _value in _SETTINGS.items():
    jax.config.update(_name, _value)
    os.environ[_name.upper()] = str(_value)

# The test files from the longest to the shortest (seconds of one worker on the 2-core CPU,
# with an empty compilation cache; from CI's slowest-tests list). Default run: reacher about
# 640, train_e2e about 280, arm1d about 150, lookahead about 150, halfcheetah about 140, hrl
# 124, every other test under 17 s. The `integration` tier: reproduce 785, bench 360,
# train_e2e 205, reproduce_resume 160, affordance 118. ``scripts/test.sh`` hands
# files to its two workers in this order (``--dist loadfile --no-loadscope-reorder``), so a
# long file never starts last and runs alone while the other worker idles; xdist's own order
# (most tests first) would start a one-test file last. Files not listed follow in their order.
# xdist also hands a worker its next file while the current one has two tests or fewer left,
# so a worker starts with the 1st and 3rd files with tests selected: in the integration tier
# the reproduce smoke (one test) shares its worker with affordance, the shortest of the rest.
_LONGEST_FIRST = (
    "test_reacher.py",
    "test_reproduce.py",
    "test_train_e2e.py",
    "test_affordance.py",
    "test_bench.py",
    "test_reproduce_resume.py",
    "test_halfcheetah.py",
    "test_train.py",
    "test_arm1d.py",
    "test_hrl.py",
    "test_lookahead.py",
    "test_tank.py",
    "test_video.py",
)


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(_LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable within a file


# Registers the learner tests' task, toy_point. Here, after `train` above: import sorting would
# put it before `train` in the block at the top.
import toy_env  # noqa: E402, F401

"""Shared test set-up: a persistent compilation cache so repeated compiles are skipped.

The cache is set through the environment as well as ``jax.config``, so the subprocesses
that some tests start (``nebjax train`` in its own process, the four-device program) read
and fill the same cache as the test processes: a program compiled once in the run is
loaded, not compiled, by every later test or subprocess that builds it again.
"""

import os

import jax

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

"""JAX's backend started in a thread while ``nebjax train`` imports the rest of itself.

On a GPU, starting JAX's backend (the CUDA plugin's libraries, the client, the device
context) takes about 1.3 s, and most of it releases Python's lock: started beside the imports
of MuJoCo, MJX and brax, the backend and the imports were ready 1.1 s sooner on an H100
(``benchmarks.backend_overlap``, ``benchmarks/results/fast-h100/backend-overlap.json``).

Only where nothing the command does later must come before the backend starts: the
``train`` command on an accelerator, without ``--deterministic`` (an XLA flag that must be set
first), ``--resume`` (the saved run may be deterministic), ``--cpu_cores`` or the CPU recipe
(the core affinity must be set before JAX's threads exist), ``--help``, or a multi-host launch
(``jax.distributed.initialize`` must come first). Everywhere else the backend starts when the
trainer first needs it, as before.
"""

from __future__ import annotations

import atexit
import os
import sys
import threading
import time
from collections.abc import Mapping, Sequence

from train.recipes import RECIPE_FORMS, default_recipe_device

# Variables that make train.loop.maybe_initialize_distributed start a multi-host run.
DISTRIBUTED_VARIABLES = ("JAX_COORDINATOR_ADDRESS", "SLURM_JOB_ID", "OMPI_COMM_WORLD_SIZE")
# --recipe values that run the accelerator's forms (the CPU form sets the core affinity).
_ACCELERATOR_RECIPES = ("auto", *(f for f in RECIPE_FORMS if f != "cpu"))
# Flags whose handling must come before the backend starts (see the module's docstring).
_BEFORE_BACKEND = ("--deterministic", "--resume", "--cpu_cores", "--help")
_ENTRY_POINTS = ("nebjax", "cli.py")  # the console script; python -m train.cli / benchmarks.cli
# Clock times (time.time()) of the early start, where there was one: "started", and "ready"
# once the backend answered (startup.json's backend_ready), "read" where the chunk's early
# read began (early_read_started); "command", the key of the command's flags (command_key).
EARLY: dict[str, float | str] = {}
# Set once the early start knows which chunk it reads back, if any
# (train.programs.load_early_chunk), or that it ended without one.
EARLY_DECIDED = threading.Event()


# Flags of `nebjax train` that never reach its programs: where its output goes, the cache's
# folder (early_cache_folder reads it) and the console's output. With a value, or without.
_NOT_IN_COMMAND_KEY = {
    "--out": True,
    "--compile_cache": True,
    "--overwrite": False,
    "--quiet": False,
}


def command_key(flags: Sequence[str]) -> str:
    """The key of a ``train`` command's flags (less ``--out``, ``--compile_cache``,
    ``--overwrite`` and ``--quiet``), under which the program store keeps the key of the
    chunk that command compiled (train.programs.load_early_chunk)."""
    import hashlib

    kept, skip = [], False
    for a in flags:
        if skip:
            skip = False
            continue
        name = a.split("=", 1)[0]
        if name in _NOT_IN_COMMAND_KEY:
            skip = _NOT_IN_COMMAND_KEY[name] and "=" not in a
            continue
        kept.append(a)
    return hashlib.sha256(repr(("train", *kept)).encode()).hexdigest()[:32]


def early_backend_wanted(argv: Sequence[str], environ: Mapping[str, str], device: str) -> bool:
    """Whether the process whose command line is ``argv`` (``sys.argv``) may start JAX's
    backend before parsing its flags; ``device`` is
    :func:`train.recipes.default_recipe_device`'s answer."""
    if len(argv) < 2 or os.path.basename(argv[0]) not in _ENTRY_POINTS or argv[1] != "train":
        return False
    if device != "accelerator" or any(k in environ for k in DISTRIBUTED_VARIABLES):
        return False
    args = list(argv[2:])
    for i, a in enumerate(args):
        name = a.split("=", 1)[0]
        if name.startswith("-") and not name.startswith("--") and "h" in name:
            return False  # -h, or -h among other short flags
        if not name.startswith("--") or len(name) < 3:
            continue

        # argparse takes an unambiguous prefix of a flag for the flag
        if any(flag.startswith(name) for flag in _BEFORE_BACKEND):
            return False
        value = a.split("=", 1)[1] if "=" in a else (args[i + 1] if i + 1 < len(args) else "")
        if "--recipe".startswith(name) and value not in _ACCELERATOR_RECIPES:
            return False
    return True


def default_compile_cache() -> str:
    """The folder of JAX's persistent compilation cache for nebjax runs: one JAX was already
    given (``JAX_COMPILATION_CACHE_DIR`` or ``jax.config``), else
    ``$XDG_CACHE_HOME/nebjax/jax`` (``~/.cache/nebjax/jax``). A second run of one
    configuration then loads its programs instead of compiling them."""
    jax = sys.modules.get("jax")  # not imported here: an entry point may pin CPU cores first
    given = os.environ.get("JAX_COMPILATION_CACHE_DIR") or (
        jax.config.jax_compilation_cache_dir if jax else None
    )
    if given:
        return given
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "nebjax", "jax")


def compile_cache_folder(choice: str) -> str | None:
    """``--compile_cache``'s folder: ``auto``, :func:`default_compile_cache`; ``off``, None
    (no cache); anything else, that path."""
    if choice == "off":
        return None
    return default_compile_cache() if choice == "auto" else choice


def early_cache_folder(argv: Sequence[str]) -> str | None:
    """The folder of the compilation cache the ``train`` command ``argv`` will use, as its
    ``--compile_cache`` (default ``auto``) chooses it (:func:`compile_cache_folder`)."""
    args = list(argv[2:])
    choice = "auto"
    for i, a in enumerate(args):
        if a.split("=", 1)[0] == "--compile_cache":
            choice = (
                a.split("=", 1)[1] if "=" in a else (args[i + 1] if i + 1 < len(args) else "off")
            )
    return compile_cache_folder(choice)


def _start(argv: Sequence[str]) -> None:
    try:
        import jax

        jax.device_put(0.0).block_until_ready()  # the client and the device's context
        EARLY["ready"] = time.time()
        folder = early_cache_folder(argv)
        from train import programs
    except Exception:  # the trainer meets (and reports) the same failure itself
        EARLY_DECIDED.set()
        return
    # The chunk this command compiled last time, read back from the cache while the
    # imports and the trainer's construction go on (train.programs.load_early_chunk).
    programs.load_early_chunk(folder, str(EARLY["command"]), EARLY_DECIDED, EARLY)


def start_backend_early(argv: Sequence[str] | None = None) -> threading.Thread | None:
    """Start JAX's backend in a daemon thread where :func:`early_backend_wanted`; the thread
    (or None). JAX's own lock makes a later ``jax.devices()`` wait for it."""
    argv = sys.argv if argv is None else argv
    # The command line first: the plugin lookup is needed only for a train command.
    if not early_backend_wanted(argv, os.environ, "accelerator"):
        return None
    if default_recipe_device() != "accelerator":
        return None
    thread = threading.Thread(target=_start, args=(argv,), name="nebjax-backend", daemon=True)
    EARLY["started"] = time.time()
    EARLY["command"] = command_key(argv[2:])
    thread.start()
    # A flag error may end the process while the thread is still inside the backend's
    # start-up: the exit waits for it (at most 30 s) rather than finalise under it.
    atexit.register(thread.join, 30)
    return thread

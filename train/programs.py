"""Stored programs: a second run of one configuration skips tracing its programs.

JAX's persistent compilation cache (``--compile_cache``) keeps the XLA compile of a program
it has seen, but each run still traces and lowers its three programs (initialiser, chunk,
evaluation) before the cache is asked: seconds of Python for the reacher's recipe. With the
cache on, nebjax also keeps each program as :mod:`jax.export` writes it (its StableHLO with
the shapes and tree structure of its arguments and results) in ``nebjax-programs/`` inside
the cache folder. A later run whose key matches deserialises the program instead of tracing
it and compiles it, which the compilation cache then answers. A run on an empty cache
exports its programs (a trace and a lowering, as before) and compiles the exported form, so
the first and the later runs compile one and the same module.

The key is a hash of everything a program's trace depends on: the program's name, the run's
settings that reach a trace (:class:`train.loop.TrainConfig` less the fields only the host
reads, :class:`train.learner.LearnerConfig`, the tank, the env's settings), the source of
nebjax's packages (``nebjax``, ``envs`` with its MJCF files, ``train``), the versions of the
libraries traced through (jax, jaxlib, mujoco, mujoco-mjx, brax, flax, optax), the JAX
settings that change a trace, and the device's platform and kind. A stored program whose
argument shapes or tree differ from the run's is not used.

On an accelerator, ``nebjax train`` goes one step further (:func:`load_early_chunk`): the
store keeps, per command line, the key of the chunk that command compiled, and a later
``nebjax train`` with the same flags reads that chunk back from the compilation cache in
the thread that starts JAX's backend, beside the imports and the trainer's construction,
which the read (a deserialisation that releases Python's lock) used to follow. The run uses
it only where the trainer's own key and argument shapes match (:func:`take_early_chunk`);
otherwise it prepares its chunk as before.

Not stored: a run on several devices (a mesh), a run with a teacher (its critic's
parameters, read from files, are constants of the programs), a task defined outside nebjax's
packages (``MODULE:TASK``: its source is not in the key), and any run where ``flatbuffers``
(which :mod:`jax.export` serialises with) is not installed. A program that cannot be
exported or read back is traced as before, with a warning.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import functools
import hashlib
import json
import os
import pickle
import time
import warnings
from importlib import metadata
from typing import Any

import jax

FOLDER = "nebjax-programs"
FORMAT = 1

# TrainConfig fields read only by the host loop (stopping, logging cadence, checkpoints,
# seeds passed as arguments): they never reach a trace, so they stay out of the key.
HOST_ONLY = frozenset(
    {
        "total_steps",
        "seed",
        "eval_every",
        "eval_from",
        "checkpoint_every",
        "max_seconds",
        "solve_rate",
        "stop_when_solved",
        "solved_seeds",
        "deterministic",  # an XLA flag: the compilation cache's key holds it
    }
)
LIBRARIES = ("jax", "jaxlib", "mujoco", "mujoco-mjx", "brax", "flax", "optax", "numpy")
JAX_SETTINGS = (
    "jax_enable_x64",
    "jax_default_matmul_precision",
    "jax_default_prng_impl",
    "jax_threefry_partitionable",
    "jax_numpy_dtype_promotion",
    "jax_enable_custom_prng",
)
PACKAGES = ("nebjax", "envs", "train")


@functools.cache
def source_digest() -> str:
    """SHA-256 of nebjax's packages: every ``.py`` and ``.xml`` file, with its path."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    h = hashlib.sha256()
    for pkg in PACKAGES:
        for folder, dirs, files in sorted(os.walk(os.path.join(root, pkg))):
            dirs.sort()
            for name in sorted(files):
                if name.endswith((".py", ".xml")):
                    path = os.path.join(folder, name)
                    h.update(os.path.relpath(path, root).encode())
                    with open(path, "rb") as f:
                        h.update(hashlib.sha256(f.read()).digest())
    return h.hexdigest()


@functools.cache
def _versions() -> str:
    out = []
    for lib in LIBRARIES:
        try:
            out.append(f"{lib}={metadata.version(lib)}")
        except metadata.PackageNotFoundError:
            out.append(f"{lib}=-")
    return ",".join(out)


def _settings(obj: Any) -> Any:
    """A stable, hashable form of a run's settings (dataclasses, dicts, tuples)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return (type(obj).__qualname__, _settings(dataclasses.asdict(obj)))
    if isinstance(obj, dict):
        return tuple(sorted((str(k), _settings(v)) for k, v in obj.items()))
    if isinstance(obj, list | tuple):
        return tuple(_settings(v) for v in obj)
    if hasattr(obj, "shape") and hasattr(obj, "dtype"):  # an array: its bytes (a repr elides)
        import numpy as np

        a = np.asarray(obj)
        return ("array", a.shape, str(a.dtype), hashlib.sha256(a.tobytes()).hexdigest())
    return obj


def why_not_stored(trainer) -> str | None:
    """The reason ``trainer``'s programs are not stored, or None where they are."""
    import envs

    if trainer.mesh is not None:
        return "a run on several devices"
    if trainer.config.teacher:
        return "a run with a teacher"
    spec = envs.spec(trainer.config.env)
    for part in (spec.task, spec.success_rule, spec.task_config):
        module = getattr(part, "__module__", None) or ""
        if part is not None and module.split(".")[0] not in PACKAGES:
            return f"a task defined outside nebjax's packages ({module})"
    try:
        import flatbuffers  # noqa: F401 (what jax.export serialises with)
    except ImportError:
        return "flatbuffers is not installed"
    return None


def _physics_trace(trainer) -> tuple:
    """How the task's physics is traced, where an :class:`envs.base.MjxEnv` sets it on the
    class or the env: its matmul precision and its solver loop (``"fixed"`` or ``"while"``)."""
    from envs.base import MjxEnv

    env = getattr(trainer.env, "unwrapped", trainer.env)
    if not isinstance(env, MjxEnv):
        return ()
    return (env.matmul_precision, env.traced_solver_loop())


def program_key(trainer, name: str) -> str:
    """The hash a stored program ``name`` of ``trainer``'s run is filed under."""
    config = {k: v for k, v in dataclasses.asdict(trainer.config).items() if k not in HOST_ONLY}
    device = jax.devices()[0]
    parts = (
        FORMAT,
        name,
        _settings(config),
        _settings(trainer.learner),
        _settings(trainer.neb_env.tank),
        _settings(trainer.env_overrides),
        _settings(trainer._eval_overrides),
        source_digest(),
        _versions(),
        tuple((s, str(getattr(jax.config, s, None))) for s in JAX_SETTINGS),
        _physics_trace(trainer),
        device.platform,
        device.device_kind,
    )
    return hashlib.sha256(repr(parts).encode()).hexdigest()[:32]


@dataclasses.dataclass
class Prepared:
    """A program ready to compile: its lowering (flat arguments), how to rebuild its
    results' tree, and the shapes of its results."""

    lowered: Any
    out_tree: Any
    out_avals: tuple
    kind: str  # "stored" (read back), "exported" (traced, exported, stored) or "traced"


class FlatProgram:
    """A compiled flat program called with the original (tree-shaped) arguments."""

    def __init__(self, compiled, out_tree):
        self.compiled, self.out_tree = compiled, out_tree

    def __call__(self, *args):
        return jax.tree.unflatten(self.out_tree, self.compiled(*jax.tree.leaves(args)))


def _specs(leaves) -> list:
    return [
        jax.ShapeDtypeStruct(
            x.shape,
            x.dtype,
            sharding=getattr(x, "sharding", None),
            weak_type=getattr(x, "weak_type", False),
        )
        for x in leaves
    ]


class ProgramStore:
    """The folder of a run's stored programs (``nebjax-programs/`` in the compilation
    cache's folder)."""

    def __init__(self, folder: str):
        self.folder = folder

    @classmethod
    def for_trainer(cls, trainer) -> ProgramStore | None:
        """The store of the compilation cache JAX uses now, or None where the cache is off
        or the run's programs are not stored (:func:`why_not_stored`)."""
        if not jax.config.jax_enable_compilation_cache:
            return None
        cache = jax.config.jax_compilation_cache_dir
        if not cache or why_not_stored(trainer):
            return None
        return cls(os.path.join(cache, FOLDER))

    def path(self, key: str) -> str:
        return os.path.join(self.folder, f"{key}.jaxexport")

    def early_path(self, command: str) -> str:
        """The record of the chunk the command ``command`` compiled (:func:`note_early_chunk`)."""
        return os.path.join(self.folder, f"early-{command}.json")

    def read(self, key: str) -> tuple[Any, Any, Any] | None:
        """The stored ``(Exported, in_tree, out_tree)`` for ``key``, or None where none is
        stored in this format; a damaged file raises."""
        if not os.path.exists(self.path(key)):
            return None
        with open(self.path(key), "rb") as f:
            rec = pickle.load(f)
        if rec.get("format") != FORMAT:
            return None
        exported = jax.export.deserialize(bytearray(rec["exported"]))
        return exported, rec["in_tree"], rec["out_tree"]

    def load(self, key: str, in_tree, specs: list) -> tuple[Any, Any] | None:
        """The stored (Exported, out_tree) for ``key`` if its arguments are ``in_tree`` of
        ``specs``; None if none is stored or it does not match (then it is replaced)."""
        path = self.path(key)
        try:
            found = self.read(key)
            if found is None or found[1] != in_tree:
                return None
            exported, _, out_tree = found
            avals = [(a.shape, a.dtype) for a in exported.in_avals]
            if avals != [(s.shape, s.dtype) for s in specs]:
                return None
            return exported, out_tree
        except Exception as e:  # a damaged or foreign file: traced again, then replaced
            warnings.warn(
                f"nebjax: stored program {path} not used ({type(e).__name__}: {e})", stacklevel=2
            )
            return None

    def save(self, key: str, exported, in_tree, out_tree) -> None:
        """Write one program atomically (a reader never sees half a file)."""
        try:
            data = pickle.dumps(
                {
                    "format": FORMAT,
                    "exported": bytes(exported.serialize()),
                    "in_tree": in_tree,
                    "out_tree": out_tree,
                }
            )
            _write_whole(self.path(key), data)
        except Exception as e:  # unpicklable, or a folder one may not write: run on unstored
            warnings.warn(f"nebjax: program not stored ({type(e).__name__}: {e})", stacklevel=2)

    def stored(self, key: str, args: tuple, donate: bool = False) -> Prepared | None:
        """``key``'s stored program for ``args``, lowered, or None where none matches."""
        leaves, in_tree = jax.tree.flatten(args)
        specs = _specs(leaves)
        found = self.load(key, in_tree, specs)
        if found is None:
            return None
        exported, out_tree = found
        return self._lowered(exported, out_tree, specs, donate, "stored")

    @staticmethod
    def _lowered(exported, out_tree, specs: list, donate: bool, kind: str) -> Prepared:
        donated = tuple(range(len(specs))) if donate else ()
        lowered = jax.jit(exported.call, donate_argnums=donated).trace(*specs).lower()
        return Prepared(lowered, out_tree, tuple(exported.out_avals), kind)

    def prepare(self, key: str, fn, args: tuple, donate: bool) -> Prepared:
        """``fn(*args)`` lowered from its stored export, or traced, exported and stored now.

        ``args`` are arrays or :class:`jax.ShapeDtypeStruct` trees; ``donate`` gives every
        argument's buffers to the program (the chunk's state)."""
        found = self.stored(key, args, donate)
        if found is not None:
            return found
        leaves, in_tree = jax.tree.flatten(args)
        specs = _specs(leaves)
        box = {}

        def flat(*xs):
            out = fn(*jax.tree.unflatten(in_tree, list(xs)))
            ys, box["out_tree"] = jax.tree.flatten(out)
            return ys

        jitted = jax.jit(flat, donate_argnums=tuple(range(len(specs))) if donate else ())
        try:
            # Our own store, read back only by the same versions on the same platform: a
            # custom call's stability across versions does not matter here.
            exported = jax.export.export(
                jitted, disabled_checks=[jax.export.DisabledSafetyCheck.custom_call("ALL")]
            )(*specs)
        except Exception as e:  # not exportable: traced and lowered as before
            warnings.warn(f"nebjax: program not stored ({type(e).__name__}: {e})", stacklevel=2)
            traced = jitted.trace(*specs)
            return Prepared(traced.lower(), box["out_tree"], tuple(traced.out_info), "traced")
        self.save(key, exported, in_tree, box["out_tree"])
        return self._lowered(exported, box["out_tree"], specs, donate, "exported")


# ---- the chunk read back early (nebjax train on an accelerator) ------------------------


@dataclasses.dataclass
class EarlyChunk:
    """A chunk read back from the compilation cache before the trainer exists: the program
    key it was stored under, its argument shapes, and a future of ``(FlatProgram, seconds
    the read took)``."""

    key: str
    specs: list
    future: concurrent.futures.Future
    started: float


class _Early:
    chunk: EarlyChunk | None = None
    taken = False  # take_early_chunk asked: once per process


def _write_whole(path: str, data: bytes) -> None:
    """``data`` into ``path`` through a temporary file of this process (a reader never sees
    half a file, two writers never share one)."""
    os.makedirs(os.path.dirname(path), exist_ok=True)
    tmp = f"{path}.{os.getpid()}.tmp"
    with open(tmp, "wb") as f:
        f.write(data)
    os.replace(tmp, path)


def note_early_chunk(store: ProgramStore, key: str, command: str | None) -> None:
    """Record ``key`` as the chunk of the command ``command`` (train.backend.command_key;
    None: a process that started no early read, nothing recorded), atomically, where it is
    not recorded already."""
    if command is None:
        return
    path = store.early_path(command)
    try:
        if os.path.exists(path):
            with open(path) as f:
                if json.load(f).get("chunk") == key:
                    return
        _write_whole(path, json.dumps({"format": FORMAT, "chunk": key}).encode())
    except Exception as e:  # a folder one may not write: the next run reads its chunk later
        warnings.warn(f"nebjax: {path} not written ({type(e).__name__}: {e})", stacklevel=2)


def load_early_chunk(folder: str | None, command: str, decided, marks: dict) -> None:
    """Read back, in this thread, the chunk the command ``command`` compiled last time, where
    ``folder`` (its compilation cache) holds a record of it (:func:`note_early_chunk`) and its
    stored program; :func:`take_early_chunk` hands it to the trainer. Sets the event
    ``decided`` once it knows what it reads, if anything, and ``marks["read"]`` to the clock
    time its read began. Sets JAX's compilation cache to ``folder`` first, as the command
    itself will; never raises."""
    try:
        store = ProgramStore(os.path.join(folder, FOLDER)) if folder is not None else None
        if store is None or not os.path.exists(store.early_path(command)):
            return
        marks["read"] = time.time()  # startup.json's early_read_started
        with open(store.early_path(command)) as f:
            record = json.load(f)
        found = store.read(record["chunk"]) if record.get("format") == FORMAT else None
        if found is None:
            return
        key = record["chunk"]
        exported, _, out_tree = found
        device = jax.devices()[0]
        sharding = jax.sharding.SingleDeviceSharding(device, memory_kind=_memory_kind(device))
        specs = [
            jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=sharding, weak_type=a.weak_type)
            for a in exported.in_avals
        ]
        jax.config.update("jax_enable_compilation_cache", True)
        jax.config.update("jax_compilation_cache_dir", folder)
        future = concurrent.futures.Future()
        _Early.chunk = EarlyChunk(key, specs, future, time.time())
    except Exception:  # anything amiss: the run prepares its chunk as without this
        return
    finally:
        decided.set()
    try:
        t = time.time()
        prepared = ProgramStore._lowered(exported, out_tree, specs, True, "stored")
        compiled = prepared.lowered.compile()
        future.set_result((FlatProgram(compiled, prepared.out_tree), time.time() - t))
    except BaseException as e:  # raised where the run calls its chunk
        future.set_exception(e)


def _memory_kind(device) -> str | None:
    try:
        return device.default_memory().kind
    except Exception:
        return None


def take_early_chunk(
    key: str, specs: list, command: str | None, decided, wait: float = 30.0
) -> EarlyChunk | None:
    """The chunk :func:`load_early_chunk` reads back, if it is the program ``key`` for
    arguments ``specs``; else None (and it is dropped). Where the process started an early
    read (``command`` not None) waits, at most ``wait`` seconds, for the event ``decided``
    (that function knows what it reads); at most once per process."""
    if command is None or _Early.taken:
        return None
    _Early.taken = True
    decided.wait(wait)
    chunk, _Early.chunk = _Early.chunk, None
    if chunk is None or chunk.key != key or chunk.specs != specs:
        return None
    return chunk

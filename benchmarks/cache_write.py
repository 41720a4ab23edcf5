"""What writing the chunk's executable into JAX's persistent compilation cache costs.

A cold ``nebjax train`` compiles its chunk with the cache on, and JAX writes the executable
(serialised, then compressed: zstd where ``zstandard`` is installed, else zlib) before the
compile returns, so the write is on the first row's path.
``python -m benchmarks.cache_write [nebjax train flags] --out FILE`` compiles the chunk with
the cache off, then times each part of a write: the serialisation, each compressor JAX may
use (with the sizes), and JAX's whole write (``put_executable_and_time``) into an empty
folder. Adds one row to ``FILE`` (JSON).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
import zlib

from benchmarks import common


def main(argv=None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--recipe", default="auto")
    args, rest = p.parse_known_args(argv)

    from benchmarks.split_compile import chunk_setup

    trainer, form, spec, _ = chunk_setup(rest, args.recipe, state=False)
    import jax
    from jax._src import compilation_cache

    rec = {"flags": rest, "recipe": form, "device": jax.devices()[0].device_kind}
    lo = jax.jit(trainer.over_runs(trainer.chunk), donate_argnums=0).trace(spec).lower()
    t = time.perf_counter()
    compiled = lo.compile()
    rec["compile_s"] = round(time.perf_counter() - t, 3)
    executable = compiled.runtime_executable()
    backend = jax.devices()[0].client
    t = time.perf_counter()
    raw = backend.serialize_executable(executable)
    rec["serialize_s"] = round(time.perf_counter() - t, 3)
    rec["serialized_mb"] = round(len(raw) / 2**20, 2)
    t = time.perf_counter()
    rec["zlib_mb"] = round(len(zlib.compress(raw)) / 2**20, 2)
    rec["zlib_s"] = round(time.perf_counter() - t, 3)
    try:
        import zstandard

        t = time.perf_counter()
        rec["zstd_mb"] = round(len(zstandard.ZstdCompressor().compress(raw)) / 2**20, 2)
        rec["zstd_s"] = round(time.perf_counter() - t, 3)
    except ImportError:
        rec["zstd_s"] = None  # not installed: JAX compresses with zlib
    with tempfile.TemporaryDirectory() as folder:
        jax.config.update("jax_compilation_cache_dir", folder)
        jax.config.update("jax_enable_compilation_cache", True)
        compilation_cache.reset_cache()
        t = time.perf_counter()
        compilation_cache.put_executable_and_time(
            "probe", "chunk", executable, backend, int(rec["compile_s"])
        )
        rec["jax_write_s"] = round(time.perf_counter() - t, 3)
        written = [os.path.join(r, f) for r, _, fs in os.walk(folder) for f in fs]
        if not written:  # the cache was not initialised: nothing was written, nothing timed
            raise RuntimeError(f"the compilation cache wrote nothing into {folder}")
        rec["jax_written_bytes"] = sum(os.path.getsize(f) for f in written)
    print(json.dumps(rec), flush=True)
    common.append_row(args.out, rec)


if __name__ == "__main__":
    main()

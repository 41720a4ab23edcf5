"""Training metrics as TensorBoard event files, beside ``metrics.jsonl``.

Every row ``nebjax train`` logs goes to ``RUN_DIR/tb/<run>/``: one folder per vmapped run
(``seed0``, ``seed1``, ...; with a sweep ``k=5_seed0``, ...), so ``tensorboard --logdir
RUN_DIR/tb`` (or ``--logdir runs`` for every run) shows the seeds and swept values as
separate curves. Per-run values (lists in the row) go to their run's folder; values shared by
all runs (wall-clock, throughput) to every folder. The x axis is env steps per run.
"""

from __future__ import annotations

import glob
import math
import os
import struct
import sys


def _import_tensorboardx():
    """tensorboardX, imported without PyTorch.

    tensorboardX's writer tries ``import torch`` at import time, only so that it can accept
    torch tensors, which nothing here passes. Where PyTorch is installed that import costs
    seconds (1.0-1.4 s for the CPU build on a 2-core machine; a CUDA build likely more), on
    the way to a run's first row. Unless the process has imported torch already, torch is
    marked absent while tensorboardX imports, then unmarked: ``import torch`` later works
    as ever.
    """
    if "torch" in sys.modules:
        import tensorboardX
    else:
        sys.modules["torch"] = None  # ``import torch`` raises ImportError meanwhile
        try:
            import tensorboardX
        finally:
            del sys.modules["torch"]
    return tensorboardX


SummaryWriter = _import_tensorboardx().SummaryWriter
from tensorboardX.proto import event_pb2  # noqa: E402 (after the import above)

# Row entries that are bookkeeping, not curves.
SKIP = ("step", "stopped_by", "solved_wall_time")


def run_names(seeds: int, runs: int, sweep_name: str | None, sweep_values=None) -> list[str]:
    """Folder names of the vmapped runs, value-major like the runs themselves."""
    if sweep_name is None or sweep_values is None:
        return [f"seed{i}" for i in range(runs)]
    return [f"{sweep_name}={v:g}_seed{i % seeds}" for i, v in enumerate(sweep_values)]


class TensorBoardLog:
    """One ``SummaryWriter`` per run under ``run_dir/tb``; :meth:`write` takes a metrics row."""

    def __init__(self, run_dir: str, names: list[str], purge_step: int | None = None):
        """``purge_step``: a resumed run's first step after its checkpoint; TensorBoard then
        drops the events an interrupted sitting wrote from that step on."""
        self.names = list(names)
        root = os.path.join(run_dir, "tb")
        self.writers = [
            SummaryWriter(os.path.join(root, n), purge_step=purge_step) for n in self.names
        ]

    def write(self, row: dict) -> None:
        step = int(row["step"])
        for key, value in row.items():
            if key in SKIP:
                continue
            values = value if isinstance(value, list) else [value] * len(self.writers)
            if len(values) != len(self.writers):
                continue
            for writer, v in zip(self.writers, values, strict=True):
                if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
                    writer.add_scalar(key, v, step)
        for writer in self.writers:
            writer.flush()

    def close(self) -> None:
        for writer in self.writers:
            writer.close()


def read_scalars(folder: str) -> dict[str, list[tuple[int, float]]]:
    """``{tag: [(step, value), ...]}`` from the TFRecord event files in ``folder``."""
    out: dict[str, list[tuple[int, float]]] = {}
    for path in sorted(glob.glob(os.path.join(folder, "events.out.tfevents.*"))):
        data = open(path, "rb").read()
        i = 0
        while i < len(data):
            (length,) = struct.unpack("<Q", data[i : i + 8])
            event = event_pb2.Event.FromString(data[i + 12 : i + 12 + length])
            i += 12 + length + 4
            for v in event.summary.value:
                out.setdefault(v.tag, []).append((event.step, v.simple_value))
    return out

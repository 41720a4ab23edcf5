"""A run killed with SIGKILL (after a row, and inside a checkpoint write where one is caught)
and resumed, twice, ends with every metrics row and the final checkpoint of a run that was
never interrupted. The toy task, each sitting its own ``nebjax train`` process."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import jax
import numpy as np
import pytest
import toy_env

from train import checkpoint
from train.result import read_rows

HERE = os.path.dirname(os.path.abspath(__file__))
FLAGS = [
    "--env",
    toy_env.NAME,
    "--num_envs",
    "4",
    "--total_steps",
    "4096",
    "--log_every",
    "128",
    "--checkpoint_every",
    "512",
    "--eval_every",
    "0",
    "--learner.batch_size",
    "8",
    "--learner.buffer_capacity",
    "64",
    "--learner.actor_hidden",
    "16,16",
    "--learner.critic_hidden",
    "16,16",
    "--recipe",
    "cpu",
    "--quiet",
]
TIMING = ("wall_time", "chunk_seconds", "env_steps_per_second", "eval_wall_time")
# The toy task registers itself when its module is imported: the sitting imports it after the
# command line (whose import sets the process up before MuJoCo comes in) and before it runs.
CMD = [
    sys.executable,
    "-c",
    "import sys; from train.cli import main; import toy_env; sys.exit(main())",
]


def _start(args, env):
    return subprocess.Popen([*CMD, "train", *args], env=env, stdout=subprocess.DEVNULL)


def _rows(out):
    return [{k: v for k, v in r.items() if k not in TIMING} for r in read_rows(out)]


def _kill_when(proc, ready, limit=120.0):
    """SIGKILL ``proc`` as soon as ``ready()`` holds (polled); False if it ended first."""
    t0 = time.time()
    while proc.poll() is None and time.time() - t0 < limit:
        if ready():
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            return True
        time.sleep(0.0005)
    proc.wait()
    return False


@pytest.mark.integration
def test_sigkill_then_resume_gives_the_uninterrupted_runs_rows_and_checkpoint(tmp_path):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([HERE, os.environ.get("PYTHONPATH", "")])}
    straight, broken = str(tmp_path / "straight"), str(tmp_path / "broken")
    assert _start([*FLAGS, "--out", straight], env).wait() == 0
    metrics = os.path.join(broken, "metrics.jsonl")

    def rows_at_least(n):
        return lambda: os.path.exists(metrics) and len(open(metrics).readlines()) >= n

    def in_checkpoint_write():
        folder = os.path.join(broken, "checkpoints")
        return os.path.isdir(folder) and any("tmp" in n for n in os.listdir(folder))

    killed = [_kill_when(_start([*FLAGS, "--out", broken], env), rows_at_least(10))]
    # Second sitting: killed inside a checkpoint write if the poll catches one, else after
    # more rows.
    proc = _start(["--resume", broken, "--quiet"], env)
    killed.append(_kill_when(proc, lambda: in_checkpoint_write() or rows_at_least(24)()))
    assert _start(["--resume", broken, "--quiet"], env).wait() == 0
    assert any(killed), "no sitting was killed: the runs ended before the kill"
    assert [r["step"] for r in read_rows(broken)] == [128 * i for i in range(1, 33)]
    assert _rows(broken) == _rows(straight)
    walls = [r["wall_time"] for r in read_rows(broken)]
    assert walls == sorted(walls)  # the clock never goes back at a resume
    like = _like(straight)
    a = checkpoint.restore(straight, like)[1]
    b = checkpoint.restore(broken, like)[1]
    assert checkpoint.latest_step(broken) == checkpoint.latest_step(straight) == 4096
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def _like(run_dir):
    from train.loop import Trainer

    return Trainer.from_run(run_dir).init_runs()

"""A resumed run's records are exact (issue: reliability): the rows an interrupted sitting
logged after its checkpoint are cut back, the clock goes on, and refusals come before
anything is written. On the analytic toy task (tests/toy_env.py), in-process."""

from __future__ import annotations

import json
import os
import shutil

import jax
import numpy as np
import pytest
import toy_env

import train
from train import checkpoint
from train.result import read_rows

TIMING = ("wall_time", "chunk_seconds", "env_steps_per_second", "eval_wall_time")


def _config(total=64, **train_kw):
    return toy_env.run_config(total, **train_kw)


def _rows(run_dir):
    return [{k: v for k, v in r.items() if k not in TIMING} for r in read_rows(run_dir)]


def test_a_resume_after_an_interruption_gives_the_rows_and_checkpoint_of_a_straight_run(
    tmp_path, capsys
):
    straight, broken = str(tmp_path / "straight"), str(tmp_path / "broken")
    train.run(_config(), straight)
    train.run(_config(), broken)
    # As a sitting killed after its checkpoint at 48 and the row at 56 leaves it: the last
    # checkpoint and row gone (orbax keeps the two newest: 48 and 64).
    shutil.rmtree(os.path.join(broken, "checkpoints", "64"))
    rows = open(os.path.join(broken, "metrics.jsonl")).readlines()
    assert json.loads(rows[-1])["step"] == 64
    open(os.path.join(broken, "metrics.jsonl"), "w").writelines(rows[:-1])
    before = {r["step"]: r["wall_time"] for r in read_rows(broken)}
    result = train.run(_config(), broken, resume=True, verbose=True)
    assert f"resuming {broken} from its checkpoint at step 48" in capsys.readouterr().out
    assert [r["step"] for r in read_rows(broken)] == [8 * i for i in range(1, 9)]
    assert _rows(broken) == _rows(straight)  # no row twice, each the straight run's
    resumed = {r["step"]: r["wall_time"] for r in read_rows(broken)}
    assert all(resumed[s] == before[s] for s in range(8, 49, 8))  # kept as they were
    assert resumed[56] > before[48]  # the clock goes on from the checkpoint's row
    assert result.metrics[0]["step"] == 56
    like = result.state
    _, a = checkpoint.restore(straight, like)
    _, b = checkpoint.restore(broken, like)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    # The csv holds the same rows as the jsonl, once each.
    csv_lines = open(os.path.join(broken, "metrics.csv")).read().splitlines()
    assert len(csv_lines) == 1 + 8


def test_a_resume_says_from_which_step(tmp_path, capsys):
    out = str(tmp_path / "run")
    train.run(_config(32), out)
    capsys.readouterr()
    train.run(_config(64), out, resume=True, verbose=True)
    assert f"nebjax: resuming {out} from its checkpoint at step 32" in capsys.readouterr().out


def test_a_resume_with_fewer_total_steps_than_taken_is_refused_and_keeps_the_config(tmp_path):
    out = str(tmp_path / "run")
    train.run(_config(64), out)
    saved = open(os.path.join(out, "config.json")).read()
    with pytest.raises(train.ConfigError, match=r"--total_steps \(32\) is below the 64 steps"):
        train.run(_config(32), out, resume=True)
    assert open(os.path.join(out, "config.json")).read() == saved


def test_a_batch_larger_than_the_buffer_is_refused_by_name():
    cfg = train.config(
        toy_env.NAME,
        recipe="cpu",
        train={"num_envs": 8, "total_steps": 2000},
        learner={"batch_size": 4096, "buffer_capacity": 1024},
    )
    with pytest.raises(
        train.ConfigError,
        match=r"--learner.batch_size \(4096\) is larger than "
        r"--learner.buffer_capacity \(1024\)",
    ):
        train.run(cfg)


def test_a_run_folder_has_one_writer(tmp_path):
    """While a process holds a run folder's lock, another run there is refused with the
    holder's pid (a resume and an overwrite alike) and nothing is removed; once the holder
    is gone (killed), the folder can be written again."""
    import signal
    import subprocess
    import sys

    out = str(tmp_path / "run")
    train.run(_config(16), out)
    code = (
        "import sys, time; from train.api import RunLock; "
        f"lock = RunLock({out!r}).acquire(); print('held', flush=True); time.sleep(120)"
    )
    holder = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        line = ""
        while line not in ("held", None):  # past MJX's import notice, if it prints one
            line = holder.stdout.readline().strip() or (None if holder.poll() is not None else "")
        assert line == "held"
        for kw in ({"resume": True}, {"overwrite": True}):
            with pytest.raises(train.ConfigError, match=rf"another process \(pid {holder.pid}\)"):
                train.run(_config(32), out, **kw)
        assert (tmp_path / "run" / "checkpoints" / "16").is_dir()  # nothing removed
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    train.run(_config(32), out, resume=True)
    assert [r["step"] for r in read_rows(out)] == [8, 16, 24, 32]

"""Rollout videos through MuJoCo's renderer (skipped, with the reason, where none can run)."""

from __future__ import annotations

import os
import subprocess
import sys

import jax
import numpy as np
import pytest

from train import video
from train.ddpg import LearnerConfig
from train.loop import TrainConfig, Trainer

REASON = video.check_rendering()
pytestmark = pytest.mark.skipif(REASON is not None, reason=REASON or "")


def test_rollout_video_shows_the_arm_the_target_and_the_tank(tmp_path):
    config = TrainConfig(num_envs=2, total_steps=2, log_every=2, eval_envs=2, episode_length=12)
    small = LearnerConfig(batch_size=2, buffer_capacity=8, actor_hidden=(8,), critic_hidden=(8,))
    trainer = Trainer(config, small)
    actor = trainer.ddpg.init(jax.random.PRNGKey(0)).actor
    frames, env = video.rollout(trainer, actor, seed=1)
    assert len(frames) == 12
    images = video.render_frames(env, frames, width=160, height=120)
    assert images[0].shape == (120, 160 + video.PANEL, 3)
    scene = np.stack([im[:, :160] for im in images])
    assert scene.std() > 5  # not a blank frame
    # The target marker is drawn: frames with it differ from frames without it.
    bare = video.render_frames(env, [{**f, "markers": []} for f in frames[:1]], 160, 120)[0]
    assert np.abs(bare[:, :160].astype(int) - images[0][:, :160]).sum() > 0
    path = str(tmp_path / "episode.mp4")
    summary = video.rollout_video(trainer, actor, path, seed=1, width=160, height=120)
    assert os.path.getsize(path) > 1000 and summary["frames"] == 12
    assert summary["max_energy"] <= 10.0
    with open(path, "rb") as f:
        assert b"ftyp" in f.read(64)  # an MP4 container


def test_the_gl_backend_is_egl_only_where_libegl_exists(monkeypatch):
    import ctypes.util

    import train

    monkeypatch.setattr(ctypes.util, "find_library", lambda name: None)
    assert train.default_gl() == "disable"  # egl would make `import mujoco` fail
    monkeypatch.setattr(ctypes.util, "find_library", lambda name: f"lib{name}.so.1")
    assert train.default_gl() == "egl"


def test_importing_nebjax_changes_nothing_and_the_entry_points_set_the_gl_backend():
    """Importing the packages leaves ``MUJOCO_GL`` as it was and MJX's import as MJX makes
    it; an entry point's set-up (nebjax.entry, what ``nebjax`` and ``benchmarks`` run first)
    sets nebjax's backend before MuJoCo is imported, and rendering then works as before."""
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    library = "import nebjax, envs, train, os\nprint(os.environ.get('MUJOCO_GL'))\n"
    entry = (
        "from nebjax.entry import prepare_process\n"
        "prepare_process()\n"
        "import os, mujoco, train\n"
        "from nebjax.gl import default_gl\n"
        "from train.video import check_rendering\n"
        "print(os.environ['MUJOCO_GL'] == default_gl(), check_rendering())\n"
    )
    seen = []
    for script in (library, entry):
        out = subprocess.run(
            [sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=300
        )
        assert out.returncode == 0, out.stderr
        seen.append(out.stdout.strip().splitlines()[-1])  # after any import chatter
    assert seen == ["None", "True None"], seen

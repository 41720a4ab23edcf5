"""The command line without training: help, run folders, intervals that fit the run."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os

import pytest

import envs
from nebjax.tank import TankConfig
from train import cli
from train.ddpg import LearnerConfig
from train.loop import TrainConfig
from train.recipes import RECIPES, fit_intervals


def test_train_help_lists_every_flag_with_default_and_description(capsys):
    assert cli.main(["train", "--help"]) == 0
    text = capsys.readouterr().out
    spec = envs.spec("reacher2d")
    groups = [("", TrainConfig), ("learner.", LearnerConfig), ("env.", spec.task_config)]
    groups.append(("tank.", TankConfig))
    for prefix, cls in groups:
        for f in dataclasses.fields(cls):
            if cls is TankConfig and f.name == "feeding":
                continue
            line = next(
                (x for x in text.splitlines() if x.startswith(f"  --{prefix}{f.name} ")), ""
            )
            assert line, f"--{prefix}{f.name} missing from nebjax train --help"
            flag, _, description = line.partition("  ")[2].partition("  ")
            assert description.strip(), f"--{prefix}{f.name} has no description"
    # Defaults are the env's: the recipe's learner values and the experiment's tank preset.
    assert "--num_envs 1024 (recipe)" in text and "--learner.actor_lr 0.0001 (recipe)" in text
    assert "--tank.e0 7.0 " in text and "--env.num_obstacles 0 " in text


def test_fit_intervals_adapts_only_what_the_user_did_not_set():
    recipe = {**RECIPES["reacher2d"]["train"], "num_envs": 8, "total_steps": 2000}
    out, notes = fit_intervals(recipe, {"num_envs", "total_steps"})
    assert out["log_every"] == 2000 and out["eval_every"] == 2000
    assert out["checkpoint_every"] == 2000 and len(notes) == 3
    TrainConfig(**out)  # consistent
    # 7 iterations of 1000 envs and a 4-iteration log: the log becomes the largest divisor of
    # the run's 7 iterations that is at most 4 (1); the checkpoint interval the run's length.
    out, _ = fit_intervals(
        {
            "num_envs": 1000,
            "total_steps": 7000,
            "log_every": 4000,
            "eval_every": 0,
            "checkpoint_every": 9000,
        },
        {"num_envs", "total_steps"},
    )
    assert out["log_every"] == 1000 and out["eval_every"] == 0
    assert out["checkpoint_every"] == 7000
    # Nothing set by the user: total_steps rounds down to whole iterations.
    out, _ = fit_intervals(
        {
            "num_envs": 1000,
            "total_steps": 12_288_000,
            "log_every": 204_800,
            "eval_every": 4_096_000,
            "checkpoint_every": 4_096_000,
        },
        {"num_envs"},
    )
    TrainConfig(**out)
    assert out["total_steps"] <= 12_288_000 and out["total_steps"] % out["log_every"] == 0


def test_a_short_run_as_a_new_user_types_it_is_accepted(capsys):
    argv = ["--env", "reacher2d", "--num_envs", "8", "--total_steps", "2000"]
    train, learner, tank, env, notes = cli.resolve_train_flags(argv, None)
    tc, _ = cli.build_configs(train, learner, tank, env)
    assert tc.total_steps == 2000 and tc.log_every == 2000 and notes


def test_explicit_contradictions_are_still_errors(tmp_path):
    argv = ["train", "--num_envs", "8", "--total_steps", "2000", "--log_every", "1600"]
    with pytest.raises(SystemExit, match="--total_steps.*multiple of --log_every"):
        cli.main([*argv, "--out", str(tmp_path / "r")])
    assert not (tmp_path / "r").exists()  # refused before any folder was made


def _old_run(path):
    os.makedirs(path / "checkpoints" / "96")
    (path / "config.json").write_text(json.dumps({"train": {}}))
    (path / "metrics.jsonl").write_text("{}\n")
    (path / "notes.txt").write_text("mine")


def _args(**kw):
    return argparse.Namespace(**{"resume": None, "out": None, "overwrite": False, **kw})


def test_a_fresh_run_into_a_used_folder_refuses_naming_resume_and_out(tmp_path):
    _old_run(tmp_path / "run")
    with pytest.raises(SystemExit, match=r"--resume .*run.*--out.*--overwrite"):
        cli._prepare_run_dir(_args(out=str(tmp_path / "run")))
    assert (tmp_path / "run" / "checkpoints" / "96").exists()  # nothing lost


def test_overwrite_starts_clean_and_keeps_what_nebjax_did_not_write(tmp_path):
    _old_run(tmp_path / "run")
    assert cli._prepare_run_dir(_args(out=str(tmp_path / "run"), overwrite=True))
    assert sorted(os.listdir(tmp_path / "run")) == ["notes.txt"]


def test_default_run_folder_is_new_and_linked_from_latest(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    first = cli._prepare_run_dir(_args())
    second = cli._prepare_run_dir(_args())
    assert first != second and os.path.isdir(first) and os.path.isdir(second)
    assert os.path.realpath("runs/latest") == os.path.realpath(second)


def test_recipe_noise_decays_within_the_run():
    r = RECIPES["reacher2d"]
    iterations = r["train"]["total_steps"] // r["train"]["num_envs"]
    assert 0 < r["learner"]["noise_decay_steps"] <= iterations

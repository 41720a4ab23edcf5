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
from train.recipes import (
    CPU_RECIPES,
    RECIPE_DEVICES,
    RECIPES,
    default_recipe_device,
    fit_intervals,
    recipe,
)


def test_train_help_lists_every_flag_with_default_and_description(capsys):
    assert cli.main(["train", "--recipe", "accelerator", "--help"]) == 0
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


def test_recipe_has_a_cpu_form_chosen_by_the_device(capsys, monkeypatch):
    gpu, cpu = recipe("reacher2d", "accelerator"), recipe("reacher2d", "cpu")
    for group in ("train", "learner"):
        form = CPU_RECIPES["reacher2d"][group]
        assert {k: cpu[group][k] for k in form} == form
        assert {k: v for k, v in cpu[group].items() if k not in form} == {
            k: v for k, v in gpu[group].items() if k not in form
        }
    assert recipe("arm1d_push", "cpu") == recipe("arm1d_push")  # no CPU form: the same
    for device in RECIPE_DEVICES:  # each form is a valid run as it stands
        r = recipe("reacher2d", device)
        tc = TrainConfig(env="reacher2d", **r["train"])
        LearnerConfig(**r["learner"])
        iterations = tc.total_steps // tc.num_envs
        assert 0 < r["learner"]["noise_decay_steps"] <= iterations
        assert r["learner"]["buffer_capacity"] % tc.num_envs == 0
    assert cli.main(["train", "--recipe", "cpu", "--help"]) == 0
    assert "--num_envs 32 (recipe)" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="--recipe must be auto, accelerator or cpu"):
        cli.main(["train", "--recipe", "gpu", "--help"])
    with pytest.raises(ValueError, match="recipe device"):
        recipe("reacher2d", "tpu")


def test_cpu_cores_keeps_one_core_with_the_cpu_recipe_only(monkeypatch, tmp_path):
    assert cli._cpu_cores("auto", True) == 1  # a task's CPU recipe form
    assert cli._cpu_cores("auto", False) is None
    assert cli._cpu_cores("all", True) is None and cli._cpu_cores("3", False) == 3
    for bad in ("0", "-1", "two"):
        with pytest.raises(SystemExit, match="--cpu_cores must be auto, all or a positive"):
            cli.main(["train", "--cpu_cores", bad, "--out", str(tmp_path / "r")])
    assert not (tmp_path / "r").exists()  # refused before the run folder is made
    kept = []
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {5, 2, 7}, raising=False)
    monkeypatch.setattr(
        os, "sched_setaffinity", lambda pid, cores: kept.append(cores), raising=False
    )
    monkeypatch.setattr(cli, "_current_cpu", lambda: 5)  # from the core it runs on, onwards
    assert cli._limit_cpu_cores(1) == "5" and cli._limit_cpu_cores(2) == "5,7"
    assert cli._limit_cpu_cores(3) is None and cli._limit_cpu_cores(None) is None
    monkeypatch.setattr(cli, "_current_cpu", lambda: None)  # not known: the first ones
    assert cli._limit_cpu_cores(2) == "2,5"
    assert kept == [[5], [5, 7], [2, 5]]  # keeping every allowed core changes nothing


def test_compile_cache_keeps_jax_s_folder_else_the_user_cache_and_refuses_a_file(
    monkeypatch, tmp_path
):
    import jax

    assert cli._compile_cache("off") is None
    assert cli._compile_cache(str(tmp_path / "c")) == str(tmp_path / "c")
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", "/somewhere")
    assert cli._compile_cache("auto") == "/somewhere"  # JAX's own setting wins
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    given = jax.config.jax_compilation_cache_dir  # the test run's own cache
    assert cli._compile_cache("auto") == given
    jax.config.update("jax_compilation_cache_dir", None)
    try:
        assert cli._compile_cache("auto") == str(tmp_path / "xdg" / "nebjax" / "jax")
    finally:
        jax.config.update("jax_compilation_cache_dir", given)
    (tmp_path / "f").write_text("")
    with pytest.raises(SystemExit, match="--compile_cache .* is a file, not a folder"):
        cli.main(["train", "--compile_cache", str(tmp_path / "f"), "--out", str(tmp_path / "r")])
    assert not (tmp_path / "r").exists()  # refused before the run folder is made


def test_cpu_cores_kept_gives_the_cores_back_even_when_the_run_fails(monkeypatch):
    affinity = {0, 1, 2, 3}
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(affinity), raising=False)

    def set_affinity(pid, cores):
        affinity.clear()
        affinity.update(cores)

    monkeypatch.setattr(os, "sched_setaffinity", set_affinity, raising=False)
    monkeypatch.setattr(cli, "_current_cpu", lambda: 2)
    with pytest.raises(RuntimeError):
        with cli._cpu_cores_kept(1) as kept:
            assert kept == "2" and affinity == {2}
            raise RuntimeError("the run failed")
    assert affinity == {0, 1, 2, 3}
    with cli._cpu_cores_kept(None) as kept:  # --cpu_cores all: nothing changes
        assert kept is None and affinity == {0, 1, 2, 3}


def test_current_cpu_reads_a_core_this_process_may_run_on():
    now = cli._current_cpu()
    assert now is None or now in os.sched_getaffinity(0)


def test_default_recipe_device_follows_jax_platforms_then_installed_plugins(monkeypatch):
    import importlib.metadata

    from train import recipes

    monkeypatch.setenv("JAX_PLATFORMS", "cpu")
    assert default_recipe_device() == "cpu"
    monkeypatch.setenv("JAX_PLATFORMS", "cuda,cpu")
    assert default_recipe_device() == "accelerator"
    monkeypatch.delenv("JAX_PLATFORMS")
    monkeypatch.setattr(recipes, "_has_module", lambda name: False)
    monkeypatch.setattr(importlib.metadata, "entry_points", lambda group: [])
    assert default_recipe_device() == "cpu"
    monkeypatch.setattr(importlib.metadata, "entry_points", lambda group: ["xla_cuda12"])
    assert default_recipe_device() == "accelerator"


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

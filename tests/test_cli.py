"""The command line without training: help, run folders, intervals that fit the run."""

from __future__ import annotations

import dataclasses
import json
import os

import pytest

import envs
from nebjax.tank import TankConfig
from train import cli
from train.api import ConfigError, prepare_out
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
    assert "--num_envs 1024 (recipe)" in text and "--learner.actor_lr 0.001 (recipe)" in text
    assert "--env.physics fastest (recipe)" in text and "--eval_physics default (recipe)" in text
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
    with pytest.raises(SystemExit, match="--recipe must be auto, accelerator, cpu or thesis"):
        cli.main(["train", "--recipe", "gpu", "--help"])
    with pytest.raises(ValueError, match="recipe device"):
        recipe("reacher2d", "tpu")


def test_the_thesis_recipe_is_table_4_2_with_one_env(capsys):
    for name in ("reacher2d", "arm1d_push", "halfcheetah"):
        r = recipe(name, "thesis")
        tc = TrainConfig(env=name, **r["train"])
        lc = LearnerConfig(**r["learner"])
        assert tc.num_envs == 1 and lc.updates_per_step == 1  # one gradient step per env step
        # Table 4.2 (thesis-models.md): whatever the experiment, only batch and buffer vary.
        assert (lc.actor_lr, lc.critic_lr, lc.gamma, lc.tau) == (1e-3, 1e-3, 0.99, 0.001)
        assert lc.actor_hidden == (512, 256, 128) and lc.critic_hidden == (400, 300)
        assert lc.reward_scale == 1.0 and lc.noise_decay_steps == 0
        assert not (lc.layer_norm or lc.twin_critic) and lc.n_step == 1
    assert recipe("reacher2d", "thesis")["train"]["total_steps"] == 5000 * 200
    assert LearnerConfig(**recipe("reacher2d", "thesis")["learner"]).batch_size == 256
    assert LearnerConfig(**recipe("arm1d_push", "thesis")["learner"]).batch_size == 512
    assert recipe("arm1d_push", "thesis")["train"]["total_steps"] == 10000 * 200
    assert recipe("halfcheetah", "thesis")["learner"]["buffer_capacity"] == 20_000
    train, learner, *_ = cli.resolve_train_flags(["--env", "reacher2d"], None, "thesis")
    assert train["num_envs"] == 1 and learner == {}
    assert cli.main(["train", "--recipe", "thesis", "--help"]) == 0
    out = capsys.readouterr().out
    assert "--num_envs 1 (recipe)" in out and "--learner.batch_size 256 " in out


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
    assert out["checkpoint_every"] == 2000 and out["eval_from"] == 2000 and len(notes) == 4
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
    os.makedirs(path / "tb" / "seed0")  # the old run's TensorBoard events
    (path / "tb" / "seed0" / "events.out.tfevents.1").write_bytes(b"")
    (path / "best_actor.msgpack").write_bytes(b"")
    (path / "notes.txt").write_text("mine")


def test_a_fresh_run_into_a_used_folder_refuses_naming_resume_and_out(tmp_path, capsys):
    _old_run(tmp_path / "run")
    with pytest.raises(SystemExit, match=r"--resume .*run.*--out.*--overwrite"):
        cli.main(["train", "--out", str(tmp_path / "run"), "--num_envs", "4"])
    assert (tmp_path / "run" / "checkpoints" / "96").exists()  # nothing lost
    with pytest.raises(ConfigError, match="already holds a run"):
        prepare_out(str(tmp_path / "run"), resume=False, overwrite=False)
    assert (tmp_path / "run" / "checkpoints" / "96").exists()


def test_overwrite_starts_clean_and_keeps_what_nebjax_did_not_write(tmp_path):
    _old_run(tmp_path / "run")
    prepare_out(str(tmp_path / "run"), resume=False, overwrite=True)
    assert sorted(os.listdir(tmp_path / "run")) == ["notes.txt"]


def test_default_run_folder_is_new_and_linked_from_latest(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    first = cli._new_run_dir()
    second = cli._new_run_dir()
    assert first != second and os.path.isdir(first) and os.path.isdir(second)
    assert os.path.realpath("runs/latest") == os.path.realpath(second)


def test_recipe_noise_decays_within_the_run():
    r = RECIPES["reacher2d"]
    iterations = r["train"]["total_steps"] // r["train"]["num_envs"]
    assert 0 < r["learner"]["noise_decay_steps"] <= iterations


def test_an_out_that_is_a_file_is_refused_by_every_command(tmp_path):
    from benchmarks import reproduce, suite

    (tmp_path / "f").write_text("mine")
    with pytest.raises(SystemExit, match="--out .*f is a file, not a folder"):
        cli.main(["train", "--out", str(tmp_path / "f")])
    for main in (suite.main, reproduce.main):  # argparse errors: exit code 2
        with pytest.raises(SystemExit):
            main(["--out", str(tmp_path / "f")])
    assert (tmp_path / "f").read_text() == "mine"


def test_bad_values_of_the_command_s_own_flags_are_named(tmp_path, capsys):
    with pytest.raises(SystemExit, match="--env: unknown env 'bogus'"):
        cli.main(["train", "--env", "bogus", "--help"])
    for n in ("0", "-1"):
        with pytest.raises(SystemExit, match="--devices must be >= 1"):
            cli.main(["train", "--devices", n, "--out", str(tmp_path / "r")])
    with pytest.raises(SystemExit, match="--resume .* --out .* give one of them"):
        cli.main(["train", "--resume", str(tmp_path / "a"), "--out", str(tmp_path / "b")])
    assert not (tmp_path / "r").exists()
    with pytest.raises(SystemExit, match="--episodes must be >= 1"):
        cli.main(["eval", str(_finished_run(tmp_path / "run")), "--episodes", "0"])


def test_values_that_pass_a_range_check_but_mean_nothing_are_refused(tmp_path):
    short = ["--num_envs", "8", "--total_steps", "64", "--log_every", "32"]
    cases = {
        "learner.actor_lr must be finite": ["--learner.actor_lr", "inf"],
        "learner.reward_scale must be finite": ["--learner.reward_scale", "inf"],
        r"--max_seconds must be >= 0, got nan": ["--max_seconds", "nan"],
    }
    for message, flags in cases.items():
        train, learner, tank, env, _ = cli.resolve_train_flags([*short, *flags], None, "cpu")
        with pytest.raises(SystemExit, match=message):
            cli.build_configs(train, learner, tank, env)
    with pytest.raises(SystemExit, match=r"--eval_every \(6400\) is longer than the run"):
        cli.main(["train", *short, "--eval_every", "6400", "--out", str(tmp_path / "r")])
    assert not (tmp_path / "r").exists()
    argv = ["--num_envs", "32", "--total_steps", "1000"]  # the recipe's log_every is not set
    train, learner, tank, env, _ = cli.resolve_train_flags(argv, None, "cpu")
    with pytest.raises(SystemExit, match=r"--total_steps \(1000\) .* multiple of --num_envs"):
        cli.build_configs(train, learner, tank, env)


def _finished_run(path):
    """A run folder as ``nebjax train`` leaves it (its config; no training needed)."""
    argv = ["--num_envs", "8", "--total_steps", "64", "--log_every", "32", "--eval_every", "0"]
    train, learner, tank, env, _ = cli.resolve_train_flags(argv, None, "cpu")
    tc, lc = cli.build_configs(train, learner, tank, env)
    os.makedirs(path / "checkpoints" / "64")
    record = {"train": dataclasses.asdict(tc), "learner": dataclasses.asdict(lc)}
    (path / "config.json").write_text(json.dumps({**record, "tank": {}, "env": {}}))
    return path


def test_resume_may_change_only_when_the_run_stops_evaluates_and_checkpoints(tmp_path):
    run = _finished_run(tmp_path / "run")
    before = (run / "config.json").read_text()
    for flags, named in (
        (["--num_envs", "16"], "--num_envs"),
        (["--learner.buffer_capacity", "12"], "--learner.buffer_capacity"),
        (["--learner.actor_lr", "0.5"], "--learner.actor_lr"),
        (["--tank.k", "3"], "--tank.feeding_coefficient"),
        (["--env.num_obstacles", "2", "--seeds", "2"], "--seeds, --env.num_obstacles"),
    ):
        with pytest.raises(SystemExit, match=f"{named} cannot change"):
            cli.main(["train", "--resume", str(run), *flags])
    assert (run / "config.json").read_text() == before  # refused before anything is written
    saved = json.loads(before)
    argv = ["--total_steps", "128", "--max_seconds", "60", "--eval_every", "64"]
    argv += ["--num_envs", "8"]  # a fixed value given again as it was is no change
    cli._check_resume_flags(saved, *cli.resolve_train_flags(argv, saved)[:4])


def test_an_error_found_by_the_trainer_leaves_the_out_folder_as_it_was(tmp_path):
    # n-step returns need a buffer of whole iterations: only the trainer checks that.
    argv = ["train", "--recipe", "cpu", "--num_envs", "8", "--total_steps", "64"]
    argv += ["--learner.buffer_capacity", "12", "--learner.n_step", "3"]
    with pytest.raises(SystemExit, match="needs --learner.buffer_capacity"):
        cli.main([*argv, "--out", str(tmp_path / "new")])
    assert not (tmp_path / "new").exists()  # a corrected retry is not refused
    _old_run(tmp_path / "run")
    with pytest.raises(SystemExit, match="needs --learner.buffer_capacity"):
        cli.main([*argv, "--out", str(tmp_path / "run"), "--overwrite"])
    assert (tmp_path / "run" / "checkpoints" / "96").exists()  # --overwrite deleted nothing


def _fits(value, hint) -> bool:
    """Whether ``value`` is of the dataclass field's annotated type (the kinds recipes use)."""
    import typing

    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if origin is tuple:
        return isinstance(value, tuple) and all(_fits(v, args[0]) for v in value)
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        return any(_fits(value, a) for a in args)
    return isinstance(value, hint)


def test_every_recipe_names_real_fields_with_values_of_their_types():
    """A recipe is a typed value: each name is a field of TrainConfig, LearnerConfig or the
    task's config, each value of that field's type; a misspelt name or a wrong type fails
    here, not in a user's run."""
    import typing

    import envs
    from train.ddpg import LearnerConfig
    from train.recipes import THESIS_RECIPES, Recipe

    seen = 0
    for table in (RECIPES, CPU_RECIPES, THESIS_RECIPES):
        for env_name, r in table.items():
            assert isinstance(r, Recipe)
            task = envs.spec(env_name).task_config
            for group, cls in (("train", TrainConfig), ("learner", LearnerConfig), ("env", task)):
                hints = typing.get_type_hints(cls)
                for name, value in r[group].items():
                    assert name in hints, f"{env_name} recipe: {group}.{name} is not a field"
                    assert _fits(value, hints[name]), (env_name, group, name, value, hints[name])
                    seen += 1
    assert seen > 40
    with pytest.raises(TypeError):  # read-only: a recipe is not changed by a run
        RECIPES["reacher2d"].train["num_envs"] = 8

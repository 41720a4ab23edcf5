"""train.config and train.run, the library's entry points; README's Python example runs."""

from __future__ import annotations

import dataclasses
import json
import os
import re

import pytest

import train

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _readme_example() -> str:
    text = open(os.path.join(ROOT, "README.md")).read()
    section = text.split("## Train from Python", 1)[1]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_readme_python_example_trains_writes_the_run_and_acts(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    exec(compile(_readme_example(), "README.md", "exec"), {})
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("3200 ")  # the callback's row: step, return
    assert out[-1].startswith("total_steps [")  # stopped_by, then the action
    run_dir = tmp_path / "runs" / "first"
    saved = json.load(open(run_dir / "config.json"))
    assert saved["train"]["total_steps"] == 3200 and saved["recipe"] == "cpu"
    rows = [json.loads(x) for x in open(run_dir / "metrics.jsonl")]
    assert [r["step"] for r in rows] == [3200]
    assert (run_dir / "checkpoints").is_dir()
    startup = json.load(open(run_dir / "startup.json"))  # seconds from the run's start
    assert startup["trainer_built"] <= startup["traced"] <= startup["first_row"]
    for name in ("init", "chunk"):
        assert 0 < startup[f"{name}_compile_started"] <= startup[f"{name}_compiled"]
    assert startup["chunk_compiled"] <= startup["first_row"]
    # The host loop's own steps before the first chunk, in order.
    assert startup["traced"] <= startup["state_ready"] <= startup["loop_ready"]
    assert startup["loop_ready"] <= startup["first_chunk_started"] <= startup["first_row"]


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"env": "nope"}, "unknown env 'nope'"),
        ({"recipe": "gpu"}, "recipe must be auto or one of"),
        ({"train": {"num_envs": -1}}, "--num_envs must be >= 1"),
        ({"learner": {"bogus": 1}}, "bogus"),
        ({"tank": {"emax": -1.0}}, "e_max must be > 0"),
        ({"task": {"physics": "iterations=x"}}, "iterations"),
        ({"train": {"eval_from": 1000}}, "--eval_from (1000) must be a multiple of --log_every"),
        ({"train": {"eval_every": 0, "eval_from": 102_400}}, "--eval_from needs --eval_every"),
    ],
)
def test_config_refuses_bad_settings_by_name(kwargs, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        train.config(**kwargs)


def test_run_refuses_a_used_folder_before_writing(tmp_path):
    (tmp_path / "config.json").write_text("{}")
    cfg = train.config("reacher2d", recipe="cpu", train={"total_steps": 3200, "eval_every": 0})
    with pytest.raises(train.ConfigError, match="already holds a run"):
        train.run(cfg, out=str(tmp_path))
    assert os.listdir(tmp_path) == ["config.json"]


def test_evaluations_start_at_eval_from_then_follow_eval_every(tmp_path):
    import toy_env

    schedule = {"num_envs": 4, "total_steps": 64, "log_every": 8, "eval_every": 16}
    small = {"batch_size": 8, "buffer_capacity": 64, "actor_hidden": (8,), "critic_hidden": (8,)}
    cfg = train.config(
        toy_env.NAME,
        train={**schedule, "eval_from": 24, "eval_envs": 2, "checkpoint_every": 0},
        learner=small,
    )
    result = train.run(cfg, out=str(tmp_path / "run"), verbose=False)
    assert [r["step"] for r in result.metrics if "eval/return" in r] == [24, 40, 56]
    # startup.json, written again after the first evaluation: its compile and its call.
    startup = json.load(open(tmp_path / "run" / "startup.json"))
    assert startup["first_row"] <= startup["first_eval_started"] <= startup["first_eval_done"]
    assert startup["first_chunk_started"] <= startup["eval_compile_started"]
    assert startup["eval_compile_started"] <= startup["eval_compiled"] <= startup["first_eval_done"]
    plain = dataclasses.replace(cfg.train, eval_from=0)
    assert [s for s in range(8, 65, 8) if plain.evaluates_at(s)] == [16, 32, 48, 64]
    # A recipe's start that the run does not reach moves to the run's end; off with evaluation.
    short = train.config("reacher2d", recipe="accelerator", train={"total_steps": 1_024_000})
    assert short.train.eval_from == 1_024_000 and short.train.evaluates_at(1_024_000)
    off = train.config("reacher2d", recipe="accelerator", train={"eval_every": 0})
    assert off.train.eval_from == 0
    assert train.config("reacher2d", recipe="cpu").train.eval_from == 0

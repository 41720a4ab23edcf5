"""``nebjax reproduce --budget smoke``: every item's code path on the CPU, the report, resume."""

from __future__ import annotations

import json
import pathlib

import pytest

from benchmarks import reproduce
from benchmarks.cli import main


@pytest.mark.integration
def test_reproduce_smoke_runs_every_item_writes_the_report_and_resumes(tmp_path, capsys):
    out, work = tmp_path / "report", tmp_path / "work"
    argv = ["reproduce", "--out", str(out), "--work", str(work), "--budget", "smoke"]
    assert main(argv) == 0
    report = (out / "report.md").read_text()
    for item in reproduce.ITEMS:
        result = json.loads((out / item / "result.json").read_text())
        assert {"thesis", "value", "verdict", "device", "seconds"} <= set(result)
        assert f"| {item} | {result['thesis']} |" in report
        for name in result["files"]:
            assert (out / item / name).exists(), (item, name)
    assert json.loads((out / "fig4.6-4.7" / "result.json").read_text())["highest_level"] <= 10.0
    assert not list(out.rglob("checkpoints"))  # checkpoints stay in --work
    from train import video

    if video.check_rendering() is None:
        # The video again from the saved policy alone, as for a report written without GL:
        # the same episode, so the same summary.
        first = json.loads((out / "fig4.8" / "result.json").read_text())["video"]
        (out / "fig4.8" / "tracking.mp4").unlink()
        assert main(["reproduce", "--out", str(out), "--render_video"]) == 0
        again = json.loads((out / "fig4.8" / "result.json").read_text())["video"]
        assert (out / "fig4.8" / "tracking.mp4").stat().st_size > 0
        assert again.pop("rendered_on") and again == first
        assert "Video rendered on" in (out / "report.md").read_text()
    capsys.readouterr()
    # A rerun skips what is done; an evaluation item without its training run is refused.
    assert main([*argv, "--only", "fig4.8,table5.2"]) == 0
    assert capsys.readouterr().out.count("done before") == 2
    with pytest.raises(SystemExit):
        main(
            [
                "reproduce",
                "--out",
                str(out),
                "--work",
                str(tmp_path / "none"),
                "--only",
                "fig4.9",
                "--force",
            ]
        )
    with pytest.raises(SystemExit):
        main(["reproduce", "--out", str(out), "--only", "fig9.9"])


def test_render_video_refuses_a_report_without_fig48_or_other_flags(tmp_path):
    with pytest.raises(SystemExit, match="2"):
        main(["reproduce", "--out", str(tmp_path), "--render_video"])
    for name in ("fig4.8/result.json", "fig4.8/policy.msgpack", "fig4.6-4.7/config.json"):
        (tmp_path / name).parent.mkdir(exist_ok=True)
        (tmp_path / name).write_text("{}")
    with pytest.raises(SystemExit, match="2"):
        main(["reproduce", "--out", str(tmp_path), "--render_video", "--only", "fig4.8"])


def test_max_seconds_must_not_be_negative(tmp_path):
    with pytest.raises(SystemExit):
        main(["reproduce", "--out", str(tmp_path), "--max_seconds", "-1"])


def _fig62_study(folder) -> str:
    """A Fig. 6.2 study folder as ``benchmarks.early_stopping`` writes it with the full
    budget's flags: the tank and no-tank settings, 16 seeds, three snapshots of made-up
    forward distances (the tank 2 m ahead at the end)."""
    import numpy as np

    from benchmarks import early_stopping
    from benchmarks.common import mean_interval, write_json

    flags = reproduce.BUDGETS["full"]["fig6.2"]
    args = early_stopping._parser().parse_args(["--out", str(folder), *flags])
    config = early_stopping.study_config(args)
    device = {"device": "NVIDIA H200", "slug": "h200", "platform": "gpu", "device_count": 1}
    steps = [0, args.total_steps // 2, args.total_steps]
    rng = np.random.default_rng(0)
    doc = {"device": device, "started": "2026-12-01T00:00:00Z", "config": config, "settings": {}}
    for name, ahead in (("tank", 1.0), ("no_tank", 0.0)):
        per_seed = {
            k: (rng.normal(size=(len(steps), args.seeds)) + np.arange(len(steps))[:, None] * ahead)
            for k in ("forward_distance", "gym_return", "depleted_rate")
        }
        doc["settings"][name] = {
            "device": device["device"],
            "tank": early_stopping.SETTINGS[name][0],
            "env": early_stopping.SETTINGS[name][1],
            "num_envs": int(args.num_envs),
            "seeds": args.seeds,
            "steps": steps,
            "per_seed": {k: v.tolist() for k, v in per_seed.items()},
            "summary": {
                k: [mean_interval(row) for row in per_seed[k]]
                for k in ("forward_distance", "gym_return")
            },
            "training": [],
            "train_seconds": 1.0,
            "eval_seconds": 1.0,
        }
    early_stopping.compare(doc, [int(args.num_envs)])
    folder.mkdir(parents=True, exist_ok=True)
    write_json(str(folder / "early_stopping.json"), doc)
    return str(folder)


@pytest.fixture
def study(tmp_path):
    return _fig62_study(tmp_path / "fig62-study")


def test_reuse_builds_fig62_from_a_study_run_before_and_names_it(tmp_path, study):
    out = tmp_path / "out"
    assert (
        main(["reproduce", "--out", str(out), "--only", "fig6.2", "--reuse", f"fig6.2={study}"])
        == 0
    )
    result = json.loads((out / "fig6.2" / "result.json").read_text())
    doc = json.loads(open(f"{study}/early_stopping.json").read())
    assert result["reused"]["from"] == study
    assert result["device"] == doc["device"]  # the study's device, not this machine's
    d = doc["final_difference_tank_minus_no_tank"]["forward_distance"]
    assert d["difference"] > 1.0 and f"{d['difference']:.2f} m" in result["value"]
    assert result["verdict"] == "reproduced"  # the tank's made-up 2 m lead, 16 seeds
    assert (out / "fig6.2" / "fig6.2.png").exists()
    assert f"| {doc['device']['device']} |" in (out / "report.md").read_text()


@pytest.mark.parametrize(
    "reuse",
    ["fig6.2", "table5.2={S}", "fig6.2=/nowhere", "fig6.2={S},fig6.2={S}"],
)
def test_reuse_refuses_what_it_cannot_reuse(tmp_path, study, reuse):
    out = tmp_path / "out"
    with pytest.raises(SystemExit):
        main(["reproduce", "--out", str(out), "--only", "fig6.2", "--reuse", reuse.format(S=study)])
    assert not (out / "fig6.2" / "result.json").exists()


def test_reuse_refuses_a_study_run_with_other_flags(tmp_path, study):
    """The smoke budget's flags are not the study's: the merge's check refuses it."""
    out = tmp_path / "out"
    argv = ["reproduce", "--out", str(out), "--only", "fig6.2", "--budget", "smoke"]
    with pytest.raises(SystemExit):
        main([*argv, "--reuse", f"fig6.2={study}"])
    assert not (out / "fig6.2" / "result.json").exists()


def _table52_study(folder) -> str:
    """A Table 5.2 study folder as ``benchmarks.affordance`` leaves it after the full
    budget's training and measurement: the training's ``config.json`` (the recipe under the
    item's flags) and ``metrics.jsonl`` up to its last step, and a ``soft_limit.json`` of
    made-up push shares (each K's limit near the thesis's)."""
    import numpy as np

    from benchmarks import affordance
    from benchmarks.common import write_json
    from train.api import RunConfig, atomic_json

    budget = reproduce.BUDGETS["full"]
    tc, lc, tk, e, notes = reproduce.table52_training(budget)
    cfg = RunConfig(tc, lc, tk, e, "accelerator", tuple(notes))
    folder.mkdir(parents=True, exist_ok=True)
    atomic_json(str(folder / "config.json"), cfg.record())
    total, every = cfg.train.total_steps, cfg.train.log_every
    with open(folder / "metrics.jsonl", "w") as f:
        for step in range(every, total + 1, every):
            f.write(json.dumps({"step": step, "wall_time": step / total * 400.0}) + "\n")
    grid = affordance.GRID
    ks = list(affordance.THESIS_LIMITS)
    runs = len(ks) * tc.seeds
    sweep = np.repeat(ks, tc.seeds)
    # each K's runs spread about the thesis's limit
    limits = np.asarray([affordance.THESIS_LIMITS[k] for k in sweep]) + np.tile(
        np.linspace(-0.13, 0.16, tc.seeds), len(ks)
    )
    push = np.clip(0.5 + (limits[:, None] - np.asarray(grid)[None]) / 2, 0.0, 1.0)
    result = {
        "light_success": np.ones(runs),
        "light_positive": np.ones(runs),
        "side": np.ones(runs, int),
        "push": push,
        "round": 1.0 - push,
        "fail": np.zeros_like(push),
    }
    argv = ["--out", str(folder), "--run_dir", str(folder), *budget["table5.2_measure"]]
    write_json(
        str(folder / "soft_limit.json"),
        {
            "device": {"device": "NVIDIA H100 80GB HBM3", "slug": "h100"},
            "run_dir": str(folder),
            "actor": "best",
            "actor_steps": [total] * runs,
            "command": "python -m benchmarks.affordance " + " ".join(argv),
            "train_seconds": 400.0,
            "measure_seconds": 10.0,
            **affordance.summarize(result, sweep, grid),
        },
    )
    # benchmarks.push_energy's file as the committed study has it (no contact counts yet).
    pushes = [
        {"k": float(k), "push": [1.0, 1.0], "energy_out": [5.0, 6.0], "energy_in": [2.0, 2.0]}
        | {"lowest_level": [2.0, 1.5]}
        for k in ks
    ]
    write_json(str(folder / "push_energy.json"), {"masses_kg": [2.0, 3.5], "runs": pushes})
    return str(folder)


@pytest.fixture
def table52(tmp_path):
    return _table52_study(tmp_path / "table52-study")


def test_reuse_builds_table52_from_a_study_with_the_recipes_training(tmp_path, table52):
    out = tmp_path / "out"
    argv = ["reproduce", "--out", str(out), "--only", "table5.2"]
    assert main([*argv, "--reuse", f"table5.2={table52}"]) == 0
    result = json.loads((out / "table5.2" / "result.json").read_text())
    study = json.loads(open(f"{table52}/soft_limit.json").read())
    assert result["reused"]["from"] == table52
    assert result["device"] == study["device"]  # the measurement's device
    for k, v in study["per_k"].items():
        assert f"K={k}: {v['mean']:.2f}" in result["value"]
    assert result["reused"]["training_last_wall_seconds"] == 400.0
    for name in result["files"]:
        assert (out / "table5.2" / name).exists(), name
    # Why the limit does not move with K, from the arm's physics (benchmarks.push_budget).
    budget = json.loads((out / "table5.2" / "push_budget.json").read_text())
    assert sorted(budget["travel_feed_j"]) == sorted(str(float(k)) for k in study["per_k"])
    report = (out / "report.md").read_text().split("## table5.2", 1)[1]
    assert f"at most {budget['motor_limit_kg']:.2f} kg out of its way" in report
    assert "braking-branch step at full torque is charged 9 J" in report
    # The study's measured pushes come with it into the explanation.
    assert "push_energy.json" in result["files"]
    assert "The trained actors' pushes at K = 1.5: 5.0 J out, lowest level 2.0 J" in report


def _edit_json(path, edit):
    doc = json.loads(path.read_text())
    edit(doc)
    path.write_text(json.dumps(doc))


@pytest.mark.parametrize(
    "change, named",
    [
        (lambda d: _edit_json(d / "config.json", lambda c: c["learner"].update(tau=0.01)), "tau"),
        (lambda d: _edit_json(d / "config.json", lambda c: c["train"].update(seeds=2)), "seeds"),
        (
            lambda d: _edit_json(
                d / "soft_limit.json", lambda s: s.update(command=s["command"] + " --episodes 8")
            ),
            "--episodes",
        ),
        (
            lambda d: (d / "metrics.jsonl").write_text(
                "".join((d / "metrics.jsonl").read_text().splitlines(True)[:5])
            ),
            "stopped at step",
        ),
        (lambda d: (d / "config.json").unlink(), "no config.json"),
    ],
)
def test_reuse_refuses_a_table52_study_unlike_the_item(tmp_path, capsys, table52, change, named):
    """Any training setting, the measurement's settings, an unfinished training: refused by
    name before anything runs; the unchanged study is accepted."""
    study = pathlib.Path(table52)
    assert reproduce.check_table52_reuse(str(study), reproduce.BUDGETS["full"]) is None
    change(study)
    argv = ["reproduce", "--out", str(tmp_path / "out"), "--only", "table5.2"]
    with pytest.raises(SystemExit):
        main([*argv, "--reuse", f"table5.2={study}"])
    assert named in capsys.readouterr().err
    assert not (tmp_path / "out" / "table5.2").exists()


def test_seed_starts_the_reacher_items_and_fig62_elsewhere_and_keeps_sets_apart(tmp_path, study):
    budget = reproduce.BUDGETS["smoke"]
    assert reproduce.with_seed(budget, 0) is budget
    other = reproduce.with_seed(budget, 7)
    for key in ("reacher", "power", "fig6.2"):
        assert other[key] == [*budget[key], "--seed", "7"]
    assert other["table5.2"] == budget["table5.2"]
    out = tmp_path / "out"
    refused = [
        ["--seed", "-1"],
        ["--seed", "7", "--reuse", f"fig6.2={study}"],
        ["--seed", "7", "--only", "table5.2"],
    ]
    for flags in refused:
        with pytest.raises(SystemExit):
            main(["reproduce", "--out", str(out), *flags])
    assert not out.exists()
    # A report folder holding seed 0's item refuses another set's run, before it starts.
    assert (
        main(["reproduce", "--out", str(out), "--only", "fig6.2", "--reuse", f"fig6.2={study}"])
        == 0
    )
    assert json.loads((out / "fig6.2" / "result.json").read_text())["seed"] == 0
    with pytest.raises(SystemExit, match="2"):
        main(["reproduce", "--out", str(out), "--only", "fig6.2", "--seed", "7"])


def test_fig62_trainings_left_stopped_are_reported_and_keep_seed_sets_apart(tmp_path, capsys):
    """Fig. 6.2's settings stopped at ``--max_seconds`` in ``--work`` (the study's progress
    on a CPU, a part's side by side): a later command names them as unfinished, and one with
    another ``--seed`` is refused by name before anything runs."""
    out, work = tmp_path / "out", tmp_path / "work"
    for folder in ("progress/tank", "parts/no_tank/progress/no_tank"):
        (work / "fig6.2" / folder).mkdir(parents=True)
        record = {"config": {"seed": 0}, "chunks": 1 + ("parts" in folder)}
        (work / "fig6.2" / folder / "progress.json").write_text(json.dumps(record))
    _, unfinished = reproduce._earlier(str(out), str(work))
    assert unfinished == {
        "fig6.2": "trainings stopped at --max_seconds: tank at chunk 1, no_tank at chunk 2"
    }
    argv = ["reproduce", "--out", str(out), "--work", str(work), "--only", "fig6.2"]
    with pytest.raises(SystemExit):
        main([*argv, "--seed", "7"])
    assert "holds fig6.2's study from --seed 0, not 7" in capsys.readouterr().err
    assert not out.exists()


def test_compare_sets_another_seed_sets_verdicts_beside_these(tmp_path, study):
    first, second = tmp_path / "seed0", tmp_path / "seed7"
    with pytest.raises(SystemExit):  # not a report folder
        main(["reproduce", "--out", str(second), "--compare", str(tmp_path)])
    flags = ["--only", "fig6.2", "--reuse", f"fig6.2={study}"]
    assert main(["reproduce", "--out", str(first), *flags]) == 0
    with pytest.raises(SystemExit):  # itself
        main(["reproduce", "--out", str(first), "--compare", str(first)])
    assert main(["reproduce", "--out", str(second), *flags, "--compare", str(first)]) == 0
    text = (second / "report.md").read_text()
    assert "## Against another seed set" in text
    (row,) = [x for x in text.splitlines() if x.startswith("| fig6.2 | 0 |")]
    assert row.endswith("| yes |") and row.count("reproduced") == 2
    # Verdicts agree by kind, whatever their reasons and numbers.
    assert reproduce.verdict_kind("inconclusive at 8 seeds") == "inconclusive"
    assert reproduce.verdict_kind("differs: the mean limit does not rise") == "differs"
    lines = reproduce.seed_sets(
        {"fig4.8": {"value": "a", "verdict": "reproduced", "seed": 0}},
        {"fig4.8": {"value": "b", "verdict": "inconclusive at 8 seeds", "seed": 100}},
    )
    assert lines[-1].startswith("| fig4.8 | 0 | a | reproduced | 100 |") and lines[-1].endswith(
        "| no |"
    )

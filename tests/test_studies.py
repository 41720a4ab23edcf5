"""Pure parts of the learner ablation and the early-stopping study."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from benchmarks import ablation, early_stopping, solve


def test_welch_interval_matches_scipy():
    rng = np.random.default_rng(0)
    a, b = rng.normal(1.0, 1.0, 8), rng.normal(0.0, 3.0, 8)
    got = early_stopping.welch_interval(a, b)
    ci = stats.ttest_ind(a, b, equal_var=False).confidence_interval(0.95)
    assert got["difference"] == pytest.approx(a.mean() - b.mean())
    assert (got["low"], got["high"]) == pytest.approx((ci.low, ci.high))


def test_ablation_table_counts_unsolved_seeds():
    doc = {
        "max_seconds": 120.0,
        "settings": [
            {
                "setting": "fast",
                "returncode": 0,
                "seeds": 3,
                "solved_seeds": 2,
                "median_seconds": 80.0,
                "median_env_steps": 2.5e6,
                "depleted_fraction": 0.125,
                "per_seed": [
                    {"seconds": 70.0, "env_steps": 2e6},
                    {"seconds": None, "env_steps": None},
                    {"seconds": 80.0, "env_steps": 2.5e6},
                ],
            },
            {"setting": "broken", "returncode": 1},
        ],
    }
    lines = ablation.table(doc).splitlines()
    assert lines[2] == "| fast | 2 / 3 | 80 s | 2.50M | 12.5% | 70, -, 80 |"
    assert lines[3].startswith("| broken | error")


def test_depleted_fraction_weighs_each_chunk_and_seed_by_its_episodes():
    rows = [
        {"episodes": [10.0, 30.0], "depleted_fraction": [0.5, 0.0]},
        {"episodes": [0.0, 60.0], "depleted_fraction": [0.0, 0.25]},
        {"eval/success_rate": [0.1, 0.2]},  # an evaluation row has no training stats
    ]
    assert solve._depleted_fraction(rows) == pytest.approx((5 + 15) / 100)
    assert solve._depleted_fraction([{"episodes": 4.0, "depleted_fraction": 0.5}]) == 0.5
    assert solve._depleted_fraction([]) is None


def test_early_stopping_compares_the_settings_at_each_env_count():
    def run(final):  # 3 seeds' forward distances at the first and the last snapshot
        return {"per_seed": {k: [[0.0] * 3, final] for k in ("forward_distance", "gym_return")}}

    counts = [100, 10]
    doc = {
        "settings": {
            "tank": run([5.0, 6.0, 7.0]),
            "no_tank": run([1.0, 1.5, 2.0]),
            "tank@10envs": run([1.0, 2.0, 3.0]),
        }
    }
    early_stopping.compare(doc, counts)
    assert doc["final_difference_tank_minus_no_tank"]["forward_distance"]["difference"] == 4.5
    assert doc["outcome_by_num_envs"] == {"100": "above 0"}
    assert "same_outcome_at_every_env_count" not in doc  # 10 envs lacks no_tank yet
    doc["settings"]["no_tank@10envs"] = run([1.0, 2.5, 3.5])
    early_stopping.compare(doc, counts)
    assert doc["outcome_by_num_envs"] == {"100": "above 0", "10": "includes 0"}
    assert doc["same_outcome_at_every_env_count"] is False
    doc["settings"]["no_tank@10envs"] = run([-3.0, -2.0, -1.5])
    early_stopping.compare(doc, counts)
    assert doc["same_outcome_at_every_env_count"] is True
    assert early_stopping.setting_key("tank", 100, counts) == "tank"
    assert early_stopping.setting_key("tank", 10, counts) == "tank@10envs"


def test_study_settings_are_refused_before_compiling():
    with pytest.raises(SystemExit):
        early_stopping.main(["--out", "/tmp/x", "--only", "tank,nope"])
    with pytest.raises(SystemExit):
        early_stopping.main(["--out", "/tmp/x", "--num_envs", "3"])  # 10000 % 3
    for bad in ("100,3", "10,10", "ten"):  # 10000 % 3; a count twice; not a number
        with pytest.raises(SystemExit):
            early_stopping.main(["--out", "/tmp/x", "--num_envs", bad])
    with pytest.raises(SystemExit):
        ablation.main(["--out", "/tmp/x", "--only", "nope"])


def test_reproduce_verdicts_need_a_95_interval_not_just_the_means():
    """Reproduced where the 95% interval lies on the thesis's side, differs where it lies on
    the other, inconclusive at N seeds where it straddles the threshold or is missing."""
    from benchmarks import reproduce

    rising, flat = ([-100, -120, -90], [-20, -30, -25]), ([-50, -40, -60], [-10, -90, -55])
    falling = ([-20, -30, -25], [-100, -120, -90])
    assert reproduce.training_verdict(9.9, 10.0, *rising)[0] == "reproduced"
    assert "exceeded Emax" in reproduce.training_verdict(10.5, 10.0, *rising)[0]
    assert reproduce.training_verdict(9.9, 10.0, *flat)[0].startswith(
        "inconclusive at 3 seeds: the 95% interval"
    )  # rises 40, -50, 5
    assert "return fell" in reproduce.training_verdict(9.9, 10.0, *falling)[0]
    assert reproduce.obstacles_verdict([0.9, 0.8, 0.95], [0.05, 0.1, 0.0])[0] == "reproduced"
    # Mean above, interval not: two seeds of 0.9 - 0.0 and 0.1 - 0.05.
    verdict = reproduce.obstacles_verdict([0.9, 0.1], [0.0, 0.05])[0]
    assert verdict.startswith("inconclusive at 2 seeds") and "includes 0%" in verdict
    assert reproduce.obstacles_verdict([0.0, 0.05, 0.02], [0.5, 0.6, 0.55])[0].startswith(
        "differs: touching a box empties the tank less often"
    )
    assert reproduce.obstacles_verdict([0.9, np.nan], [0.05, 0.1])[0] == (
        "inconclusive at 1 seeds: no 95% interval"
    )
    verdict, gap = reproduce.power_verdict([0.5, 0.6, 0.4], [4.0, 4.2, 3.9])
    assert verdict == "reproduced" and gap["mean"] == pytest.approx(3.5333, abs=1e-3)
    assert reproduce.power_verdict([4.0, 4.2, 3.9], [0.5, 0.6, 0.4])[0].startswith("differs")
    assert reproduce.power_verdict([0.5], [4.0])[0].startswith("inconclusive")
    # Fig. 4.8's 90%: the flip between cards (90.1% against 87.1% [57.8, 116.4]) reads the
    # same on both sides of the threshold.
    wide = {"n": 3, "mean": 0.871, "low": 0.578, "high": 1.164}
    assert reproduce.interval_verdict(wide, 0.9, "below", pct=True).startswith(
        "inconclusive at 3 seeds: the 95% interval 87.1% [57.8%, 116.4%] includes 90%"
    )
    assert reproduce.interval_verdict({**wide, "mean": 0.901}, 0.9, "below").startswith(
        "inconclusive"
    )


def test_chunk_power_is_energy_over_duration_per_run_and_plots(tmp_path):
    from benchmarks import power_budget, reproduce

    rows = [  # two runs per row, then one value for every run (a single-run log's form)
        {"step": 10, "episode_energy_out": [2.0, 8.0], "episode_length": [10, 20]},
        {"step": 20, "episode_energy_out": 3.0, "episode_length": 30},
    ]
    power = power_budget.chunk_power(rows, runs=2, dt=0.1)
    np.testing.assert_allclose(power, [[2.0, 4.0], [1.0, 1.0]])
    reproduce.plot_power(str(tmp_path / "power.png"), [10, 20], power, seeds=1)
    assert (tmp_path / "power.png").stat().st_size > 0


def _fake_study(monkeypatch, before_training=None) -> list[str]:
    """Replace the study's training and evaluation by stand-ins: every setting trains in no
    time, and its seeds' final forward distances are 5, 6, 7 m for ``tank`` and 1, 2, 3 m
    otherwise. ``before_training(name, args)`` runs first (it may raise to cut a sitting
    off). Returns the list of the settings' keys in the order they trained."""
    trained = []

    def fake_train(name, args, n, key, **_):
        if before_training is not None:
            before_training(name, args)
        trained.append(key)
        return {"trainer": None, "snapshots": [0, 1], "log": [], "train_seconds": 1.0}

    def fake_eval(trainer, snapshots, seed):
        final = 5.0 if trained[-1] == "tank" else 1.0
        per_seed = np.array([[0.0, 0.0, 0.0], [final, final + 1, final + 2]])
        return {"forward_distance": per_seed, "gym_return": per_seed, "depleted_rate": per_seed}

    monkeypatch.setattr(early_stopping, "train_setting", fake_train)
    monkeypatch.setattr(early_stopping, "evaluate_snapshots", fake_eval)
    return trained


def test_early_stopping_resume_keeps_the_settings_already_measured(tmp_path, monkeypatch, capsys):
    """A study cut off after its first setting: ``--resume`` runs only the missing one and
    compares both; other flags than the file's are refused, naming the flag."""
    import json

    def cut_off(name, args):
        if name == "no_tank" and not args.resume:
            raise KeyboardInterrupt  # the first sitting is cut off here

    trained = _fake_study(monkeypatch, cut_off)
    out = str(tmp_path)
    argv = ["--out", out, "--only", "tank,no_tank", "--tiny", "--seeds", "3"]
    argv += ["--total_steps", "1000", "--eval_every", "500", "--buffer", "500"]
    with pytest.raises(KeyboardInterrupt):
        early_stopping.main(argv)
    doc = json.loads((tmp_path / "early_stopping.json").read_text())
    assert list(doc["settings"]) == ["tank"] and "final_difference_tank_minus_no_tank" not in doc
    assert early_stopping.main([*argv, "--resume"]) == 0
    assert trained == ["tank", "no_tank"]  # the tank setting was not trained again
    assert "== tank: kept from" in capsys.readouterr().out
    doc = json.loads((tmp_path / "early_stopping.json").read_text())
    assert list(doc["settings"]) == ["tank", "no_tank"]
    assert doc["final_difference_tank_minus_no_tank"]["forward_distance"]["difference"] == 4.0
    assert doc["devices"] == [doc["settings"]["tank"]["device"]]
    with pytest.raises(SystemExit):
        early_stopping.main([*argv, "--resume", "--seed", "7"])
    assert "--seed 0 (now 7)" in capsys.readouterr().err
    # The config records the physics' written-out options; one written before it did
    # trained on what halfcheetah's default meant then, the MJCF's 4 / 8: not today's.
    import envs

    assert doc["config"]["physics"] == envs.written_physics("halfcheetah", "default")
    del doc["config"]["physics"]
    (tmp_path / "early_stopping.json").write_text(json.dumps(doc))
    with pytest.raises(SystemExit):
        early_stopping.main([*argv, "--resume"])
    assert "--physics ''" in capsys.readouterr().err
    assert early_stopping.main([*argv, "--resume", "--physics", "mjcf"]) == 0
    with pytest.raises(SystemExit):
        early_stopping.main([*argv, "--physics", "nope"])
    assert "--physics: physics 'nope'" in capsys.readouterr().err


def test_early_stopping_merge_joins_settings_run_side_by_side(tmp_path, monkeypatch, capsys):
    """One process per setting, joined by ``--merge``: both settings and their comparison in
    one file, nothing trained; parts written with other flags, or holding the same setting,
    are refused by name."""
    import json

    trained = _fake_study(monkeypatch)
    flags = ["--tiny", "--seeds", "3", "--total_steps", "1000", "--eval_every", "500"]
    flags += ["--buffer", "500"]
    for name in ("tank", "no_tank"):
        early_stopping.main(["--out", str(tmp_path / name), "--only", name, *flags])
    merged = tmp_path / "all"
    parts = f"{tmp_path / 'tank'},{tmp_path / 'no_tank'}"
    assert early_stopping.main(["--out", str(merged), "--merge", parts, *flags]) == 0
    assert trained == ["tank", "no_tank"]  # the merge trained nothing
    doc = json.loads((merged / "early_stopping.json").read_text())
    assert sorted(doc["settings"]) == ["no_tank", "tank"]
    assert doc["final_difference_tank_minus_no_tank"]["forward_distance"]["difference"] == 4.0
    assert [s["from"] for s in doc["sittings"]] == ["tank", "no_tank"]
    assert (merged / "fig6.2.png").exists()
    with pytest.raises(SystemExit):
        early_stopping.main(["--out", str(merged), "--merge", parts, *flags, "--seed", "3"])
    assert "--merge: " in (err := capsys.readouterr().err) and "--seed 0 (now 3)" in err
    with pytest.raises(SystemExit):
        early_stopping.main(["--out", str(merged), "--merge", f"{parts},{merged}", *flags])
    assert "is in more than one of" in capsys.readouterr().err


class _Ended:
    """A part's process that has already ended with ``returncode``."""

    def __init__(self, returncode):
        self.returncode = returncode

    def poll(self):
        return self.returncode

    def wait(self):
        return self.returncode


def test_early_stopping_side_by_side_runs_one_part_per_setting(tmp_path, monkeypatch):
    """``--side_by_side`` starts one part per setting, with the study's own flags (so that
    the parts merge: a flag lost on the way would be refused), and joins them."""
    import json

    _fake_study(monkeypatch)
    calls = []

    def fake_spawn(cmd, log, env):  # the part runs here, in this process
        calls.append((cmd, env["XLA_PYTHON_CLIENT_MEM_FRACTION"]))
        assert cmd[1:3] == ["-m", "benchmarks.early_stopping"]
        assert early_stopping.main(cmd[3:]) == 0
        return _Ended(0)

    monkeypatch.setattr(early_stopping, "_spawn", fake_spawn)
    monkeypatch.delenv("XLA_PYTHON_CLIENT_MEM_FRACTION", raising=False)
    flags = ["--tiny", "--seeds", "3", "--total_steps", "1000", "--eval_every", "500"]
    flags += ["--buffer", "500", "--seed", "4"]
    argv = ["--out", str(tmp_path), "--only", "tank,no_tank", "--side_by_side", *flags]
    assert early_stopping.main(argv) == 0
    assert [cmd[cmd.index("--only") + 1] for cmd, _ in calls] == ["tank", "no_tank"]
    assert all("--seed" in cmd and cmd[cmd.index("--seed") + 1] == "4" for cmd, _ in calls)
    assert [fraction for _, fraction in calls] == ["0.30", "0.30"]  # a share of the GPU each
    assert (tmp_path / "parts" / "no_tank" / "early_stopping.json").exists()
    doc = json.loads((tmp_path / "early_stopping.json").read_text())
    assert sorted(doc["settings"]) == ["no_tank", "tank"] and doc["config"]["seed"] == 4
    assert doc["final_difference_tank_minus_no_tank"]["forward_distance"]["difference"] == 4.0


def test_early_stopping_clears_progress_it_cannot_continue(tmp_path, monkeypatch, capsys):
    """A setting's progress folder without its progress.json (a save cut off) is cleared
    before training, so no stale checkpoint is left for Orbax to keep in place of a new one;
    one with it is discarded, saying so, where the command has no ``--resume``."""
    import json

    _fake_study(monkeypatch)
    flags = ["--tiny", "--seeds", "3", "--total_steps", "1000", "--eval_every", "500"]
    argv = ["--out", str(tmp_path), "--only", "tank", *flags, "--buffer", "500"]
    cut = tmp_path / "progress" / "tank" / "checkpoints" / "1"
    cut.mkdir(parents=True)
    assert early_stopping.main([*argv, "--resume"]) == 0
    assert not (tmp_path / "progress" / "tank").exists()
    (tmp_path / "progress" / "tank").mkdir(parents=True)
    (tmp_path / "progress" / "tank" / "progress.json").write_text(json.dumps({"chunks": 1}))
    capsys.readouterr()
    assert early_stopping.main(argv) == 0
    assert "discarded" in capsys.readouterr().out
    assert not (tmp_path / "progress" / "tank").exists()


def test_early_stopping_side_by_side_a_failed_part_fails_the_study(tmp_path, monkeypatch):
    """A part that crashed makes the study's exit status 1 even where another part only
    stopped at ``--max_seconds`` (status 3): the crash is not hidden behind "unfinished"."""
    statuses = {"tank": 1, "no_tank": early_stopping.UNFINISHED}

    def fake_spawn(cmd, log, env):
        return _Ended(statuses[cmd[cmd.index("--only") + 1]])

    monkeypatch.setattr(early_stopping, "_spawn", fake_spawn)
    flags = ["--tiny", "--seeds", "2", "--total_steps", "1000", "--eval_every", "500"]
    argv = ["--out", str(tmp_path), "--only", "tank,no_tank", "--side_by_side", *flags]
    assert early_stopping.main([*argv, "--buffer", "500"]) == 1
    statuses["tank"] = early_stopping.UNFINISHED
    assert early_stopping.main([*argv, "--buffer", "500"]) == early_stopping.UNFINISHED


@pytest.mark.integration
def test_early_stopping_stopped_at_max_seconds_resumes_to_the_same_result(tmp_path, capsys):
    """A setting's training stopped after its first chunk (``--max_seconds``) exits with
    status 3 and keeps its state; ``--resume`` continues it to exactly what one sitting
    gives. Progress written with other flags is refused by name."""
    import json

    flags = ["--tiny", "--seeds", "2", "--num_envs", "4", "--total_steps", "40"]
    flags += ["--eval_every", "20", "--buffer", "40", "--episode_length", "10"]
    flags += ["--eval_episodes", "1", "--only", "tank"]
    whole, parts = tmp_path / "whole", tmp_path / "parts"
    assert early_stopping.main(["--out", str(whole), *flags]) == 0
    argv = ["--out", str(parts), *flags]
    assert early_stopping.main([*argv, "--max_seconds", "1e-9"]) == early_stopping.UNFINISHED
    assert not (parts / "early_stopping.json").exists()
    progress = json.loads((parts / "progress" / "tank" / "progress.json").read_text())
    assert progress["chunks"] == 1 and len(progress["log"]) == 1
    with pytest.raises(SystemExit):
        early_stopping.main([*argv, "--resume", "--seed", "5"])
    assert "was stopped with other flags: --seed 0 (now 5)" in capsys.readouterr().err
    assert (parts / "progress" / "tank" / "progress.json").exists()  # kept for the right flags
    assert early_stopping.main([*argv, "--resume"]) == 0
    got = json.loads((parts / "early_stopping.json").read_text())["settings"]["tank"]
    want = json.loads((whole / "early_stopping.json").read_text())["settings"]["tank"]
    assert got["per_seed"] == want["per_seed"]
    assert [r["return"] for r in got["training"]] == [r["return"] for r in want["training"]]
    assert not (parts / "progress" / "tank").exists()  # done: its progress is gone

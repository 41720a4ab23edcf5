"""``nebjax reproduce --max_seconds``: an item's training left unfinished, then continued."""

from __future__ import annotations

import json

import pytest

from benchmarks.cli import main


@pytest.mark.integration
def test_max_seconds_leaves_items_unfinished_and_the_same_command_continues_them(tmp_path, capsys):
    out, work = tmp_path / "report", tmp_path / "work"
    argv = ["reproduce", "--out", str(out), "--work", str(work), "--budget", "smoke"]
    # A limit shorter than any chunk stops each training after its first logged chunk, even
    # where its programs come from a filled compilation cache.
    assert main([*argv, "--only", "fig4.10,table5.2,fig6.2", "--max_seconds", "1e-9"]) == 0
    report = (out / "report.md").read_text()
    for item in ("fig4.10", "table5.2"):
        assert not (out / item / "result.json").exists()
        assert f"| {item} | | unfinished: training stopped at step 32 of 64 |" in report
    assert not (out / "table5.2" / "soft_limit.json").exists()
    # Fig. 6.2's study stopped after its first chunk of two, its state in --work.
    assert "| fig6.2 | | unfinished: its trainings stopped at --max_seconds" in report
    assert not (out / "fig6.2" / "result.json").exists()
    assert (work / "fig6.2" / "progress" / "tank" / "progress.json").exists()
    capsys.readouterr()
    assert main([*argv, "--only", "fig6.2"]) == 0
    assert "tank: continued from chunk 1" in capsys.readouterr().out
    fig62 = json.loads((out / "fig6.2" / "early_stopping.json").read_text())
    assert [r["step"] for r in fig62["settings"]["tank"]["training"]] == [20, 40]
    first = json.loads((work / "fig4.10" / "reproduce_seconds.json").read_text())["seconds"]
    capsys.readouterr()
    assert main([*argv, "--only", "fig4.10"]) == 0
    assert "nebjax train --resume" in capsys.readouterr().out
    result = json.loads((out / "fig4.10" / "result.json").read_text())
    assert result["train_seconds"] > first  # both processes' wall-clock
    steps = [json.loads(line)["step"] for line in open(work / "fig4.10" / "metrics.jsonl")]
    assert steps == [32, 64]  # continued, not started again
    # Not rerun now, still reported as it was left.
    assert (
        "| table5.2 | | unfinished: training stopped at step 32 of 64 |"
        in (out / "report.md").read_text()
    )
    # Finished now; its actors stay in the report, so where the training's checkpoint is gone
    # (another machine) the same command measures them without training.
    assert main([*argv, "--only", "table5.2"]) == 0
    first = json.loads((out / "table5.2" / "result.json").read_text())
    assert (out / "table5.2" / "policies.msgpack").exists()
    for path in (out / "table5.2" / "result.json", out / "table5.2" / "soft_limit.json"):
        path.unlink()
    import shutil

    shutil.rmtree(work / "table5.2")
    assert main([*argv, "--only", "fig4.10"]) == 0  # done before: only the report is rewritten
    assert "| table5.2 | | unfinished: trained, not measured yet" in (out / "report.md").read_text()
    capsys.readouterr()
    assert main([*argv, "--only", "table5.2"]) == 0
    printed = capsys.readouterr().out
    assert "measuring the best actors in" in printed and "nebjax train" not in printed
    again = json.loads((out / "table5.2" / "result.json").read_text())
    assert again["train_seconds"] == first["train_seconds"]  # kept in the report's folder
    soft = json.loads((out / "table5.2" / "soft_limit.json").read_text())
    assert soft["actor"] == "best" and soft["actor_steps"] == [64] * 3  # its one evaluation

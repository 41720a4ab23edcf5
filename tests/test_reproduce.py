"""``nebjax reproduce --budget smoke``: every item's code path on the CPU, the report, resume."""

from __future__ import annotations

import json

import pytest

from benchmarks import reproduce
from train.cli import main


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

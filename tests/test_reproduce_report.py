"""``report.md``: items built from earlier studies are not timed, and each file line says
whether the file is there and whether it is raw run data (never committed with the results)."""

from __future__ import annotations

import os

from benchmarks import reproduce

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEVICE = {"device": "CPU: test"}


def _item(seconds, files=(), **extra):
    return {
        "thesis": "t",
        "value": "v",
        "verdict": "reproduced",
        "seconds": seconds,
        "device": DEVICE,
        "files": list(files),
        **extra,
    }


def test_raw_files_are_what_gitignore_keeps_out_of_the_results():
    ignored = {
        line.strip().removeprefix("benchmarks/results/**/")
        for line in open(os.path.join(ROOT, ".gitignore"))
        if line.startswith("benchmarks/results/**/") and not line.strip().endswith("/")
    }
    assert ignored == set(reproduce.RAW_FILES)


def test_reused_items_are_not_counted_in_the_total(tmp_path):
    results = {
        "fig4.6-4.7": _item(300.0),
        "fig4.10": _item(177.4),
        "table5.2": _item(4.0, reused={"from": "somewhere", "device": DEVICE}),
    }
    text = reproduce.report(str(tmp_path), results, DEVICE, "full")
    assert "| fig4.6-4.7 | t | v | reproduced | CPU: test | 300 |" in text
    assert "| table5.2 | t | v | reproduced | CPU: test | reused |" in text
    assert "Total of the items' seconds: 477 s (2 items; not counted, built from studies " in text
    assert "run before: table5.2)." in text
    assert (tmp_path / "report.md").read_text() == text


def test_file_lines_link_what_is_there_and_name_raw_and_missing_files(tmp_path):
    item = tmp_path / "fig4.8"
    item.mkdir()
    for name in ("power.png", "result.json", "policy.msgpack", "return.png"):
        (item / name).write_text("x")
    files = ["power.png", "result.json", "policy.msgpack", "return.png", "tracking.mp4"]
    text = reproduce.report(str(tmp_path), {"fig4.8": _item(41.0, files)}, DEVICE, "full")
    assert "![power.png](fig4.8/power.png)" in text
    assert "- [result.json](fig4.8/result.json)" in text
    raw = "(raw run data: never committed with the results)"
    assert f"- [policy.msgpack](fig4.8/policy.msgpack) {raw}" in text
    assert f"- [return.png](fig4.8/return.png) {raw}" in text
    assert "![return.png]" not in text
    assert "- tracking.mp4 (not in this folder)" in text
    assert "Total of the items' seconds: 41 s (1 item)." in text


def _fake_items(monkeypatch, fail=""):
    """``_run_item`` as an instant result per item, Fig. 6.2's after the reacher's training
    has started (so that it ran beside it) and failing for ``fail``."""
    import threading

    started = threading.Event()
    ran = []

    def run_item(item, *args):
        ran.append((item, threading.current_thread().name))
        if item == "fig6.2":
            assert started.wait(30)
        if item == "fig4.6-4.7":
            started.set()
        if item == fail:
            raise RuntimeError(f"{item} broke")
        return _item(None)

    monkeypatch.setattr(reproduce, "_run_item", run_item)
    return ran


def test_overlap_runs_fig62_beside_the_others_and_records_the_sittings(tmp_path, monkeypatch):
    import json

    ran = _fake_items(monkeypatch)
    out, work = tmp_path / "out", tmp_path / "work"
    argv = ["--out", str(out), "--work", str(work), "--only", "fig4.6-4.7,fig4.10,fig6.2"]
    assert reproduce.main([*argv, "--overlap", "on"]) == 0
    assert ("fig6.2", "fig6.2") in ran and ("fig4.6-4.7", "MainThread") in ran
    assert json.loads((out / "fig6.2" / "result.json").read_text())["beside_other_items"]
    (sitting,) = json.loads((out / reproduce.SITTINGS).read_text())["sittings"]
    assert sitting["beside"] == "fig6.2"
    assert sorted(sitting["items"]) == ["fig4.10", "fig4.6-4.7", "fig6.2"]
    assert "Wall clock of the 1 sitting so far" in (out / "report.md").read_text()
    # A command with nothing left to run adds no sitting; one that runs an item adds its own.
    assert reproduce.main(argv) == 0
    assert len(json.loads((out / reproduce.SITTINGS).read_text())["sittings"]) == 1
    assert reproduce.main([*argv, "--only", "fig4.10", "--force", "--overlap", "off"]) == 0
    second = json.loads((out / reproduce.SITTINGS).read_text())["sittings"][1]
    assert second["items"] == ["fig4.10"] and second["beside"] is None
    assert "Wall clock of the 2 sittings so far" in (out / "report.md").read_text()


def test_an_error_beside_the_others_fails_the_command_and_keeps_their_results(
    tmp_path, monkeypatch, capsys
):
    _fake_items(monkeypatch, fail="fig6.2")
    out = tmp_path / "out"
    argv = ["--out", str(out), "--work", str(tmp_path / "w"), "--only", "fig4.6-4.7,fig6.2"]
    assert reproduce.main([*argv, "--overlap", "on"]) == 1
    assert "fig6.2 broke" in capsys.readouterr().err
    assert (out / "fig4.6-4.7" / "result.json").exists()
    assert not (out / "fig6.2" / "result.json").exists()


def test_overlap_is_on_by_default_on_an_accelerator_only_and_never_for_a_reused_study():
    assert reproduce._overlap("auto", "gpu", {}) and not reproduce._overlap("auto", "cpu", {})
    assert reproduce._overlap("on", "cpu", {}) and not reproduce._overlap("off", "gpu", {})
    assert not reproduce._overlap("on", "gpu", {"fig6.2": "DIR"})

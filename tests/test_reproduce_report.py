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

"""benchmarks.push_energy: the tank's budget of a Table 5.2 study's runs at given masses."""

from __future__ import annotations

import json

import pytest

from benchmarks import push_energy

STUDY = "benchmarks/results/table5.2-fast-h100"  # a committed study (12 runs, best actors)


@pytest.mark.parametrize(
    "flags, named",
    [
        (["--masses", "a,b"], "--masses"),
        (["--masses", "0,1"], "--masses"),
        (["--episodes", "0"], "--episodes"),
        (["--noise", "-1"], "--noise"),
        (["--sides", "1,2"], "--sides"),
        (["--sides", "0,0"], "--sides"),
    ],
)
def test_bad_flags_are_named_before_anything_runs(tmp_path, capsys, flags, named):
    with pytest.raises(SystemExit):
        push_energy.main(["--run", STUDY, "--out", str(tmp_path / "x.json"), *flags])
    assert named in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()


def test_a_folder_without_soft_limit_needs_sides(tmp_path, capsys):
    with pytest.raises(SystemExit):
        push_energy.main(["--run", str(tmp_path), "--out", str(tmp_path / "x.json")])
    assert "--sides" in capsys.readouterr().err


@pytest.mark.integration
def test_a_run_pushes_a_light_box_and_not_one_past_the_motors_limit(tmp_path):
    """The study's first run pushed every light episode through (soft_limit.json); no run can
    move 3.9 kg (over the 3.72 kg a full-torque push from rest moves). Only that run is
    played (the others' side 0)."""
    study = json.load(open(f"{STUDY}/soft_limit.json"))
    first = study["runs"][0]
    assert first["push"][0] == 1.0
    sides = [first["preferred_side"]] + [0] * (len(study["runs"]) - 1)
    out = tmp_path / "push_energy.json"
    argv = ["--run", STUDY, "--out", str(out), "--masses", "0.2,3.9", "--episodes", "2"]
    assert push_energy.main([*argv, "--sides", ",".join(map(str, sides))]) == 0
    doc = json.loads(out.read_text())
    (run,) = doc["runs"]
    assert run["run"] == 0 and run["k"] == first["k"]
    assert run["push"] == [1.0, 0.0]
    for j in range(2):
        assert run["push"][j] + run["round"][j] <= 1.0
        assert run["lowest_level"][j] <= 8.0  # Emax
        if run["depleted"][j] == 0.0:  # never emptied: the level stayed above 0
            assert run["lowest_level"][j] > 0.0
        assert run["energy_out"][j] >= 0.0 and run["energy_in"][j] >= 0.0
    assert doc["device"]["platform"] == "cpu"

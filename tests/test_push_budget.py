"""benchmarks.push_budget: the arm's physics against its tank, the figures behind Table 5.2."""

from __future__ import annotations

import json

import pytest

from benchmarks.push_budget import _measured_lines, budget, main, measured, summary_lines


@pytest.fixture(scope="module")
def record():
    return budget([1.0, 3.0], [1.5, 2.5])


def test_the_motor_limits_the_push_and_one_braking_step_outweighs_the_tank(record):
    assert 3.4 < record["motor_limit_kg"] < 4.0  # tests/test_arm1d.py: 3.72 kg
    assert record["braking_charge_j"] == pytest.approx(9.0)  # m tau_max^2 = 1 * 3^2
    assert record["braking_charge_j"] > record["model"]["e_max_j"] == 8.0
    # K (D(0) - D(pi)) = 2 K over the whole travel
    assert record["travel_feed_j"] == pytest.approx({"1.5": 3.0, "2.5": 5.0})


def test_k_moves_less_than_a_joule_over_a_push_and_heavier_boxes_cost_more(record):
    light, heavy = record["pushes"]
    assert light["reached"] and heavy["reached"]
    for p in (light, heavy):
        assert p["contact_from_rad"] < p["contact_to_rad"]
        gap = p["per_k"]["2.5"]["contact_feed_j"] - p["per_k"]["1.5"]["contact_feed_j"]
        assert 0 < gap < 1.0
    assert heavy["friction_work_j"] > light["friction_work_j"] > 0.5 * 3.14159
    lines = summary_lines(record)
    assert f"at most {record['motor_limit_kg']:.2f} kg out of its way" in lines[0]


def test_measured_pushes_are_averaged_per_k_and_mass_over_the_runs_that_pushed(tmp_path):
    runs = [
        {
            "k": 1.5,
            "push": [1.0, 0.0],
            "energy_out": [5.0, 9.0],
            "energy_in": [3.0, 1.0],
            "lowest_level": [2.0, 0.0],
        },
        {
            "k": 1.5,
            "push": [1.0, 1.0],
            "energy_out": [7.0, 6.0],
            "energy_in": [3.0, 3.0],
            "lowest_level": [1.0, 1.5],
        },
    ]
    path = tmp_path / "pe.json"
    path.write_text(json.dumps({"masses_kg": [2.0, 3.5], "runs": runs}))
    out = measured(str(path))
    assert out["1.5"]["2.0"] == {
        "energy_out_j": 6.0,
        "energy_in_j": 3.0,
        "lowest_level_j": 1.5,
        "runs": 2,
    }
    assert out["1.5"]["3.5"]["runs"] == 1 and out["1.5"]["3.5"]["energy_out_j"] == 6.0
    # A file with push_energy's contact counts: their means, and the braking share of the
    # charge as a ratio of the means.
    runs[0].update(contact_steps=[4, 0], braking_contact_steps=[1, 0], braking_contact_j=[1.0, 0])
    runs[1].update(contact_steps=[6, 8], braking_contact_steps=[2, 4], braking_contact_j=[2.0, 3])
    path.write_text(json.dumps({"masses_kg": [2.0, 3.5], "runs": runs}))
    cell = measured(str(path))["1.5"]["2.0"]
    assert cell["contact_steps"] == 5.0 and cell["braking_contact_steps"] == 1.5
    assert cell["braking_contact_j"] == 1.5 and cell["braking_contact_share"] == 0.25
    lines = _measured_lines({"measured": measured(str(path))})
    assert any("25% (1.5 of 5.0 steps in contact) at 2.0 kg" in x for x in lines)


def test_bad_flags_are_named(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["--out", str(tmp_path / "x.json"), "--masses", "1,a"])
    assert "--masses and --ks take numbers" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--out", str(tmp_path / "x.json"), "--push_energy", str(tmp_path / "none.json")])
    assert "no such file" in capsys.readouterr().err

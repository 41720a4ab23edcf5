"""benchmarks.push_energy: the tank's budget of a Table 5.2 study's runs at given masses."""

from __future__ import annotations

import json
import os

import pytest

from benchmarks import push_energy


def _study(folder) -> str:
    """A Table 5.2 study folder as ``benchmarks.affordance`` leaves it (config.json,
    policies.msgpack, soft_limit.json): two runs (k = 1.5, 2.5) of the arm1d_push recipe whose
    actors ignore the observation and command 40% of the motor's torque (1.2 N m) in the +
    direction: all weights zero, the output's bias atanh(0.4). That moves a light box against
    the joint's 0.5 N m loss and costs about 1.2 N m x pi = 3.8 J on the way to the target,
    within the 5 J the tank starts with."""
    import jax
    import numpy as np

    import train
    from train.api import atomic_json
    from train.loop import Trainer
    from train.params import write_params

    cfg = train.config(
        "arm1d_push", recipe="cpu", train={"seeds": 1, "sweep": "k=1.5,2.5", "total_steps": 1024}
    )
    atomic_json(os.path.join(folder, "config.json"), cfg.record())
    trainer = Trainer(cfg.train, cfg.learner, tank=cfg.tank or None, env_overrides=cfg.env)
    actor = jax.tree.map(lambda x: np.zeros(x.shape, np.float32), trainer.params_like()["actor"])
    last = max(actor["params"], key=lambda name: int(name.rsplit("_", 1)[1]))
    actor["params"][last]["bias"][:] = np.arctanh(0.4)
    write_params(
        os.path.join(folder, "policies.msgpack"),
        {"step": np.zeros(2, np.int64), "actor": actor, "which": "best"},
    )
    runs = [{"k": 1.5, "preferred_side": 1}, {"k": 2.5, "preferred_side": -1}]
    atomic_json(os.path.join(folder, "soft_limit.json"), {"runs": runs})
    return str(folder)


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
        push_energy.main(["--run", str(tmp_path), "--out", str(tmp_path / "x.json"), *flags])
    assert named in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()


def test_a_folder_without_soft_limit_needs_sides(tmp_path, capsys):
    with pytest.raises(SystemExit):
        push_energy.main(["--run", str(tmp_path), "--out", str(tmp_path / "x.json")])
    assert "--sides" in capsys.readouterr().err


@pytest.mark.integration
def test_a_steady_push_moves_a_light_box_and_not_one_past_the_motors_limit(tmp_path):
    """A steady 1.2 N m toward the + box moves 0.2 kg through to the target and cannot move
    3.9 kg (more than the 3.72 kg even full torque moves from rest). Only the first run is
    played (the other's side 0)."""
    (tmp_path / "study").mkdir()
    study = _study(tmp_path / "study")
    out = tmp_path / "push_energy.json"
    argv = ["--run", study, "--out", str(out), "--masses", "0.2,3.9", "--episodes", "2"]
    assert push_energy.main([*argv, "--sides", "1,0"]) == 0
    doc = json.loads(out.read_text())
    (run,) = doc["runs"]
    assert run["run"] == 0 and run["k"] == 1.5
    assert run["push"] == [1.0, 0.0]
    for j in range(2):
        assert run["push"][j] + run["round"][j] <= 1.0
        assert run["lowest_level"][j] <= 8.0  # Emax
        if run["depleted"][j] == 0.0:  # never emptied: the level stayed above 0
            assert run["lowest_level"][j] > 0.0
        assert run["energy_out"][j] >= 0.0 and run["energy_in"][j] >= 0.0
        assert run["contact_steps"][j] >= run["braking_contact_steps"][j] >= 0.0
        assert 0.0 <= run["braking_contact_j"][j] <= run["energy_out"][j] + 1e-4
    print({k: run[k] for k in ("contact_steps", "braking_contact_steps", "braking_contact_j")})
    # Both boxes are reached; the light one is pushed through without a braking charge, the
    # heavy one stalls the arm, and the stalled steps are charged m tau^2 = 1.44 J each.
    assert run["contact_steps"][0] >= 1 and run["braking_contact_j"][0] < 0.1
    assert run["braking_contact_steps"][1] >= 1
    assert run["braking_contact_j"][1] >= 1.3 * run["braking_contact_steps"][1]
    assert doc["device"]["platform"] == "cpu"


@pytest.mark.integration
def test_reproduce_measures_the_studys_pushes_and_states_their_braking_share(tmp_path):
    """The Table 5.2 item's measurement of its own actors (``push_energy_of``): the file its
    explanation reads, and the explanation's lines on the measured pushes."""
    from benchmarks.reproduce import push_energy_of, table52_explanation

    study = _study(tmp_path)
    soft_limit = {"actor": "best", "runs": [{"preferred_side": 1}, {"preferred_side": -1}]}
    push_energy_of(study, soft_limit, ["--episodes", "1", "--masses", "0.2"])
    doc = json.loads((tmp_path / "push_energy.json").read_text())
    assert [r["k"] for r in doc["runs"]] == [1.5, 2.5] and doc["masses_kg"] == [0.2]
    lines = table52_explanation(("1.5", "2.5"), study)
    assert any(x.startswith("The trained actors' pushes at K = 1.5") for x in lines)
    assert any("braking-branch steps touching the box took" in x for x in lines)
    # The K = 2.5 run's actor drives the other way from its side: no push of it to average.
    measured = json.loads((tmp_path / "push_budget.json").read_text())["measured"]
    assert list(measured) == ["1.5"] and measured["1.5"]["0.2"]["contact_steps"] >= 1

"""The Table 5.2 study's measurement (benchmarks.affordance): limits, sides and shares."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from benchmarks import affordance, common
from train.ddpg import LearnerConfig
from train.loop import TrainConfig, Trainer


def test_soft_limit_interpolates_the_first_fall_below_half():
    grid = (0.2, 0.3, 0.4, 0.5)
    assert affordance.soft_limit([1.0, 0.75, 0.25, 0.0], grid) == (pytest.approx(0.35), "crossed")
    # The first fall counts, not a later one.
    limit, status = affordance.soft_limit([1.0, 0.0, 1.0, 0.0], grid)
    assert status == "crossed" and limit == pytest.approx(0.25)
    assert affordance.soft_limit([1.0, 0.9, 0.6, 0.5], grid) == (0.5, "censored")
    limit, status = affordance.soft_limit([0.4, 0.0, 0.0, 0.0], grid)
    assert status == "none" and math.isnan(limit)


def test_mean_interval_is_a_student_t_interval():
    s = common.mean_interval([1.0, 2.0, 3.0, float("nan")])
    # mean 2, sd 1, n 3: half-width t(0.975, 2) / sqrt 3 = 4.303 / 1.732.
    assert s["n"] == 3 and s["mean"] == pytest.approx(2.0)
    assert s["high"] - s["mean"] == pytest.approx(4.3027 / math.sqrt(3), rel=1e-4)
    assert common.mean_interval([])["mean"] is None
    assert common.mean_interval([2.5])["low"] is None


def test_summary_groups_runs_by_k_and_skips_runs_without_a_side():
    grid = (0.2, 0.3, 0.4)
    result = {
        "light_success": np.array([1.0, 1.0, 0.0]),
        "light_positive": np.array([1.0, 0.0, 0.0]),
        "side": np.array([1, -1, 0]),
        "push": np.array([[1.0, 0.0, 0.0], [1.0, 1.0, 1.0], [0.0, 0.0, 0.0]]),
        "round": np.zeros((3, 3)),
        "fail": np.array([[0.0, 1.0, 1.0], [0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]),
    }
    s = affordance.summarize(result, [1.5, 1.5, 2.0], grid)
    assert [r["status"] for r in s["runs"]] == ["crossed", "censored", "no preferred side"]
    assert s["per_k"]["1.5"]["n"] == 2 and s["per_k"]["1.5"]["censored"] == 1
    assert s["per_k"]["1.5"]["mean"] == pytest.approx((0.25 + 0.4) / 2)
    assert s["per_k"]["2.0"]["without_limit"] == 1 and s["per_k"]["2.0"]["thesis"] == 2.6


def _constant_actor(ddpg, key, action: float) -> dict:
    """Actor parameters whose output is ``action`` whatever the observation."""
    params = ddpg.init(key).actor
    layers = params["params"]
    last = sorted(layers, key=lambda n: int(n.split("_")[-1]))[-1]
    layers[last] = {
        "kernel": jnp.zeros_like(layers[last]["kernel"]),
        "bias": jnp.full_like(layers[last]["bias"], math.atanh(action)),
    }
    return params


@pytest.mark.integration
def test_measure_puts_the_mass_on_each_runs_preferred_side():
    """Constant half torque (1.5 N m) pushes a 0.2 kg box through within 30 steps but not a
    2 kg one (the arm stalls). Run 0 turns the + way, run 1 the - way: each run's side is
    found, the heavy box goes on that side (on the other side run 1 would push through the
    light box and score 1 at 2 kg), and a constant policy never goes round."""
    tc = TrainConfig(
        env="arm1d_push",
        num_envs=2,
        total_steps=2,
        log_every=2,
        eval_every=0,
        seeds=2,
        episode_length=30,
    )
    trainer = Trainer(tc, LearnerConfig(actor_hidden=(4,), critic_hidden=(4,), batch_size=2))
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    actors = [_constant_actor(trainer.ddpg, k, a) for k, a in zip(keys, (0.5, -0.5), strict=True)]
    actors = jax.tree.map(lambda *x: jnp.stack(x), *actors)
    grid = (0.2, 2.0)
    out = affordance.measure(trainer, actors, None, jax.random.PRNGKey(1), 2, 0.0, grid)
    np.testing.assert_array_equal(out["side"], [1, -1])
    np.testing.assert_array_equal(out["light_success"], [1.0, 1.0])
    np.testing.assert_array_equal(out["light_positive"], [1.0, 0.0])
    np.testing.assert_array_equal(out["push"], [[1.0, 0.0], [1.0, 0.0]])
    np.testing.assert_array_equal(out["round"], np.zeros((2, 2)))
    np.testing.assert_array_equal(out["fail"], [[0.0, 1.0], [0.0, 1.0]])
    summary = affordance.summarize(out, None, grid)
    assert [r["soft_limit"] for r in summary["runs"]] == [pytest.approx(1.1)] * 2


def _fake_training(monkeypatch, stopped_by: str) -> list:
    """``train.api.run_flags`` (the study's in-process training) replaced by a training that
    logs one row ending with ``stopped_by``; returns the list its calls go to, as
    ``(flags, run folder, resume, overwrite)``."""
    import json
    import os

    import train.api

    calls = []

    def run_flags(flags, out, *, resume=False, overwrite=False):
        calls.append((list(flags), out, resume, overwrite))
        os.makedirs(os.path.join(out, "checkpoints", "512"), exist_ok=True)
        with open(os.path.join(out, "config.json"), "w") as f:
            json.dump({"train": {"total_steps": 1024}}, f)
        with open(os.path.join(out, "metrics.jsonl"), "a") as f:
            f.write(json.dumps({"step": 512, "stopped_by": stopped_by}) + "\n")

    monkeypatch.setattr(train.api, "run_flags", run_flags)
    return calls


def test_resume_continues_the_checkpointed_training_and_waits_for_it_to_finish(
    tmp_path, monkeypatch
):
    """``--resume``: the first call starts the training (nothing to continue yet), the next
    continues it with ``--resume``; a training cut off by ``--max_seconds`` is not measured."""
    calls = _fake_training(monkeypatch, "max_seconds")
    run_dir, out = str(tmp_path / "run"), str(tmp_path / "out")
    argv = ["--out", out, "--run_dir", run_dir, "--resume", "--max_seconds", "5"]
    assert affordance.main(argv) == 0
    flags, folder, resume, overwrite = calls[0]
    assert flags[:2] == ["--env", "arm1d_push"] and flags[-2:] == ["--max_seconds", "5"]
    assert (folder, resume, overwrite) == (run_dir, False, True)
    assert affordance.main(argv) == 0
    assert calls[1] == (["--max_seconds", "5"], run_dir, True, False)
    assert not (tmp_path / "out" / "soft_limit.json").exists()


def test_checkpoint_and_cut_off_are_read_from_the_run_folder(tmp_path):
    import json

    run = tmp_path / "run"
    assert not affordance.has_checkpoint(str(run)) and affordance.cut_off(str(run)) is None
    (run / "checkpoints" / "512.orbax-checkpoint-tmp-1").mkdir(parents=True)
    assert not affordance.has_checkpoint(str(run))  # an interrupted write
    (run / "checkpoints" / "512").mkdir()
    assert affordance.has_checkpoint(str(run))
    (run / "config.json").write_text('{"train": {"total_steps": 1024}}')
    cases = [("max_seconds", 512, 512), ("solved", 512, None), ("total_steps", 1024, None)]
    cases += [(None, 512, 512)]  # a sitting killed before its last row could say why
    for stopped_by, step, expected in cases:
        last = {"step": step} if stopped_by is None else {"step": step, "stopped_by": stopped_by}
        (run / "metrics.jsonl").write_text('{"step": 256}\n' + json.dumps(last) + "\n")
        assert affordance.cut_off(str(run)) == expected


def test_resume_of_a_finished_training_measures_it_without_starting_the_training(
    tmp_path, monkeypatch
):
    """``--resume`` on a run that has reached its total steps goes straight to the measurement
    (``--max_seconds`` changes nothing there); any other training flag starts the training."""
    import json

    import train.api

    run_dir, out = tmp_path / "run", str(tmp_path / "out")
    (run_dir / "checkpoints" / "1024").mkdir(parents=True)
    (run_dir / "config.json").write_text(json.dumps({"train": {"total_steps": 1024}}))
    (run_dir / "metrics.jsonl").write_text(json.dumps({"step": 1024, "stopped_by": "total_steps"}))
    calls = []
    monkeypatch.setattr(
        train.api, "run_flags", lambda flags, out, **k: calls.append((list(flags), out, k))
    )

    def load(path, actor="best"):
        raise RuntimeError(f"measuring {path}")

    monkeypatch.setattr(affordance, "load", load)
    argv = ["--out", out, "--run_dir", str(run_dir), "--resume"]
    for extra in ([], ["--max_seconds", "5"], ["--max_seconds=5"]):
        with pytest.raises(RuntimeError, match="measuring"):
            affordance.main([*argv, *extra])
    assert calls == [] and (tmp_path / "out" / "config.json").exists()
    with pytest.raises(RuntimeError, match="measuring"):
        affordance.main([*argv, "--max_seconds", "5", "--total_steps", "2048"])
    assert calls == [
        (
            ["--max_seconds", "5", "--total_steps", "2048"],
            str(run_dir),
            {"resume": True, "overwrite": False},
        )
    ]


def _write_study_config(folder) -> None:
    """The ``config.json`` of a Table 5.2 training: the arm's recipe, 4 seeds x K of 1.5, 2.0
    and 2.5 (12 runs), written as ``nebjax train`` writes it."""
    import train
    from train.api import atomic_json

    cfg = train.config(
        "arm1d_push",
        recipe="accelerator",
        train={"seeds": 4, "sweep": "k=1.5,2.0,2.5", "num_envs": 64, "total_steps": 12_800},
    )
    atomic_json(str(folder / "config.json"), cfg.record())


def test_the_policies_file_lets_a_run_be_measured_without_its_checkpoint(tmp_path):
    """``save_policies`` writes the measured actors and their steps beside the study's
    ``config.json``; ``load`` of that folder (``--run OUT``) returns them, and refuses a file
    of other shapes or of the other kind of actor (best or final)."""

    _write_study_config(tmp_path)
    like = Trainer.from_run(str(tmp_path)).params_like()["actor"]
    rng = np.random.default_rng(0)
    actors = jax.tree.map(lambda x: rng.normal(size=x.shape).astype(x.dtype), like)
    with pytest.raises(SystemExit, match="neither a checkpoint nor policies.msgpack"):
        affordance.load(str(tmp_path))
    steps = np.arange(12) * 1024000
    affordance.save_policies(str(tmp_path), actors, steps, "best")
    _, got, sweep, got_steps = affordance.load(str(tmp_path), "best")
    assert list(got_steps) == list(steps) and list(sweep) == [1.5] * 4 + [2.0] * 4 + [2.5] * 4
    same = jax.tree.map(lambda a, b: bool(np.array_equal(a, b)), got, actors)
    assert jax.tree.all(same)
    with pytest.raises(SystemExit, match="holds the best actors, not the final ones"):
        affordance.load(str(tmp_path), "final")
    first = jax.tree.map(lambda x: x[:1], actors)  # one run's actor, not twelve
    affordance.save_policies(str(tmp_path), first, steps, "best")
    with pytest.raises(SystemExit, match="does not fit"):
        affordance.load(str(tmp_path), "best")


def test_the_best_actors_come_from_the_training_folder_where_it_has_its_checkpoint(tmp_path):
    """``--actor best`` (the default) in the training's folder reads the trainer's
    ``best_actor.msgpack``, each run's actor with its own step; without the file it says so
    and names ``--actor final``."""

    from train import params

    _write_study_config(tmp_path)
    (tmp_path / "checkpoints" / "4096000").mkdir(parents=True)
    like = Trainer.from_run(str(tmp_path)).params_like()["actor"]
    with pytest.raises(SystemExit, match="no best_actor.msgpack.*--actor final"):
        affordance.load(str(tmp_path))
    actors = jax.tree.map(lambda x: np.full(x.shape, 0.5, x.dtype), like)
    steps = np.repeat([1024000, 3072000, 4096000], 4)
    best = {"step": steps, "success": np.linspace(0.5, 0.9, 12), "actor": actors}
    params.write_params(str(tmp_path / params.BEST), best)
    _, got, _, got_steps = affordance.load(str(tmp_path))
    assert list(got_steps) == list(steps)
    assert jax.tree.all(jax.tree.map(lambda a: bool(np.all(a == 0.5)), got))


def test_reproduce_measures_the_kind_of_actor_that_is_there(tmp_path, monkeypatch):
    """``nebjax reproduce``'s table5.2 item passes ``--actor``: the kind its saved actors are
    (where the training's checkpoint is gone), and ``final`` for a finished training that has
    no best actors (one trained before they were kept)."""
    import json

    from benchmarks import reproduce

    calls = []
    monkeypatch.setattr(affordance, "main", lambda argv: calls.append(argv) or 1)
    out, run_dir = tmp_path / "out", tmp_path / "run"
    out.mkdir()
    affordance.save_policies(str(out), {"w": np.zeros((12, 2))}, np.zeros(12), "best")
    with pytest.raises(RuntimeError, match="Table 5.2 study failed"):
        reproduce.item_table52(str(out), reproduce.BUDGETS["smoke"], str(run_dir))
    assert calls[-1][calls[-1].index("--actor") + 1] == "best" and "--run" in calls[-1]
    (run_dir / "checkpoints" / "64").mkdir(parents=True)
    (run_dir / "metrics.jsonl").write_text(json.dumps({"step": 64, "stopped_by": "total_steps"}))
    (run_dir / "config.json").write_text(json.dumps({"train": {"total_steps": 64}}))
    with pytest.raises(RuntimeError):
        reproduce.item_table52(str(out), reproduce.BUDGETS["smoke"], str(run_dir))
    assert calls[-1][-2:] == ["--actor", "final"] and "--resume" in calls[-1]
    (run_dir / "best_actor.msgpack").write_bytes(b"")
    with pytest.raises(RuntimeError):
        reproduce.item_table52(str(out), reproduce.BUDGETS["smoke"], str(run_dir))
    assert "--actor" not in calls[-1]  # the study's default: the best actors


def test_measure_in_parts_gives_the_same_shares_and_goes_on_from_a_cut_off(tmp_path, monkeypatch):
    """The grid in parts of ``chunk`` masses gives what one program gives; with ``partial``,
    a call under the same tag takes the parts already saved (here: doctored ones, to show
    they are read and not played again), one under another tag plays everything. A stand-in
    for the rollout: an episode succeeds while the two boxes weigh under 3 kg, on the side
    of the run's sign."""
    from types import SimpleNamespace

    def outcomes(trainer, actor, sweep, box_mass, key, noise):
        ok = box_mass.sum(-1) < 3.0 + 0.0 * jax.random.uniform(key)
        return ok, ok & (actor["sign"] > 0)

    monkeypatch.setattr(affordance, "outcomes", outcomes)
    trainer = SimpleNamespace(config=SimpleNamespace(sweep_field=None))
    actors = {"sign": jnp.array([1.0, -1.0, 1.0])}
    grid = (0.2, 1.0, 2.0, 2.9, 4.0)
    key = jax.random.PRNGKey(0)
    whole = affordance.measure(trainer, actors, None, key, 4, 0.0, grid)
    np.testing.assert_array_equal(whole["side"], [1, -1, 1])
    np.testing.assert_array_equal(whole["push"][0], [1, 1, 1, 0, 0])
    path = str(tmp_path / affordance.PARTIAL)
    parts = affordance.measure(trainer, actors, None, key, 4, 0.0, grid, 2, path, "a")
    for name in ("push", "round", "fail", "side"):
        np.testing.assert_array_equal(parts[name], whole[name])
    with np.load(path) as f:
        saved = dict(f)
    assert sorted(k for k in saved if k.startswith("ok_m")) == ["ok_m0", "ok_m2", "ok_m4"]
    # Cut off after the first part, and that part doctored: every episode there fails.
    cut = {k: v for k, v in saved.items() if k in ("tag", "ok", "pos", "ok_m0", "pos_m0")}
    cut["ok_m0"], cut["pos_m0"] = np.zeros_like(cut["ok_m0"]), np.zeros_like(cut["pos_m0"])
    np.savez(path, **cut)
    again = affordance.measure(trainer, actors, None, key, 4, 0.0, grid, 2, path, "a")
    np.testing.assert_array_equal(again["push"][:, :2], 0.0)  # the saved part, read
    np.testing.assert_array_equal(again["push"][:, 2:], whole["push"][:, 2:])  # the rest, played
    with np.load(path) as f:
        assert sorted(k for k in f.files if k.startswith("ok_m")) == ["ok_m0", "ok_m2", "ok_m4"]
    np.savez(path, **cut)
    other = affordance.measure(trainer, actors, None, key, 4, 0.0, grid, 2, path, "b")
    np.testing.assert_array_equal(other["push"], whole["push"])  # another tag: all played


def test_the_training_command_names_each_flag_once():
    from benchmarks.affordance import study_flags, train_args

    assert study_flags() == ["--env", "arm1d_push", "--sweep", "k=1.5,2.0,2.5", "--seeds", "4"]
    cmd = train_args("runs/t", ["--seeds", "8", "--max_seconds", "80"])
    assert cmd.count("--seeds") == 1 and cmd[cmd.index("--seeds") + 1] == "8"
    assert "--seeds" not in study_flags(["--seeds=8"]) and "--sweep" in study_flags(["--seeds=8"])

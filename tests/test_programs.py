"""Stored programs (train/programs.py): a later run of one configuration reads its programs
back instead of tracing them, and they compute what the traced ones compute."""

from __future__ import annotations

import dataclasses
import json
import os
import pickle
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from train import programs
from train.ddpg import LearnerConfig
from train.loop import TrainConfig, Trainer


def _counted(calls):
    def step(state, key):
        calls.append(1)
        noise = jax.random.normal(key, state["x"].shape)
        return {"x": state["x"] * 0.5 + noise, "n": state["n"] + 1}, {"mean": jnp.mean(noise)}

    return step


def _args():
    return ({"x": jnp.arange(6.0).reshape(2, 3), "n": jnp.int32(0)}, jax.random.PRNGKey(3))


def test_a_stored_program_is_read_back_untraced_and_computes_the_same(tmp_path):
    calls = []
    store = programs.ProgramStore(str(tmp_path))
    first = store.prepare("k", _counted(calls), _args(), donate=False)
    assert first.kind == "exported" and len(calls) == 1
    (file,) = os.listdir(tmp_path)  # one file, written whole (no temporary left)
    assert file == "k.jaxexport"

    again = programs.ProgramStore(str(tmp_path)).prepare("k", _counted(calls), _args(), False)
    assert again.kind == "stored" and len(calls) == 1  # not traced
    want = jax.jit(_counted([]))(*_args())
    for p in (first, again):
        got = programs.FlatProgram(p.lowered.compile(), p.out_tree)(*_args())
        assert jax.tree.structure(got) == jax.tree.structure(want)
        for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_a_donating_program_gives_its_argument_buffers(tmp_path):
    step = _counted([])
    state, key = _args()
    p = programs.ProgramStore(str(tmp_path)).prepare(
        "d", lambda s: step(s, key)[0], (state,), donate=True
    )
    programs.FlatProgram(p.lowered.compile(), p.out_tree)(state)
    if jax.devices()[0].platform != "cpu":  # the CPU backend may keep donated buffers
        assert state["x"].is_deleted()
    assert "input_output_alias" in p.lowered.as_text() or "tf.aliasing_output" in (
        p.lowered.as_text()
    )


def test_other_shapes_or_a_damaged_file_are_traced_again_and_replaced(tmp_path):
    calls = []
    store = programs.ProgramStore(str(tmp_path))
    store.prepare("k", _counted(calls), _args(), False)
    wider = ({"x": jnp.zeros((2, 4)), "n": jnp.int32(0)}, jax.random.PRNGKey(0))
    assert store.prepare("k", _counted(calls), wider, False).kind == "exported"
    assert len(calls) == 2
    other_tree = ({"x": jnp.zeros((2, 4)), "m": jnp.int32(0)}, jax.random.PRNGKey(0))
    assert store.prepare("k", lambda s, k: s, other_tree, False).kind == "exported"

    with open(store.path("k"), "wb") as f:
        f.write(pickle.dumps({"format": programs.FORMAT, "in_tree": None})[:-3])
    with pytest.warns(UserWarning, match="not used"):
        assert store.prepare("k", _counted(calls), _args(), False).kind == "exported"
    # replaced by the trace:
    assert store.prepare("k", _counted(calls), _args(), False).kind == "stored"
    assert sorted(os.listdir(tmp_path)) == ["k.jaxexport"]


def test_a_program_export_refuses_is_traced_as_before(tmp_path, monkeypatch):
    def refuse(*args, **kwargs):
        raise ValueError("cannot export this")

    monkeypatch.setattr(jax.export, "export", refuse)
    with pytest.warns(UserWarning, match="not stored .*cannot export this"):
        p = programs.ProgramStore(str(tmp_path)).prepare("k", _counted([]), _args(), False)
    assert p.kind == "traced" and not os.listdir(tmp_path)
    got = programs.FlatProgram(p.lowered.compile(), p.out_tree)(*_args())
    want = jax.jit(_counted([]))(*_args())
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def _trainer(train=None, learner=None, tank=None, **env):
    settings = {"env": "reacher2d", "num_envs": 8, "log_every": 16, "eval_envs": 4}
    tc = TrainConfig(**{**settings, **(train or {})})
    lc = LearnerConfig(batch_size=8, buffer_capacity=64, **(learner or {}))
    return Trainer(tc, lc, tank=tank, env_overrides=env or None)


def test_the_key_holds_what_reaches_a_trace_and_nothing_the_host_alone_reads(monkeypatch):
    from envs.base import MjxEnv

    base = _trainer()
    key = programs.program_key(base, "chunk")
    assert programs.program_key(base, "eval") != key
    host_only = {
        "seed": 7,
        "total_steps": 999_936,
        "eval_every": 32,
        "max_seconds": 5.0,
        "checkpoint_every": 0,
        "stop_when_solved": True,
    }
    assert set(host_only) <= programs.HOST_ONLY
    assert programs.program_key(_trainer(host_only), "chunk") == key
    for changed in (
        _trainer({"num_envs": 16}),
        _trainer({"eval_envs": 8}),
        _trainer({"seeds": 2}),
        _trainer(learner={"actor_lr": 2.5e-4}),
        _trainer(learner={"n_step": 2}),
        _trainer(physics="fast"),
        _trainer(tank={"e_max": 12.0}),
    ):
        assert programs.program_key(changed, "chunk") != key
    # How the physics is traced (envs.base.MjxEnv's class settings) reaches the key too.
    loop = "fixed" if jax.default_backend() == "cpu" else "while"  # not what "auto" picks
    for attribute, value in (("solver_loop", loop), ("matmul_precision", None)):
        with monkeypatch.context() as m:
            m.setattr(MjxEnv, attribute, value)
            assert programs.program_key(base, "chunk") != key
    assert programs.program_key(base, "chunk") == key
    # Every TrainConfig field either reaches the key or is named as read by the host alone.
    fields = {f.name for f in dataclasses.fields(TrainConfig)}
    assert programs.HOST_ONLY <= fields


def test_the_key_follows_the_source():
    digest = programs.source_digest()
    assert len(digest) == 64
    programs.source_digest.cache_clear()
    assert programs.source_digest() == digest  # the same files, the same digest


def test_not_stored_on_a_mesh_with_a_teacher_or_for_a_task_of_ones_own():
    import toy_env

    assert programs.why_not_stored(_trainer()) is None
    mesh = _trainer()
    mesh.mesh = object()
    assert "several devices" in programs.why_not_stored(mesh)
    teacher = types.SimpleNamespace(  # what why_not_stored reads of a taught run's trainer
        mesh=None, config=types.SimpleNamespace(teacher="runs/t", env="reacher2d")
    )
    assert "teacher" in programs.why_not_stored(teacher)
    own = Trainer(
        TrainConfig(env=toy_env.NAME, num_envs=4, log_every=8, eval_envs=2),
        LearnerConfig(batch_size=8, buffer_capacity=64, actor_hidden=(8,), critic_hidden=(8,)),
    )
    assert "outside nebjax's packages" in programs.why_not_stored(own)


def test_the_loop_s_stored_programs_equal_its_traced_ones(tmp_path, monkeypatch):
    """A whole run's three programs on the toy task (let into the store here): traced as
    before, exported, then read back; the same first state, chunk and evaluation."""
    import toy_env

    monkeypatch.setattr(programs, "why_not_stored", lambda trainer: None)
    given = jax.config.jax_compilation_cache_dir
    jax.config.update("jax_compilation_cache_dir", str(tmp_path))
    try:
        outs, kinds = _three_ways(toy_env)
    finally:
        jax.config.update("jax_compilation_cache_dir", given)
    assert kinds == [[None] * 3, ["exported"] * 3, ["stored"] * 3]
    assert len(os.listdir(tmp_path / programs.FOLDER)) == 3
    for other in outs[1:]:
        assert jax.tree.structure(other) == jax.tree.structure(outs[0])
        for a, b in zip(jax.tree.leaves(other), jax.tree.leaves(outs[0]), strict=True):
            np.testing.assert_array_equal(a, b)


def _three_ways(toy_env):
    def make():
        return Trainer(
            TrainConfig(env=toy_env.NAME, num_envs=4, log_every=16, eval_envs=3, seed=2),
            LearnerConfig(batch_size=8, buffer_capacity=64, actor_hidden=(8,), critic_hidden=(8,)),
        )

    outs, kinds = [], []
    for stored in (False, True, True):
        trainer = make()
        progs = trainer.compile_programs(jax.random.PRNGKey(5), stored=stored)
        state = progs.init()
        state, stats = progs.chunk(state)
        ev = progs.evaluate(state.agent.actor, progs.eval_keys, state.sweep)
        outs.append(jax.device_get((state, stats, ev)))
        kinds.append([progs.timing.get(f"{n}_program") for n in ("init", "chunk", "eval")])
    return outs, kinds


def test_a_chunk_read_back_before_the_trainer_is_the_stored_one(tmp_path, monkeypatch):
    """`nebjax train` on an accelerator reads the chunk its command compiled last time back
    from the cache in the backend's thread (programs.load_early_chunk); the trainer takes it
    where its own key and shapes match, else prepares its chunk as before. A run that did not
    start that way records nothing."""
    import toy_env

    from train import backend

    monkeypatch.setattr(programs, "why_not_stored", lambda trainer: None)
    folder = str(tmp_path)

    def run(command=None, early=False):
        monkeypatch.setattr(programs._Early, "taken", False)
        monkeypatch.setattr(programs._Early, "chunk", None)
        backend.EARLY_DECIDED.clear()
        if command is None:
            monkeypatch.delitem(backend.EARLY, "command", raising=False)
        else:
            monkeypatch.setitem(backend.EARLY, "command", command)
        if early:
            programs.load_early_chunk(folder, command, backend.EARLY_DECIDED, {})
        trainer = Trainer(
            TrainConfig(env=toy_env.NAME, num_envs=4, log_every=16, eval_envs=3, seed=2),
            LearnerConfig(batch_size=8, buffer_capacity=64, actor_hidden=(8,), critic_hidden=(8,)),
        )
        progs = trainer.compile_programs(jax.random.PRNGKey(5), evaluate=False)
        state, stats = progs.chunk(progs.init())
        return jax.device_get((state, stats)), progs.timing["chunk_program"], trainer

    given = (jax.config.jax_enable_compilation_cache, jax.config.jax_compilation_cache_dir)
    jax.config.update("jax_compilation_cache_dir", folder)
    try:
        plain, kind, trainer = run()  # a library run: exported, no record
        assert kind == "exported"
        assert not [f for f in os.listdir(tmp_path / programs.FOLDER) if f.startswith("early")]
        command = backend.command_key(["--env", toy_env.NAME])
        assert run(command)[1] == "stored"  # the command's first run records its chunk
        record = tmp_path / programs.FOLDER / f"early-{command}.json"
        assert json.load(open(record))["chunk"] == programs.program_key(trainer, "chunk")
        again, kind, _ = run(command, early=True)
        assert kind == "early"
        for a, b in zip(jax.tree.leaves(again), jax.tree.leaves(plain), strict=True):
            np.testing.assert_array_equal(a, b)
        # A record naming another program (here the initialiser): not taken, and replaced.
        json.dump({"format": programs.FORMAT, "chunk": programs.program_key(trainer, "init")},
                  open(record, "w"))  # fmt: skip
        assert run(command, early=True)[1] == "stored"
        assert json.load(open(record))["chunk"] == programs.program_key(trainer, "chunk")
    finally:
        jax.config.update("jax_enable_compilation_cache", given[0])
        jax.config.update("jax_compilation_cache_dir", given[1])


def test_the_command_s_key_and_cache_folder():
    from train import backend

    key = backend.command_key
    assert key(["--env", "reacher2d"]) == key(["--env", "reacher2d", "--out", "a", "--quiet"])
    assert key(["--out=b", "--env", "reacher2d", "--compile_cache", "c", "--overwrite"]) == key(
        ["--env", "reacher2d"]
    )
    assert key(["--env", "reacher2d"]) != key(["--env", "reacher2d", "--seeds", "8"])
    folder = backend.early_cache_folder
    assert folder(["nebjax", "train"]) == backend.default_compile_cache()
    assert folder(["nebjax", "train", "--compile_cache", "auto"]) == backend.default_compile_cache()
    assert folder(["nebjax", "train", "--compile_cache=/tmp/x"]) == "/tmp/x"
    assert folder(["nebjax", "train", "--compile_cache", "off"]) is None

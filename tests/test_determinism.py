"""The determinism benchmark's scatter inventory and its flag checks (no training runs)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import pytest

from benchmarks import determinism
from benchmarks.iteration_profile import PHASES, make_trainer


def _inventory(fn, *args):
    return determinism.scatter_inventory(jax.jit(fn).lower(*args).as_text(debug_info=True))


def test_scatter_inventory_tells_adds_from_sets_and_names_the_scope():
    x, i, v = jnp.zeros(8), jnp.array([1, 1, 3]), jnp.ones(3)

    def adds(x, i, v):
        with jax.named_scope("outer"):
            return x.at[i].add(v)

    def sets(x, i, v):
        with jax.named_scope("outer"):
            return x.at[i].set(v)

    def unique_adds(x, i, v):
        return x.at[i].add(v, unique_indices=True)

    def multiplies(x, i, v):
        return x.at[i].multiply(v)

    add = _inventory(adds, x, i, v)
    assert list(add.values()) == [1]
    (key,) = add
    assert key.startswith("add ") and "outer" in key
    (key,) = _inventory(sets, x, i, v)
    assert key.startswith("set ") and "outer" in key
    (key,) = _inventory(unique_adds, x, i, v)
    assert key.startswith("add-unique ")
    (key,) = _inventory(multiplies, x, i, v)
    assert key.startswith("other ")
    assert _inventory(lambda x: x * 2, x) == {}


def test_the_reacher_programs_scatter_adds_are_all_in_the_physics():
    """On a GPU a scatter-add with repeatable indices adds with atomics, in an order that can
    change between runs. The reacher's training chunk has such adds only in MJX's forward
    pass (in the env step and the resets); the learner's phases have no scatter at all."""
    trainer = make_trainer("reacher2d", num_envs=16, iterations=2)
    ops = determinism.chunk_scatters(trainer)
    adds = {k: n for k, n in ops.items() if k.startswith("add ")}
    assert adds and all("fwd_" in k for k in adds), adds
    assert any(k.startswith("add env_step/") for k in adds)
    learner = [p for p in PHASES if p not in ("env_step", "replay_insert")]
    in_learner = [k for k in ops if any(p in k.split(" ", 1)[1].split("/") for p in learner)]
    assert in_learner == []


def test_bad_modes_are_named_before_any_run(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        determinism.main(["--out", str(tmp_path / "d.json"), "--modes", "default,fast"])
    assert e.value.code == 2
    assert "'fast'" in capsys.readouterr().err
    assert not (tmp_path / "d.json").exists()

"""Matmul precision is scoped: float32 physics, the networks at JAX's default (TF32 on a GPU).

On a CPU both compute in float32, so the tests read the precision each dot is lowered with.
"""

from __future__ import annotations

import re

import jax
import jax.numpy as jnp
import pytest

import envs
from benchmarks.iteration_profile import make_trainer

_DOT = re.compile(r"stablehlo\.dot_general.*?precision = \[(\w+), (\w+)\]")


def _precisions(fn, *args) -> list[str]:
    text = jax.jit(fn).lower(*args).as_text()
    return [m.group(1) for m in _DOT.finditer(text)]


@pytest.mark.parametrize("name", ["reacher2d", "arm1d_push"])
def test_the_physics_is_float32(name):
    env = envs.make(name)
    key = jax.random.PRNGKey(0)
    state = jax.eval_shape(env.reset, key)
    action = jnp.zeros(env.action_size)
    for fn, args in ((env.reset, (key,)), (env.step, (state, action))):
        found = _precisions(fn, *args)
        assert found, "no dot found: the check would pass vacuously"
        assert "DEFAULT" not in found, found


def test_unscoped_physics_lowers_at_the_default():
    """The check above can fail: with the scope off the same step has DEFAULT dots."""
    env = envs.make("reacher2d")
    env.unwrapped.matmul_precision = None
    key = jax.random.PRNGKey(0)
    state = jax.eval_shape(env.reset, key)
    assert "DEFAULT" in _precisions(env.step, state, jnp.zeros(env.action_size))


def test_the_training_chunk_keeps_the_networks_at_the_default():
    trainer = make_trainer("reacher2d", num_envs=16, iterations=2)
    found = _precisions(trainer.chunk, jax.eval_shape(trainer.init_runs))
    assert "DEFAULT" in found  # the networks: no global highest-precision setting
    assert "HIGHEST" in found  # the physics


@pytest.mark.parametrize("flag, seen", [("default", None), ("float32", "float32")])
def test_the_throughput_benchmark_sets_the_physics_precision_and_restores_it(
    flag, seen, tmp_path, monkeypatch
):
    from benchmarks import throughput
    from envs.base import MjxEnv

    during = []
    monkeypatch.setattr(
        throughput, "run_section", lambda *a, **k: during.append(MjxEnv.matmul_precision)
    )
    out = tmp_path / "t.json"
    throughput.main(["--out", str(out), "--physics_precision", flag])
    assert during == [seen]
    assert MjxEnv.matmul_precision == "float32"  # the class default again
    with pytest.raises(SystemExit):
        throughput.main(["--out", str(out), "--physics_precision", "bf16"])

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


def test_learner_matmul_precision_sets_the_networks_dots_and_not_the_physics():
    """``--learner.matmul_precision BF16_BF16_F32``: every network dot of the chunk is
    lowered with the bfloat16 algorithm, the physics' stay float32, the parameters' shapes
    and dtypes are the default's (checkpoints are interchangeable); a bad value is named."""
    from train.ddpg import LearnerConfig

    default = make_trainer("reacher2d", num_envs=16, iterations=2)
    bf16 = make_trainer("reacher2d", num_envs=16, iterations=2, matmul_precision="BF16_BF16_F32")
    assert bf16.learner.matmul_precision == "BF16_BF16_F32"
    text = jax.jit(bf16.chunk).lower(jax.eval_shape(bf16.init_runs)).as_text()
    dots = [x for x in text.splitlines() if "stablehlo.dot_general" in x]
    algorithm = [x for x in dots if "lhs_precision_type = bf16" in x]
    assert algorithm and all("DEFAULT" in x for x in algorithm)
    assert all("HIGHEST" in x for x in dots if x not in algorithm)  # the physics
    plain = jax.jit(default.chunk).lower(jax.eval_shape(default.init_runs)).as_text()
    assert "lhs_precision_type" not in plain
    # The same number of network dots, now all with the algorithm.
    assert len(algorithm) == sum(
        1 for x in plain.splitlines() if "stablehlo.dot_general" in x and "DEFAULT" in x
    )
    shapes = lambda t: jax.tree.map(lambda x: (x.shape, x.dtype), t.params_like())  # noqa: E731
    assert shapes(bf16) == shapes(default)
    with pytest.raises(ValueError, match="matmul_precision"):
        LearnerConfig(matmul_precision="bfloat16")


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

"""Physics options (envs.physics), the one-forward RK4, and each task's parity budget."""

from __future__ import annotations

import subprocess
import sys

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

import envs
from benchmarks.physics import parity
from envs import physics
from envs.base import load_asset, rk4_step


def _within_budget(env_name: str, physics_name: str, episodes: int) -> tuple[bool, dict]:
    """Each task's PARITY_BUDGET ({steps: rad}): MJX in float32 with ``physics_name`` against
    MuJoCo C in float64 with MuJoCo's default solver settings, from the task's reset."""
    import importlib

    budget = importlib.import_module(envs.spec(env_name).task.__module__).PARITY_BUDGET
    result = parity(env_name, physics_name, episodes=episodes, steps=max(budget))
    within = result["hinge_error_within"]
    return all(within[n - 1] <= tol for n, tol in budget.items()), result


def test_parse_and_apply():
    options = physics.parse("integrator=euler, iterations=3,ls_iterations=2,disable=warmstart")
    assert options == {
        "integrator": "euler",
        "iterations": 3,
        "ls_iterations": 2,
        "disable": ("warmstart",),
    }
    m = mujoco.MjModel.from_xml_string(load_asset("reacher2d.xml"))
    physics.apply(m, options)
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
    assert (m.opt.iterations, m.opt.ls_iterations) == (3, 2)
    assert m.opt.disableflags == mujoco.mjtDisableBit.mjDSBL_WARMSTART
    assert physics.describe(m)["disable"] == "warmstart"
    assert physics.parse("") == {}


@pytest.mark.parametrize(
    "bad, says",
    [
        ("iterations=0", "must be >= 1"),
        ("iterations=two", "an integer"),
        ("solver=magic", "one of"),
        ("tolerance=-1", "must be >= 0"),
        ("disable=gravityx", "unknown flag"),
        ("speed=9", "KEY=VALUE"),
        ("turbo", "a preset"),
    ],
)
def test_bad_options_are_named(bad, says):
    with pytest.raises(ValueError, match=says):
        envs.make("reacher2d", physics=bad)


def test_presets_set_the_model():
    from envs.reacher2d import PHYSICS

    for name, text in PHYSICS.items():
        m = envs.make("reacher2d", neb=False, physics=name).mj_model
        for key, value in physics.parse(text).items():
            assert physics.describe(m)[key] == value, (name, key)
    exact = envs.make("reacher2d", neb=False, physics="exact").mj_model
    assert (exact.opt.iterations, exact.opt.ls_iterations, exact.opt.tolerance) == (100, 50, 1e-8)


def test_rk4_step_is_mjx_step():
    """One traced forward for the four stages computes MuJoCo's RK4 step (float64, where
    rounding cannot hide a wrong stage), including the warm start it leaves."""
    script = """
import jax, numpy as np
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
from mujoco import mjx
import envs
from envs.base import rk4_step
env = envs.make("reacher2d", neb=False)
m = env.mjx_model
d = env.reset(jax.random.PRNGKey(0)).pipeline_state
a = b = d
f, g = jax.jit(lambda d: mjx.step(m, d)), jax.jit(lambda d: rk4_step(m, d))
rng = np.random.default_rng(0)
err = 0.0
for _ in range(40):
    c = jnp.asarray(rng.uniform(-1, 1, 2))
    a, b = f(a.replace(ctrl=c)), g(b.replace(ctrl=c))
    for x, y in ((a.qpos, b.qpos), (a.qvel, b.qvel), (a.qacc_warmstart, b.qacc_warmstart)):
        err = max(err, float(jnp.max(jnp.abs(x - y))))
assert float(jnp.max(jnp.abs(a.qpos - d.qpos))) > 0.1, "the arm did not move"
print(err)
"""
    out = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, check=True
    ).stdout
    assert float(out.strip().splitlines()[-1]) < 1e-10


def test_rk4_step_float32_matches_mjx_step_closely():
    env = envs.make("reacher2d", neb=False)
    m = env.mjx_model
    d = env.reset(jax.random.PRNGKey(1)).pipeline_state.replace(ctrl=jnp.array([0.9, -0.8]))
    a = jax.jit(lambda d: mjx.step(m, d))(d)
    b = jax.jit(lambda d: rk4_step(m, d))(d)
    np.testing.assert_allclose(b.qpos, a.qpos, atol=1e-6)
    np.testing.assert_allclose(b.qvel, a.qvel, atol=1e-5)
    assert not np.allclose(a.qpos, d.qpos)


def test_reacher_default_is_within_its_parity_budget():
    ok, result = _within_budget("reacher2d", "default", 16)
    assert ok, result


@pytest.mark.integration
def test_reacher_fast_preset_is_outside_the_budget():
    """The "fast" preset is beyond the budget, so runs trained on it are judged on
    "default" (its documented deviation is measured, not assumed)."""
    ok, result = _within_budget("reacher2d", "fast", 16)
    assert not ok, result


@pytest.mark.integration
@pytest.mark.parametrize("env_name", ["arm1d_push", "halfcheetah"])
def test_task_default_is_within_its_parity_budget(env_name):
    ok, result = _within_budget(env_name, "default", 16)
    assert ok, result


def test_eval_physics_is_checked_by_name_before_anything_compiles(tmp_path):
    from train import cli

    argv = ["train", "--env", "reacher2d", "--eval_physics", "turbo"]
    with pytest.raises(SystemExit, match="--eval_physics: reacher2d: physics 'turbo'"):
        cli.main([*argv, "--out", str(tmp_path / "r")])
    assert not (tmp_path / "r").exists()
    with pytest.raises(SystemExit, match="physics option iterations='x'"):
        cli.main(["train", "--env.physics", "iterations=x", "--out", str(tmp_path / "r")])


def test_the_recipe_trains_fast_and_evaluates_on_the_budgeted_physics():
    from train.flags import build_configs, resolve_train_flags
    from train.loop import Trainer

    train, learner, tank, env, _ = resolve_train_flags(
        ["--env", "reacher2d", "--num_envs", "8", "--total_steps", "80"], None, "accelerator"
    )
    assert env == {"physics": "fastest"} and train["eval_physics"] == "default"
    # Where nothing chose the physics, the run still records it.
    assert resolve_train_flags(["--env", "reacher2d"], None, "thesis")[3] == {"physics": "default"}
    learner.update(batch_size=8, buffer_capacity=80)
    tc, lc = build_configs(train, learner, tank, env)
    trainer = Trainer(tc, lc, env_overrides=env)
    assert trainer.neb_env.unwrapped.mj_model.opt.iterations == 1
    assert trainer.eval_env.unwrapped.mj_model.opt.iterations == 5
    # The CPU form trains and evaluates on the budgeted "default" alike.
    train, _, _, env, _ = resolve_train_flags(["--env", "reacher2d"], None, "cpu")
    assert env == {"physics": "default"} and train["eval_physics"] == ""
    # A user's --env.physics replaces the recipe's.
    _, _, _, env, _ = resolve_train_flags(
        ["--env", "reacher2d", "--env.physics", "default"], None, "accelerator"
    )
    assert env == {"physics": "default"}


def test_an_old_runs_config_keeps_the_physics_it_was_trained_on(tmp_path):
    """Runs saved before the physics setting ran the MJCF's own options: loading their
    config.json (eval, resume) names those, not today's default."""
    import json

    from train.result import read_config

    def saved(env_name, env):
        (tmp_path / "config.json").write_text(json.dumps({"train": {"env": env_name}, "env": env}))
        return read_config(str(tmp_path))["env"]

    assert saved("reacher2d", {"omega_max": 1.0}) == {"omega_max": 1.0, "physics": "mjcf"}
    assert saved("reacher2d", {"physics": "fast"}) == {"physics": "fast"}
    # A task without the setting (here the tests' toy task) is left as it was saved.
    import toy_env

    assert saved(toy_env.NAME, {}) == {}
    for name in ("reacher2d", "arm1d_push", "halfcheetah"):
        envs.make(name, physics="mjcf")


def test_a_run_keeps_the_physics_it_recorded_when_a_preset_changes(tmp_path, monkeypatch):
    """config.json records the written-out options each physics setting stood for; read
    back after a preset's meaning changed, the run keeps them (through a preset that still
    stands for them, or the options themselves), and a config from before the record reads
    halfcheetah's ``default`` as the MJCF's options it meant then."""
    import json

    import envs.reacher2d as reacher
    from train import api
    from train.result import read_config

    cfg = api.config("reacher2d", "accelerator", task={"physics": "fast"})
    record = cfg.record()
    assert record["physics"] == {
        "env": reacher.PHYSICS["fast"],
        "eval": reacher.PHYSICS[cfg.train.eval_physics],
    }
    (tmp_path / "config.json").write_text(json.dumps(record))
    assert read_config(str(tmp_path))["env"]["physics"] == "fast"  # nothing changed

    presets = {**reacher.PHYSICS, "fast": "iterations=1,ls_iterations=4"}
    monkeypatch.setattr(reacher, "PHYSICS", presets)
    saved = read_config(str(tmp_path))
    assert saved["env"]["physics"] == record["physics"]["env"]  # no preset stands for it now
    assert saved["train"]["eval_physics"] == cfg.train.eval_physics  # unchanged preset
    presets["quick"] = record["physics"]["env"]
    assert read_config(str(tmp_path))["env"]["physics"] == "quick"

    damaged = {**record, "physics": {"env": "iterations=two"}}
    (tmp_path / "config.json").write_text(json.dumps(damaged))
    with pytest.raises(ValueError, match="config.json: its physics record: .*iterations"):
        read_config(str(tmp_path))

    old = {"train": {"env": "halfcheetah"}, "env": {"physics": "default"}}
    (tmp_path / "config.json").write_text(json.dumps(old))
    assert read_config(str(tmp_path))["env"]["physics"] == "mjcf"
    assert api.recorded_physics("halfcheetah", {})["env"] != envs.written_physics(
        "halfcheetah", "mjcf"
    )


@pytest.mark.parametrize("env_name", ["reacher2d", "arm1d_push"])
def test_a_kinematics_only_reset_steps_as_a_forward_computed_one(env_name):
    """pipeline_init computes kinematics only; the next steps equal those from a fully
    forward-computed reset bit for bit, and the reset's poses equal forward's (to float32
    rounding: two compiled programs)."""
    env = envs.make(env_name, neb=False)
    state = env.reset(jax.random.PRNGKey(3))
    data = state.pipeline_state
    full = jax.jit(lambda d: env.forward(env.mjx_model, d))(data)
    np.testing.assert_allclose(data.geom_xpos, full.geom_xpos, atol=1e-6)
    np.testing.assert_allclose(data.xpos, full.xpos, atol=1e-6)
    step = jax.jit(lambda d, u: env.pipeline_step(d, u))
    a, b = data, full
    for u in jnp.linspace(-1.0, 1.0, 3 * env.action_size).reshape(3, env.action_size):
        a, b = step(a, u), step(b, u)
        np.testing.assert_array_equal(a.qpos, b.qpos)
        np.testing.assert_array_equal(a.qvel, b.qvel)
    assert not np.array_equal(a.qpos, data.qpos)


@pytest.mark.parametrize(
    "env_name, overrides",
    [(name, {}) for name in envs.names()] + [("reacher2d", {"num_obstacles": 3})],
)
def test_the_observation_size_is_that_of_a_full_reset(env_name, overrides):
    """``MjxEnv.observation_size`` traces a reset without its kinematics (they change no
    shape); the length is that of the reset's observation with them."""
    env = envs.make(env_name, neb=False, **overrides)
    full = jax.eval_shape(env.reset, jax.ShapeDtypeStruct((2,), jnp.uint32))
    assert env.observation_size == full.obs.shape[-1]
    assert "kinematics" not in vars(env)  # the method is back in force after the trace
    assert jax.tree.leaves(jax.eval_shape(env.reset, jax.ShapeDtypeStruct((2,), jnp.uint32))) == (
        jax.tree.leaves(full)
    )

"""Strict passivity by lookahead (TankConfig.passivity="lookahead") on the reacher.

Every property is checked on jitted, vmapped rollouts of random linear policies with noise
from random, often nearly empty, tanks. One program per mode is compiled: the initial level
is a traced tank field (``with_tank``), so hypothesis's examples reuse it.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import envs
from envs.base import MjxEnv
from nebjax import TankConfig
from nebjax.passivity import LOOKAHEAD_SAFETY, lookahead_passivity, lookahead_scales
from nebjax.wrapper import NEBWrapper, check_lookahead_actuators, with_tank

N_ENVS, STEPS = 4, 10
OBS, ACT = 14, 2
E_MAX = 10.0  # the reacher preset's Emax


@functools.cache
def rollout(passivity: str):
    """``run(keys, e0, W, b, noise)``: per env, ``a_t = W obs_t + b + noise_t`` from a tank
    of ``e0``; returns per step the action, the level before it and the next state."""
    env = envs.make("reacher2d", tank={"passivity": passivity})

    def one(key, e0, w, b, noise):
        e = with_tank(env, e0=e0)

        def body(s, eps):
            a = w @ s.obs + b + eps
            n = e.step(s, a)
            return n, (a, s.info["tank"].energy, n)

        return jax.lax.scan(body, e.reset(key), noise)[1]

    return jax.jit(jax.vmap(one))


def _inputs(seed, e0, gain, sigma):
    rng = np.random.default_rng(seed)
    keys = jax.random.split(jax.random.PRNGKey(seed), N_ENVS)
    w = (gain * rng.standard_normal((N_ENVS, ACT, OBS)) / np.sqrt(OBS)).astype(np.float32)
    b = (gain * rng.standard_normal((N_ENVS, ACT))).astype(np.float32)
    noise = (sigma * rng.standard_normal((N_ENVS, STEPS, ACT))).astype(np.float32)
    return keys, np.asarray(e0, np.float32), w, b, noise


def _run(passivity, inputs):
    return jax.device_get(rollout(passivity)(*inputs))


def _never_overdraws(records) -> np.ndarray:
    """Per env: no step drew more than the level before it, and none started empty."""
    _, level, nxt = records
    drawn = nxt.info["tank"].energy_out.sum(-1)
    return np.all((drawn <= level) & (level > 0), axis=1)


# total E_out / steps / dt: a diagnostic whose last bit depends on how XLA rewrites the
# division by the constant dt in the surrounding program, not on the step.
_DERIVED = "tank/episode_average_power"


def _assert_same(a, b, envs_mask=slice(None)):
    """Every leaf equal bit for bit (the derived average power to 1 ulp)."""
    pairs = zip(jax.tree_util.tree_leaves_with_path(a), jax.tree.leaves(b), strict=True)
    for (path, x), y in pairs:
        x, y = np.asarray(x)[envs_mask], np.asarray(y)[envs_mask]
        if _DERIVED in jax.tree_util.keystr(path):
            np.testing.assert_allclose(x, y, rtol=2e-7, atol=0)
        else:
            np.testing.assert_array_equal(x, y)


def _check_lookahead(records):
    action, level, nxt = records
    tank = nxt.info["tank"]
    alpha = nxt.metrics["tank/action_scale"]
    ctrl = nxt.pipeline_state.ctrl
    finite = np.all(np.isfinite(action), -1)
    # The level never goes below zero, and no step draws more than the tank held.
    assert np.all(tank.energy >= 0) and np.all(tank.min_energy >= 0)
    assert np.all(tank.energy_out.sum(-1) <= np.maximum(level, 0))
    assert np.all((alpha >= 0) & (alpha <= 1))
    # The executed control (MuJoCo clamps ctrl to [-1, 1]) is alpha * clip(action).
    a = np.where(np.isfinite(action), action, 0.0).astype(np.float32)
    executed = np.clip(ctrl, -1, 1)
    expected = alpha[..., None] * np.clip(a, -1, 1)
    np.testing.assert_array_equal(executed[finite], expected[finite])
    # Only scaled down, never flipped; the full action is applied as given.
    assert np.all((np.sign(ctrl) == np.sign(a)) | (ctrl == 0))
    assert np.all(np.abs(executed) <= np.abs(a))
    full = alpha == 1
    np.testing.assert_array_equal(ctrl[full], a[full])
    # Decoupled (empty before the step): zero control.
    empty = ~(level >= np.finfo(np.float32).tiny)
    assert np.all(ctrl[empty] == 0) and np.all(alpha[empty] == 0)
    for leaf in jax.tree.leaves(tank):
        assert np.all(np.isfinite(leaf))


@settings(max_examples=5, deadline=None, derandomize=True)
@given(
    seed=st.integers(0, 2**31 - 1),
    e0=st.lists(st.floats(1e-3, 2.0), min_size=N_ENVS, max_size=N_ENVS),
    gain=st.floats(0.05, 3.0),
    sigma=st.floats(0.0, 2.0),
)
def test_lookahead_never_overdraws_and_only_scales_down(seed, e0, gain, sigma):
    inputs = _inputs(seed, e0, gain, sigma)
    la = _run("lookahead", inputs)
    _check_lookahead(la)
    # Wherever the threshold layer never overdraws, the two modes agree bit for bit.
    th = _run("threshold", inputs)
    same = _never_overdraws(th)
    _assert_same(th, la, same)
    np.testing.assert_array_equal(la[2].metrics["tank/action_scale"][same], 1.0)


def test_full_tank_small_actions_equal_threshold_bit_for_bit():
    inputs = _inputs(3, [9.5, 9.0, 8.0, 9.9], gain=0.1, sigma=0.1)
    th, la = _run("threshold", inputs), _run("lookahead", inputs)
    assert np.all(_never_overdraws(th))
    _assert_same(th, la)
    np.testing.assert_array_equal(th[2].metrics["tank/action_scale"], 1.0)


def test_threshold_overdraws_where_lookahead_does_not():
    inputs = _inputs(7, [0.05, 0.02, 0.1, 1e-3], gain=2.0, sigma=1.0)
    th, la = _run("threshold", inputs), _run("lookahead", inputs)
    # The property is not vacuous: the threshold layer lets one step overdraw the tank.
    assert np.all(th[2].info["tank"].energy.min(axis=1) < 0)
    _check_lookahead(la)
    alpha = la[2].metrics["tank/action_scale"]
    # Scaled (0 < alpha < 1) and not only decoupled: some energy was still spent usefully.
    assert np.any((alpha > 0) & (alpha < 1))


def test_replaying_the_applied_controls_reproduces_the_lookahead_run():
    """The chosen candidate's next state is exactly the state of stepping that control: the
    threshold mode, fed the controls the lookahead applied, retraces the run bit for bit."""
    inputs = _inputs(11, [0.3, 0.05, 1.5, 0.01], gain=1.5, sigma=1.0)
    la = _run("lookahead", inputs)
    assert np.any(la[2].metrics["tank/action_scale"] < 1)
    keys, e0, w, b, _ = inputs
    replay = (keys, e0, np.zeros_like(w), np.zeros_like(b), la[2].pipeline_state.ctrl)
    th = _run("threshold", replay)
    _assert_same(th[2].pipeline_state, la[2].pipeline_state)
    _assert_same(th[2].info["tank"], la[2].info["tank"])
    np.testing.assert_array_equal(th[2].reward, la[2].reward)
    np.testing.assert_array_equal(th[2].obs, la[2].obs)


def test_non_finite_actions_empty_the_tank_to_exactly_zero():
    inputs = list(_inputs(5, [1.0, 1.0, 1.0, 0.5], gain=0.3, sigma=0.3))
    noise = inputs[4].copy()
    noise[0, 3] = np.nan  # both components
    noise[1, 3, 0] = np.inf
    noise[2, 3, 1] = np.nan
    inputs[4] = noise
    la = _run("lookahead", inputs)
    _check_lookahead(la)
    tank, nxt = la[2].info["tank"], la[2]
    np.testing.assert_array_equal(tank.energy[:3, 3], 0.0)
    assert np.all(tank.depleted[:3, 3]) and np.all(nxt.done[:3, 3] == 1)
    np.testing.assert_array_equal(nxt.pipeline_state.ctrl[:3, 3], 0.0)
    # The first non-finite component is charged the whole budget, once.
    np.testing.assert_array_equal(tank.energy_out[:3, 3].sum(-1), la[1][:3, 3])
    assert not np.any(tank.depleted[3])
    # As today, the threshold layer empties the tank too (to -E_t with two NaN components).
    th = _run("threshold", inputs)
    assert np.all(th[2].info["tank"].energy[:3, 3] <= 0)
    # Neither layer lets a non-finite command reach the physics: its components are zero.
    ctrl = th[2].pipeline_state.ctrl[:3, 3]
    np.testing.assert_array_equal(ctrl[~np.isfinite(noise[:3, 3])], 0.0)
    for leaf in (th[2].pipeline_state.qpos, th[2].pipeline_state.qvel):
        assert np.all(np.isfinite(leaf))


def test_lookahead_scales_are_the_linear_and_quadratic_estimates():
    scales = jax.jit(lookahead_scales)(jnp.float32(1.0), jnp.float32(4.0))
    np.testing.assert_allclose(scales, [np.sqrt(0.99 / 4), 0.99 / 4], rtol=1e-6)
    np.testing.assert_array_equal(lookahead_scales(jnp.float32(1.0), jnp.float32(0.0)), 1.0)
    np.testing.assert_array_equal(lookahead_scales(jnp.float32(-1.0), jnp.float32(2.0)), 0.0)


@pytest.mark.parametrize("power", [1, 2])
def test_lookahead_takes_the_largest_admissible_scale(power):
    """With ``E_out(alpha) = c alpha^power`` (linear, or quadratic like braking), the layer
    returns the full action if it fits, else ``rho ** (1 / power)``, the largest of its
    candidates that fits (``rho = 0.99 E / E_out(A)``), else zero control."""
    command = jnp.array([0.6, -0.8], jnp.float32)

    def simulate(ctrl):
        e_out = 2.0 * jnp.sum(jnp.abs(ctrl) ** power)
        return {"ctrl": ctrl, "e_out": e_out}, e_out

    e_full = float(jax.jit(simulate)(command)[1])  # a level of exactly E_out(A) admits A
    energy = np.array([10.0, e_full, 0.5 * e_full, 0.05 * e_full, 0.0, np.nan], np.float32)
    alpha, out = jax.jit(jax.vmap(lambda e: lookahead_passivity(simulate, command, e)))(energy)
    rho = LOOKAHEAD_SAFETY * energy[2:4] / e_full
    want = np.concatenate([[1.0, 1.0], rho ** (1.0 / power), [0.0, 0.0]]).astype(np.float32)
    np.testing.assert_allclose(alpha, want, rtol=1e-6)
    assert np.all(np.asarray(out["e_out"])[:5] <= energy[:5])
    np.testing.assert_allclose(out["ctrl"], alpha[:, None] * np.asarray(command), rtol=1e-6)
    np.testing.assert_array_equal(out["ctrl"][4:], 0.0)


def test_passivity_field_is_validated_and_static():
    with pytest.raises(ValueError, match="TankConfig.passivity"):
        TankConfig(passivity="strict")
    leaves = jax.tree.leaves(TankConfig(passivity="lookahead"))
    assert "lookahead" not in leaves and TankConfig().passivity == "threshold"


_POSITION_ACTUATED = """
<mujoco><worldbody><body><joint name="j" type="hinge"/><geom size="0.1"/></body></worldbody>
<actuator><position joint="j" kp="10"/><motor joint="j" ctrlrange="0.2 1" ctrllimited="true"/>
</actuator></mujoco>
"""


def test_lookahead_refuses_actuators_that_pull_at_zero_control():
    with pytest.raises(ValueError, match="bias force.*ctrlrange excludes 0"):
        check_lookahead_actuators(mujoco.MjModel.from_xml_string(_POSITION_ACTUATED))
    check_lookahead_actuators(envs.make("reacher2d", neb=False).mj_model)
    toy = MjxEnv(_POSITION_ACTUATED, n_substeps=1)
    with pytest.raises(ValueError, match="TankConfig.passivity='lookahead'"):
        NEBWrapper(toy, TankConfig(passivity="lookahead"), potential=lambda s: 0.0)
    threshold = NEBWrapper(toy, TankConfig(), potential=lambda s: 0.0)
    with pytest.raises(ValueError, match="TankConfig.passivity='lookahead'"):
        with_tank(threshold, passivity="lookahead").step(None, jnp.zeros(2))


def test_cli_parses_the_passivity_flag():
    from train.flags import parse_overrides

    _, _, tank, _ = parse_overrides([("--tank.passivity", "lookahead")], "reacher2d")
    assert tank == {"passivity": "lookahead"}
    env = envs.make("reacher2d", tank=tank)
    assert env.tank.passivity == "lookahead"

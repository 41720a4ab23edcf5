"""The homeostatic drive as the tank's reward (TankConfig.reward="hrl", thesis Eq. 7.1-7.2).

Jitted, vmapped rollouts of the reacher with open-loop random actions; the initial level is
a traced tank field (``with_tank``), so each mode compiles once.
"""

from __future__ import annotations

import functools

import jax
import numpy as np
import pytest

import envs
from nebjax import TankConfig
from nebjax.wrapper import with_tank

N_ENVS, STEPS = 4, 8
E_MAX = np.float32(10.0)  # the reacher preset's Emax, the default set point


@functools.cache
def rollout(**tank):
    """``run(keys, e0, actions)``: per env the level before each step and the next state."""
    env = envs.make("reacher2d", tank=tank)

    def one(key, e0, actions):
        e = with_tank(env, e0=e0)

        def body(s, a):
            n = e.step(s, a)
            return n, (s.info["tank"].energy, n)

        return jax.lax.scan(body, e.reset(key), actions)[1]

    return jax.jit(jax.vmap(one))


def _run(inputs, **tank):
    return jax.device_get(rollout(**tank)(*inputs))


def _inputs(seed, e0, scale):
    rng = np.random.default_rng(seed)
    keys = jax.random.split(jax.random.PRNGKey(seed), N_ENVS)
    actions = rng.uniform(-scale, scale, (N_ENVS, STEPS, 2)).astype(np.float32)
    return keys, np.asarray(e0, np.float32), actions


# Levels between Emax/2 and Emax: Emax - E is exact (Sterbenz), so (Emax - E_t) - (Emax -
# E_{t+1}) and E_{t+1} - E_t are the same real number rounded once: equal bit for bit.
CALM = _inputs(0, [9.5, 8.0, 7.0, 6.0], scale=0.3)


def _levels(records):
    level, nxt = records
    assert np.all(level >= E_MAX / 2) and not np.any(nxt.info["tank"].depleted)
    return level, nxt.info["tank"].energy


def test_drive_reduction_with_n_m_1_is_the_level_change_exactly():
    records = _run(CALM, reward="hrl")
    e_t, e_next = _levels(records)
    nxt = records[1]
    np.testing.assert_array_equal(nxt.metrics["reward/hrl"], e_next - e_t)
    # The reward is the task reward plus the drive reduction, nothing else.
    task = nxt.metrics["reward/task"]
    np.testing.assert_array_equal(nxt.reward, task + (e_next - e_t))
    np.testing.assert_allclose(nxt.reward - task, e_next - e_t, rtol=0, atol=1e-5)
    for term in ("energy", "level", "tank", "depletion"):
        np.testing.assert_array_equal(nxt.metrics[f"reward/{term}"], 0.0)
    assert np.any(e_next != e_t)


def test_drive_reduction_with_n_2_is_the_difference_of_squared_gaps():
    records = _run(CALM, reward="hrl", hrl_n=2.0)
    e_t, e_next = _levels(records)
    nxt = records[1]
    want = np.square(E_MAX - e_t) - np.square(E_MAX - e_next)
    np.testing.assert_allclose(nxt.metrics["reward/hrl"], want, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(nxt.reward - nxt.metrics["reward/task"], want, atol=2e-5)
    # Not the n = 1 reward: a gap of g > 1 J weighs g times more.
    assert not np.allclose(want, e_next - e_t)


def test_depletion_pays_the_penalty_instead_of_the_drive_reduction():
    records = _run(_inputs(1, [0.05, 0.02, 0.1, 0.05], scale=1.0), reward="hrl")
    level, nxt = records
    depleted = nxt.info["tank"].depleted
    first = depleted & ~np.concatenate([np.zeros((N_ENVS, 1), bool), depleted[:, :-1]], 1)
    assert first.sum() >= 2 and np.all(first.sum(1) <= 1), "some tanks should empty, once"
    task = nxt.metrics["reward/task"]
    np.testing.assert_allclose(nxt.reward[first], task[first] - 500.0, rtol=1e-6)
    np.testing.assert_array_equal(nxt.metrics["reward/depletion"][first], -500.0)
    np.testing.assert_array_equal(nxt.metrics["reward/hrl"][depleted], 0.0)
    np.testing.assert_allclose(nxt.reward[depleted & ~first], task[depleted & ~first])
    # Before it, the drive reduction (levels near 0: Emax - E rounds, hence the tolerance).
    coupled = ~depleted
    change = nxt.info["tank"].energy - level
    np.testing.assert_allclose(nxt.metrics["reward/hrl"][coupled], change[coupled], atol=2e-6)
    assert np.all(nxt.done[first] == 1)


def test_default_mode_is_unchanged_and_hrl_changes_only_the_reward():
    neb, hrl = _run(CALM), _run(CALM, reward="hrl")
    nxt = neb[1]
    tank = nxt.info["tank"]
    # Eq. 4.6 of the reacher preset: task + (E_in - E_out) - 5 (1 - E / Emax).
    want = (
        nxt.metrics["reward/task"]
        + (tank.energy_in - tank.energy_out.sum(-1))
        - 5.0 * (1.0 - tank.energy / E_MAX)
    )
    np.testing.assert_allclose(nxt.reward, want, rtol=1e-6, atol=1e-5)
    np.testing.assert_array_equal(nxt.metrics["reward/hrl"], 0.0)
    # The reward mode touches neither the physics nor the tank.
    for a, b in zip(
        jax.tree.leaves((nxt.pipeline_state, tank, nxt.obs)),
        jax.tree.leaves((hrl[1].pipeline_state, hrl[1].info["tank"], hrl[1].obs)),
        strict=True,
    ):
        np.testing.assert_array_equal(a, b)
    assert not np.allclose(nxt.reward, hrl[1].reward)


def test_reward_fields_are_validated():
    assert TankConfig().reward == "neb"
    with pytest.raises(ValueError, match="TankConfig.reward"):
        TankConfig(reward="homeostatic")
    with pytest.raises(ValueError, match="TankConfig.hrl_n"):
        TankConfig(hrl_n=0.0)
    with pytest.raises(ValueError, match="TankConfig.hrl_m"):
        TankConfig(hrl_m=-1.0)
    with pytest.raises(ValueError, match="TankConfig.hrl_setpoint"):
        TankConfig(hrl_setpoint="half")
    with pytest.raises(ValueError, match="TankConfig.hrl_setpoint"):
        TankConfig(e0=1.0, e_max=float("inf"), reward="hrl")
    TankConfig(e0=1.0, e_max=float("inf"), reward="hrl", hrl_setpoint="e0")
    env = envs.make("reacher2d", tank={"reward": "hrl", "hrl_setpoint": "e0", "e0": 4.0})
    assert float(env.homeostatic_setpoint()) == 4.0
    assert float(envs.make("reacher2d").homeostatic_setpoint()) == 10.0


def test_cli_parses_the_reward_flags():
    from train.flags import parse_overrides

    pairs = [("--tank.reward", "hrl"), ("--tank.hrl_n", "2"), ("--tank.hrl_setpoint", "e0")]
    _, _, tank, _ = parse_overrides(pairs, "reacher2d")
    assert tank == {"reward": "hrl", "hrl_n": 2.0, "hrl_setpoint": "e0"}

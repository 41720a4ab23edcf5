"""Homeostatic drive, feeding functions, teacher-critic potentials and torque scaling."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import nebjax
from nebjax import (
    LinearFeeding,
    SaturatingFeeding,
    TankConfig,
    critic_potential,
    drive,
    homeostatic_reward,
    progress,
    stack_configs,
    tank_init,
    tank_step,
)
from nebjax import rewards as rewards_module

E_MAX = 10.0

# ---------------------------------------------------------------------------------------
# Homeostatic drive (Eq. 7.1) and reward (Eq. 7.2)
# ---------------------------------------------------------------------------------------

# H = (3, 1), H* = (1, 2): gaps (2, 1).
VECTOR_CASES = {(1, 1): 3.0, (2, 1): 5.0, (1, 2): math.sqrt(3.0), (2, 2): math.sqrt(5.0)}
# h = 7, h* = 10: gap 3, D = 3^(n/m).
SCALAR_CASES = {(1, 1): 3.0, (2, 1): 9.0, (1, 2): math.sqrt(3.0), (2, 2): 3.0}


@pytest.mark.parametrize("n, m", sorted(VECTOR_CASES))
def test_drive_hand_computed_vector(n, m):
    h, h_star = jnp.array([3.0, 1.0]), jnp.array([1.0, 2.0])
    for fn in (drive, jax.jit(drive)):
        d = fn(h, h_star, n, m)
        assert d.shape == ()
        np.testing.assert_allclose(d, VECTOR_CASES[n, m], rtol=1e-6)


@pytest.mark.parametrize("n, m", sorted(SCALAR_CASES))
def test_drive_scalar_state_gives_a_scalar(n, m):
    """One internal variable per env: a 0-d level gives a 0-d drive (Eq. 7.1 with N = 1)."""
    for fn in (drive, jax.jit(drive)):
        d = fn(jnp.float32(7.0), E_MAX, n, m)
        assert d.shape == ()
        np.testing.assert_allclose(d, SCALAR_CASES[n, m], rtol=1e-6)
    assert drive(7.0, E_MAX, n, m).shape == ()  # Python floats too


@pytest.mark.parametrize("n, m", [(1, 1), (2, 1), (1, 2), (2, 2)])
def test_drive_vmapped_batch_of_scalars_is_per_env(n, m):
    """Three envs, one scalar level each: one drive per env, not one summed number."""
    energy = jnp.array([7.0, 10.0, 4.0])
    want = np.abs(E_MAX - np.asarray(energy)) ** (n / m)
    per_env = jax.jit(jax.vmap(lambda e: drive(e, E_MAX, n, m)))(energy)
    assert per_env.shape == (3,)
    np.testing.assert_allclose(per_env, want, rtol=1e-6)
    # axis=() says the same without vmap: every element is its own one-variable state.
    np.testing.assert_allclose(drive(energy, E_MAX, n, m, axis=()), want, rtol=1e-6)
    # By the convention a 1-D array is ONE state with three variables.
    one = drive(energy, E_MAX, n, m)
    assert one.shape == ()
    np.testing.assert_allclose(one, np.sum(np.abs(E_MAX - np.asarray(energy)) ** n) ** (1 / m))


def test_drive_batch_of_vectors_reduces_the_last_axis_only():
    h = jnp.array([[3.0, 1.0], [1.0, 2.0], [0.0, 0.0]])
    h_star = jnp.array([1.0, 2.0])  # broadcast over the batch
    np.testing.assert_allclose(drive(h, h_star, 2, 1), [5.0, 0.0, 5.0], rtol=1e-6)
    np.testing.assert_allclose(jax.vmap(lambda x: drive(x, h_star, 2, 1))(h), [5.0, 0.0, 5.0])
    np.testing.assert_allclose(drive(h.T, h_star[:, None], 2, 1, axis=0), [5.0, 0.0, 5.0])
    np.testing.assert_allclose(drive(h, 0.0, 1, 1, axis=None), 7.0)


@pytest.mark.parametrize("n, m", [(1, 1), (2, 1), (1, 2), (2, 2)])
def test_homeostatic_reward_hand_computed(n, m):
    """R = D(H_t) - D(H_{t+1}): from 7 to 8 J below Emax = 10, gaps 3 then 2."""
    want = 3.0 ** (n / m) - 2.0 ** (n / m)
    r = jax.jit(homeostatic_reward, static_argnums=(3, 4))(7.0, 8.0, E_MAX, n, m)
    assert r.shape == ()
    np.testing.assert_allclose(r, want, rtol=1e-6)
    h0, h1, h_star = jnp.array([3.0, 1.0]), jnp.array([2.0, 2.0]), jnp.array([1.0, 2.0])
    want_vec = VECTOR_CASES[n, m] - 1.0  # gaps (1, 0): D = 1
    np.testing.assert_allclose(homeostatic_reward(h0, h1, h_star, n, m), want_vec, rtol=1e-6)


def test_homeostatic_reward_of_the_tank_is_the_energy_change():
    """H = E, H* = Emax, n = m = 1: R = E_{t+1} - E_t (Sec. 7.2), per env under jit+vmap."""
    reward = jax.jit(jax.vmap(lambda e0, e1: homeostatic_reward(e0, e1, E_MAX)))
    # Multiples of 1/8 in [0, Emax]: every subtraction is exact, so equality is exact.
    grid = np.arange(0, 81, dtype=np.float32) / 8
    e0, e1 = np.meshgrid(grid, grid)
    e0, e1 = e0.ravel(), e1.ravel()
    r = np.asarray(reward(e0, e1))
    assert r.shape == e0.shape
    np.testing.assert_array_equal(r, e1 - e0)
    # Levels of real tank updates: equal up to the rounding of Emax - E.
    config = TankConfig(e0=7.0, e_max=E_MAX, feeding_coefficient=15.0)
    rng = np.random.default_rng(0)
    batch = 64
    state = jax.vmap(lambda _: tank_init(config, 2))(jnp.arange(batch))
    step = jax.jit(jax.vmap(lambda s, t, q, v: tank_step(config, s, t, q, q + 0.1, v, 0.0)))
    for _ in range(10):
        tau = rng.uniform(-1, 1, (batch, 2)).astype(np.float32)
        q = rng.uniform(-1, 1, (batch, 2)).astype(np.float32)
        v = rng.uniform(0, 0.2, batch).astype(np.float32)
        new = step(state, tau, q, v)
        r = np.asarray(reward(state.energy, new.energy))
        assert np.all(np.asarray(new.energy) <= E_MAX)
        np.testing.assert_allclose(r, new.energy - state.energy, rtol=0, atol=4e-6 * E_MAX)
        state = new


@pytest.mark.parametrize("n, m", [(0.0, 1.0), (1.0, 0.0), (-1.0, 1.0)])
def test_drive_rejects_non_positive_exponents(n, m):
    with pytest.raises(ValueError, match="must be > 0"):
        drive(7.0, E_MAX, n, m)


def test_package_exports():
    assert nebjax.drive is rewards_module.drive
    assert nebjax.homeostatic_reward is rewards_module.homeostatic_reward
    for name in nebjax.__all__:
        assert hasattr(nebjax, name), name
    np.testing.assert_allclose(nebjax.homeostatic_reward(7.0, 8.5, E_MAX), 1.5)


# ---------------------------------------------------------------------------------------
# torque_scale (Experiment 3's units)
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("scale", [0.01, 0.5, 3.0])
def test_torque_scale_equals_scaling_the_torque_in_both_branches(scale):
    m = np.float32(0.5)
    tau = np.array([60.0, -45.0, 30.0, 0.0], np.float32)  # e.g. gear 120 x ctrl 0.5
    q0 = np.zeros(4, np.float32)
    q1 = np.array([0.1, 0.2, 0.0, 0.3], np.float32)  # motoring, braking, no motion, no torque
    base = dict(e0=4e4, e_max=1e5, feeding_coefficient=2.0, braking_coefficient=m)
    scaled = TankConfig(**base, torque_scale=scale)
    plain = TankConfig(**base)
    step = jax.jit(tank_step)
    a = step(scaled, tank_init(scaled, 4), tau, q0, q1, 1.0, 0.5)
    b = step(plain, tank_init(plain, 4), np.float32(scale) * tau, q0, q1, 1.0, 0.5)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(x, y)
    st = np.float32(scale) * tau
    want = [st[0] * q1[0], m * st[1] ** 2, m * st[2] ** 2, 0.0]
    np.testing.assert_allclose(a.energy_out, want, rtol=1e-6)
    assert float(a.energy_out[0]) > 0  # the motoring branch, not m tau^2
    np.testing.assert_allclose(float(a.energy), 4e4 - sum(want) + 1.0, rtol=1e-6)


def test_torque_scale_thesis_experiment_3_numbers():
    """tau' = gear ctrl / 100 with m = 1 on tau': 60 N m -> 0.6, so 0.06 J or 0.36 J."""
    config = TankConfig(e0=40.0, e_max=math.inf, torque_scale=0.01, level_reference="e0")
    tau = jnp.array([60.0, 60.0])
    out = jax.jit(tank_step)(
        config, tank_init(config, 2), tau, jnp.zeros(2), jnp.array([0.1, -0.1]), 0.0, 0.0
    )
    np.testing.assert_allclose(out.energy_out, [0.06, 0.36], rtol=1e-5)


def test_torque_scale_is_a_sweepable_leaf():
    scales = [0.01, 0.1, 1.0]
    configs = stack_configs([TankConfig(torque_scale=s) for s in scales])
    out = jax.jit(
        jax.vmap(
            lambda c: tank_step(
                c, tank_init(TankConfig(), 1), jnp.ones(1), jnp.zeros(1), jnp.zeros(1), 0.0, 0.0
            ).energy_out[0]
        )
    )(configs)
    np.testing.assert_allclose(out, np.square(scales), rtol=1e-6)  # braking, m = 1


# ---------------------------------------------------------------------------------------
# SaturatingFeeding
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("limit", [0.7, 1.0, 25.0])
def test_saturating_feeding_shape_of_f(limit):
    f = jax.jit(SaturatingFeeding(limit))
    assert float(f(0.0)) == 0.0
    x = np.linspace(-30 * limit, 30 * limit, 200_001, dtype=np.float32)
    y = np.asarray(f(x))
    np.testing.assert_array_equal(np.asarray(f(-x)), -y)  # odd
    assert np.all(np.sign(y) == np.sign(x))  # ISP: no energy for non-positive progress
    assert np.all(np.abs(y) <= np.float32(limit))
    # Strictly below the limit wherever float32 tanh has not yet rounded to 1.
    inner = np.abs(x) <= 5 * limit
    assert np.all(np.abs(y[inner]) < np.float32(limit))
    # Monotone: strictly on the near-linear part, to a few ulps elsewhere.
    assert np.all(np.diff(y[np.abs(x) <= 2 * limit]) > 0)
    assert np.all(np.diff(y) >= -4 * np.finfo(np.float32).eps * limit)
    assert float(jax.grad(SaturatingFeeding(limit))(0.0)) == pytest.approx(1.0, abs=1e-6)
    np.testing.assert_allclose(f(1e-3 * limit), 1e-3 * limit, rtol=1e-6)  # linear near 0


def test_saturating_feeding_numbers():
    np.testing.assert_allclose(SaturatingFeeding(0.7)(0.7), 0.7 * math.tanh(1.0), rtol=1e-6)
    np.testing.assert_allclose(SaturatingFeeding(1.0)(-2.0), -0.9640275800758169, rtol=1e-6)
    np.testing.assert_allclose(SaturatingFeeding(2.0)(1.0), 2 * math.tanh(0.5), rtol=1e-6)
    assert float(SaturatingFeeding(2.0)(100.0)) == 2.0
    # Through the tank: K P = 3 with limit 2 gives 2 tanh(1.5) J.
    config = TankConfig(e0=1.0, e_max=10.0, feeding_coefficient=3.0, feeding=SaturatingFeeding(2))
    out = tank_step(config, tank_init(config, 1), jnp.zeros(1), jnp.zeros(1), jnp.zeros(1), 1, 0)
    np.testing.assert_allclose(out.energy_in, 2 * math.tanh(1.5), rtol=1e-6)


@pytest.mark.parametrize(
    "bad", [0.0, -1.0, math.nan, math.inf, -math.inf, "1", None, np.ones(2), 1j]
)
def test_saturating_feeding_rejects_a_bad_limit(bad):
    with pytest.raises(ValueError, match="SaturatingFeeding.limit"):
        SaturatingFeeding(bad)


def test_saturating_feeding_limit_is_stored_as_a_float():
    """A NumPy or JAX scalar limit must still give a hashable, static feeding function."""
    for limit in (np.float32(2.0), jnp.float32(2.0), 2):
        f = SaturatingFeeding(limit)
        assert type(f.limit) is float and f.limit == 2.0
        assert f == SaturatingFeeding(2.0) and hash(f) == hash(SaturatingFeeding(2.0))
        TankConfig(feeding=f)


# ---------------------------------------------------------------------------------------
# Teacher-critic potential (Sec. 7.4)
# ---------------------------------------------------------------------------------------


def _teacher_value(state):
    """A stand-in critic: higher value closer to the origin."""
    return -jnp.sum(jnp.square(state), axis=-1)


def test_critic_potential_is_minus_value_and_progress_is_value_gain():
    potential = critic_potential(_teacher_value)
    rng = np.random.default_rng(1)
    s0 = rng.normal(size=(32, 3)).astype(np.float32)
    s1 = rng.normal(size=(32, 3)).astype(np.float32)
    pot = jax.jit(jax.vmap(potential))
    np.testing.assert_array_equal(pot(s0), -jax.jit(jax.vmap(_teacher_value))(s0))
    gain = jax.jit(jax.vmap(lambda a, b: progress(potential(a), potential(b))))(s0, s1)
    np.testing.assert_allclose(gain, _teacher_value(s1) - _teacher_value(s0), rtol=1e-6)
    # The teacher judging the new state better means positive progress, so energy in.
    better = np.asarray(_teacher_value(s1) > _teacher_value(s0))
    assert np.all(np.asarray(gain)[better] > 0) and np.all(np.asarray(gain)[~better] <= 0)


@pytest.mark.parametrize("feeding", [LinearFeeding(), SaturatingFeeding(50.0)])
def test_critic_fed_tank_never_exceeds_emax(feeding):
    """A black-box teacher with huge (even infinite) value jumps cannot overfill the tank."""
    config = TankConfig(e0=5.0, e_max=E_MAX, feeding_coefficient=1e3, feeding=feeding)
    potential = critic_potential(lambda s: s[0])  # the teacher's value is the first entry
    jumps = np.array([1e30, 3e38, np.inf, 1.0, 1e-3, 0.0, -1e30, -np.inf, np.nan], np.float32)
    levels = np.array([1e-3, 5.0, 9.999, 10.0], np.float32)
    jump, level = (x.ravel() for x in np.meshgrid(jumps, levels))

    def one(j, e):
        state = tank_init(config, 2).replace(energy=e)
        s0 = jnp.zeros(2)
        s1 = jnp.array([j, 0.0])
        return tank_step(
            config, state, jnp.zeros(2), jnp.zeros(2), jnp.zeros(2), *map(potential, (s0, s1))
        )

    out = jax.jit(jax.vmap(one))(jump, level)
    energy = np.asarray(out.energy)
    assert np.all(np.isfinite(energy)) and np.all(energy <= np.float32(E_MAX))
    assert np.all(np.asarray(out.energy_in) >= 0)
    # Non-positive or NaN gains bring nothing (ISP); a huge gain fills the tank, no further.
    assert np.all(np.asarray(out.energy_in)[~(jump > 0)] == 0)
    big = jump >= 1e30
    np.testing.assert_array_equal(energy[big], np.float32(E_MAX))
    # Repeated huge jumps keep it pinned at Emax.
    state = tank_init(config, 2)
    step = jax.jit(
        lambda s, v0, v1: tank_step(config, s, jnp.zeros(2), jnp.zeros(2), jnp.zeros(2), v0, v1)
    )
    for k in range(5):
        state = step(
            state,
            potential(jnp.array([1e30 * k, 0.0])),
            potential(jnp.array([1e30 * (k + 1), 0.0])),
        )
        assert float(state.energy) <= E_MAX and float(state.max_energy) <= E_MAX

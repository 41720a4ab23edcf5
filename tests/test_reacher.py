"""The Experiment 1 reacher, the NEB wrapper on it, and the registry."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from brax.envs.wrappers.training import EpisodeWrapper, VmapWrapper

import envs
from envs.reacher2d import OBSERVATION_NAMES, Reacher2D
from nebjax.wrapper import AutoResetWrapper, NEBWrapper

# MJX (float32) against MuJoCo C (float64), 50 control steps of random torques: the joint
# trajectories agree to this many radians (float64 MJX agrees to 1e-15).
PARITY_QPOS_ATOL = 1e-4
PARITY_STEPS = 50


def test_parity_with_mujoco_c():
    env = Reacher2D()
    m = env.mj_model
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    d.qpos[:] = rng.uniform(-0.1, 0.1, 2)
    d.qvel[:] = rng.uniform(-0.005, 0.005, 2)
    mujoco.mj_forward(m, d)
    data = env.pipeline_init(jnp.asarray(d.qpos, jnp.float32), jnp.asarray(d.qvel, jnp.float32))
    step = jax.jit(env.pipeline_step)
    moved = 0.0
    for _ in range(PARITY_STEPS):
        u = rng.uniform(-1, 1, 2)
        d.ctrl[:] = u
        for _ in range(env.n_substeps):
            mujoco.mj_step(m, d)
        data = step(data, jnp.asarray(u, jnp.float32))
        np.testing.assert_allclose(np.asarray(data.qpos), d.qpos, atol=PARITY_QPOS_ATOL)
        np.testing.assert_allclose(np.asarray(data.actuator_force), d.actuator_force, atol=1e-6)
        moved = max(moved, float(np.abs(d.qpos).max()))
    assert moved > 0.2  # the arm really moved: the comparison is not of two resting arms


def test_model_matches_the_facts():
    m = Reacher2D().mj_model
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert m.opt.timestep == pytest.approx(0.05)
    np.testing.assert_allclose(m.dof_frictionloss, [0.5, 0.5])
    np.testing.assert_allclose(m.dof_damping, [0.1, 0.1])
    np.testing.assert_allclose(m.dof_armature, [0.01, 0.01])
    np.testing.assert_allclose(m.actuator_gear[:, 0], [1, 1])
    np.testing.assert_allclose(m.actuator_ctrlrange, [[-1, 1], [-1, 1]])
    assert not m.jnt_limited[0] and m.jnt_limited[1]
    np.testing.assert_allclose(m.jnt_range[1], [-3, 3])
    # Capsule of radius 0.1, length 0.75 at density 10: pi r^2 (L + 4/3 r) * 10.
    link = math.pi * 0.01 * (0.75 + 4 / 3 * 0.1) * 10
    np.testing.assert_allclose(m.body_mass[1], link + 4 / 3 * math.pi * 0.001 * 10 * 0, rtol=1e-6)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(d.geom_xpos[m.geom("fingertip").id], [1.6, 0, 0.2], atol=1e-9)
    assert Reacher2D().dt == pytest.approx(0.1)


def _rollout(env, n_envs, n_steps, key, actions=None):
    """Jitted scan of random (or given) actions; returns per-step states' pytrees."""

    def run(key):
        keys = jax.random.split(key, n_envs + 1)
        state = jax.vmap(env.reset)(keys[1:])

        def body(carry, k):
            state, t = carry
            if actions is None:
                a = jax.random.uniform(k, (n_envs, env.action_size), minval=-1, maxval=1)
            else:
                a = actions[t]
            nstate = jax.vmap(env.step)(state, a)
            rec = dict(
                action=a,
                force=nstate.pipeline_state.actuator_force,
                ctrl=nstate.pipeline_state.ctrl,
                q_prev=state.pipeline_state.qpos,
                q_next=nstate.pipeline_state.qpos,
                tank=nstate.info["tank"],
                obs=nstate.obs,
                reward=nstate.reward,
                done=nstate.done,
            )
            return (nstate, t + 1), rec

        return jax.lax.scan(body, (state, 0), jax.random.split(keys[0], n_steps))[1]

    return jax.jit(run)(key)


def test_energy_bookkeeping_matches_an_independent_recomputation():
    env = envs.make("reacher2d", mode="inference", on_depletion="continue")
    rec = jax.device_get(_rollout(env, 8, 60, jax.random.PRNGKey(3)))
    tau, dq = rec["force"], rec["q_next"] - rec["q_prev"]
    work = tau * dq
    expected = np.where(work > 0, work, 1.0 * tau**2)
    np.testing.assert_allclose(rec["tank"].energy_out, expected, rtol=1e-5, atol=1e-7)
    motoring = work > 0
    assert motoring.mean() > 0.1 and (~motoring).mean() > 0.1  # both branches exercised
    # Level bookkeeping: E_{t+1} = E_t - sum E_out + E_in, from E_0 = 7.
    levels = np.concatenate([np.full((1, 8), 7.0), rec["tank"].energy], 0)
    drained = levels[:-1] - rec["tank"].energy_out.sum(-1)
    np.testing.assert_allclose(levels[1:], drained + rec["tank"].energy_in, atol=1e-5)


def test_tank_never_exceeds_emax_under_random_actions():
    for k, steps in ((15.0, 80), (1000.0, 80)):
        env = AutoResetWrapper(EpisodeWrapper(envs.make("reacher2d", tank={"k": k}), 40, 1))
        rec = jax.device_get(_rollout(env, 64, steps, jax.random.PRNGKey(int(k))))
        assert np.all(rec["tank"].energy <= 10.0)
        assert np.all(rec["tank"].max_energy <= 10.0)
        if k == 1000.0:
            assert np.mean(rec["tank"].energy == 10.0) > 0.05  # the limit is really hit


@pytest.mark.slow
def test_tank_never_exceeds_emax_1e4_steps_64_envs():
    env = AutoResetWrapper(EpisodeWrapper(envs.make("reacher2d", tank={"k": 1000.0}), 200, 1))
    rec = jax.device_get(_rollout(env, 64, 10_000, jax.random.PRNGKey(0)))
    assert np.all(rec["tank"].energy <= 10.0)


def test_actions_exactly_zero_after_decoupling():
    env = envs.make(
        "reacher2d", mode="inference", on_depletion="continue", tank={"e0": 0.5, "k": 0.0}
    )
    actions = jnp.ones((30, 4, 2))
    rec = jax.device_get(_rollout(env, 4, 30, jax.random.PRNGKey(0), actions=actions))
    depleted = rec["tank"].depleted
    assert depleted[-1].all()
    first = depleted.argmax(0)
    for i in range(4):
        after = slice(first[i] + 1, None)
        assert np.all(rec["ctrl"][after, i] == 0) and np.all(rec["force"][after, i] == 0)
        assert np.all(rec["ctrl"][: first[i] + 1, i] == 1)
        assert not np.any(rec["done"][:, i])  # "continue": the episode goes on
        # The tank stays empty: no energy comes in while decoupled.
        assert np.all(rec["tank"].energy_in[after, i] == 0)


def test_learning_mode_terminates_with_penalty_and_inference_stops():
    for mode in ("learning", "inference"):
        env = envs.make("reacher2d", mode=mode, tank={"e0": 0.5, "k": 0.0})
        rec = jax.device_get(
            _rollout(env, 2, 10, jax.random.PRNGKey(0), actions=jnp.ones((10, 2, 2)))
        )
        t = rec["tank"].depleted.argmax(0)
        for i in range(2):
            assert rec["done"][t[i], i] == 1 and not rec["done"][: t[i], i].any()
            if mode == "learning":
                assert rec["reward"][t[i], i] < -500


def test_observation_layout_names_each_slot():
    env = envs.make("reacher2d")
    state = jax.jit(env.step)(env.reset(jax.random.PRNGKey(1)), jnp.array([0.7, -0.9]))
    obs, data, tank = np.asarray(state.obs), state.pipeline_state, state.info["tank"]
    q, qd = np.asarray(data.qpos), np.asarray(data.qvel)
    ee = np.asarray(data.geom_xpos[env.unwrapped.mj_model.geom("fingertip").id, :2])
    expected = {
        "cos_q1": np.cos(q[0]),
        "cos_q2": np.cos(q[1]),
        "sin_q1": np.sin(q[0]),
        "sin_q2": np.sin(q[1]),
        "qd1": qd[0],
        "qd2": qd[1],
        "x_target": state.info["target"][0],
        "y_target": state.info["target"][1],
        "x_ee": ee[0],
        "y_ee": ee[1],
        "E": tank.energy,
        "E_out_1": tank.energy_out[0],
        "E_out_2": tank.energy_out[1],
        "E_in": tank.energy_in,
    }
    assert list(expected)[:10] == list(OBSERVATION_NAMES)
    assert obs.shape == (14,) and env.observation_size == 14
    for i, (name, value) in enumerate(expected.items()):
        assert obs[i] == pytest.approx(float(value), abs=1e-6), name
    assert float(tank.energy_out[0]) > 0 and float(tank.energy_out[1]) > 0


def test_target_moves_on_a_circle_with_the_drawn_omega():
    env = envs.make("reacher2d")
    s0 = env.reset(jax.random.PRNGKey(5))
    step = jax.jit(env.step)
    s = s0
    for _ in range(10):
        s = step(s, jnp.zeros(2))
    r0, r1 = np.linalg.norm(s0.info["target"]), np.linalg.norm(s.info["target"])
    assert r0 == pytest.approx(r1, rel=1e-5) and r0 <= 1.5
    a0 = np.arctan2(s0.info["target"][1], s0.info["target"][0])
    a1 = np.arctan2(s.info["target"][1], s.info["target"][0])
    dphi = (a1 - a0 + np.pi) % (2 * np.pi) - np.pi
    assert dphi == pytest.approx(float(s0.info["target_omega"]) * 1.0, abs=1e-4)
    omegas = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), 512)).info["target_omega"]
    assert -1 <= float(omegas.min()) < -0.9 and 0.9 < float(omegas.max()) <= 1


def test_jit_vmap_consistency_and_one_compile():
    env = envs.make("reacher2d")
    traces = {"reset": 0, "step": 0}

    def reset(k):
        traces["reset"] += 1
        return env.reset(k)

    def step(s, a):
        traces["step"] += 1
        return env.step(s, a)

    keys = jax.random.split(jax.random.PRNGKey(0), 4)
    vreset, vstep = jax.jit(jax.vmap(reset)), jax.jit(jax.vmap(step))
    batch = vreset(keys)
    actions = jax.random.uniform(jax.random.PRNGKey(1), (4, 2), minval=-1, maxval=1)
    nbatch = vstep(batch, actions)
    for _ in range(3):
        nbatch = vstep(nbatch, actions)
    assert traces == {"reset": 1, "step": 1}
    for i in (0, 3):
        single = env.reset(keys[i])
        np.testing.assert_allclose(batch.obs[i], single.obs, rtol=1e-6, atol=1e-6)
        one = env.step(single, actions[i])
        np.testing.assert_allclose(vstep(batch, actions).obs[i], one.obs, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(
            vstep(batch, actions).info["tank"].energy[i], one.info["tank"].energy, rtol=1e-5
        )


def test_truncation_is_not_reported_as_depletion():
    base = envs.make("reacher2d")
    env = AutoResetWrapper(VmapWrapper(EpisodeWrapper(base, 5, 1)))
    state = jax.jit(env.reset)(jax.random.split(jax.random.PRNGKey(0), 3))
    step = jax.jit(env.step)
    for _ in range(5):
        state = step(state, jnp.zeros((3, 2)))
    assert np.all(state.done == 1) and np.all(state.info["truncation"] == 1)
    assert np.all(state.metrics["tank/depleted"] == 0)
    # After the auto-reset the tank is full again and the step counter restarts.
    np.testing.assert_allclose(state.info["tank"].energy, 7.0)
    assert np.all(state.info["steps"] == 0)
    assert not np.allclose(state.info["terminal_obs"], state.obs)
    # A depletion before the limit is a termination, not a truncation.
    drained = AutoResetWrapper(
        VmapWrapper(EpisodeWrapper(envs.make("reacher2d", tank={"e0": 0.3, "k": 0.0}), 50, 1))
    )
    s = jax.jit(drained.reset)(jax.random.split(jax.random.PRNGKey(0), 3))
    dstep, seen = jax.jit(drained.step), np.zeros(3, bool)
    for _ in range(20):
        s = dstep(s, jnp.ones((3, 2)))
        done = np.asarray(s.done) == 1
        new = done & ~seen
        assert np.all(np.asarray(s.info["truncation"])[new] == 0)
        assert np.all(np.asarray(s.metrics["tank/depleted"])[new] == 1)
        seen |= done
    assert seen.all()


def test_auto_reset_draws_a_new_episode():
    env = AutoResetWrapper(VmapWrapper(EpisodeWrapper(envs.make("reacher2d"), 2, 1)))
    s = jax.jit(env.reset)(jax.random.split(jax.random.PRNGKey(0), 2))
    omega0 = np.asarray(s.info["target_omega"])
    step = jax.jit(env.step)
    s = step(step(s, jnp.zeros((2, 2))), jnp.zeros((2, 2)))
    assert not np.allclose(omega0, s.info["target_omega"])


def test_unbounded_and_pure_depletion_tanks_run():
    for tank in ({"emax": math.inf, "level_reward_weight": 0.0}, {"k": 0.0}):
        env = envs.make("reacher2d", tank=tank)
        rec = jax.device_get(_rollout(env, 4, 20, jax.random.PRNGKey(0)))
        assert np.all(np.isfinite(rec["tank"].energy)) and np.all(np.isfinite(rec["reward"]))
        if tank.get("k") == 0.0:
            assert np.all(rec["tank"].energy_in == 0)


def test_obstacle_drains_the_tank_without_energy_in():
    env = envs.make(
        "reacher2d",
        num_obstacles=1,
        mode="inference",
        on_depletion="continue",
        tank={"k": 15.0, "e0": 9.0},
    )
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))  # eager MJX reset is slower
    data = state.pipeline_state
    # A box just ahead of link 1 in its direction of rotation; target behind the arm.
    state = state.replace(
        pipeline_state=data.replace(mocap_pos=jnp.array([[0.5, 0.25, 0.2]])),
        info={
            **state.info,
            # float32 as the step returns them: weakly typed inputs would retrace it once.
            "target_radius": jnp.float32(1.0),
            "target_omega": jnp.float32(0.0),
            "target_phase": jnp.float32(math.pi / 2),
        },
    )
    step = jax.jit(env.step)
    levels, q1 = [], []
    for _ in range(30):
        state = step(state, jnp.array([1.0, 0.0]))
        levels.append(float(state.info["tank"].energy))
        q1.append(float(state.pipeline_state.qpos[0]))
    assert max(q1) < 0.35  # blocked by the box (free, it would pass pi/2)
    assert levels[-1] < 9.0 - 10 * 0.5  # braking cost drains it
    free = envs.make("reacher2d", mode="inference", on_depletion="continue")
    s, free_step = jax.jit(free.reset)(jax.random.PRNGKey(0)), jax.jit(free.step)
    for _ in range(30):
        s = free_step(s, jnp.array([1.0, 0.0]))
    assert float(s.pipeline_state.qpos[0]) > 1.0


def test_1024_envs_200_steps_under_one_jit():
    env = envs.make("reacher2d")
    rec = _rollout(env, 1024, 200, jax.random.PRNGKey(0))
    energy = np.asarray(rec["tank"].energy)
    assert energy.shape == (200, 1024) and np.all(energy <= 10.0)


def test_registry_errors_list_what_exists():
    assert "reacher2d" in envs.names()
    with pytest.raises(ValueError, match="reacher2d"):
        envs.make("reacher3d")
    with pytest.raises(ValueError, match="num_obstacles"):
        envs.make("reacher2d", num_obstacle=2)
    with pytest.raises(ValueError, match="feeding_coefficient"):
        envs.make("reacher2d", tank={"kk": 1.0})
    with pytest.raises(ValueError, match="e0"):
        envs.make("reacher2d", tank={"e0": 20.0})
    with pytest.raises(ValueError, match="omega_max"):
        envs.make("reacher2d", omega_max=-1.0)
    bare = envs.make("reacher2d", neb=False)
    assert bare.observation_size == 10 and not isinstance(bare, NEBWrapper)

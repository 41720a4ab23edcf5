"""The Experiment 1 reacher, the NEB wrapper on it, and the registry."""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from brax.envs.wrappers.training import EpisodeWrapper, VmapWrapper
from shared_programs import jit_tank_traced

import envs
from envs.reacher2d import OBSERVATION_NAMES, Reacher2D
from nebjax.wrapper import AutoResetWrapper, NEBWrapper

# MJX (float32) against MuJoCo C (float64) with the same solver options (the MJCF's own,
# physics="mjcf"), 50 control steps of random torques: the joint trajectories agree to this
# many radians (float64 MJX agrees to 1e-5 at the model's solver tolerance of 1e-6, and to
# 1e-15 at MuJoCo's default of 1e-8). The default preset's budget against MuJoCo's default
# solver settings is tests/test_physics.py's.
PARITY_QPOS_ATOL = 1e-4
PARITY_STEPS = 50


def test_parity_with_mujoco_c():
    env = Reacher2D(physics="mjcf")
    m = env.mj_model
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    d.qpos[:] = rng.uniform(-0.1, 0.1, 2)
    d.qvel[:] = rng.uniform(-0.005, 0.005, 2)
    mujoco.mj_forward(m, d)
    init = jax.jit(env.pipeline_init)  # MJX op by op compiles hundreds of small programs
    data = init(jnp.asarray(d.qpos, jnp.float32), jnp.asarray(d.qvel, jnp.float32))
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
    # Capsule of radius 0.1, length 0.75 at density 10: pi r^2 (L + 4/3 r) * 10; sphere of
    # radius 0.1 at density 10: 4/3 pi r^3 * 10.
    link = math.pi * 0.1**2 * (0.75 + 4 / 3 * 0.1) * 10
    sphere = 4 / 3 * math.pi * 0.1**3 * 10
    for name in ("link1", "link2"):
        assert m.geom_bodyid[m.geom(name).id] == m.body(name).id
        np.testing.assert_allclose(m.body_mass[m.body(name).id], link, rtol=1e-6)
    # The fingertip sphere is the only geom of its own body, welded to link2 (no joint); that
    # body carries exactly the sphere's mass, so link2 plus its tip weighs link + sphere.
    tip = m.geom_bodyid[m.geom("fingertip").id]
    assert tip == m.body("fingertip").id and m.body_parentid[tip] == m.body("link2").id
    assert m.body_jntnum[tip] == 0 and np.sum(m.geom_bodyid == tip) == 1
    np.testing.assert_allclose(m.body_mass[tip], sphere, rtol=1e-6)
    np.testing.assert_allclose(m.body_subtreemass[m.body("link2").id], link + sphere, rtol=1e-6)
    np.testing.assert_allclose(m.body_subtreemass[0], 2 * link + sphere, rtol=1e-6)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(d.geom_xpos[m.geom("fingertip").id], [1.6, 0, 0.2], atol=1e-9)
    assert Reacher2D().dt == pytest.approx(0.1)


def _rollout(env, n_envs, n_steps, key, actions=None):
    """Reset ``n_envs`` envs and step them through ``actions`` (``(n_steps, n_envs, A)``;
    uniform random in [-1, 1] when ``None``) in one jitted scan; per-step records.

    The tank's numbers are traced (``shared_programs``): rollouts that differ only in them
    share one compiled program."""
    reset_key, action_key = jax.random.split(key)
    if actions is None:
        actions = jax.random.uniform(
            action_key, (n_steps, n_envs, env.action_size), minval=-1, maxval=1
        )
    assert actions.shape == (n_steps, n_envs, env.action_size), actions.shape

    def run(env, keys, actions):
        state = jax.vmap(env.reset)(keys)

        def body(state, a):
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
            return nstate, rec

        return jax.lax.scan(body, state, actions)[1]

    return jit_tank_traced(run, env)(jax.random.split(reset_key, n_envs), actions)


def _retarget(env, state, radius, phase, omega=0.0):
    """``state`` with the target on a new circle, ``info["target"]`` and the tank's stored
    potential ``V(S_t)`` recomputed to match (a stale ``V(S_t)`` would feed the first step
    with the jump between the old and the new target). The observation keeps the old target
    until the next step; the fixed-action rollouts below do not read it."""
    radius, phase, omega = (jnp.float32(x) for x in (radius, phase, omega))
    info = {**state.info, "target_radius": radius, "target_phase": phase, "target_omega": omega}
    angle = phase + omega * info["time"]
    info["target"] = radius * jnp.stack([jnp.cos(angle), jnp.sin(angle)])
    state = state.replace(info=info)
    return state.replace(info={**info, "tank_potential": env.potential(state)})


def _scan(env, state, actions, batched=False):
    """Jitted rollout of the given actions from ``state`` (tank numbers traced); per-step
    records, on the host."""
    return jax.device_get(_scan_program(env, batched)(state, actions))


@functools.cache
def _scan_program(env, batched):
    """One jitted rollout per env: a test that scans the same env twice traces it once."""
    return jit_tank_traced(lambda e, s, a: _scan_body(e, s, a, batched), env)


def _vreset(env):
    """Jitted, vmapped reset, tank numbers traced: ``keys -> states``."""
    return jit_tank_traced(lambda e, keys: jax.vmap(e.reset)(keys), env)


def _fingertip(env) -> int:
    return env.unwrapped.mj_model.geom("fingertip").id


def _scan_body(env, state, actions, batched=False):
    ee = _fingertip(env)
    step = jax.vmap(env.step) if batched else env.step

    def body(s, a):
        n = step(s, a)
        tank = n.info["tank"]
        rec = dict(
            ee=n.pipeline_state.geom_xpos[..., ee, :2],
            qpos=n.pipeline_state.qpos,
            energy=tank.energy,
            energy_in=tank.energy_in,
            energy_out=tank.energy_out,
            depleted=tank.depleted,
            reward=n.reward,
            done=n.done,
        )
        return n, rec

    return jax.lax.scan(body, state, actions)[1]


def _distances(env, state, rec):
    """``D_0 .. D_T`` recomputed in float64 from the end-effector positions and the target's
    circle (radius, phase, omega in the initial state's info), shape ``(T + 1, ...)``."""
    info = jax.device_get(state.info)
    ee0 = np.asarray(state.pipeline_state.geom_xpos)[..., _fingertip(env), :2]
    ee = np.concatenate([ee0[None], rec["ee"]], 0).astype(np.float64)
    steps = np.arange(ee.shape[0]).reshape((-1,) + (1,) * (ee.ndim - 2))
    t = np.asarray(info["time"], np.float64) + env.dt * steps
    angle = np.asarray(info["target_phase"], np.float64) + np.asarray(info["target_omega"]) * t
    target = np.asarray(info["target_radius"], np.float64)[..., None] * np.stack(
        [np.cos(angle), np.sin(angle)], -1
    )
    return np.linalg.norm(ee - target, axis=-1)


def _eq_4_6(d, e_in, e_out, energy, depleted, depleted_before):
    """Eq. 4.6 with Algorithm 2's depletion step, from recorded quantities (Emax = 10)."""
    task = -0.5 * d + 20.0 * (d < 0.05)
    tank = e_in - e_out.sum(-1) - 5.0 * (1.0 - energy / 10.0)
    penalty = np.where(depleted & ~depleted_before, -500.0, 0.0)
    return np.where(depleted, task + penalty, task + tank)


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
    actions = jnp.ones((60, 8, 2))  # the shape of the bookkeeping test's rollout: one program
    rec = jax.device_get(_rollout(env, 8, 60, jax.random.PRNGKey(0), actions=actions))
    depleted = rec["tank"].depleted
    assert depleted[-1].all()
    first = depleted.argmax(0)
    for i in range(8):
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
            _rollout(env, 8, 60, jax.random.PRNGKey(0), actions=jnp.ones((60, 8, 2)))
        )
        t = rec["tank"].depleted.argmax(0)
        assert rec["tank"].depleted[-1].all()
        for i in range(8):
            assert rec["done"][t[i], i] == 1 and not rec["done"][: t[i], i].any()
            if mode == "learning":
                assert rec["reward"][t[i], i] < -500


def test_observation_layout_names_each_slot():
    env = envs.make("reacher2d")
    state = jax.jit(env.step)(jax.jit(env.reset)(jax.random.PRNGKey(1)), jnp.array([0.7, -0.9]))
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
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    s0 = reset(jax.random.PRNGKey(5))
    s = s0
    for _ in range(10):
        s = step(s, jnp.zeros(2))
    r0, r1 = np.linalg.norm(s0.info["target"]), np.linalg.norm(s.info["target"])
    assert r0 == pytest.approx(r1, rel=1e-5) and r0 <= 1.5
    a0 = np.arctan2(s0.info["target"][1], s0.info["target"][0])
    a1 = np.arctan2(s.info["target"][1], s.info["target"][0])
    dphi = (a1 - a0 + np.pi) % (2 * np.pi) - np.pi
    assert dphi == pytest.approx(float(s0.info["target_omega"]) * 1.0, abs=1e-4)
    keys = jax.random.split(jax.random.PRNGKey(0), 512)
    omegas = jax.jit(jax.vmap(env.reset))(keys).info["target_omega"]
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
    # Each vmapped env against the same env alone (jitted: MJX op by op is a compile per op).
    one_reset, one_step = jax.jit(env.reset), jax.jit(env.step)
    for i in (0, 3):
        single = one_reset(keys[i])
        np.testing.assert_allclose(batch.obs[i], single.obs, rtol=1e-6, atol=1e-6)
        one = one_step(single, actions[i])
        np.testing.assert_allclose(vstep(batch, actions).obs[i], one.obs, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(
            vstep(batch, actions).info["tank"].energy[i], one.info["tank"].energy, rtol=1e-5
        )


EPISODE = 20  # steps of the auto-reset tests' episodes (one program for all of them)


def _episodes(tank=None, n_envs=3):
    """Jitted ``(reset, step)`` of ``n_envs`` auto-reset reachers with ``EPISODE``-step
    episodes, tank numbers traced."""
    env = AutoResetWrapper(
        VmapWrapper(EpisodeWrapper(envs.make("reacher2d", tank=tank), EPISODE, 1))
    )
    reset = jit_tank_traced(lambda e, k: e.reset(jax.random.split(k, n_envs)), env)
    return reset, jit_tank_traced(lambda e, s, a: e.step(s, a), env)


def test_truncation_is_not_reported_as_depletion():
    reset, step = _episodes()
    state = reset(jax.random.PRNGKey(0))
    for _ in range(EPISODE):
        assert not np.any(state.done == 1)
        state = step(state, jnp.zeros((3, 2)))
    assert np.all(state.done == 1) and np.all(state.info["truncation"] == 1)
    assert np.all(state.metrics["tank/depleted"] == 0)
    # After the auto-reset the tank is full again and the step counter restarts.
    np.testing.assert_allclose(state.info["tank"].energy, 7.0)
    assert np.all(state.info["steps"] == 0)
    assert not np.allclose(state.info["terminal_obs"], state.obs)
    # A depletion before the limit is a termination, not a truncation.
    reset, step = _episodes(tank={"e0": 0.3, "k": 0.0})
    s, seen = reset(jax.random.PRNGKey(0)), np.zeros(3, bool)
    for _ in range(EPISODE - 1):
        s = step(s, jnp.ones((3, 2)))
        done = np.asarray(s.done) == 1
        new = done & ~seen
        assert np.all(np.asarray(s.info["truncation"])[new] == 0)
        assert np.all(np.asarray(s.metrics["tank/depleted"])[new] == 1)
        seen |= done
    assert seen.all()


def test_auto_reset_draws_a_new_episode():
    reset, step = _episodes()
    s = reset(jax.random.PRNGKey(1))
    omega0 = np.asarray(s.info["target_omega"])
    for _ in range(EPISODE - 1):
        s = step(s, jnp.zeros((3, 2)))
    np.testing.assert_array_equal(s.info["target_omega"], omega0)  # the same episode
    s = step(s, jnp.zeros((3, 2)))
    assert not np.any(np.isclose(omega0, s.info["target_omega"]))


def test_unbounded_and_pure_depletion_tanks_run():
    for tank in ({"emax": math.inf, "level_reward_weight": 0.0}, {"k": 0.0}):
        env = envs.make("reacher2d", tank=tank)
        rec = jax.device_get(_rollout(env, 8, 60, jax.random.PRNGKey(0)))
        assert np.all(np.isfinite(rec["tank"].energy)) and np.all(np.isfinite(rec["reward"]))
        if tank.get("k") == 0.0:
            assert np.all(rec["tank"].energy_in == 0)


def test_obstacle_drains_the_tank_and_energy_in_follows_eq_3_7():
    k, e0, e_max = 15.0, 9.0, 10.0
    env = envs.make(
        "reacher2d",
        num_obstacles=1,
        mode="inference",
        on_depletion="continue",
        tank={"k": k, "e0": e0},
    )
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))  # eager MJX reset is slower
    # A box just ahead of link 1 in its direction of rotation; target behind the box.
    box = np.array([[0.5, 0.25, 0.2]])
    state = state.replace(
        pipeline_state=state.pipeline_state.replace(mocap_pos=jnp.asarray(box, jnp.float32))
    )
    state = _retarget(env, state, 1.0, math.pi / 2)
    rec = _scan(env, state, jnp.tile(jnp.array([1.0, 0.0]), (30, 1)))
    q1 = rec["qpos"][:, 0]
    assert q1.max() < 0.35  # blocked by the box (free, it would pass pi/2)
    assert rec["energy"][-1] <= 0 and rec["depleted"][-1]  # braking against it drains it
    # Eq. 3.7 recomputed from the recorded distances: E_in = clip(K (D_t - D_{t+1}), 0,
    # Emax - drained), and nothing while the drained level is <= 0.
    d = _distances(env, state, rec)
    before = np.concatenate([[e0], rec["energy"][:-1]])
    drained = before - rec["energy_out"].sum(-1)
    expected = np.where(drained > 0, np.clip(k * (d[:-1] - d[1:]), 0, e_max - drained), 0.0)
    np.testing.assert_allclose(rec["energy_in"], expected, atol=2e-5)
    # Contact from MuJoCo C on the recorded poses (the reset pose first): within 1 mm of the
    # box or pressed into it (MuJoCo's contacts are soft).
    m = env.unwrapped.mj_model
    data = mujoco.MjData(m)
    data.mocap_pos[:] = box
    arm, obstacle = [m.geom(g).id for g in ("link1", "link2", "fingertip")], m.geom("obstacle0").id
    gap = []
    for q in np.concatenate([np.asarray(state.pipeline_state.qpos)[None], rec["qpos"]]):
        data.qpos[:] = q
        mujoco.mj_kinematics(m, data)
        gap.append(min(mujoco.mj_geomDistance(m, data, a, obstacle, 1.0, None) for a in arm))
    touching = np.asarray(gap) < 1e-3
    assert not touching[0] and touching[-1] and touching[touching.argmax() :].all()
    blocked = touching[:-1] & touching[1:]  # steps that start and end against the box
    assert blocked.sum() >= 25
    # Conclusion: the energy in is right by Eq. 3.7. With K = 15 it enters while D really
    # decreases: about 0.21 J as the arm closes its 8.6 mm gap to the box and 0.07 J on the
    # first blocked step, as the arm sinks 2.4 mm further into the soft contact. Afterwards
    # it is pushed back, D stops decreasing and nothing enters, while braking at full torque
    # costs 1 J a step. (An earlier version of this test moved the target without updating
    # the stored V(S_0); the jump between the old and the new target then fed a spurious
    # 1.0 J on the first step.)
    e_in, e_out = rec["energy_in"], rec["energy_out"].sum(-1)
    assert e_in[blocked].sum() < 0.02 * e_out[blocked].sum()
    assert np.all(e_in[-20:] == 0)
    assert e_in.sum() < 0.05 * e_out.sum()
    # The same push with the box out of reach (the same compiled program): the arm swings on.
    far = state.pipeline_state.replace(mocap_pos=jnp.asarray([[0.0, -3.0, 0.2]], jnp.float32))
    free = _scan(env, state.replace(pipeline_state=far), jnp.tile(jnp.array([1.0, 0.0]), (30, 1)))
    assert free["qpos"][:, 0].max() > 1.0


def _arm_obstacle_distance(m, data, qpos, mocap_pos):
    """Least MuJoCo C signed distance between an arm geom and an obstacle (< 0: overlap)."""
    data.qpos[:] = qpos
    data.mocap_pos[:] = mocap_pos
    mujoco.mj_kinematics(m, data)
    arm = [m.geom(g).id for g in ("link1", "link2", "fingertip")]
    boxes = [m.geom(f"obstacle{i}").id for i in range(len(mocap_pos))]
    return min(mujoco.mj_geomDistance(m, data, a, b, 1.0, None) for a in arm for b in boxes)


def test_obstacles_start_clear_of_the_arm():
    env = Reacher2D(num_obstacles=3)
    m, data = env.mj_model, mujoco.MjData(env.mj_model)
    n = 2048
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), n))
    qpos = np.asarray(states.pipeline_state.qpos)
    mocap = np.asarray(states.pipeline_state.mocap_pos)
    gaps = np.array([_arm_obstacle_distance(m, data, qpos[i], mocap[i]) for i in range(n)])
    # The old rule (angle in [0.35, 2 pi - 0.35]) overlapped the arm in ~2.7% of resets.
    assert gaps.min() > 0, f"{np.sum(gaps <= 0)} resets start with the arm in a box"
    # MuJoCo finds no contact either (the arm and the boxes collide with each other only).
    for i in np.argsort(gaps)[:20]:
        data.qpos[:], data.mocap_pos[:] = qpos[i], mocap[i]
        mujoco.mj_forward(m, data)
        assert data.ncon == 0
    # Boxes still come close to the arm and fill the allowed ring of radii.
    radius = np.linalg.norm(mocap[..., :2], axis=-1)
    assert gaps.min() < 0.1 and radius.min() < 0.4 and radius.max() > 1.45
    np.testing.assert_allclose(mocap[..., 2], 0.2)
    # The bound itself: boxes exactly at alpha_min(rho) (either side) miss the arm in every
    # corner of the initial-pose box |q1|, |q2| <= 0.1, and they can come closer than the old
    # 0.35 rad only where the radius allows it.
    rho = np.linspace(0.35, 1.5, 24)
    alpha = np.asarray(env.obstacle_min_angle(jnp.asarray(rho)))
    assert np.all(np.diff(alpha) < 0) and alpha[-1] < 0.37 and alpha[0] > 0.9
    for sign in (1, -1):
        xy = rho[:, None] * np.stack([np.cos(sign * alpha), np.sin(sign * alpha)], -1)
        for q in ((0.1, 0.1), (0.1, -0.1), (-0.1, 0.1), (-0.1, -0.1), (0.0, 0.0)):
            for c in xy:
                assert _arm_obstacle_distance(m, data, q, [[*c, 0.2]]) > 0
    with pytest.raises(ValueError, match="init_qpos_noise"):
        Reacher2D(num_obstacles=1, init_qpos_noise=1.5)


def test_wrapped_reward_is_eq_4_6():
    env, n, steps = envs.make("reacher2d"), 8, 40
    reset = _vreset(env)

    def check(state, rec):
        d = _distances(env, state, rec)[1:]
        depleted = rec["depleted"]
        before = np.concatenate([np.zeros((1, n), bool), depleted[:-1]])
        expected = _eq_4_6(d, rec["energy_in"], rec["energy_out"], rec["energy"], depleted, before)
        np.testing.assert_allclose(rec["reward"], expected, atol=1e-4)
        return d

    # Random torques: the tank terms, both energy branches (an env may empty its tank).
    state = reset(jax.random.split(jax.random.PRNGKey(2), n))
    actions = jax.random.uniform(jax.random.PRNGKey(3), (steps, n, 2), minval=-1, maxval=1)
    rec = _scan(env, state, actions, batched=True)
    check(state, rec)
    assert rec["energy_in"].max() > 0.05 and rec["energy_out"].max() > 0.05
    # Target on the end effector, standing still, no torque: the +20 near term every step.
    state = reset(jax.random.split(jax.random.PRNGKey(4), n))
    ee = state.pipeline_state.geom_xpos[:, _fingertip(env), :2]
    radius, phase = jnp.linalg.norm(ee, axis=-1), jnp.arctan2(ee[:, 1], ee[:, 0])
    state = jax.vmap(lambda s, r, p: _retarget(env, s, r, p))(state, radius, phase)
    rec = _scan(env, state, jnp.zeros((steps, n, 2)), batched=True)
    d = check(state, rec)
    assert np.all(d < 0.05) and not rec["depleted"].any()
    assert np.all(rec["reward"] > 18)  # 20 - 0.5 D - 5 (1 - 7/10), nothing out
    # The near term is the reacher's near_reward setting.
    other = Reacher2D(near_reward=3.0)
    one = jax.jit(other.step)(jax.tree.map(lambda x: x[0], state), jnp.zeros(2))
    assert float(one.reward) == pytest.approx(3.0 - 0.5 * d[0, 0], abs=1e-5)


def test_depletion_step_pays_the_penalty_once():
    env = envs.make("reacher2d", tank={"e0": 0.05})  # learning mode
    n = 8  # 8 envs and 40 steps, as in the Eq. 4.6 test: the same two programs
    state = _vreset(env)(jax.random.split(jax.random.PRNGKey(6), n))
    # Full positive torque turns the arm away from a target at -90 degrees: no energy in.
    state = jax.vmap(lambda s: _retarget(env, s, 1.5, -math.pi / 2))(state)
    rec = _scan(env, state, jnp.ones((40, n, 2)), batched=True)
    d = _distances(env, state, rec)[1:]
    depleted = rec["depleted"]
    before = np.concatenate([np.zeros((1, n), bool), depleted[:-1]])
    assert depleted[-1].all() and not depleted[0].all()
    expected = _eq_4_6(d, rec["energy_in"], rec["energy_out"], rec["energy"], depleted, before)
    np.testing.assert_allclose(rec["reward"], expected, atol=1e-4)
    first = depleted.argmax(0)
    for i in range(n):
        t = first[i]
        # On the emptying step: task reward - 500 (Algorithm 2), and the episode ends.
        assert rec["reward"][t, i] == pytest.approx(-0.5 * d[t, i] - 500.0, abs=1e-4)
        assert rec["done"][t, i] == 1 and not rec["done"][:t, i].any()
        # Stepped on past the end without a reset, the penalty is not paid again.
        assert np.sum(rec["reward"][:, i] < -400) == 1
        np.testing.assert_allclose(rec["reward"][t + 1 :, i], -0.5 * d[t + 1 :, i], atol=1e-5)


def test_1024_envs_50_steps_under_one_jit():
    # 50 steps: on a 2-core CPU the run, not the compile, is what grows with the steps
    # (200 steps took 65 s here); the 1e4-step property test above is the long one.
    env = envs.make("reacher2d")
    rec = _rollout(env, 1024, 50, jax.random.PRNGKey(0))
    energy = np.asarray(rec["tank"].energy)
    assert energy.shape == (50, 1024) and np.all(energy <= 10.0)
    assert np.unique(energy[0]).size > 1000  # 1024 distinct envs, not one broadcast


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
    with pytest.raises(ValueError, match="near_reward"):
        envs.make("reacher2d", near_reward=-1.0)
    # The per-step near reward is not the tank's success bonus P (TankConfig.success_bonus).
    with pytest.raises(ValueError, match="near_reward"):
        envs.make("reacher2d", success_bonus=20.0)
    bare = envs.make("reacher2d", neb=False)
    assert bare.observation_size == 10 and not isinstance(bare, NEBWrapper)

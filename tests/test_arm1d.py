"""The Experiment 2 pushing task (envs/arm1d.py): model, per-env masses, limit, registry."""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from brax.envs.base import State
from mujoco import mjx

import envs
from envs.arm1d import (
    BOX_NAMES,
    OBSERVATION_NAMES,
    TANK_OBSERVATION_NAMES,
    Arm1D,
    Arm1DConfig,
    ReachTarget,
    _arm_touches,
    mj_model_with_masses,
    push_limit,
    reaches_target,
)

# The batch of the parity and per-env-mass tests: the +pi/4 box (the one the arm pushes under
# positive torque) gets eight different masses, the other box others again.
PUSH_MASSES = np.array(
    [
        [0.3, 1.0],
        [0.8, 2.0],
        [1.4, 0.5],
        [2.0, 3.0],
        [2.6, 1.0],
        [3.2, 4.0],
        [3.6, 0.2],
        [4.0, 2.0],
    ]
)
PUSH_STEPS = 40  # 2 s of full torque: the arm meets the box at step 3 and pushes it on

# MJX (float32) against MuJoCo C (float64) while the arm pushes a box. Before the first
# contact the two agree to float32 rounding (FREE_QPOS_ATOL). With contact they cannot agree
# to that along a whole trajectory, and not because of float32 (MJX in float64 differs from C
# as much): MJX's capsule-box collision routine is not MuJoCo C's. At the same configuration,
# once the pushed box has turned by ~0.3 rad against the arm, MJX reports the arm-box distance
# up to ~3 mm larger than C does (C's value is confirmed by mj_geomDistance), so one of them
# sees a contact the other does not, and impacts are sensitive to the instant of contact.
# So the contact phase is checked two ways: (1) re-synchronised, one control step from C's
# own state: within ONE_STEP_ATOL in at least ONE_STEP_SHARE of the steps (the rest are such
# collision events, each still below ONE_STEP_MAX); (2) over the whole trajectory, what the
# push achieved: each box's displacement within DISPLACEMENT_ATOL + DISPLACEMENT_RTOL of C's
# (measured: at most 2 cm of 0.2-3.5 m).
FREE_QPOS_ATOL = 1e-5
ONE_STEP_ATOL = 1e-4
ONE_STEP_SHARE = 0.75
ONE_STEP_MAX = 2e-2
DISPLACEMENT_ATOL = 0.02
DISPLACEMENT_RTOL = 0.02


@functools.cache
def _task() -> Arm1D:
    return Arm1D()


@functools.cache
def _task_step():
    """The bare task's step, jitted and vmapped once for the whole module."""
    env = _task()
    return jax.jit(jax.vmap(env.step))


def _c_data(env, masses):
    models = [mj_model_with_masses(env, m) for m in masses]
    datas = [mujoco.MjData(m) for m in models]
    for m, d in zip(models, datas, strict=True):
        mujoco.mj_forward(m, d)
    return models, datas


def _task_states(env, models, datas, masses) -> State:
    """A batch of task states at MuJoCo C's states, with the given per-env box masses."""
    parts = [mjx.put_data(m, d) for m, d in zip(models, datas, strict=True)]
    data = jax.tree.map(lambda *x: jnp.stack(x), *parts)
    n = len(parts)
    q, qd = data.qpos[:, 0], data.qvel[:, 0]
    zeros = jnp.zeros(n)
    no = jnp.zeros(n, bool)
    info = {"box_mass": jnp.asarray(masses, jnp.float32), "success": no}
    metrics = jax.vmap(env._metrics)(data, zeros, env.distance(q), no)
    obs = jax.vmap(env._obs)(q, qd, q, qd, zeros)
    return _on_device(State(data, obs, zeros, zeros, metrics, info))


def _on_device(tree):
    """``tree`` committed to the default device. A jitted function's outputs are committed
    there; an argument that is not (built from numpy) would make jit compile the same
    program a second time for it."""
    return jax.device_put(tree, jax.devices()[0])


def _arm_box_contacts(env, data) -> np.ndarray:
    """Number of active arm-box contacts per env in an MJX batch."""
    c = data._impl.contact
    geom = np.asarray(c.geom)
    arm = (geom[..., 0] == env.arm_geom) | (geom[..., 1] == env.arm_geom)
    return np.sum(arm & (np.asarray(c.dist) < 0), axis=-1)


@functools.cache
def _pushing_run():
    """Full torque from the reset pose for PUSH_STEPS steps, MJX (one vmapped batch of the
    eight masses) and MuJoCo C side by side; MJX also re-synchronised to C every step."""
    env = _task()
    step = _task_step()
    models, datas = _c_data(env, PUSH_MASSES)
    state = _task_states(env, models, datas, PUSH_MASSES)
    action = _on_device(jnp.ones((len(datas), 1)))
    out = {k: [] for k in ("mjx_qpos", "c_qpos", "one_step", "contacts", "c_contacts")}
    for _ in range(PUSH_STEPS):
        synced = step(_task_states(env, models, datas, PUSH_MASSES), action)
        state = step(state, action)
        for m, d in zip(models, datas, strict=True):
            d.ctrl[0] = 1.0
            for _ in range(env.n_substeps):
                mujoco.mj_step(m, d)
        c_qpos = np.stack([d.qpos.copy() for d in datas])
        out["mjx_qpos"].append(np.asarray(state.pipeline_state.qpos))
        out["c_qpos"].append(c_qpos)
        out["one_step"].append(np.abs(np.asarray(synced.pipeline_state.qpos) - c_qpos).max(-1))
        out["contacts"].append(_arm_box_contacts(env, state.pipeline_state))
        out["c_contacts"].append(
            [
                sum(env.arm_geom in (d.contact[i].geom1, d.contact[i].geom2) for i in range(d.ncon))
                for d in datas
            ]
        )
    out = {k: np.asarray(v) for k, v in out.items()}
    out["mjx_displacement"] = np.stack(
        [np.asarray(state.metrics[f"{b}_displacement"]) for b in BOX_NAMES], -1
    )
    out["c_displacement"] = np.stack(
        [np.linalg.norm(d.xpos[env.box_bodies, :2] - env.box_start, axis=-1) for d in datas]
    )
    return out


def _contact_angle(env) -> float:
    """The arm angle at which it first touches the +pi/4 box in its reset pose (MuJoCo C)."""
    m = env.mj_model
    d = mujoco.MjData(m)
    lo, hi = 0.0, env.config.box_angle
    for _ in range(40):
        d.qpos[:] = m.qpos0
        d.qpos[0] = 0.5 * (lo + hi)
        mujoco.mj_kinematics(m, d)
        gap = mujoco.mj_geomDistance(m, d, env.arm_geom, env.box_geoms[0], 1.0, None)
        lo, hi = (d.qpos[0], hi) if gap > 0 else (lo, d.qpos[0])
    return lo


def test_model_matches_the_facts():
    env = _task()
    m = env.mj_model
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert m.opt.timestep == pytest.approx(0.01) and env.n_substeps == 5
    assert env.dt == pytest.approx(0.05)
    assert m.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    assert Arm1D(friction_cone="pyramidal").mj_model.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL
    assert m.nu == 1 and m.njnt == 3  # the hinge and the boxes' free joints
    hinge = m.joint("hinge")
    assert hinge.type == mujoco.mjtJoint.mjJNT_HINGE and not m.jnt_limited[hinge.id]
    np.testing.assert_allclose(m.jnt_axis[hinge.id], [0, 0, 1])
    np.testing.assert_allclose(m.dof_frictionloss[0], 0.5)
    np.testing.assert_allclose(m.dof_damping[0], 0.1)
    np.testing.assert_allclose(m.dof_armature[0], 0.01)
    np.testing.assert_allclose(m.actuator_ctrlrange[0], [-1, 1])
    # 3 N m per unit of ctrl, and data.actuator_force (what NEBWrapper charges the tank with)
    # is that joint torque: gain 3 on gear 1. (A <motor gear="3"> would move the joint the
    # same way, but its actuator_force would be ctrl, a third of the torque.)
    np.testing.assert_allclose(m.actuator_gear[0], [1, 0, 0, 0, 0, 0])
    assert m.actuator_gaintype[0] == mujoco.mjtGain.mjGAIN_FIXED
    assert m.actuator_biastype[0] == mujoco.mjtBias.mjBIAS_NONE
    assert m.actuator_dyntype[0] == mujoco.mjtDyn.mjDYN_NONE
    np.testing.assert_allclose(m.actuator_gainprm[0, 0], 3)
    d = mujoco.MjData(m)
    d.ctrl[0] = -0.7
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(d.actuator_force[0], -2.1)
    np.testing.assert_allclose(d.qfrc_actuator[0], -2.1)
    d.ctrl[0] = 5.0  # clamped to the range: at most 3 N m
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(d.qfrc_actuator[0], 3.0)
    # Capsule of radius 0.1, length 0.75 at density 10, hinged at its end, at z = 0.2.
    arm = m.body("arm").id
    np.testing.assert_allclose(
        m.body_mass[arm], math.pi * 0.1**2 * (0.75 + 4 / 3 * 0.1) * 10, rtol=1e-6
    )
    np.testing.assert_allclose(m.body_pos[arm], [0, 0, 0.2])
    np.testing.assert_allclose(m.geom_size[env.arm_geom][:2], [0.1, 0.375])
    np.testing.assert_allclose(m.geom_pos[env.arm_geom], [0.375, 0, 0])
    # Free boxes of half-sizes 0.1 x 0.1 x 0.2 on the floor, at +-pi/4, radius 0.5 sqrt 2.
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    for b, g, sign in zip(env.box_bodies, env.box_geoms, (1, -1), strict=True):
        np.testing.assert_allclose(m.geom_size[g], [0.1, 0.1, 0.2])
        np.testing.assert_allclose(d.xpos[b], [0.5, sign * 0.5, 0.2], atol=1e-12)
        assert m.body_jntnum[b] == 1 and m.jnt_type[m.body_jntadr[b]] == mujoco.mjtJoint.mjJNT_FREE
    np.testing.assert_allclose(env.box_start, [[0.5, 0.5], [0.5, -0.5]], atol=1e-12)
    # Friction 0.1 on every geom (MuJoCo uses the larger of a pair): box-floor and arm-box.
    np.testing.assert_allclose(m.geom_friction[:, 0], 0.1)
    # Who touches whom: arm-box and box-floor only.
    floor = m.geom("floor").id

    def collide(a, b):
        return bool(
            (m.geom_contype[a] & m.geom_conaffinity[b])
            or (m.geom_contype[b] & m.geom_conaffinity[a])
        )

    box_p, box_n = env.box_geoms
    assert collide(env.arm_geom, box_p) and collide(env.arm_geom, box_n)
    assert collide(floor, box_p) and collide(floor, box_n)
    assert not collide(env.arm_geom, floor) and not collide(box_p, box_n)
    # The target site at angle pi, where the arm's tip (0.85 m from the hinge) would be.
    np.testing.assert_allclose(d.site_xpos[m.site("target").id], [-0.85, 0, 0.2], atol=1e-12)
    np.testing.assert_allclose(d.site_xpos[m.site("tip").id], [0.85, 0, 0.2], atol=1e-12)


def test_per_env_model_is_what_mujoco_compiles_for_that_mass():
    env = _task()
    nominal = jax.tree_util.tree_leaves(env.mjx_model)
    for masses in ([0.2, 3.7], [4.0, 1.0]):
        ours = jax.tree_util.tree_leaves_with_path(env.model_for(jnp.asarray(masses)))
        ref = jax.tree_util.tree_leaves(mjx.put_model(mj_model_with_masses(env, masses)))
        assert len(ours) == len(ref) == len(nominal)
        changed = set()
        for (path, a), b, c in zip(ours, ref, nominal, strict=True):
            name = jax.tree_util.keystr(path)
            if name == ".light_poscom0":  # where a light sits relative to the CoM: rendering only
                continue
            a, b = np.asarray(a), np.asarray(b)
            if a.dtype.kind == "f":
                np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7, err_msg=name)
                if not np.array_equal(a, np.asarray(c)):
                    changed.add(name)
        assert {".body_mass", ".body_inertia", ".body_invweight0", ".dof_invweight0"} <= changed


def test_parity_with_mujoco_c_while_pushing():
    env = _task()
    run = _pushing_run()
    contacts, c_contacts = run["contacts"], run["c_contacts"]
    # Contacts really happen, in MJX and in C, in every env (counted at the ends of control
    # steps; an impact inside a step that throws a light box off is not seen there).
    assert np.all(contacts.sum(0) > 0) and np.all(c_contacts.sum(0) > 0)
    # Free motion: every step that ends before the arm reaches the box (C's angle below the
    # first-touch angle) agrees to float32 rounding.
    touch = _contact_angle(env)
    free = np.cumprod(run["c_qpos"][:, :, 0] < touch, axis=0).astype(bool)
    assert free.sum(0).min() >= 2 and not free[-1].any()
    err = np.abs(run["mjx_qpos"] - run["c_qpos"]).max(-1)
    assert err[free].max() < FREE_QPOS_ATOL
    # Contact phase, re-synchronised to C's state each step.
    pushing = ~free
    one = run["one_step"][pushing]
    share = np.mean(one < ONE_STEP_ATOL)
    print(f"one-step MJX-C: {share:.0%} within {ONE_STEP_ATOL}, worst {one.max():.2e}")
    assert share >= ONE_STEP_SHARE and one.max() < ONE_STEP_MAX
    # Over the whole push: how far each box went.
    np.testing.assert_allclose(
        run["mjx_displacement"],
        run["c_displacement"],
        atol=DISPLACEMENT_ATOL,
        rtol=DISPLACEMENT_RTOL,
    )
    assert run["c_displacement"][:, 0].min() > 0.1  # every box was really pushed
    assert env.mj_model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC


def test_per_env_masses_differ_inside_one_vmapped_batch():
    run = _pushing_run()
    pushed = run["mjx_displacement"][:, 0]  # the +pi/4 box, under positive torque
    c_pushed = run["c_displacement"][:, 0]
    print("box mass -> displacement after 2 s (MJX, C):")
    for mass, a, b in zip(PUSH_MASSES[:, 0], pushed, c_pushed, strict=True):
        print(f"  {mass:.1f} kg: {a:.3f} m, {b:.3f} m")
    # Heavier boxes go less far, env by env, within one vmapped program: with every env on
    # the first env's mass they would all go the same distance.
    assert np.all(np.diff(pushed) < 0)
    assert pushed[0] - pushed[-1] > 1.0
    tol = DISPLACEMENT_ATOL + DISPLACEMENT_RTOL * c_pushed
    assert np.all(np.abs(pushed - c_pushed) <= tol)
    # ... and each matches the C run with its own mass, not the first env's.
    assert np.all(np.abs(pushed[1:] - c_pushed[0]) > 5 * tol[1:])


def test_push_limit_at_full_torque():
    """The thesis: "the robot is capable of displacing a maximum mass of 3 kg when the motor
    exerts the maximum torque of 3 N m".

    Measured here (MuJoCo C, 0.02 kg resolution): 3.72 kg with the elliptic cone (the
    default), 5.07 kg with MuJoCo's pyramidal cone. The pyramidal cone's diamond
    |f_x| + |f_y| <= mu f_n resists a push at angle a to the x axis with only
    mu f_n / (|cos a| + |sin a|); the box is pushed towards about 120 degrees, where that is
    0.73 of the Coulomb force, and 3.72 / 0.73 = 5.1. With isotropic (elliptic) friction the
    limit follows the
    net torque: it is 2.97 kg at gear 2.5 and 4.44 kg without the 0.5 N m frictionloss, i.e.
    m* = (tau_max - tau_loss) / (mu g r) with an effective lever r = 0.68 m (the box's centre
    is at 0.71 m). The thesis's 3 kg is the same balance with the lever at the arm's tip:
    (3 - 0.5) / (0.1 * 9.81 * 0.85) = 3.0 kg.
    """
    elliptic = push_limit(_task())
    pyramidal = push_limit(Arm1D(friction_cone="pyramidal"))
    print(f"push limit at 3 N m: elliptic cone {elliptic:.2f} kg, pyramidal {pyramidal:.2f} kg")
    assert 3.4 < elliptic < 4.0
    assert 4.7 < pyramidal < 5.5
    # Part of the U(0.2, 4) draw cannot be pushed through at all (the thesis's setting:
    # masses above the limit force the other way round), and light boxes can.
    assert elliptic < Arm1DConfig().box_mass_max
    assert reaches_target(_task(), 1.0) and not reaches_target(_task(), 4.0)


def test_arm_touches_reads_the_contacts_mujoco_c_has():
    """Along 40 full-torque steps from rest with a 2 kg + box in MuJoCo C (the arm pushes it
    aside, swings on round and meets the - box), each step's state carried into MJX
    (``mjx.put_data``) touches each box exactly when MuJoCo C's contacts say so; a reset's
    state touches neither."""
    env = _task()
    m = mj_model_with_masses(env, [2.0, 1.0])
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    touches = jax.jit(env.arm_touches)
    assert not np.any(touches(env.reset(jax.random.PRNGKey(0)).pipeline_state))
    got, want = [], []
    for _ in range(40):
        d.ctrl[0] = 1.0
        for _ in range(env.n_substeps):
            mujoco.mj_step(m, d)
        mujoco.mj_forward(m, d)
        flags = np.asarray(touches(mjx.put_data(m, d)))
        got.append(flags)
        want.append([_arm_touches(env, d, 0), _arm_touches(env, d, 1)])
    got, want = np.array(got), np.array(want)
    # Each box is touched for part of the way only, and never both at once.
    assert 5 <= want[:, 0].sum() <= 35 and 1 <= want[:, 1].sum() <= 35
    assert not (want[:, 0] & want[:, 1]).any()
    np.testing.assert_array_equal(got, want)


def _eq_5_4(distance, e_in, e_out, energy, depleted, depleted_before, success):
    task = -0.2 * distance
    tank = e_in - e_out - 2.0 * (1.0 - energy / 8.0)
    penalty = np.where(depleted & ~depleted_before, -500.0, 0.0)
    bonus = np.where(success & ~depleted, 500.0, 0.0)
    return np.where(depleted, task + penalty, task + tank) + bonus


@functools.cache
def _neb():
    env = envs.make("arm1d_push")
    return env, jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.step))


def test_registry_builds_it_obs_eq_5_3_tank_and_success():
    env, reset, step = _neb()
    assert "arm1d_push" in envs.names()
    spec = envs.spec("arm1d_push")
    assert spec.episode_length == 200 and spec.success_terminates
    tank = env.tank
    assert (tank.e0, tank.e_max, tank.feeding_coefficient, tank.braking_coefficient) == (
        5.0,
        8.0,
        1.5,
        1.0,
    )
    assert (tank.depletion_penalty, tank.success_bonus) == (500.0, 500.0)
    assert env.observation_size == 14 == len(OBSERVATION_NAMES + TANK_OBSERVATION_NAMES)
    assert env.action_size == 1
    n = 64
    state = reset(_on_device(jax.random.split(jax.random.PRNGKey(0), n)))
    mass = np.asarray(state.info["box_mass"])
    assert mass.shape == (n, 2) and np.all((mass >= 0.2) & (mass <= 4.0))
    assert len(np.unique(mass)) == 2 * n  # every env and box draws its own
    assert state.obs.shape == (n, 14)
    np.testing.assert_allclose(state.obs[:, 8:], [[5 / 8, 5 / 8, 0, 0, 0, 0]] * n)

    # Random torques for a few steps: the tank stays within [.., Emax], rewards are Eq. 5.4.
    keys = jax.random.split(jax.random.PRNGKey(1), 6)
    prev = state
    for k in keys:
        action = _on_device(jax.random.uniform(k, (n, 1), minval=-1, maxval=1))
        nxt = step(prev, action)
        t, t0 = nxt.info["tank"], prev.info["tank"]
        assert np.all(np.asarray(t.energy) <= 8.0) and np.all(np.asarray(t.max_energy) <= 8.0)
        q = np.asarray(nxt.pipeline_state.qpos[:, 0], np.float64)
        d = np.abs(-1.0 - np.cos(q))
        expected = _eq_5_4(
            d,
            np.asarray(t.energy_in),
            np.asarray(t.energy_out).sum(-1),
            np.asarray(t.energy),
            np.asarray(t.depleted),
            np.asarray(t0.depleted),
            d < 0.01,
        )
        np.testing.assert_allclose(nxt.reward, expected, atol=1e-4)
        # Energy out is charged on the joint torque tau = 3 A N m (Eq. 3.3-3.5, m = 1).
        executed = np.where(np.asarray(t0.depleted), 0.0, np.clip(np.asarray(action[:, 0]), -1, 1))
        tau = 3.0 * executed
        work = tau * (q - np.asarray(prev.pipeline_state.qpos[:, 0], np.float64))
        np.testing.assert_allclose(
            np.asarray(t.energy_out)[:, 0], np.where(work > 0, work, tau**2), rtol=1e-3, atol=1e-5
        )
        # The layout of Eq. 5.3 (A_{t-1} in the task's part), env 0.
        o, qd = np.asarray(nxt.obs[0]), np.asarray(nxt.pipeline_state.qvel[0, 0])
        q_prev = np.asarray(prev.pipeline_state.qpos[0, 0])
        qd_prev = np.asarray(prev.pipeline_state.qvel[0, 0])
        t_0 = jax.tree.map(lambda x: np.asarray(x[0]), t)
        values = {
            "cos_q": np.cos(q[0]),
            "sin_q": np.sin(q[0]),
            "cos_q_prev": np.cos(q_prev),
            "sin_q_prev": np.sin(q_prev),
            "qd": qd,
            "qd_prev": qd_prev,
            "cos_q_target": -1.0,
            "action_prev": 0.0 if t0.depleted[0] else float(action[0, 0]),
            "E/Emax": t_0.energy / 8.0,
            "E_prev/Emax": t_0.prev_energy / 8.0,
            "E_in": t_0.energy_in,
            "E_in_prev": t_0.prev_energy_in,
            "E_out": t_0.energy_out[0],
            "E_out_prev": t_0.prev_energy_out[0],
        }
        assert list(values) == list(OBSERVATION_NAMES + TANK_OBSERVATION_NAMES)
        for i, (name, value) in enumerate(values.items()):
            assert o[i] == pytest.approx(float(value), abs=1e-5), name
        prev = nxt
    assert np.asarray(prev.info["tank"].energy_out).max() > 0.1  # the tank really ran

    # Success: arms placed at rest 0.15 rad short of the target (D = 0.0112), pushed on with
    # full torque, reach D < 0.01 in one step: +500 on top of Eq. 5.4, and the episode ends.
    near = np.arange(n) % 2 == 0
    start = np.where(near, math.pi - 0.15, 0.0)
    qpos = state.pipeline_state.qpos.at[:, 0].set(jnp.asarray(start, jnp.float32))
    pipeline = state.pipeline_state.replace(qpos=qpos)
    info = dict(state.info)
    info["tank_potential"] = jnp.asarray(np.abs(-1.0 - np.cos(start)), jnp.float32)
    placed = _on_device(state.replace(pipeline_state=pipeline, info=info))
    action = _on_device(jnp.asarray(np.where(near, 1.0, 0.0)[:, None], jnp.float32))
    out = step(placed, action)
    q = np.asarray(out.pipeline_state.qpos[:, 0], np.float64)
    d = np.abs(-1.0 - np.cos(q))
    t = out.info["tank"]
    assert np.all(d[near] < 0.01) and np.all(d[~near] > 1.9)
    np.testing.assert_array_equal(np.asarray(out.done), near.astype(np.float32))
    np.testing.assert_array_equal(np.asarray(out.info["success"]), near)
    expected = _eq_5_4(
        d,
        np.asarray(t.energy_in),
        np.asarray(t.energy_out).sum(-1),
        np.asarray(t.energy),
        np.asarray(t.depleted),
        np.zeros(n, bool),
        d < 0.01,
    )
    np.testing.assert_allclose(out.reward, expected, atol=1e-4)
    assert np.all(np.asarray(out.reward)[near] > 498) and np.all(np.asarray(out.reward)[~near] < 0)
    assert not np.asarray(t.depleted).any()
    # The energy in was the potential's decrease times K = 1.5.
    np.testing.assert_allclose(
        np.asarray(t.energy_in)[near], 1.5 * (1 - np.cos(0.15) - d[near]), rtol=1e-3
    )


def test_reach_target_rule():
    rule = envs.success_rule("arm1d_push", Arm1DConfig(), 200)
    assert isinstance(rule, ReachTarget) and rule.success_distance == 0.01
    assert set(rule.metrics) == {"distance", "q"}
    steps = 5
    big = np.full(steps, 1.0)
    # Episodes: reached at step 2 going +; reached at step 3 going -; never; reached only
    # after the tank emptied; reached, then the tank emptied (evaluation steps on past the
    # successful end: it still counts).
    distance = np.stack(
        [
            [1.0, 0.5, 0.005, 0.004, 0.5],
            [1.0, 0.5, 0.2, 0.001, 0.0],
            big,
            [1.0, 0.5, 0.2, 0.001, 0.0],
            [1.0, 0.005, 0.2, 0.3, 0.4],
        ],
        axis=1,
    )
    q = np.stack([np.full(steps, 3.0), np.full(steps, -3.0), big, big, big], axis=1)
    depleted = np.zeros((steps, 5), np.float32)
    depleted[2:, 3] = 1.0
    depleted[3:, 4] = 1.0
    out = jax.device_get(
        rule({"distance": distance, "q": q, "tank/depleted": jnp.asarray(depleted)})
    )
    np.testing.assert_array_equal(out["success_rate"], [True, True, False, False, True])
    np.testing.assert_array_equal(out["reached_rate"], [True, True, False, True, True])
    np.testing.assert_array_equal(out["steps_to_target"], [3, 4, 5, 5, 2])
    np.testing.assert_array_equal(out["positive_side_rate"], [True, False, False, False, True])
    np.testing.assert_allclose(out["min_distance"], [0.004, 0.0, 1.0, 0.0, 0.005])
    with pytest.raises(ValueError, match="success_distance"):
        ReachTarget(success_distance=0.0)


def test_task_metrics_and_reset():
    env, reset, _ = _neb()
    task = env.unwrapped
    state = reset(_on_device(jax.random.split(jax.random.PRNGKey(3), 64)))
    keys = {"reward/task", "distance", "success", "q"}
    keys |= {f"{b}_displacement" for b in BOX_NAMES}
    assert keys <= set(state.metrics)
    np.testing.assert_allclose(state.metrics["distance"], 2.0)
    np.testing.assert_allclose(state.metrics["q"], 0.0)
    np.testing.assert_allclose(state.obs[:, :8], [[1, 0, 1, 0, 0, 0, -1, 0]] * 64, atol=1e-6)
    np.testing.assert_allclose(jax.vmap(task.potential)(state), 2.0)
    np.testing.assert_allclose(state.info["tank_potential"], 2.0)
    assert not np.asarray(state.info["success"]).any()


def test_config_validation_and_help_text():
    from train.cli import _attribute_docs

    docs = _attribute_docs(Arm1DConfig)
    fields = [f.name for f in dataclasses.fields(Arm1DConfig)]
    assert sorted(docs) == sorted(fields) and all(docs.values())
    for field, value in (
        ("n_substeps", 0),
        ("box_mass_min", 0.0),
        ("box_mass_max", 0.1),
        ("box_angle", 4.0),
        ("box_radius", 0.1),
        ("target_angle", math.inf),
        ("success_distance", 0.0),
        ("distance_weight", -1.0),
        ("friction_cone", "square"),
    ):
        with pytest.raises(ValueError, match=field):
            Arm1DConfig(**{field: value})
    with pytest.raises(ValueError, match="box_mass"):
        envs.make("arm1d_push", box_mas=1.0)
    # Moved boxes are where the config says.
    moved = Arm1D(box_angle=math.pi / 3, box_radius=0.6)
    np.testing.assert_allclose(
        moved.box_start,
        [[0.3, 0.6 * math.sin(math.pi / 3)], [0.3, -0.6 * math.sin(math.pi / 3)]],
        atol=1e-12,
    )

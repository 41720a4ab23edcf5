"""Teacher-critic feeding (Sec. 7.4): a frozen critic of an earlier run is the tank's potential."""

from __future__ import annotations

import dataclasses
import json
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import toy_env

from train import checkpoint
from train.ddpg import LearnerConfig
from train.loop import TrainConfig, Trainer
from train.teacher import teacher_value

TOY = toy_env.NAME  # the analytic task of tests/toy_env.py: feeding does not need MJX
SMALL = LearnerConfig(batch_size=4, buffer_capacity=8, actor_hidden=(16,), critic_hidden=(16,))


def _config(**kw):
    base = dict(env=TOY, num_envs=4, total_steps=4, log_every=4, eval_every=0, checkpoint_every=0)
    return TrainConfig(**{**base, **kw})


@pytest.fixture(scope="module")
def teacher_dir(tmp_path_factory):
    """A run directory as `nebjax train` leaves it: config.json and a checkpoint."""
    path = tmp_path_factory.mktemp("teacher")
    tc = _config(seeds=2)
    trainer = Trainer(tc, SMALL)
    state = trainer.init_runs()
    # Make the critic's output depend strongly on the state so that feeding is visible.
    state = state.replace(
        agent=state.agent.replace(critic=jax.tree.map(lambda x: 30.0 * x, state.agent.critic))
    )
    checkpoint.save(str(path), 4, state)
    record = {"train": dataclasses.asdict(tc), "learner": dataclasses.asdict(SMALL)}
    record.update(tank={}, env={})
    (path / "config.json").write_text(json.dumps(record))
    return str(path), state


def test_the_student_tank_is_fed_by_the_teacher_value_and_never_passes_emax(teacher_dir):
    path, teacher_state = teacher_dir
    value = teacher_value(path, TOY, run=1)
    trainer = Trainer(_config(teacher=path, teacher_run=1), SMALL)
    env = trainer.eval_env  # the NEB env with the teacher's potential, no auto-reset
    k, e_max = float(env.tank.feeding_coefficient), float(env.tank.e_max)
    task_obs, nu = env.env.observation_size, env.action_size

    def v(state):  # V_T on the task part of the student's observation
        return value(types.SimpleNamespace(obs=state.obs[..., :task_obs]))

    @jax.jit
    def rollout(key):
        state = jax.vmap(env.reset)(jax.random.split(key, 16))

        def body(state, k_act):
            action = jax.random.uniform(k_act, (16, nu), minval=-1, maxval=1)
            nstate = jax.vmap(env.step)(state, action)
            tank = nstate.info["tank"]
            drained = state.info["tank"].energy - jnp.sum(tank.energy_out, -1)
            return nstate, (jax.vmap(v)(state), jax.vmap(v)(nstate), drained, tank)

        return jax.lax.scan(body, state, jax.random.split(key, 40))[1]

    v0, v1, drained, tank = jax.device_get(rollout(jax.random.PRNGKey(0)))
    expected = np.where(drained > 0, np.clip(k * (v1 - v0), 0.0, e_max - drained), 0.0)
    np.testing.assert_allclose(tank.energy_in, expected, rtol=1e-4, atol=1e-5)
    assert (tank.energy_in > 0).mean() > 0.05  # the teacher really feeds it (12% here)
    assert np.all(tank.energy <= e_max)
    # The teacher's value is its critic at its own policy, with the tank slots of a full tank.
    slots = jnp.zeros(env.observation_size - task_obs).at[0].set(e_max)  # E first, no flows
    obs = jnp.concatenate([jnp.ones(task_obs), slots])
    params = jax.tree.map(lambda x: x[1], teacher_state.agent)
    q = trainer.ddpg.critic.apply(params.critic, obs, trainer.ddpg.act(params.actor, obs))
    assert float(value(types.SimpleNamespace(obs=jnp.ones(task_obs)))) == pytest.approx(float(q))


def test_bad_teachers_are_named_before_anything_compiles(teacher_dir, tmp_path):
    with pytest.raises(ValueError, match="--teacher .*no config.json"):
        _config(teacher=str(tmp_path / "nope"))
    (tmp_path / "config.json").write_text(json.dumps({"train": {"env": TOY}}))
    with pytest.raises(ValueError, match="--teacher .*no checkpoint"):
        _config(teacher=str(tmp_path))
    with pytest.raises(ValueError, match="--teacher_run 2: the teacher has 2 runs"):
        Trainer(_config(teacher=teacher_dir[0], teacher_run=2), SMALL)

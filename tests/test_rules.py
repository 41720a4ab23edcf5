"""Success rules: owned by each task, thresholds from its config, strict about the tank."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import toy_env

import envs
from envs import registry
from envs.rules import ReachAndHold
from train.ddpg import LearnerConfig
from train.loop import TrainConfig, Trainer

RULE = ReachAndHold(reach_distance=0.05, reach_by=100, hold_distance=0.1)


def _trace(distance, depleted=None):
    distance = jnp.asarray(distance, jnp.float32).reshape(200, -1)
    if depleted is None:
        depleted = jnp.zeros(distance.shape, bool)
    return {"distance": distance, "tank/depleted": jnp.asarray(depleted).reshape(distance.shape)}


def _touch_at(step, after=0.02, before=0.5):
    """Distance 0.5 m until ``step`` (1-based), then ``after``."""
    d = np.full(200, before)
    d[step - 1 :] = after
    return d


def test_reaching_by_mid_episode_and_holding_succeeds():
    out = jax.jit(RULE)(_trace(_touch_at(60)))
    assert bool(out["success_rate"][0]) and bool(out["reached_rate"][0])
    np.testing.assert_allclose(out["hold_distance"], [0.02], rtol=1e-6)
    np.testing.assert_allclose(out["final_distance"], [0.02], rtol=1e-6)


def test_a_first_touch_after_mid_episode_fails_even_at_the_last_step():
    assert bool(RULE(_trace(_touch_at(100)))["success_rate"][0])  # step 100 of 200: in time
    late = RULE(_trace(np.stack([_touch_at(101), _touch_at(200)], -1)))
    assert not np.any(late["success_rate"]) and not np.any(late["reached_rate"])


def test_an_episode_whose_tank_empties_fails():
    depleted = np.zeros(200, bool)
    depleted[150:] = True  # empties after a perfect reach
    out = RULE(_trace(_touch_at(10), depleted))
    assert bool(out["reached_rate"][0]) and not bool(out["success_rate"][0])


def test_holding_is_the_mean_distance_from_the_first_touch_to_the_end():
    d = _touch_at(50)
    d[60:] = 0.3  # touches, then drifts away: mean after the touch about 0.27 m
    out = RULE(_trace(d))
    np.testing.assert_allclose(out["hold_distance"], [np.mean(d[49:])], rtol=1e-5)
    assert not bool(out["success_rate"][0])


def test_vmapped_rule_matches_per_episode_calls():
    d = np.stack([_touch_at(s) for s in (5, 80, 120, 199)], -1)
    batched = RULE(_trace(d))
    for i in range(4):
        one = RULE(_trace(d[:, i : i + 1]))
        assert bool(one["success_rate"][0]) == bool(batched["success_rate"][i])


def test_reacher_rule_takes_its_thresholds_from_the_task_config():
    rule = envs.success_rule("reacher2d", envs.spec("reacher2d").task_config(), 200)
    assert rule == ReachAndHold(reach_distance=0.05, reach_by=100, hold_distance=0.1)
    c = TrainConfig(num_envs=4, total_steps=4, log_every=4, eval_every=0, checkpoint_every=0)
    small = LearnerConfig(batch_size=4, buffer_capacity=8, actor_hidden=(8,), critic_hidden=(8,))
    trainer = Trainer(
        dataclasses.replace(c, episode_length=60), small, env_overrides={"success_distance": 0.3}
    )
    assert trainer.success_rule.reach_distance == 0.3 and trainer.success_rule.reach_by == 30


@pytest.fixture
def ruleless(monkeypatch):
    spec = dataclasses.replace(envs.spec(toy_env.NAME), name="ruleless", success_rule=None)
    monkeypatch.setitem(registry._REGISTRY, "ruleless", spec)
    return spec


def test_a_task_without_a_rule_reports_no_success_rate(ruleless):
    c = TrainConfig(
        env="ruleless", num_envs=4, total_steps=4, log_every=4, eval_envs=3, eval_every=0
    )
    small = LearnerConfig(batch_size=4, buffer_capacity=8, actor_hidden=(8,), critic_hidden=(8,))
    trainer = Trainer(dataclasses.replace(c, episode_length=5, checkpoint_every=0), small)
    actor = trainer.ddpg.init(jax.random.PRNGKey(0)).actor
    out = jax.jit(trainer.evaluate)(actor, jax.random.PRNGKey(1))
    assert trainer.success_rule is None
    assert "eval/success_rate" not in out and "eval/return" in out and "eval/depleted_rate" in out


def test_stop_when_solved_refuses_a_task_without_a_rule(ruleless):
    with pytest.raises(ValueError, match="ruleless.*no success rule"):
        TrainConfig(env="ruleless", stop_when_solved=True)

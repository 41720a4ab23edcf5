"""Learner correctness: replay FIFO, probe-env Q values, truncation, compile-once, resume."""

from __future__ import annotations

import dataclasses
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import toy_env

from train import checkpoint
from train.cli import main
from train.ddpg import DDPG, LearnerConfig
from train.loop import TrainConfig, Trainer
from train.replay import (
    Transition,
    buffer_init,
    buffer_insert,
    buffer_sample,
    buffer_sample_nstep,
)

SMALL = dict(actor_hidden=(32, 32), critic_hidden=(32, 32))
# The loop's mechanics on the analytic toy task (tests/toy_env.py): a second or two to compile
# where the MJX reacher takes a minute.
TOY = toy_env.NAME


def _tiny(total, env=TOY, **kw):
    return TrainConfig(
        env=env, num_envs=4, total_steps=total, log_every=8, eval_every=0, checkpoint_every=0, **kw
    )


def test_buffer_fifo_exact_after_wraparound_under_jit():
    buf = buffer_init({"x": jnp.zeros(()), "y": jnp.zeros(2)}, capacity=5)
    insert = jax.jit(buffer_insert)
    for start in (0, 3, 6):  # batches of 3: 0-2, 3-5, 6-8 -> wraps twice
        vals = jnp.arange(start, start + 3, dtype=jnp.float32)
        buf = insert(buf, {"x": vals, "y": jnp.stack([vals, -vals], -1)})
    # Capacity 5 keeps the newest 5 values 4..8 at positions (value mod 5).
    np.testing.assert_array_equal(buf.data["x"], [5, 6, 7, 8, 4])
    np.testing.assert_array_equal(buf.data["y"][:, 1], [-5, -6, -7, -8, -4])
    assert int(buf.size) == 5 and int(buf.position) == 4
    sample = jax.jit(buffer_sample, static_argnums=2)(buf, jax.random.PRNGKey(0), 1000)
    assert set(np.asarray(sample["x"]).tolist()) == {4.0, 5.0, 6.0, 7.0, 8.0}


def test_buffer_samples_only_filled_part():
    buf = buffer_insert(buffer_init(jnp.zeros(()), 100), jnp.arange(1.0, 4.0))
    s = buffer_sample(buf, jax.random.PRNGKey(0), 500)
    assert set(np.asarray(s).tolist()) == {1.0, 2.0, 3.0}


def _nstep_buffer(envs, capacity, blocks, seed=0):
    """A buffer filled the way the loop fills it (one block of ``envs`` rows per iteration),
    every row's obs its global number ``t * envs + e``, and the same rows as numpy arrays."""
    rng = np.random.default_rng(seed)
    done = (rng.random((blocks, envs)) < 0.3).astype(np.float32)
    rows = dict(
        obs=np.arange(blocks * envs, dtype=np.float32).reshape(blocks, envs, 1),
        action=np.zeros((blocks, envs, 1), np.float32),
        reward=rng.normal(size=(blocks, envs)).astype(np.float32),
        next_obs=1000 + np.arange(blocks * envs, dtype=np.float32).reshape(blocks, envs, 1),
        terminated=done * (rng.random((blocks, envs)) < 0.5),
        done=done,
    )
    example = Transition(*(jnp.zeros(v.shape[2:]) for v in rows.values()))
    buf = buffer_init(example, capacity)
    for t in range(blocks):
        buf = buffer_insert(buf, Transition(*(jnp.asarray(v[t]) for v in rows.values())))
    return buf, rows


def _nstep_reference(rows, t, e, n, gamma):
    """Walk env ``e`` forward from block ``t``: n-step return, last next_obs, terminated, m."""
    blocks = rows["reward"].shape[0]
    ret, m = 0.0, 0
    for k in range(n):
        if t + k >= blocks or (k and rows["done"][t + k - 1, e]):
            break
        ret += gamma**k * rows["reward"][t + k, e]
        m = k + 1
    last = t + m - 1
    return ret, rows["next_obs"][last, e, 0], rows["terminated"][last, e], gamma**m


@pytest.mark.parametrize("n", [1, 3])
def test_nstep_returns_follow_each_env_and_stop_at_episode_ends_and_the_newest_row(n):
    envs, capacity, blocks, gamma = 3, 12, 7, 0.9  # wraps: blocks 3..6 are kept
    buf, rows = _nstep_buffer(envs, capacity, blocks)
    sample = jax.jit(buffer_sample_nstep, static_argnums=(2, 3, 5))
    batch, discount = sample(buf, jax.random.PRNGKey(0), 256, n, gamma, envs)
    seen = set()
    for i in range(256):
        row = int(batch.obs[i, 0])
        t, e = divmod(row, envs)
        assert t >= blocks - capacity // envs  # only kept rows are drawn
        ret, next_obs, terminated, disc = _nstep_reference(rows, t, e, n, gamma)
        np.testing.assert_allclose(batch.reward[i], ret, rtol=1e-5, atol=1e-6)
        assert float(batch.next_obs[i, 0]) == next_obs
        assert float(batch.terminated[i]) == terminated
        np.testing.assert_allclose(discount[i], disc, rtol=1e-6)
        seen.add(row)
    assert len(seen) == capacity  # every kept row was drawn, the newest ones included
    if n == 1:  # the one-step sampler draws the same rows
        plain = buffer_sample(buf, jax.random.PRNGKey(0), 256)
        np.testing.assert_array_equal(plain.obs, batch.obs)
        np.testing.assert_array_equal(plain.reward, batch.reward)


def test_nstep_needs_a_capacity_that_is_a_multiple_of_the_envs():
    with pytest.raises(ValueError, match="multiple"):
        buffer_sample_nstep(_nstep_buffer(3, 12, 2)[0], jax.random.PRNGKey(0), 4, 3, 0.9, 5)
    config = TrainConfig(num_envs=4, total_steps=8, log_every=8, eval_every=0, checkpoint_every=0)
    with pytest.raises(ValueError, match="n_step 3 needs --learner.buffer_capacity"):
        Trainer(config, LearnerConfig(n_step=3, buffer_capacity=10, **SMALL))


def test_noise_spread_gives_each_env_its_own_scale():
    config = TrainConfig(env=TOY, num_envs=64, total_steps=64, log_every=64, eval_every=0)
    learner = LearnerConfig(noise_scale=0.1, noise_spread=0.9, batch_size=4, **SMALL)
    trainer = Trainer(config, learner)
    ls = trainer.init(jax.random.PRNGKey(0))
    obs = jnp.zeros_like(ls.env_state.obs)
    keys = jax.random.split(jax.random.PRNGKey(1), 400)
    explore = jax.jit(jax.vmap(lambda k: trainer.explore(ls, obs, k)[1]))
    std = np.std(np.asarray(explore(keys)), axis=(0, 2))  # per env
    expected = 0.1 * (1 + 0.9 * np.linspace(-1, 1, 64))
    np.testing.assert_allclose(std, expected, rtol=0.15, atol=0.002)
    assert std[-1] > 10 * std[0]
    with pytest.raises(ValueError, match="noise_spread"):
        LearnerConfig(noise_spread=1.5)


def _fit(batch_fn, gamma, steps=600):
    ddpg = DDPG(LearnerConfig(gamma=gamma, tau=0.05, **SMALL), obs_size=2, action_size=1)
    agent = ddpg.init(jax.random.PRNGKey(0))

    @jax.jit
    def step(agent, key):
        agent, _ = ddpg.update_critic(agent, batch_fn(key))
        return ddpg.soft_update(agent)

    for k in jax.random.split(jax.random.PRNGKey(1), steps):
        agent = step(agent, k)
    return ddpg, agent


def _batch(obs, reward, next_obs, terminated):
    # Actions span [-1, 1] and do not affect the reward, so the true Q is action-free and
    # the target actor's choice at S' cannot bias the bootstrap.
    n = obs.shape[0]
    actions = jnp.linspace(-1.0, 1.0, n)[:, None]
    return Transition(obs, actions, reward, next_obs, terminated)


def test_probe_constant_reward_one_step():
    def batch(key):
        obs = jax.random.normal(key, (64, 2))
        return _batch(obs, jnp.ones(64), obs, jnp.ones(64))

    ddpg, agent = _fit(batch, gamma=0.99)
    q = ddpg.critic.apply(
        agent.critic, jax.random.normal(jax.random.PRNGKey(9), (16, 2)), jnp.zeros((16, 1))
    )
    np.testing.assert_allclose(q, 1.0, atol=0.05)


def test_probe_observation_dependent_reward():
    def batch(key):
        obs = jax.random.uniform(key, (64, 2), minval=-1, maxval=1)
        return _batch(obs, obs[:, 0], obs, jnp.ones(64))

    ddpg, agent = _fit(batch, gamma=0.99, steps=1500)
    obs = jnp.array([[-0.8, 0.0], [0.0, 0.5], [0.7, -0.3]])
    q = ddpg.critic.apply(agent.critic, obs, jnp.zeros((3, 1)))
    np.testing.assert_allclose(q, obs[:, 0], atol=0.1)


def test_probe_two_step_discounting():
    s0, s1 = jnp.array([1.0, 0.0]), jnp.array([0.0, 1.0])

    def batch(key):
        first = jax.random.bernoulli(key, 0.5, (64,))[:, None]
        obs = jnp.where(first, s0, s1)
        return _batch(
            obs,
            jnp.where(first[:, 0], 0.0, 1.0),
            jnp.where(first, s1, s1),
            jnp.where(first[:, 0], 0.0, 1.0),
        )

    ddpg, agent = _fit(batch, gamma=0.9, steps=1500)
    q = ddpg.critic.apply(agent.critic, jnp.stack([s0, s1]), jnp.zeros((2, 1)))
    np.testing.assert_allclose(q, [0.9, 1.0], atol=0.05)


def test_truncation_bootstraps_and_terminal_obs_is_the_true_one():
    trainer = Trainer(
        _tiny(8, episode_length=2), LearnerConfig(batch_size=4, buffer_capacity=16, **SMALL)
    )
    ls = trainer.init(jax.random.PRNGKey(0))
    step = jax.jit(trainer.iteration)
    ls, _ = step(ls)
    ls, _ = step(ls)  # the time limit: every env truncates here
    data = jax.device_get(ls.buffer.data)
    np.testing.assert_array_equal(data.terminated[:8], 0)  # truncation is not termination
    # The stored next_obs of the truncated step is the last real observation, not the reset one.
    reset_obs = np.asarray(ls.env_state.obs)
    assert not np.allclose(data.next_obs[4:8], reset_obs)
    np.testing.assert_allclose(data.next_obs[4:8], np.asarray(ls.env_state.info["terminal_obs"]))


def test_depletion_is_a_termination():
    trainer = Trainer(
        _tiny(8),
        LearnerConfig(batch_size=4, buffer_capacity=64, warmup_steps=100, **SMALL),
        tank={"e0": 0.2, "feeding_coefficient": 0.0},
    )
    ls = trainer.init(jax.random.PRNGKey(0))
    step = jax.jit(trainer.iteration)
    for _ in range(5):
        ls, _ = step(ls)
    data = jax.device_get(ls.buffer.data)
    assert data.terminated[:20].sum() > 0
    penalty = trainer.neb_env.tank.depletion_penalty
    assert np.all(data.reward[:20][data.terminated[:20] == 1] <= -penalty)


def test_train_chunk_compiles_once():
    trainer = Trainer(_tiny(16), LearnerConfig(batch_size=4, buffer_capacity=64, **SMALL))
    count = {"n": 0}
    original = trainer.iteration

    def counted(ls, x=None):
        count["n"] += 1
        return original(ls, x)

    trainer.iteration = counted
    fn = trainer.chunk_fn()
    ls = trainer.init_runs()
    for _ in range(3):
        ls, _ = fn(ls)
    assert count["n"] == 1


def test_resume_equals_uninterrupted_bitwise(tmp_path):
    learner = LearnerConfig(batch_size=8, buffer_capacity=64, **SMALL)
    trainer = Trainer(_tiny(32), learner)
    fn = trainer.chunk_fn()
    straight = trainer.init_runs()
    for _ in range(4):
        straight, _ = fn(straight)
    half = trainer.init_runs()
    for _ in range(2):
        half, _ = fn(half)
    checkpoint.save(str(tmp_path), 16, half)
    del half
    # Resumed by a second trainer of the same config, as a new process would: so this also
    # shows that two runs of one config are bitwise equal.
    again = Trainer(_tiny(32), learner)
    step, resumed = checkpoint.restore(str(tmp_path), again.init_runs())
    assert step == 16
    fn = again.chunk_fn()
    for _ in range(2):
        resumed, _ = fn(resumed)
    fn(again.init_runs())  # a fresh state and a restored one call the same program
    assert fn._cache_size() == 1
    for a, b in zip(jax.tree.leaves(straight), jax.tree.leaves(resumed), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize("runs", [dict(), dict(sweep="k=5,30")])
def test_programs_compiled_in_the_background_equal_the_jitted_ones(runs, tmp_path):
    """``nebjax train`` compiles its three programs from the state's shapes and placements
    in background threads (``Trainer.compile_programs``): the states, stats and evaluations
    they give are bitwise those of ``init_runs``/``chunk_fn``/``evaluate_fn``, and a state
    restored from a checkpoint fits the compiled chunk."""
    learner = LearnerConfig(batch_size=8, buffer_capacity=64, **SMALL)
    trainer = Trainer(_tiny(16, eval_envs=2, **runs), learner)
    key = jax.random.PRNGKey(7)
    trainer.init_runs()
    # Built where the evaluation is traced, outside the other programs' traces (a model built
    # inside one would become that trace's values).
    assert "eval_env" not in vars(trainer)
    programs = trainer.compile_programs(key)
    a, b = programs.init(), trainer.init_runs()
    if a.sweep is None:
        assert trainer.sweep_argument() is None
    else:
        np.testing.assert_array_equal(trainer.sweep_argument(), a.sweep)
    checkpoint.save(str(tmp_path), 0, a)
    _, restored = checkpoint.restore(str(tmp_path), trainer.init_runs())
    a, stats_a = programs.chunk(a)
    b, stats_b = trainer.chunk_fn()(b)
    restored, _ = programs.chunk(restored)
    ev_a = programs.evaluate(a.agent.actor, programs.eval_keys, a.sweep)
    # The evaluation compiles after the chunk, whose compile the first row waits for.
    assert programs.timing["eval_compiled_at"] >= programs.timing["chunk_compiled_at"]
    keys = key if trainer.config.runs == 1 else jax.random.split(key, trainer.config.runs)
    np.testing.assert_array_equal(trainer.eval_keys(key), keys)
    ev_b = trainer.evaluate_fn()(b.agent.actor, keys, b.sweep)
    for x, y, z in zip(*map(jax.tree.leaves, (a, b, restored)), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        np.testing.assert_array_equal(np.asarray(x), np.asarray(z))
    for x, y in zip(*map(jax.tree.leaves, ((stats_a, ev_a), (stats_b, ev_b))), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_interrupted_checkpoint_write_is_not_loaded(tmp_path):
    trainer = Trainer(_tiny(8), LearnerConfig(batch_size=8, buffer_capacity=64, **SMALL))
    state = trainer.init_runs()
    checkpoint.save(str(tmp_path), 8, state)
    # A write that died half-way leaves only orbax's temporary directory behind.
    os.makedirs(tmp_path / "checkpoints" / "16.orbax-checkpoint-tmp-123" / "default")
    assert checkpoint.latest_step(str(tmp_path)) == 8


def test_policy_loads_into_an_env_with_other_shapes(tmp_path):
    """``nebjax eval --obstacles N`` of a run trained without obstacles: only the policy's
    parameters are read, so the env state's other shapes do not matter."""
    learner = LearnerConfig(batch_size=8, buffer_capacity=64, **SMALL)
    trained = Trainer(_tiny(8, seeds=2), learner)
    state = trained.init_runs()
    checkpoint.save(str(tmp_path), 8, state)
    boxes = Trainer(_tiny(8, seeds=2), learner, env_overrides={"num_obstacles": 2})
    with pytest.raises(ValueError):  # the whole state does not fit (what eval used to do)
        checkpoint.restore(str(tmp_path), boxes.init_runs())
    step, params = checkpoint.restore_params(str(tmp_path), boxes.params_like())
    assert step == 8
    leaves = zip(jax.tree.leaves(state.agent.actor), jax.tree.leaves(params["actor"]), strict=True)
    for a, b in leaves:
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_seeds_vmap_independent_runs():
    trainer = Trainer(_tiny(8, seeds=2), LearnerConfig(batch_size=8, buffer_capacity=64, **SMALL))
    ls, stats = trainer.chunk_fn()(trainer.init_runs())
    assert ls.iteration.shape == (2,)
    first = jax.tree.leaves(ls.agent.actor)[0]
    assert first.shape[0] == 2 and not np.allclose(first[0], first[1])


def test_sweep_runs_equal_plain_runs_with_each_value():
    """``--sweep k=5,30``: one program, the traced K of each run is the one it trains with."""
    learner = LearnerConfig(batch_size=8, buffer_capacity=64, **SMALL)
    sweep = Trainer(_tiny(8, sweep="k=5,30"), learner)
    ls, stats = sweep.chunk_fn()(sweep.init_runs())
    assert ls.sweep.tolist() == [5.0, 30.0]
    energy_in = ls.env_state.info["tank"].total_energy_in
    assert not np.allclose(energy_in[0], energy_in[1])  # K reaches the tank
    # Run 1 is the plain run with K = 30 (so run 0 cannot be: its tank differs).
    plain = Trainer(_tiny(8), learner, tank={"k": 30.0})
    ref, _ = plain.chunk_fn()(plain.init_runs())
    np.testing.assert_allclose(energy_in[1], ref.env_state.info["tank"].total_energy_in, 1e-5)
    pairs = zip(jax.tree.leaves(ls.agent.actor), jax.tree.leaves(ref.agent.actor), strict=True)
    for a, b in pairs:
        np.testing.assert_allclose(a[1], b, rtol=1e-4, atol=1e-6)


def test_sweep_with_seeds_is_value_major_and_bad_sweeps_are_named():
    tc = _tiny(8, sweep="tank.emax=8,10", seeds=2)
    assert (tc.sweep_field, tc.sweep_values, tc.runs) == ("e_max", (8.0, 10.0), 4)
    trainer = Trainer(tc, LearnerConfig(batch_size=8, buffer_capacity=64, **SMALL))
    assert trainer.run_sweep_values().tolist() == [8.0, 8.0, 10.0, 10.0]
    for bad, match in (("q=1,2", "numeric tank field"), ("k=a", "numbers"), ("k", "FIELD=")):
        with pytest.raises(ValueError, match=match):
            _tiny(8, sweep=bad)
    with pytest.raises(SystemExit, match="feeding_coefficient"):  # a negative K, before JAX runs
        main(["train", "--sweep", "k=5,-1", "--out", "/tmp/nebjax-never-written"])


def test_learner_sweep_runs_equal_plain_runs_with_each_value():
    """``--sweep learner.actor_lr=1e-4,3e-3``: one program; each run equals its plain run."""
    learner = LearnerConfig(batch_size=8, buffer_capacity=64, **SMALL)
    tc = _tiny(16, sweep="learner.actor_lr=1e-4,3e-3")
    assert (tc.sweep_group, tc.sweep_field, tc.runs) == ("learner", "actor_lr", 2)
    sweep = Trainer(tc, learner)
    fn = sweep.chunk_fn()
    ls = sweep.init_runs()
    for _ in range(2):
        ls, _ = fn(ls)
    # The step size reaches the updates: the runs' actors (same seed) moved apart.
    a0 = jax.tree.leaves(ls.agent.actor)[0]
    assert not np.allclose(a0[0], a0[1])
    # Run 1 is the plain run with actor_lr 3e-3 (so run 0 cannot be: its actor differs).
    plain = Trainer(_tiny(16), dataclasses.replace(learner, actor_lr=3e-3))
    pfn = plain.chunk_fn()
    ref = plain.init_runs()
    for _ in range(2):
        ref, _ = pfn(ref)
    pairs = zip(jax.tree.leaves(ls.agent), jax.tree.leaves(ref.agent), strict=True)
    for a, b in pairs:
        np.testing.assert_allclose(a[1], b, rtol=1e-4, atol=1e-6)


def test_bad_learner_sweeps_are_named_before_compiling():
    for bad, match in (
        ("learner.batch_size=8,16", "traceable learner field"),
        ("learner.nope=1", "traceable learner field"),
    ):
        with pytest.raises(ValueError, match=match):
            _tiny(8, sweep=bad)
    with pytest.raises(ValueError, match="learner.gamma"):
        Trainer(_tiny(8, sweep="learner.gamma=0.9,1.5"), LearnerConfig(batch_size=8))
    with pytest.raises(SystemExit, match="learner.tau"):
        main(["train", "--sweep", "learner.tau=0.1,0", "--out", "/tmp/nebjax-never-written"])


def test_a_sweep_takes_exactly_the_fields_marked_traced():
    """One marking (flax's ``pytree_node=False`` for static fields) decides what a sweep may
    vary, in the learner's config as in the tank's."""
    from nebjax import TankConfig
    from nebjax.fields import static_fields, traced_fields

    assert "batch_size" in static_fields(LearnerConfig) and "tau" in traced_fields(LearnerConfig)
    for cls, prefix in ((LearnerConfig, "learner."), (TankConfig, "tank.")):
        for name in traced_fields(cls):
            assert _tiny(8, sweep=f"{prefix}{name}=0.5,0.6").sweep_field == name
        for name in static_fields(cls):
            with pytest.raises(ValueError, match="--sweep must be FIELD="):
                _tiny(8, sweep=f"{prefix}{name}=1,2")


def test_deterministic_flag_sets_xla_flags(monkeypatch):
    from train.loop import DETERMINISTIC_FLAG, use_deterministic_ops

    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_foo=1")
    jax.devices()
    # JAX's backend is already running in this process: the flag is set, and said to be late.
    assert use_deterministic_ops() is False
    assert os.environ["XLA_FLAGS"].split() == ["--xla_cpu_foo=1", DETERMINISTIC_FLAG]
    use_deterministic_ops()  # idempotent
    assert os.environ["XLA_FLAGS"].split().count(DETERMINISTIC_FLAG) == 1


def test_layer_norm_and_a_small_initial_actor_are_options_off_by_default():
    obs = jax.random.normal(jax.random.PRNGKey(1), (64, 6))
    key = jax.random.PRNGKey(0)
    plain = DDPG(LearnerConfig(**SMALL), 6, 2)
    agent = plain.init(key)
    assert (
        "LayerNorm_0" not in agent.actor["params"] and "LayerNorm_0" not in agent.critic["params"]
    )
    normed = DDPG(LearnerConfig(layer_norm=True, **SMALL), 6, 2).init(key)
    assert "LayerNorm_0" in normed.actor["params"] and "LayerNorm_0" in normed.critic["params"]
    small = DDPG(LearnerConfig(actor_final_scale=0.01, **SMALL), 6, 2)
    a_plain = np.abs(np.asarray(plain.act(agent.actor, obs)))
    a_small = np.abs(np.asarray(small.act(small.init(key).actor, obs)))
    # The output layer's initial weights shrink by 100, and with them the first actions.
    assert a_small.max() < 0.05 * a_plain.max()
    with pytest.raises(ValueError, match="actor_final_scale"):
        LearnerConfig(actor_final_scale=0.0)


def test_twin_critics_regress_on_the_minimum_of_their_targets():
    cfg = LearnerConfig(twin_critic=True, gamma=0.9, **SMALL)
    ddpg = DDPG(cfg, 6, 2)
    agent = ddpg.init(jax.random.PRNGKey(0))
    k = jax.random.split(jax.random.PRNGKey(1), 4)
    batch = Transition(
        obs=jax.random.normal(k[0], (16, 6)),
        action=jax.random.uniform(k[1], (16, 2), minval=-1, maxval=1),
        reward=jax.random.normal(k[2], (16,)),
        next_obs=jax.random.normal(k[3], (16, 6)),
        terminated=jnp.zeros(16).at[:4].set(1.0),
    )
    q = ddpg.critic.apply(agent.critic, batch.obs, batch.action)
    assert q.shape == (2, 16) and not np.allclose(q[0], q[1])  # two independent critics
    nq = ddpg.critic.apply(
        agent.target_critic,
        batch.next_obs,
        ddpg.actor.apply(agent.target_actor, batch.next_obs),
    )
    target = batch.reward + 0.9 * (1 - batch.terminated) * jnp.minimum(nq[0], nq[1])
    want = jnp.mean((target - q[0]) ** 2) + jnp.mean((target - q[1]) ** 2)
    got = ddpg.critic_loss(agent.critic, agent, batch)
    np.testing.assert_allclose(got, want, rtol=1e-5)
    np.testing.assert_allclose(ddpg.q(agent.critic, batch.obs, batch.action), q.min(0))
    agent2, losses = jax.jit(ddpg.update)(agent, batch)
    assert np.isfinite(losses["loss/critic"]) and np.isfinite(losses["loss/actor"])


def _c51_reference(probs, shift, discount, v_min, v_max):
    """C51's projection written as a loop over atoms (Bellemare et al. 2017, Algorithm 1)."""
    atoms = probs.shape[1]
    z = np.linspace(v_min, v_max, atoms)
    dz = (v_max - v_min) / (atoms - 1)
    out = np.zeros_like(probs, dtype=np.float64)
    for b in range(probs.shape[0]):
        for j in range(atoms):
            tz = min(max(shift[b] + discount[b] * z[j], v_min), v_max)
            pos = (tz - v_min) / dz
            lo, hi = int(np.floor(pos)), int(np.ceil(pos))
            if lo == hi:
                out[b, lo] += probs[b, j]
            else:
                out[b, lo] += probs[b, j] * (hi - pos)
                out[b, hi] += probs[b, j] * (pos - lo)
    return out


def _random_batch(key, n=16, obs=6, act=2):
    k = jax.random.split(key, 4)
    return Transition(
        obs=jax.random.normal(k[0], (n, obs)),
        action=jax.random.uniform(k[1], (n, act), minval=-1, maxval=1),
        reward=3 * jax.random.normal(k[2], (n,)),
        next_obs=jax.random.normal(k[3], (n, obs)),
        terminated=jnp.zeros(n).at[:4].set(1.0),
    )


def test_distributional_projection_is_c51s_and_keeps_the_mass():
    ddpg = DDPG(LearnerConfig(critic_atoms=11, critic_v_min=-5.0, critic_v_max=5.0, **SMALL), 6, 2)
    k = jax.random.split(jax.random.PRNGKey(3), 3)
    probs = jax.nn.softmax(jax.random.normal(k[0], (32, 11)), -1)
    shift = 4 * jax.random.normal(k[1], (32,))  # some far enough to clip at either end
    discount = jax.random.uniform(k[2], (32,), minval=0.0, maxval=1.0).at[:3].set(1.0)
    shift = shift.at[:3].set(jnp.array([0.0, 1.0, -2.0]))  # exact atoms: lo == hi
    got = jax.jit(ddpg.project)(probs, shift, discount)
    want = _c51_reference(
        np.asarray(probs, np.float64), np.asarray(shift), np.asarray(discount), -5, 5
    )
    np.testing.assert_allclose(got, want, atol=1e-5)
    np.testing.assert_allclose(np.sum(got, -1), 1.0, rtol=1e-5)
    # A zero shift and a discount of one leave every distribution where it was.
    np.testing.assert_allclose(ddpg.project(probs, jnp.zeros(32), jnp.ones(32)), probs, atol=1e-6)
    # Vmapped over runs, as the chunk calls it.
    many = jax.vmap(ddpg.project)(
        jnp.stack([probs] * 2), jnp.stack([shift] * 2), jnp.stack([discount] * 2)
    )
    np.testing.assert_allclose(many[1], got, atol=1e-6)


@pytest.mark.parametrize("twin", [False, True])
def test_distributional_critic_loss_is_the_cross_entropy_of_the_projected_target(twin):
    cfg = LearnerConfig(
        critic_atoms=21, critic_v_min=-10.0, critic_v_max=10.0, twin_critic=twin, gamma=0.9, **SMALL
    )
    ddpg = DDPG(cfg, 6, 2)
    agent = ddpg.init(jax.random.PRNGKey(0))
    batch = _random_batch(jax.random.PRNGKey(1))
    logits = ddpg.critic.apply(agent.critic, batch.obs, batch.action)
    assert logits.shape == ((2, 16, 21) if twin else (16, 21))
    support = np.linspace(-10, 10, 21)
    values = np.sum(np.asarray(jax.nn.softmax(logits, -1)) * support, -1)
    np.testing.assert_allclose(
        ddpg.values(agent.critic, batch.obs, batch.action), values, rtol=1e-5, atol=1e-5
    )
    np.testing.assert_allclose(
        ddpg.q(agent.critic, batch.obs, batch.action), values.min(0) if twin else values, atol=1e-5
    )
    next_logits = ddpg.critic.apply(
        agent.target_critic, batch.next_obs, ddpg.actor.apply(agent.target_actor, batch.next_obs)
    )
    next_p = np.asarray(jax.nn.softmax(next_logits, -1), np.float64)
    if twin:  # the twin of lower mean, sample by sample
        means = np.sum(next_p * support, -1)
        next_p = np.where((means[0] <= means[1])[:, None], next_p[0], next_p[1])
    discount = 0.9 * (1 - np.asarray(batch.terminated))
    target = _c51_reference(next_p, np.asarray(batch.reward), discount, -10, 10)
    log_p = np.asarray(jax.nn.log_softmax(logits, -1), np.float64)
    want = -np.sum(target * log_p, -1).mean(-1)
    want = want.sum() if twin else want
    np.testing.assert_allclose(ddpg.critic_loss(agent.critic, agent, batch), want, rtol=1e-4)
    agent2, losses = jax.jit(ddpg.update)(agent, batch)
    assert np.isfinite(losses["loss/critic"]) and np.isfinite(losses["loss/actor"])
    # The actor ascends the critic's mean: its loss is minus the mean value of its actions.
    action = ddpg.act(agent2.actor, batch.obs)
    np.testing.assert_allclose(
        ddpg.actor_loss(agent2.actor, agent2.critic, batch),
        -np.mean(ddpg.values(agent2.critic, batch.obs, action)),
        rtol=1e-5,
    )


def test_distributional_critic_settings_are_checked():
    with pytest.raises(ValueError, match="critic_atoms"):
        LearnerConfig(critic_atoms=1)
    with pytest.raises(ValueError, match="critic_v_min"):
        LearnerConfig(critic_atoms=51, critic_v_min=5.0, critic_v_max=5.0)


def test_a_distributional_learner_trains_through_the_loop():
    learner = LearnerConfig(batch_size=4, buffer_capacity=64, critic_atoms=11, n_step=2, **SMALL)
    trainer = Trainer(_tiny(64), learner)
    ls = trainer.init(jax.random.PRNGKey(0))
    step = jax.jit(trainer.iteration)
    for _ in range(4):
        ls, stats = step(ls)
    assert float(stats["learning"]) == 1.0 and np.isfinite(float(stats["loss/critic"]))
    assert ls.agent.critic["params"]["Dense_2"]["kernel"].shape[-1] == 11  # the atoms' logits


def test_policy_delay_updates_the_actor_and_targets_once_per_group():
    learner = LearnerConfig(
        batch_size=4, buffer_capacity=64, updates_per_step=6, policy_delay=3, tau=0.1, **SMALL
    )
    trainer = Trainer(_tiny(64), learner)
    ls = trainer.init(jax.random.PRNGKey(0))
    step = jax.jit(trainer.iteration)
    for _ in range(3):  # fills the buffer past one minibatch; learning starts on the first
        ls, stats = step(ls)
    assert float(stats["learning"]) == 1.0
    # Adam counts its steps: the critic took all 18 gradient steps, the actor one in three.
    assert int(ls.agent.critic_opt[0].count) == 18
    assert int(ls.agent.actor_opt[0].count) == 6

    # One group is its first two minibatches' critic steps, then a whole step on the third.
    keys = jax.random.split(jax.random.PRNGKey(5), 3)
    agent, losses = jax.jit(trainer.update_group)(ls.agent, ls.buffer, keys)
    ref = ls.agent
    for k in keys[:2]:
        ref, _ = trainer.ddpg.update_critic(ref, *trainer.sample(ls.buffer, k, learner))
    ref, _ = trainer.ddpg.update(ref, *trainer.sample(ls.buffer, keys[2], learner))
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6), agent, ref)
    # The targets moved once, a tenth of the way to the group's final actor.
    mixed = jax.tree.map(lambda t, a: 0.9 * t + 0.1 * a, ls.agent.target_actor, agent.actor)
    jax.tree.map(
        lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5), agent.target_actor, mixed
    )
    assert np.isfinite(losses["loss/critic"]) and np.isfinite(losses["loss/actor"])

    with pytest.raises(ValueError, match=r"updates_per_step \(4\) must be a multiple of"):
        LearnerConfig(updates_per_step=4, policy_delay=3)
    with pytest.raises(ValueError, match="policy_delay"):
        LearnerConfig(policy_delay=0)

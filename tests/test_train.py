"""Learner correctness: replay FIFO, probe-env Q values, truncation, compile-once, resume."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from train import checkpoint
from train.cli import main
from train.ddpg import DDPG, LearnerConfig
from train.loop import TrainConfig, Trainer
from train.replay import Transition, buffer_init, buffer_insert, buffer_sample

SMALL = dict(actor_hidden=(32, 32), critic_hidden=(32, 32))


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
    config = TrainConfig(
        num_envs=4, total_steps=8, log_every=8, eval_every=0, checkpoint_every=0, episode_length=2
    )
    trainer = Trainer(config, LearnerConfig(batch_size=4, buffer_capacity=16, **SMALL))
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
    config = TrainConfig(num_envs=4, total_steps=8, log_every=8, eval_every=0, checkpoint_every=0)
    trainer = Trainer(
        config,
        LearnerConfig(batch_size=4, buffer_capacity=64, warmup_steps=100, **SMALL),
        tank={"e0": 0.2, "feeding_coefficient": 0.0},
    )
    ls = trainer.init(jax.random.PRNGKey(0))
    step = jax.jit(trainer.iteration)
    for _ in range(5):
        ls, _ = step(ls)
    data = jax.device_get(ls.buffer.data)
    assert data.terminated[:20].sum() > 0
    assert np.all(data.reward[:20][data.terminated[:20] == 1] <= -500)


def test_train_chunk_compiles_once():
    config = TrainConfig(num_envs=4, total_steps=16, log_every=8, eval_every=0, checkpoint_every=0)
    trainer = Trainer(config, LearnerConfig(batch_size=4, buffer_capacity=64, **SMALL))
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


def _tiny(total, **kw):
    return TrainConfig(
        num_envs=4, total_steps=total, log_every=8, eval_every=0, checkpoint_every=0, **kw
    )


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
    step, resumed = checkpoint.restore(str(tmp_path), trainer.init_runs())
    assert step == 16
    for _ in range(2):
        resumed, _ = fn(resumed)
    for a, b in zip(jax.tree.leaves(straight), jax.tree.leaves(resumed), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_interrupted_checkpoint_write_is_not_loaded(tmp_path):
    trainer = Trainer(_tiny(8), LearnerConfig(batch_size=8, buffer_capacity=64, **SMALL))
    state = trainer.init_runs()
    checkpoint.save(str(tmp_path), 8, state)
    # A write that died half-way leaves only orbax's temporary directory behind.
    os.makedirs(tmp_path / "checkpoints" / "16.orbax-checkpoint-tmp-123" / "default")
    assert checkpoint.latest_step(str(tmp_path)) == 8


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


def test_cli_smoke_writes_every_output(tmp_path):
    out = tmp_path / "run"
    rc = main(
        [
            "train",
            "--num_envs",
            "8",
            "--total_steps",
            "96",
            "--log_every",
            "48",
            "--eval_every",
            "96",
            "--eval_envs",
            "4",
            "--checkpoint_every",
            "48",
            "--learner.batch_size",
            "16",
            "--learner.buffer_capacity",
            "256",
            "--learner.actor_hidden",
            "32,32",
            "--learner.critic_hidden",
            "32,32",
            "--tank.k",
            "8",
            "--out",
            str(out),
            "--quiet",
        ]
    )
    assert rc == 0
    for name in ("config.json", "metrics.jsonl", "metrics.csv", "return.png", "tank.png"):
        assert (out / name).exists(), name
    rows = [json.loads(x) for x in open(out / "metrics.jsonl")]
    assert [r["step"] for r in rows] == [48, 96] and "eval/success_rate" in rows[-1]
    assert json.load(open(out / "config.json"))["tank"] == {"feeding_coefficient": 8.0}
    assert checkpoint.latest_step(str(out)) == 96
    assert main(["eval", str(out), "--episodes", "4"]) == 0
    assert (out / "eval.json").exists() and (out / "eval_rollout.png").exists()


@pytest.mark.parametrize(
    "argv, flag",
    [
        (["--num_envs", "0"], "num_envs"),
        (["--env", "nope"], "nope"),
        (["--tank.kk", "1"], "--tank.kk"),
        (["--learner.gamma", "2"], "learner.gamma"),
        (["--num_envs", "abc"], "--num_envs"),
        (["--tank.e0", "50"], "e0"),
        (["--bogus", "1"], "--bogus"),
        (["--env.num_obstacles", "-1"], "num_obstacles"),
    ],
)
def test_bad_flags_fail_before_compile_naming_the_flag(argv, flag, tmp_path):
    with pytest.raises(SystemExit, match=flag.replace(".", r"\.")):
        main(
            [
                "train",
                "--out",
                str(tmp_path / "r"),
                "--log_every",
                "1024",
                "--total_steps",
                "1024",
                "--eval_every",
                "0",
                "--checkpoint_every",
                "0",
                *argv,
            ]
        )


def test_sharded_over_four_cpu_devices_matches_one_device():
    code = r"""
import jax, numpy as np
from train.loop import Trainer, TrainConfig, make_mesh
from train.ddpg import LearnerConfig
assert len(jax.devices()) == 4
c = TrainConfig(num_envs=8, total_steps=16, log_every=8, eval_every=0, checkpoint_every=0)
l = LearnerConfig(batch_size=8, buffer_capacity=64, actor_hidden=(32,), critic_hidden=(32,))
one = Trainer(c, l); four = Trainer(c, l, mesh=make_mesh())
a, sa = one.chunk_fn()(one.init_runs())
b, sb = four.chunk_fn()(four.init_runs())
assert len(b.env_state.obs.sharding.device_set) == 4
assert b.buffer.data.obs.sharding.spec[0] == "data"
assert float(sb["max_energy"]) <= 10.0
for x, y in zip(jax.tree.leaves(a.agent), jax.tree.leaves(b.agent)):
    np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-4, atol=1e-5)
print("ok")
"""
    env = dict(
        os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu"
    )
    r = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600
    )
    assert r.returncode == 0 and "ok" in r.stdout, r.stderr[-3000:]


def test_cli_stops_once_every_run_is_solved_then_evaluates_each_run(tmp_path, monkeypatch):
    """Time-to-solve: per-run times are read after the evaluation, and the run stops early.

    The two runs are a ``--sweep k=5,15``: ``nebjax eval`` evaluates each with its own K.
    """

    def evaluate(self, actor_params, key, sweep=None):  # every run "solves" at once
        return {"eval/success_rate": jnp.ones(()), "eval/max_energy": jnp.zeros(())}

    monkeypatch.setattr(Trainer, "evaluate", evaluate)
    out = tmp_path / "run"
    argv = ["train", "--num_envs", "4", "--total_steps", "48", "--log_every", "8"]
    argv += ["--eval_every", "16", "--eval_envs", "2", "--checkpoint_every", "0"]
    argv += ["--sweep", "k=5,15", "--learner.batch_size", "4", "--learner.buffer_capacity", "64"]
    argv += ["--learner.actor_hidden", "8", "--learner.critic_hidden", "8"]
    argv += ["--stop_when_solved", "true", "--out", str(out), "--quiet"]
    assert main(argv) == 0
    rows = [json.loads(x) for x in open(out / "metrics.jsonl")]
    assert [r["step"] for r in rows] == [8, 16]  # stopped at the first evaluation, not at 48
    last = rows[-1]
    assert last["eval_wall_time"] >= last["wall_time"] > 0
    assert last["solved_wall_time"] == [last["eval_wall_time"]] * 2
    # The stopped run left a checkpoint; a multi-seed run evaluates seed by seed.
    monkeypatch.undo()
    assert main(["eval", str(out), "--episodes", "2", "--plot_seed", "1"]) == 0
    ev = json.load(open(out / "eval.json"))
    assert ev["seeds"] == 2 and len(ev["eval/success_rate"]) == 2
    assert ev["sweep"] == {"feeding_coefficient": [5.0, 15.0]}
    assert ev["eval/max_energy/mean"] == pytest.approx(np.mean(ev["eval/max_energy"]))
    assert max(ev["eval/max_energy"]) <= 10.0  # Emax of the reacher's tank
    assert (out / "eval_rollout.png").exists()
    with pytest.raises(SystemExit, match="plot_seed"):
        main(["eval", str(out), "--plot_seed", "2"])


def test_cli_stops_once_solved_seeds_have_solved(tmp_path, monkeypatch):
    """``--solved_seeds 1`` of 2: stops when seed 0 solves, seed 1 still unsolved."""

    first = jax.random.split(jax.random.PRNGKey(10_000), 2)[0]  # seed 0's eval key (seed + 1e4)

    def evaluate(self, actor_params, key, sweep=None):  # vmapped: only seed 0 "solves"
        solved = jnp.all(key == first).astype(jnp.float32)
        return {"eval/success_rate": solved, "eval/max_energy": jnp.zeros(())}

    monkeypatch.setattr(Trainer, "evaluate", evaluate)
    out = tmp_path / "run"
    argv = ["train", "--num_envs", "4", "--total_steps", "48", "--log_every", "8"]
    argv += ["--eval_every", "16", "--eval_envs", "2", "--checkpoint_every", "0", "--seeds", "2"]
    argv += ["--learner.batch_size", "4", "--learner.buffer_capacity", "64"]
    argv += ["--learner.actor_hidden", "8", "--learner.critic_hidden", "8"]
    base = [*argv, "--stop_when_solved", "true", "--out", str(out), "--quiet"]
    assert main([*base, "--solved_seeds", "1"]) == 0
    rows = [json.loads(x) for x in open(out / "metrics.jsonl")]
    assert [r["step"] for r in rows] == [8, 16]
    assert rows[-1]["solved_wall_time"] == [rows[-1]["eval_wall_time"], None]
    shutil.rmtree(out)
    assert main(base) == 0  # every seed (the default) never happens: runs to --total_steps
    assert json.loads(open(out / "metrics.jsonl").readlines()[-1])["step"] == 48
    with pytest.raises(SystemExit, match="solved_seeds"):
        main([*base, "--solved_seeds", "3"])


def test_a_later_run_in_the_same_process_counts_from_its_own_start():
    import time

    from train import PROCESS_START, cli

    cli._run_start()
    before = time.time()
    assert cli._run_start() >= before > PROCESS_START
    # In a fresh process the first run counts from the import of `train`.
    code = "from train import PROCESS_START, cli; assert cli._run_start() == PROCESS_START"
    subprocess.run([sys.executable, "-c", code], check=True, env={**os.environ})

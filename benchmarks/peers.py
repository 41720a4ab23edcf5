"""Peers on the same machine: MuJoCo C, gymnasium's MuJoCo Reacher and SB3's DDPG.

- ``mujoco_c``: the same reacher model as nebjax's, stepped by MuJoCo C (``mj_step`` x
  ``n_substeps`` per env step, random controls) in one Python thread: the engine a CPU
  simulation loop runs on.
- ``gymnasium``: ``gymnasium.make("Reacher-v5")`` (its own 2-link reacher), raw ``env.step`` of
  random actions with resets, one env, one thread.
- ``sb3_ddpg``: stable-baselines3's DDPG on ``Reacher-v5`` with the thesis's networks (actor
  512-256-128, critic 400-300), batch 256, one gradient step per env step, CPU torch; the rate
  is timed after ``learning_starts`` (when every env step also takes a gradient step).

gymnasium, stable-baselines3 and torch are the optional ``baselines`` extra
(``pip install -e '.[baselines]'``); a peer whose package is missing is recorded as skipped.
"""

from __future__ import annotations

import time

import numpy as np


def mujoco_c(env: str = "reacher2d", steps: int = 20_000) -> dict:
    import mujoco

    import envs

    task = envs.make(env, neb=False)
    model = task.mj_model
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    controls = rng.uniform(-1, 1, (steps, model.nu))
    mujoco.mj_forward(model, data)
    t0 = time.perf_counter()
    for i in range(steps):
        data.ctrl[:] = controls[i]
        for _ in range(task.n_substeps):
            mujoco.mj_step(model, data)
    seconds = time.perf_counter() - t0
    return {
        "what": f"MuJoCo C mj_step x {task.n_substeps}, nebjax {env} model, 1 thread",
        "mujoco": mujoco.__version__,
        "steps": steps,
        "seconds": seconds,
        "env_steps_per_second": steps / seconds,
    }


def gymnasium_reacher(steps: int = 20_000) -> dict:
    try:
        import gymnasium as gym
    except ImportError:
        return {"skipped": "gymnasium is not installed (optional 'baselines' extra)"}
    env = gym.make("Reacher-v5")
    env.reset(seed=0)
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(steps)]
    t0 = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
    seconds = time.perf_counter() - t0
    return {
        "what": "gymnasium Reacher-v5 env.step, random actions, 1 env",
        "gymnasium": gym.__version__,
        "steps": steps,
        "seconds": seconds,
        "env_steps_per_second": steps / seconds,
    }


def sb3_ddpg(steps: int = 2_000, learning_starts: int = 500) -> dict:
    if steps <= 0:
        return {"skipped": "not run in this profile"}
    try:
        import gymnasium as gym
        import stable_baselines3
        import torch
        from stable_baselines3 import DDPG
        from stable_baselines3.common.callbacks import BaseCallback
    except ImportError as e:
        return {"skipped": f"{e.name} is not installed (optional 'baselines' extra)"}

    class Clock(BaseCallback):
        def __init__(self):
            super().__init__()
            self.start = None

        def _on_step(self) -> bool:
            if self.num_timesteps == learning_starts:
                self.start = time.perf_counter()
            return True

    env = gym.make("Reacher-v5")
    model = DDPG(
        "MlpPolicy",
        env,
        learning_rate=1e-3,
        batch_size=256,
        train_freq=1,
        gradient_steps=1,
        learning_starts=learning_starts,
        policy_kwargs={"net_arch": {"pi": [512, 256, 128], "qf": [400, 300]}},
        device="cpu",
        seed=0,
        verbose=0,
    )
    clock = Clock()
    model.learn(total_timesteps=learning_starts + steps, callback=clock)
    seconds = time.perf_counter() - clock.start
    return {
        "what": "stable-baselines3 DDPG, Reacher-v5, actor 512-256-128, critic 400-300, "
        "batch 256, 1 gradient step per env step, CPU torch",
        "stable-baselines3": stable_baselines3.__version__,
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "steps": steps,
        "seconds": seconds,
        "env_steps_per_second": steps / seconds,
        "grad_steps_per_second": steps / seconds,
    }


def run_section(env: str, sizes: dict, on_row=None) -> dict:
    out = {}
    for name, fn, kwargs in (
        ("mujoco_c", mujoco_c, {"env": env, "steps": sizes["mujoco_c"]}),
        ("gymnasium", gymnasium_reacher, {"steps": sizes["gymnasium"]}),
        ("sb3_ddpg", sb3_ddpg, {"steps": sizes["sb3_ddpg"]}),
    ):
        try:
            out[name] = fn(**kwargs)
        except Exception as e:
            out[name] = {"error": f"{type(e).__name__}: {str(e)[:300]}"}
        print(f"peer {name}: {out[name].get('env_steps_per_second', out[name])}", flush=True)
        if on_row:
            on_row(out)
    return out

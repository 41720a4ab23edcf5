"""Teacher-critic feeding (thesis Sec. 7.4): a trained run's frozen critic feeds the tank.

``nebjax train --teacher RUN_DIR`` replaces the task's potential by the teacher's value,
``V(S) = -V_T(S)`` with ``V_T(S) = Q_T(S, pi_T(S))`` (:func:`nebjax.critic_potential`), so

    E_in = F(K (V_T(S_{t+1}) - V_T(S_t))),  clipped to [0, Emax - E]

as for any potential: energy enters only while the teacher judges the new state better, and
the level can never pass ``Emax`` whatever the teacher says. The teacher observes the task
observation plus its own tank slots; since the student's tank level is not known until the
energy in is (it depends on this value), the teacher always sees its slots as a full tank
with no flows (``E = Emax``, or ``E0`` for an unbounded tank), so its value measures task
progress alone.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

import envs
from nebjax.feeding import critic_potential
from nebjax.tank import tank_init
from train import checkpoint
from train.ddpg import DDPG, LearnerConfig


def check_teacher(run_dir: str, env: str) -> dict:
    """The teacher run's saved config; a ``ValueError`` naming what is wrong (no run there, no
    checkpoint, another env) before anything compiles."""
    path = os.path.join(run_dir, "config.json")
    if not os.path.exists(path):
        raise ValueError(f"--teacher {run_dir}: no config.json there (not a run dir)")
    from train.result import read_config

    try:
        saved = read_config(run_dir)  # with the physics it was trained on
    except ValueError as e:
        raise ValueError(f"--teacher {e}") from None
    if saved["train"]["env"] != env:
        raise ValueError(
            f"--teacher {run_dir}: trained on {saved['train']['env']!r}, not on --env {env!r}"
        )
    if not os.path.isdir(os.path.join(run_dir, "checkpoints")):
        raise ValueError(f"--teacher {run_dir}: no checkpoint to take the critic from")
    return saved


def teacher_value(run_dir: str, env: str, run: int = 0) -> Callable:
    """``V_T(state)`` of run ``run`` of the teacher in ``run_dir``, for task states of ``env``
    (their ``obs`` is the task's observation, before the tank's slots are appended)."""
    saved = check_teacher(run_dir, env)
    learner = {k: tuple(v) if isinstance(v, list) else v for k, v in saved["learner"].items()}
    sweep = saved["train"].get("sweep", "")
    runs = saved["train"]["seeds"] * (len(sweep.partition("=")[2].split(",")) if sweep else 1)
    if not 0 <= run < runs:
        raise ValueError(f"--teacher_run {run}: the teacher has {runs} runs")
    neb = envs.make(env, tank=saved["tank"] or None, **saved["env"])
    ddpg = DDPG(LearnerConfig(**learner), neb.observation_size, neb.action_size)
    _, loaded = checkpoint.restore_params(run_dir, ddpg.params_like(runs))
    if runs > 1:
        loaded = jax.tree.map(lambda x: x[run], loaded)
    loaded = jax.tree.map(np.asarray, loaded)  # constants of the student's program
    c = neb.tank
    full = c.e_max if np.isfinite(float(c.e_max)) else c.e0
    tank = tank_init(c, neb.num_actuators)
    tank = dataclasses.replace(tank, energy=jnp.float32(full), prev_energy=jnp.float32(full))

    def value(state) -> jax.Array:
        obs = neb.observe(state.obs, tank)
        return ddpg.q(loaded["critic"], obs, ddpg.act(loaded["actor"], obs))

    return value


def teacher_potential(run_dir: str, env: str, run: int = 0) -> Callable:
    """The student's potential ``V(S) = -V_T(S)``."""
    return critic_potential(teacher_value(run_dir, env, run))

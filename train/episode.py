"""One inference episode of a trained policy, as one jitted program (rollout plots, videos).

The reset and every step of the episode are one ``jax.jit`` of a ``lax.scan``: a single
compile, and no MJX call runs op by op outside it (an eager MJX reset dispatches hundreds of
small programs, each compiled on first use). The program is kept per (trainer, swept value,
length), so ``nebjax eval --video`` plots and renders the same episode from one compile.
"""

from __future__ import annotations

import functools

import numpy as np


@functools.lru_cache(maxsize=8)
def _program(trainer, sweep: float | None, length: int):
    import jax
    import jax.numpy as jnp

    env = trainer.eval_env_for(sweep)  # inference mode; a swept run: its own value
    markers = getattr(env.unwrapped, "render_markers", lambda state: [])

    def record(state) -> dict:
        d, tank = state.pipeline_state, state.info["tank"]
        return {
            "qpos": d.qpos,
            "qvel": d.qvel,
            "mocap_pos": d.mocap_pos,
            "energy": tank.energy,
            "total_energy_out": tank.total_energy_out,
            "decoupled": state.metrics["tank/decoupled"],
            "distance": state.metrics.get("distance", jnp.full((), jnp.nan)),
            "markers": markers(state),
        }

    def episode(actor_params, key):
        def body(state, _):
            state = env.step(state, trainer.ddpg.act(actor_params, state.obs))
            return state, record(state)

        return jax.lax.scan(body, env.reset(key), None, length)[1]

    return jax.jit(episode), env


def inference_episode(trainer, actor_params, seed: int = 0, length=None, sweep=None):
    """Per-step records of one inference episode from ``PRNGKey(seed)``: ``(records, env)``.

    ``records`` maps ``qpos``, ``qvel``, ``mocap_pos``, ``energy``, ``total_energy_out``,
    ``decoupled``, ``distance`` (NaN for a task without one) and ``markers`` (the task's
    ``render_markers``) to numpy arrays whose leading axis is the step, 1 to ``length``
    (default: the run's episode length).
    """
    import jax

    length = int(length or trainer.episode_length)
    value = None if sweep is None else float(sweep)
    fn, env = _program(trainer, value, length)
    records = jax.device_get(fn(actor_params, jax.random.PRNGKey(seed)))
    return jax.tree.map(np.asarray, records), env

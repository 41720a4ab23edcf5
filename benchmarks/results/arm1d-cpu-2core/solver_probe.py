"""The solver probe behind this folder's README: the arm1d env's step time and trajectory
under MJX solver settings, 128 envs pushing the +pi/4 box (ctrl 1 plus Gaussian noise 0.5,
clipped) for 20 control steps from reset.

    JAX_PLATFORMS=cpu python benchmarks/results/arm1d-cpu-2core/solver_probe.py > probe.txt

Prints each setting's ms per step and its largest |q| departure from a 64-iteration,
32-line-search, 1e-8 solve after 5, 10 and 20 steps.
"""

import time

import jax
import jax.numpy as jnp
import numpy as np

from envs import registry

N, STEPS = 128, 20
SETTINGS = [  # (iterations, ls_iterations, tolerance)
    (64, 32, 1e-8),
    (32, 16, 1e-8),
    (32, 8, 1e-6),
    (16, 8, 1e-6),
    (8, 8, 1e-6),
]


def run(iterations: int, ls_iterations: int, tolerance: float):
    env = registry.make("arm1d_push", neb=False)
    opt = env.mjx_model.opt.replace(
        iterations=iterations, ls_iterations=ls_iterations, tolerance=tolerance
    )
    env.mjx_model = env.mjx_model.replace(opt=opt)
    step = jax.jit(jax.vmap(env.step))
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), N))
    push = jnp.ones((N, 1))
    state = step(state, push)
    jax.block_until_ready(state.obs)
    qpos, t0 = [], time.perf_counter()
    for key in jax.random.split(jax.random.PRNGKey(1), STEPS):
        state = step(state, jnp.clip(push + 0.5 * jax.random.normal(key, (N, 1)), -1, 1))
        qpos.append(np.asarray(state.pipeline_state.qpos))
    return (time.perf_counter() - t0) / STEPS, np.stack(qpos)


reference = None
for setting in SETTINGS:
    seconds, qpos = run(*setting)
    reference = qpos if reference is None else reference
    departure = np.abs(qpos - reference).max(axis=(1, 2))[[4, 9, 19]]
    print(
        f"iterations {setting[0]:2d}, ls {setting[1]:2d}, tolerance {setting[2]:.0e}: "
        f"{seconds * 1e3:6.1f} ms/step, departure after 5/10/20 steps {departure}",
        flush=True,
    )

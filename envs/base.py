"""A minimal brax-API environment over a raw MJX model.

``State.pipeline_state`` is an ``mjx.Data``, as in MuJoCo Playground; brax's own wrappers
(``EpisodeWrapper``, ``VmapWrapper``) and :class:`nebjax.wrapper.NEBWrapper` work on it.
"""

from __future__ import annotations

import contextlib
import functools
from importlib import resources

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import Env, State
from mujoco import mjx
from mujoco.mjx._src import forward as mjx_forward
from mujoco.mjx._src import scan as mjx_scan

from envs import physics as envs_physics

# RK4's four stages: the fraction of the step each stage's state is advanced by from the
# step's start (the previous stage's derivative times it), and the stage's weight.
_RK4_ADVANCE = np.array([0.0, 0.5, 0.5, 1.0])
_RK4_WEIGHT = np.array([1.0, 2.0, 2.0, 1.0]) / 6.0


def rk4_step(model: mjx.Model, data: mjx.Data) -> mjx.Data:
    """One RK4 step, MuJoCo's ``mj_RungeKutta`` (as ``mjx.step`` computes it), with the four
    stages' ``mjx.forward`` traced once, as the body of a four-step ``lax.scan``.

    ``mjx.step`` calls ``forward`` for the first stage and unrolls the other three, so its
    graph holds four copies of the forward pass (collision, constraints, the solver's loops);
    here it holds one (the reacher's 50-step scan compiles in 9.5 s instead of 19-21 s on an
    H100, docs/fast.md). Stage ``i`` evaluates
    the dynamics at the step's start advanced by ``_RK4_ADVANCE[i]`` of a step with the
    previous stage's velocity and acceleration (the first stage at the start itself); the
    step then advances with the weighted sums of the stages' velocities, accelerations and
    activation rates. The solver of each stage is warm-started from ``data.qacc_warmstart``,
    and the step leaves the last stage's acceleration there, as MuJoCo does.
    """
    dt = model.opt.timestep
    d0 = data

    def stage(carry, x):
        qvel_sum, qacc_sum, act_dot_sum, kqvel, kqacc, kact_dot, d = carry
        advance, weight = x[0], x[1]
        qpos = mjx_scan.flat(
            model,
            lambda *a: mjx_forward._integrate_pos(*a, dt=dt),
            "jqv",
            "q",
            model.jnt_type,
            d0.qpos,
            advance * kqvel,
        )
        # The first stage is the step's start exactly (no rounding of a zero advance).
        qpos = jnp.where(advance > 0, qpos, d0.qpos)
        kqvel = d0.qvel + advance * kqacc * dt
        act = d0.act + advance * kact_dot * dt
        d = mjx_forward.forward(
            model, d.replace(qpos=qpos, qvel=kqvel, act=act, time=d0.time + advance * dt)
        )
        carry = (
            qvel_sum + weight * kqvel,
            qacc_sum + weight * d.qacc,
            act_dot_sum + weight * d.act_dot,
            kqvel,
            d.qacc,
            d.act_dot,
            d,
        )
        return carry, None

    # Zeros shaped (and under vmap batched) as ``x``: a carry that starts unbatched and comes
    # out batched makes ``scan``'s batching rule trace its body, the forward pass, twice.
    zeros = lambda x: jnp.where(False, x, 0)
    init = (
        zeros(d0.qvel),
        zeros(d0.qacc),
        zeros(d0.act_dot),
        d0.qvel,
        zeros(d0.qacc),
        zeros(d0.act_dot),
        d0,
    )
    stages = jnp.asarray(np.stack([_RK4_ADVANCE, _RK4_WEIGHT], 1), d0.qpos.dtype)
    (qvel, qacc, act_dot, *_, d1), _ = jax.lax.scan(stage, init, stages)
    d = d1.replace(qpos=d0.qpos, qvel=d0.qvel, act=d0.act, time=d0.time)
    return mjx_forward._advance(model, d, act_dot, qacc, qvel)


def physics_step(model: mjx.Model, data: mjx.Data) -> mjx.Data:
    """``mjx.step``, with RK4 as :func:`rk4_step` (the same step, one forward pass traced
    instead of four)."""
    if model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4:
        return rk4_step(model, data)
    return mjx.step(model, data)


def load_asset(name: str) -> str:
    """The text of an MJCF file shipped in ``envs/assets``."""
    return resources.files("envs.assets").joinpath(name).read_text()


class MjxEnv(Env):
    """Holds a MuJoCo model, its MJX copy and the number of physics substeps per action.

    Matmul precision is scoped: the physics (:meth:`forward` and :meth:`substeps`, which
    :meth:`pipeline_init` and :meth:`pipeline_step` call) is traced under
    ``jax.default_matmul_precision(matmul_precision)``, ``"float32"`` by default, while the
    learner's networks keep JAX's default, which lets a GPU compute float32 dots in
    TensorFloat32 (10 mantissa bits). On a CPU both are float32. ``None`` (set on the class
    or an instance) leaves the physics at JAX's default too.
    """

    matmul_precision: str | None = "float32"

    def __init__(self, xml: str, n_substeps: int, physics: dict | None = None):
        if n_substeps < 1:
            raise ValueError(f"n_substeps must be >= 1, got {n_substeps}")
        self.mj_model = mujoco.MjModel.from_xml_string(xml)
        # Integrator and solver options over the MJCF's <option> (envs.physics).
        envs_physics.apply(self.mj_model, physics or {})
        self.mjx_model = mjx.put_model(self.mj_model)
        self.n_substeps = int(n_substeps)

    @property
    def dt(self) -> float:
        """Control period in seconds: ``timestep * n_substeps``."""
        return float(self.mj_model.opt.timestep) * self.n_substeps

    def physics_precision(self) -> contextlib.AbstractContextManager:
        """The context the physics is traced in (see the class doc)."""
        if self.matmul_precision is None:
            return contextlib.nullcontext()
        return jax.default_matmul_precision(self.matmul_precision)

    def forward(self, model: mjx.Model, data: mjx.Data) -> mjx.Data:
        """``mjx.forward`` on ``model``, at the physics' precision."""
        with self.physics_precision():
            return mjx.forward(model, data)

    def substeps(self, model: mjx.Model, data: mjx.Data) -> mjx.Data:
        """``n_substeps`` physics steps (:func:`physics_step`) on ``model``, at the physics'
        precision."""
        with self.physics_precision():
            return jax.lax.fori_loop(0, self.n_substeps, lambda _, d: physics_step(model, d), data)

    def kinematics(self, model: mjx.Model, data: mjx.Data) -> mjx.Data:
        """``mjx.kinematics`` on ``model`` (body, geom and site poses), at the physics'
        precision."""
        # Named as forward's phases are (fwd_*), where profiles and scatter audits
        # (benchmarks.determinism) look for the physics.
        with self.physics_precision(), jax.named_scope("fwd_kinematics"):
            return mjx.kinematics(model, data)

    def pipeline_init(self, qpos: jax.Array, qvel: jax.Array, **fields) -> mjx.Data:
        """``mjx.Data`` at the given state with its kinematics computed: the body, geom and
        site poses a reset's observation and potential read.

        The dynamics (mass matrix, forces, constraints) are not computed: a physics step
        computes them from ``qpos``, ``qvel``, ``act``, ``ctrl`` and ``qacc_warmstart``
        (zero here, as after a full ``mjx.forward``) before it reads any, so the next step
        is the same bit for bit. Skipping ``forward`` at reset keeps a constraint solve out
        of every auto-reset: the reacher's training step program is about a quarter smaller.
        """
        data = mjx.make_data(self.mjx_model).replace(qpos=qpos, qvel=qvel, **fields)
        return self.kinematics(self.mjx_model, data)

    def pipeline_step(self, data: mjx.Data, ctrl: jax.Array) -> mjx.Data:
        """``n_substeps`` calls of ``mjx.step`` with the control held (zero-order hold)."""
        return self.substeps(self.mjx_model, data.replace(ctrl=ctrl))

    @functools.cached_property
    def observation_size(self) -> int:
        state = jax.eval_shape(self.reset, jax.ShapeDtypeStruct((2,), jnp.uint32))
        return int(state.obs.shape[-1])

    @property
    def action_size(self) -> int:
        return int(self.mj_model.nu)

    @property
    def backend(self) -> str:
        return "mjx"

    def reset(self, rng: jax.Array) -> State:  # pragma: no cover - abstract
        raise NotImplementedError

    def step(self, state: State, action: jax.Array) -> State:  # pragma: no cover - abstract
        raise NotImplementedError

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
from brax.envs.base import Env, State
from mujoco import mjx

from envs import physics as envs_physics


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
        """``n_substeps`` calls of ``mjx.step`` on ``model``, at the physics' precision."""
        with self.physics_precision():
            return jax.lax.fori_loop(0, self.n_substeps, lambda _, d: mjx.step(model, d), data)

    def pipeline_init(self, qpos: jax.Array, qvel: jax.Array, **fields) -> mjx.Data:
        """``mjx.Data`` at the given state, with positions-dependent quantities computed."""
        data = mjx.make_data(self.mjx_model).replace(qpos=qpos, qvel=qvel, **fields)
        return self.forward(self.mjx_model, data)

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

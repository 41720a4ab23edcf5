"""Experiment 1 (thesis Ch. 4): a 2-DOF planar reacher tracking a moving target.

The target is drawn uniformly in the disc of radius 1.5 m and circles the base at a constant
angular velocity ``omega ~ U(-omega_max, omega_max)`` rad/s, drawn per episode and not
observed. The task observation (10 values, the first ten slots of Eq. 4.5) is

    cos q1, cos q2, sin q1, sin q2, qd1, qd2, x_tar, y_tar, x_ee, y_ee

and :class:`nebjax.wrapper.NEBWrapper` appends ``E_t, E_out_1, E_out_2, E_in`` (14 in all).
The task reward is ``-0.5 D + 20 [D < 0.05]`` with ``D`` the planar end-effector-to-target
distance after the step; the tank adds ``E_in - E_out - 5 (1 - E/Emax)`` and the -500
depletion penalty (Eq. 4.6). The potential feeding the tank is ``V(S) = D``.

With ``num_obstacles > 0`` fixed boxes (half-size 0.1 x 0.1 x 0.2 m) are placed per episode
at random, away from the arm's initial pose (angle from the +x axis in [0.35, 2 pi - 0.35],
radius U(0.35, 1.5) m); pushing against them drains the tank (ISP, Fig. 4.9).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from brax.envs.base import State

from envs.base import MjxEnv, load_asset

OBSERVATION_NAMES = (
    "cos_q1",
    "cos_q2",
    "sin_q1",
    "sin_q2",
    "qd1",
    "qd2",
    "x_target",
    "y_target",
    "x_ee",
    "y_ee",
)

_OBSTACLE = (
    '<body name="obstacle{i}" mocap="true" pos="0 {y} 0.2">'
    '<geom name="obstacle{i}" type="box" size="0.1 0.1 0.2" contype="0" conaffinity="2" '
    'friction="0.1 0.005 0.0001" rgba="0.45 0.45 0.45 1"/></body>'
)


@dataclasses.dataclass(frozen=True)
class Reacher2DConfig:
    """Static settings of the reacher task (defaults: thesis Ch. 4, facts file)."""

    n_substeps: int = 2
    target_radius: float = 1.5
    omega_max: float = 1.0
    success_distance: float = 0.05
    success_bonus: float = 20.0
    distance_weight: float = 0.5
    init_qpos_noise: float = 0.1
    init_qvel_noise: float = 0.005
    num_obstacles: int = 0

    def __post_init__(self):
        for name in ("target_radius", "success_distance", "distance_weight"):
            if not getattr(self, name) > 0:
                raise ValueError(f"reacher2d: {name} must be > 0, got {getattr(self, name)}")
        for name in ("omega_max", "init_qpos_noise", "init_qvel_noise", "success_bonus"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"reacher2d: {name} must be >= 0, got {getattr(self, name)}")
        if self.n_substeps < 1:
            raise ValueError(f"reacher2d: n_substeps must be >= 1, got {self.n_substeps}")
        if not 0 <= self.num_obstacles <= 16:
            raise ValueError(
                f"reacher2d: num_obstacles must be in [0, 16], got {self.num_obstacles}"
            )


class Reacher2D(MjxEnv):
    """The Experiment 1 reacher as a brax-API env over MJX; see the module docstring."""

    def __init__(self, config: Reacher2DConfig | None = None, **overrides):
        config = dataclasses.replace(config or Reacher2DConfig(), **overrides)
        self.config = config
        xml = load_asset("reacher2d.xml")
        obstacles = "".join(_OBSTACLE.format(i=i, y=10.0 + i) for i in range(config.num_obstacles))
        super().__init__(xml.replace("<!--OBSTACLES-->", obstacles), config.n_substeps)
        self._ee_geom = self.mj_model.geom("fingertip").id

    def _target(self, info: dict, time: jax.Array) -> jax.Array:
        angle = info["target_phase"] + info["target_omega"] * time
        return info["target_radius"] * jnp.stack([jnp.cos(angle), jnp.sin(angle)])

    def end_effector(self, data) -> jax.Array:
        """Planar end-effector position ``(x_ee, y_ee)``."""
        return data.geom_xpos[self._ee_geom, :2]

    def reset(self, rng: jax.Array) -> State:
        c = self.config
        k_q, k_qd, k_r, k_phase, k_omega, k_obs = jax.random.split(rng, 6)
        qpos = jax.random.uniform(k_q, (2,), minval=-c.init_qpos_noise, maxval=c.init_qpos_noise)
        qvel = jax.random.uniform(k_qd, (2,), minval=-c.init_qvel_noise, maxval=c.init_qvel_noise)
        fields = {}
        if c.num_obstacles:
            k_a, k_rad = jax.random.split(k_obs)
            angle = jax.random.uniform(
                k_a, (c.num_obstacles,), minval=0.35, maxval=2 * jnp.pi - 0.35
            )
            radius = jax.random.uniform(k_rad, (c.num_obstacles,), minval=0.35, maxval=1.5)
            xy = radius[:, None] * jnp.stack([jnp.cos(angle), jnp.sin(angle)], -1)
            fields["mocap_pos"] = jnp.concatenate([xy, jnp.full((c.num_obstacles, 1), 0.2)], -1)
        data = self.pipeline_init(qpos, qvel, **fields)
        info = {
            # sqrt of a uniform gives a uniform density over the disc.
            "target_radius": c.target_radius * jnp.sqrt(jax.random.uniform(k_r)),
            "target_phase": jax.random.uniform(k_phase, minval=0.0, maxval=2 * jnp.pi),
            "target_omega": jax.random.uniform(k_omega, minval=-c.omega_max, maxval=c.omega_max),
            "time": jnp.zeros(()),
        }
        target = self._target(info, info["time"])
        info["target"] = target
        distance = jnp.linalg.norm(self.end_effector(data) - target)
        metrics = {"reward/task": jnp.zeros(()), "distance": distance, "success": jnp.zeros(())}
        info["success"] = jnp.zeros((), bool)
        return State(data, self._obs(data, target), jnp.zeros(()), jnp.zeros(()), metrics, info)

    def step(self, state: State, action: jax.Array) -> State:
        c = self.config
        data = self.pipeline_step(state.pipeline_state, action)
        info = dict(state.info)
        info["time"] = state.info["time"] + self.dt
        target = self._target(info, info["time"])
        info["target"] = target
        distance = jnp.linalg.norm(self.end_effector(data) - target)
        near = distance < c.success_distance
        reward = -c.distance_weight * distance + c.success_bonus * near
        info["success"] = near
        metrics = {"reward/task": reward, "distance": distance, "success": near.astype(jnp.float32)}
        return state.replace(
            pipeline_state=data,
            obs=self._obs(data, target),
            reward=reward,
            done=jnp.zeros(()),
            metrics=metrics,
            info=info,
        )

    def _obs(self, data, target: jax.Array) -> jax.Array:
        q, qd = data.qpos[:2], data.qvel[:2]
        return jnp.concatenate([jnp.cos(q), jnp.sin(q), qd, target, self.end_effector(data)])

    def potential(self, state: State) -> jax.Array:
        """``V(S) = D``: planar distance from end effector to target (Eq. 4.4)."""
        return jnp.linalg.norm(self.end_effector(state.pipeline_state) - state.info["target"])

"""Experiment 1 (thesis Ch. 4): a 2-DOF planar reacher tracking a moving target.

The target is drawn uniformly in the disc of radius 1.5 m and circles the base at a constant
angular velocity ``omega ~ U(-omega_max, omega_max)`` rad/s, drawn per episode and not
observed. The task observation (10 values, the first ten slots of Eq. 4.5) is

    cos q1, cos q2, sin q1, sin q2, qd1, qd2, x_tar, y_tar, x_ee, y_ee

and :class:`nebjax.wrapper.NEBWrapper` appends ``E_t, E_out_1, E_out_2, E_in`` (14 in all).
The task reward is ``-0.5 D + 20 [D < 0.05]`` with ``D`` the planar end-effector-to-target
distance after the step; the tank adds ``E_in - E_out - 5 (1 - E/Emax)`` and the -500
depletion penalty (Eq. 4.6). The potential feeding the tank is ``V(S) = D``.

With ``num_obstacles > 0`` fixed boxes (half-size 0.1 x 0.1 x 0.2 m, mocap bodies that collide
with the arm only) are placed per episode at random, clear of the arm's initial pose; pushing
against them drains the tank (ISP, Fig. 4.9). Placement rule, in polar coordinates
``(rho, alpha)`` of the box centre about the base, with ``alpha`` from the +x axis:

    rho ~ U(0.35, 1.5),   alpha ~ U(alpha_min(rho), 2 pi - alpha_min(rho)),
    alpha_min(rho) = 2 q_noise + arcsin((r_arm + h_box) / rho).

At reset ``|q1|, |q2| <= q_noise`` (``init_qpos_noise``), so the arm's centre line (both link
segments and the fingertip centre, all positive combinations of the two link directions) lies
in the cone ``|angle| <= max(|q1|, |q1 + q2|) <= 2 q_noise``. The arm is that centre line
dilated by ``r_arm = 0.1`` m (capsule and fingertip radius); the box's footprint lies in the
disc of radius ``h_box = 0.1 sqrt 2`` (its half-diagonal) around its centre. A centre at
angular gap ``delta <= pi/2`` from the cone is at least ``rho sin(delta)`` from it, so a gap
of ``arcsin((r_arm + h_box) / rho)`` keeps the box off the arm: no reset starts in contact
(the bound is conservative; over 20,000 resets the closest box was 6.5 cm away). The radii
and half-sizes are read from the model; the draw is branch-free and jittable.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
from brax.envs.base import State

from envs import physics as envs_physics
from envs.base import MjxEnv, load_asset

# Physics presets (``physics=``; envs.physics), measured in benchmarks/results/physics-*:
# "default" is the fastest solver setting found within the parity budget (largest joint-angle
# error at most 1e-3 rad over 50 random control steps against MuJoCo C in float64 with
# "exact", MuJoCo's default solver settings); "mjcf" the MJCF's own <option> (16 iterations
# of 16 line-search steps); "fast" two iterations of four and "fastest" one of four, beyond
# the budget, for training only: their actors are judged on "default"
# (TrainConfig.eval_physics). "fastest" is the accelerator recipe's training physics.
PHYSICS = {
    "default": "iterations=5,ls_iterations=4",
    "mjcf": "",
    "fast": "iterations=2,ls_iterations=4",
    "fastest": "iterations=1,ls_iterations=4",
    "exact": envs_physics.EXACT,
}

# The parity budget of "default": the largest hinge-joint angle error (rad) of MJX in float32
# against MuJoCo C in float64 with "exact", within the first N random control steps (N: the
# key). Measured on the CPU: 2.9e-5 rad at 50 steps; 4 iterations give 1.2e-3, "fast" 2.4e-2,
# "fastest" 0.18 (benchmarks/results/physics-cpu-2core/reacher2d.json).
PARITY_BUDGET = {50: 1e-3}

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

# Obstacle centres are drawn at these distances from the base (m); see the module docstring.
OBSTACLE_RADIUS_RANGE = (0.35, 1.5)

_OBSTACLE = (
    '<body name="obstacle{i}" mocap="true" pos="0 {y} 0.2">'
    '<geom name="obstacle{i}" type="box" size="0.1 0.1 0.2" contype="0" conaffinity="2" '
    'friction="0.1 0.005 0.0001" rgba="0.45 0.45 0.45 1"/></body>'
)


@dataclasses.dataclass(frozen=True)
class Reacher2DConfig:
    """Static settings of the reacher task (defaults: thesis Ch. 4, facts file).

    Attributes:
      n_substeps: physics steps (RK4, 0.05 s) per control step.
      target_radius: radius in m of the disc the target is drawn in.
      omega_max: the target circles the base at omega ~ U(-omega_max, omega_max) rad/s.
      success_distance: distance in m that counts as near (the +near_reward term, and the
        first touch of the success rule).
      near_reward: reward per step while nearer than success_distance (Eq. 4.6's +20); not
        TankConfig.success_bonus.
      distance_weight: weight of the -D term of the reward.
      init_qpos_noise: initial joint angles ~ U(-x, x) rad.
      init_qvel_noise: initial joint velocities ~ U(-x, x) rad/s.
      num_obstacles: fixed boxes placed per episode clear of the arm (ISP demo, Fig. 4.9).
      physics: integrator and solver options: a preset of :data:`PHYSICS` or
        ``KEY=VALUE,...`` (:mod:`envs.physics`).
    """

    n_substeps: int = 2
    target_radius: float = 1.5
    omega_max: float = 1.0
    success_distance: float = 0.05
    near_reward: float = 20.0
    distance_weight: float = 0.5
    init_qpos_noise: float = 0.1
    init_qvel_noise: float = 0.005
    num_obstacles: int = 0
    physics: str = "default"

    def __post_init__(self):
        for name in ("target_radius", "success_distance", "distance_weight"):
            if not getattr(self, name) > 0:
                raise ValueError(f"reacher2d: {name} must be > 0, got {getattr(self, name)}")
        for name in ("omega_max", "init_qpos_noise", "init_qvel_noise", "near_reward"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"reacher2d: {name} must be >= 0, got {getattr(self, name)}")
        if self.n_substeps < 1:
            raise ValueError(f"reacher2d: n_substeps must be >= 1, got {self.n_substeps}")
        try:
            envs_physics.resolve(self.physics, PHYSICS)
        except ValueError as e:
            raise ValueError(f"reacher2d: {e}") from None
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
        super().__init__(
            xml.replace("<!--OBSTACLES-->", obstacles),
            config.n_substeps,
            envs_physics.resolve(config.physics, PHYSICS),
        )
        self._ee_geom = self.mj_model.geom("fingertip").id
        if config.num_obstacles:
            self._obstacle_clearance = self._clearance_distance()
            rho_min = OBSTACLE_RADIUS_RANGE[0]
            worst = 2 * config.init_qpos_noise + math.asin(
                min(1.0, self._obstacle_clearance / rho_min)
            )
            if not (self._obstacle_clearance < rho_min and worst < math.pi):
                raise ValueError(
                    f"reacher2d: with init_qpos_noise={config.init_qpos_noise} no obstacle at "
                    f"{rho_min} m can be placed clear of the arm's initial pose"
                )

    def _clearance_distance(self) -> float:
        """``r_arm + h_box``: the least centre-line-to-box-centre distance without contact."""
        m = self.mj_model
        r_arm = max(float(m.geom(g).size[0]) for g in ("link1", "link2", "fingertip"))
        half = m.geom("obstacle0").size
        return r_arm + math.hypot(float(half[0]), float(half[1]))

    def obstacle_min_angle(self, radius: jax.Array) -> jax.Array:
        """``alpha_min(rho)``: least angle from +x of a box centre at ``radius`` (docstring)."""
        ratio = jnp.minimum(self._obstacle_clearance / radius, 1.0)
        return 2 * self.config.init_qpos_noise + jnp.arcsin(ratio)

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
            lo, hi = OBSTACLE_RADIUS_RANGE
            radius = jax.random.uniform(k_rad, (c.num_obstacles,), minval=lo, maxval=hi)
            alpha_min = self.obstacle_min_angle(radius)
            angle = jax.random.uniform(
                k_a, (c.num_obstacles,), minval=alpha_min, maxval=2 * jnp.pi - alpha_min
            )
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
        reward = -c.distance_weight * distance + c.near_reward * near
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

    def render_markers(self, state: State) -> list:
        """What a video shows that the model does not: the target, ``[(pos, radius, rgba)]``."""
        x, y = state.info["target"][0], state.info["target"][1]
        pos = jnp.stack([x, y, jnp.full((), 0.2)])
        return [(pos, self.config.success_distance, jnp.array([0.2, 0.8, 0.2, 1.0]))]

    def potential(self, state: State) -> jax.Array:
        """``V(S) = D``: planar distance from end effector to target (Eq. 4.4)."""
        return jnp.linalg.norm(self.end_effector(state.pipeline_state) - state.info["target"])

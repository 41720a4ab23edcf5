"""DDPG (thesis Sec. 2.1.3, Algorithm 1): losses, updates and the soft target update."""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

import jax
import jax.numpy as jnp
import optax
from flax import struct

from nebjax.fields import traced_fields
from train.networks import Actor, Critic, TwinCritic
from train.replay import Transition

NoiseKind = Literal["gaussian", "ou"]


@dataclasses.dataclass(frozen=True)
class LearnerConfig:
    """DDPG settings; defaults are Table 4.2 and the thesis's layer sizes.

    Fields declared ``struct.field(pytree_node=False)`` are static: they shape the program
    (sizes, counts, schedules' lengths). The others are numbers used only inside it and may be
    traced, one value per run of a ``--sweep learner.FIELD=...`` (:data:`TRACEABLE`).

    Attributes:
      actor_lr, critic_lr: Adam step sizes.
      gamma: discount factor.
      tau: soft target update rate (Eq. 2.14).
      batch_size: minibatch per gradient step (over all devices).
      updates_per_step: gradient steps per vectorised env step (all ``num_envs`` envs).
      buffer_capacity: replay transitions kept (FIFO).
      warmup_steps: env steps (per env) of uniform random actions before learning.
      noise: ``"gaussian"`` or ``"ou"`` (Ornstein-Uhlenbeck) exploration, per env.
      noise_scale: standard deviation of the noise (OU: of its stationary law).
      noise_final_scale: the noise scale at the end of the decay.
      noise_decay_steps: linear decay of the scale to ``noise_final_scale`` over this many
        env steps (per env); 0 keeps it constant.
      ou_theta: OU mean-reversion rate per step.
      reward_scale: rewards are multiplied by this before the critic sees them.
      actor_hidden, critic_hidden: layer widths.
      layer_norm: LayerNorm before each hidden ReLU of both networks (off: the thesis's).
      actor_final_scale: multiplies the actor output layer's initial weights; 1 is the
        default initialisation, a small value (0.01) starts the policy near zero action.
      twin_critic: clipped double Q (TD3): two critics, each regressed on the target
        ``r + gamma min(q1', q2')``; the actor ascends their mean (off: Algorithm 1).
      n_step: critic targets from n-step returns of the replayed env's next steps
        (:func:`train.replay.buffer_sample_nstep`); 1 is Algorithm 1's one-step target.
      noise_spread: env ``e`` of ``N`` explores with the noise scale times
        ``1 + noise_spread (2 e / (N - 1) - 1)``, evenly spread around the scale (mean
        unchanged); 0 gives every env the same scale (the thesis's).
      policy_delay: TD3's delayed policy updates: of each ``policy_delay`` gradient steps,
        all update the critic and only the last updates the actor and the targets (on that
        step's minibatch); ``updates_per_step`` must be a multiple of it. 1 updates all
        three every step (Algorithm 1).
      critic_atoms: 0 for Algorithm 1's critic (one value per pair); at least 2 for a
        distributional critic (C51, as FastTD3 uses with 101): the critic gives a categorical
        distribution over ``critic_atoms`` evenly spaced returns from ``critic_v_min`` to
        ``critic_v_max`` (in scaled reward units), is trained by cross-entropy on the
        target's distribution shifted by the reward and projected back onto the support,
        and its value is the distribution's mean. With twin critics the target takes, per
        sample, the distribution of the twin of lower mean.
      critic_v_min, critic_v_max: the distributional critic's support; returns outside it
        are clipped to its ends.
      matmul_precision: how the networks' dense layers compute their float32 dots (the
        physics keeps its own, :class:`envs.base.MjxEnv`): ``"default"`` is JAX's default
        (TensorFloat32 on recent NVIDIA GPUs, float32 on a CPU), or a dot algorithm:
        ``"F32_F32_F32"`` (float32), ``"TF32_TF32_F32"``, ``"BF16_BF16_F32"`` (bfloat16
        inputs, float32 sums). Parameters and optimiser state stay float32.
    """

    actor_lr: float = 1e-3
    critic_lr: float = 1e-3
    gamma: float = 0.99
    tau: float = 0.001
    batch_size: int = struct.field(pytree_node=False, default=256)
    updates_per_step: int = struct.field(pytree_node=False, default=1)
    buffer_capacity: int = struct.field(pytree_node=False, default=1_000_000)
    warmup_steps: int = struct.field(pytree_node=False, default=0)
    noise: NoiseKind = struct.field(pytree_node=False, default="gaussian")
    noise_scale: float = 0.1
    noise_final_scale: float = 0.1
    noise_decay_steps: int = struct.field(pytree_node=False, default=0)
    ou_theta: float = struct.field(pytree_node=False, default=0.15)
    reward_scale: float = 1.0
    actor_hidden: tuple[int, ...] = struct.field(pytree_node=False, default=(512, 256, 128))
    critic_hidden: tuple[int, ...] = struct.field(pytree_node=False, default=(400, 300))
    layer_norm: bool = struct.field(pytree_node=False, default=False)
    actor_final_scale: float = struct.field(pytree_node=False, default=1.0)
    twin_critic: bool = struct.field(pytree_node=False, default=False)
    n_step: int = struct.field(pytree_node=False, default=1)
    noise_spread: float = 0.0
    policy_delay: int = struct.field(pytree_node=False, default=1)
    matmul_precision: str = struct.field(pytree_node=False, default="default")
    critic_atoms: int = struct.field(pytree_node=False, default=0)
    critic_v_min: float = struct.field(pytree_node=False, default=-10.0)
    critic_v_max: float = struct.field(pytree_node=False, default=10.0)

    def __post_init__(self):
        # A copy holding a traced value (one run's value of a --sweep learner.* field, made
        # inside the vmapped program) skips the checks; the concrete values were checked.
        if any(isinstance(getattr(self, f), jax.core.Tracer) for f in TRACEABLE):
            return
        checks = {
            "actor_lr": self.actor_lr > 0,
            "critic_lr": self.critic_lr > 0,
            "gamma": 0 <= self.gamma <= 1,
            "tau": 0 < self.tau <= 1,
            "batch_size": self.batch_size >= 1,
            "updates_per_step": self.updates_per_step >= 0,
            "buffer_capacity": self.buffer_capacity >= 1,
            "warmup_steps": self.warmup_steps >= 0,
            "noise": self.noise in ("gaussian", "ou"),
            "noise_scale": self.noise_scale >= 0,
            "noise_final_scale": self.noise_final_scale >= 0,
            "noise_decay_steps": self.noise_decay_steps >= 0,
            "ou_theta": 0 < self.ou_theta <= 1,
            "reward_scale": self.reward_scale > 0,
            "actor_hidden": len(self.actor_hidden) > 0 and min(self.actor_hidden) > 0,
            "critic_hidden": len(self.critic_hidden) > 0 and min(self.critic_hidden) > 0,
            "actor_final_scale": self.actor_final_scale > 0,
            "n_step": self.n_step >= 1,
            "noise_spread": 0 <= self.noise_spread <= 1,
            "policy_delay": self.policy_delay >= 1,
            "critic_atoms": self.critic_atoms == 0 or self.critic_atoms >= 2,
        }
        if self.matmul_precision not in MATMUL_PRECISIONS:
            raise ValueError(
                f"learner.matmul_precision must be one of {', '.join(MATMUL_PRECISIONS)}, got "
                f"{self.matmul_precision!r}"
            )
        for name, ok in checks.items():
            if not ok:
                raise ValueError(f"learner.{name} has an invalid value: {getattr(self, name)!r}")
        for f in dataclasses.fields(self):  # inf passes the range checks above
            value = getattr(self, f.name)
            if isinstance(value, float) and not math.isfinite(value):
                raise ValueError(f"learner.{f.name} must be finite, got {value!r}")
        if not self.critic_v_min < self.critic_v_max:
            raise ValueError(
                f"learner.critic_v_min ({self.critic_v_min!r}) must be below "
                f"learner.critic_v_max ({self.critic_v_max!r})"
            )
        if self.updates_per_step % self.policy_delay:
            raise ValueError(
                f"learner.updates_per_step ({self.updates_per_step}) must be a multiple of "
                f"learner.policy_delay ({self.policy_delay})"
            )


# LearnerConfig.matmul_precision's values: JAX's default, or a dot algorithm's name.
MATMUL_PRECISIONS = ("default", "F32_F32_F32", "TF32_TF32_F32", "BF16_BF16_F32")

# The learner's fields that may be traced (``--sweep learner.actor_lr=1e-4,3e-4``): those
# not marked static above, as TankConfig's numeric fields are (nebjax.fields.traced_fields).
TRACEABLE = traced_fields(LearnerConfig)


@struct.dataclass
class AgentState:
    """Parameters and optimiser states of the actor, the critic and their targets."""

    actor: dict
    critic: dict
    target_actor: dict
    target_critic: dict
    actor_opt: optax.OptState
    critic_opt: optax.OptState


class DDPG:
    """The networks and optimisers of one learner; all methods are pure and jittable."""

    def __init__(self, config: LearnerConfig, obs_size: int, action_size: int):
        self.config = config
        self.obs_size = obs_size
        self.action_size = action_size
        precision = None if config.matmul_precision == "default" else config.matmul_precision
        self.actor = Actor(
            action_size,
            config.actor_hidden,
            config.layer_norm,
            config.actor_final_scale,
            precision=precision,
        )
        critic = TwinCritic if config.twin_critic else Critic
        self.critic = critic(
            config.critic_hidden, config.layer_norm, precision=precision, atoms=config.critic_atoms
        )
        self.actor_tx = optax.adam(config.actor_lr)
        self.critic_tx = optax.adam(config.critic_lr)

    def init(self, key: jax.Array) -> AgentState:
        k_a, k_c = jax.random.split(key)
        obs = jnp.zeros((1, self.obs_size))
        act = jnp.zeros((1, self.action_size))
        actor = self.actor.init(k_a, obs)
        critic = self.critic.init(k_c, obs, act)
        return AgentState(
            actor=actor,
            critic=critic,
            target_actor=actor,
            target_critic=critic,
            actor_opt=self.actor_tx.init(actor),
            critic_opt=self.critic_tx.init(critic),
        )

    def params_like(self, runs: int = 1) -> dict:
        """Shapes of ``{"actor", "critic"}`` parameters (a checkpoint's ``params`` item),
        stacked over ``runs`` when there are several, without computing any."""

        def params(key):
            agent = self.init(key)
            return {"actor": agent.actor, "critic": agent.critic}

        if runs == 1:
            return jax.eval_shape(params, jax.ShapeDtypeStruct((2,), jnp.uint32))
        return jax.eval_shape(jax.vmap(params), jax.ShapeDtypeStruct((runs, 2), jnp.uint32))

    def act(self, actor_params: dict, obs: jax.Array) -> jax.Array:
        return self.actor.apply(actor_params, obs)

    @property
    def support(self) -> jax.Array:
        """The distributional critic's returns, ``(critic_atoms,)``."""
        c = self.config
        return jnp.linspace(c.critic_v_min, c.critic_v_max, c.critic_atoms)

    def values(self, critic_params: dict, obs: jax.Array, action: jax.Array) -> jax.Array:
        """The critic's (or each twin's, leading axis 2) value of ``(obs, action)``: the
        network's output, or a distributional critic's mean."""
        out = self.critic.apply(critic_params, obs, action)
        if not self.config.critic_atoms:
            return out
        return jnp.sum(jax.nn.softmax(out, axis=-1) * self.support, axis=-1)

    def q(self, critic_params: dict, obs: jax.Array, action: jax.Array) -> jax.Array:
        """The critic's value of ``(obs, action)``; with twin critics, their minimum."""
        q = self.values(critic_params, obs, action)
        return jnp.min(q, axis=0) if self.config.twin_critic else q

    def project(self, probs: jax.Array, shift: jax.Array, discount: jax.Array) -> jax.Array:
        """C51's projection: the distribution ``probs`` (``(batch, atoms)``) of returns ``z``
        moved to ``shift + discount z`` (each ``(batch,)``), clipped to the support, and its
        mass split between the two nearest atoms in proportion to nearness."""
        c = self.config
        z = self.support
        moved = jnp.clip(shift[:, None] + discount[:, None] * z, c.critic_v_min, c.critic_v_max)
        position = jnp.clip((moved - c.critic_v_min) / (z[1] - z[0]), 0, c.critic_atoms - 1)
        lower = jnp.floor(position)  # position in atom units, (batch, atoms)
        frac = position - lower  # in [0, 1]; 0 at the top atom, so nothing lands past it
        lower = lower.astype(jnp.int32)
        upper = jnp.minimum(lower + 1, c.critic_atoms - 1)
        rows = jnp.broadcast_to(jnp.arange(probs.shape[0])[:, None], lower.shape)
        out = jnp.zeros_like(probs).at[rows, lower].add(probs * (1.0 - frac))
        return out.at[rows, upper].add(probs * frac)

    def critic_loss(
        self,
        critic_params: dict,
        agent: AgentState,
        batch: Transition,
        discount: jax.Array | None = None,
    ) -> jax.Array:
        """``L = mean (y - q(S, A))^2``, ``y = r + gamma (1 - terminated) q'(S', pi'(S'))``
        (twin critics: ``q'`` the minimum of the two targets, ``L`` summed over both).
        ``discount`` replaces ``gamma`` per sample (n-step returns: ``gamma^m``)."""
        c = self.config
        discount = c.gamma if discount is None else discount
        next_action = self.actor.apply(agent.target_actor, batch.next_obs)
        if c.critic_atoms:
            return self._distributional_loss(critic_params, agent, batch, discount, next_action)
        next_q = self.q(agent.target_critic, batch.next_obs, next_action)
        target = c.reward_scale * batch.reward + discount * (1.0 - batch.terminated) * next_q
        q = self.critic.apply(critic_params, batch.obs, batch.action)
        error = jnp.square(jax.lax.stop_gradient(target) - q)
        return jnp.sum(jnp.mean(error, axis=-1)) if c.twin_critic else jnp.mean(error)

    def _distributional_loss(self, critic_params, agent, batch, discount, next_action):
        """Cross-entropy of the critic's distribution against the target's, shifted by the
        scaled reward, discounted and projected (:meth:`project`); summed over twins."""
        c = self.config
        logits = self.critic.apply(agent.target_critic, batch.next_obs, next_action)
        probs = jax.nn.softmax(logits, axis=-1)
        if c.twin_critic:  # per sample, the twin whose mean is lower
            means = jnp.sum(probs * self.support, axis=-1)  # (2, batch)
            probs = jnp.where((means[0] <= means[1])[:, None], probs[0], probs[1])
        discount = jnp.broadcast_to(discount, batch.reward.shape) * (1.0 - batch.terminated)
        target = self.project(probs, c.reward_scale * batch.reward, discount)
        log_p = jax.nn.log_softmax(self.critic.apply(critic_params, batch.obs, batch.action))
        loss = -jnp.sum(jax.lax.stop_gradient(target) * log_p, axis=-1)
        return jnp.sum(jnp.mean(loss, axis=-1)) if c.twin_critic else jnp.mean(loss)

    def actor_loss(self, actor_params: dict, critic_params: dict, batch: Transition) -> jax.Array:
        """``-mean q(S, pi(S))``: ascending the deterministic policy gradient (twin
        critics: their mean)."""
        action = self.actor.apply(actor_params, batch.obs)
        return -jnp.mean(self.values(critic_params, batch.obs, action))

    def update_critic(
        self, agent: AgentState, batch: Transition, discount: jax.Array | None = None
    ) -> tuple[AgentState, jax.Array]:
        loss, grads = jax.value_and_grad(self.critic_loss)(agent.critic, agent, batch, discount)
        updates, opt = self.critic_tx.update(grads, agent.critic_opt, agent.critic)
        return agent.replace(
            critic=optax.apply_updates(agent.critic, updates), critic_opt=opt
        ), loss

    def update_actor(self, agent: AgentState, batch: Transition) -> tuple[AgentState, jax.Array]:
        loss, grads = jax.value_and_grad(self.actor_loss)(agent.actor, agent.critic, batch)
        updates, opt = self.actor_tx.update(grads, agent.actor_opt, agent.actor)
        return agent.replace(actor=optax.apply_updates(agent.actor, updates), actor_opt=opt), loss

    def soft_update(self, agent: AgentState) -> AgentState:
        """``theta' <- tau theta + (1 - tau) theta'`` for both networks (Eq. 2.14)."""
        tau = self.config.tau
        mix = lambda t, s: (1 - tau) * t + tau * s
        return agent.replace(
            target_actor=jax.tree.map(mix, agent.target_actor, agent.actor),
            target_critic=jax.tree.map(mix, agent.target_critic, agent.critic),
        )

    def update(
        self, agent: AgentState, batch: Transition, discount: jax.Array | None = None
    ) -> tuple[AgentState, dict]:
        """One gradient step of Algorithm 1: critic, then actor, then targets (``discount``:
        see :meth:`critic_loss`)."""
        with jax.named_scope("critic_update"):
            agent, critic_loss = self.update_critic(agent, batch, discount)
        with jax.named_scope("actor_update"):
            agent, actor_loss = self.update_actor(agent, batch)
        with jax.named_scope("target_update"):
            agent = self.soft_update(agent)
        return agent, {"loss/critic": critic_loss, "loss/actor": actor_loss}

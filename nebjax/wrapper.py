"""Turn any brax-API MJX environment into a Neural Energy Budget environment.

The tank state lives in ``state.info["tank"]``, so ``jax.vmap`` over environments and
``jax.jit`` of ``reset``/``step`` need no host synchronisation. One step follows Algorithm 2
(learning) or 3 (inference):

1. passivity layer on the action (Eq. 3.10); non-finite components become 0 and charge the
   whole budget (see :mod:`nebjax.tank`);
2. physics step of the wrapped env;
3. energy out from the joint torques ``gear * data.actuator_force`` and the actuated joints'
   positions before and after (``actuator_trnid`` -> ``jnt_qposadr``), Eq. 3.3-3.6;
4. energy in from the task potential ``V(state)``, Eq. 3.7-3.9; tank update;
5. augmented observation and reward (Sec. 3.3, or Eq. 7.2 with ``TankConfig.reward="hrl"``),
   termination or decoupling on depletion.

With ``TankConfig.passivity="lookahead"`` steps 1-4 run for several scalings of the action
and the largest that the tank can pay for is kept (:func:`nebjax.passivity.lookahead_passivity`).
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable, Sequence
from typing import Literal

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import Env, State, Wrapper

from nebjax.passivity import lookahead_passivity, passivity_layer
from nebjax.rewards import energy_reward, homeostatic_reward, level_penalty, tank_reward
from nebjax.tank import TankConfig, TankState, is_empty, tank_init, tank_step

ObsSlot = Literal[
    "energy",
    "prev_energy",
    "energy_in",
    "prev_energy_in",
    "energy_out",
    "prev_energy_out",
    "energy_fraction",
    "prev_energy_fraction",
]
OBS_SLOTS = ObsSlot.__args__
OnDepletion = Literal["stop", "continue", "ignore"]
ON_DEPLETION = OnDepletion.__args__


def actuated_qpos_addresses(mj_model: mujoco.MjModel) -> np.ndarray:
    """``qpos`` address of the joint each actuator drives, ``(nu,)``."""
    trn_types = np.asarray(mj_model.actuator_trntype)
    if not np.all(trn_types == mujoco.mjtTrn.mjTRN_JOINT):
        raise ValueError("NEBWrapper needs every actuator to drive a joint (trntype 'joint')")
    joints = np.asarray(mj_model.actuator_trnid)[:, 0]
    types = np.asarray(mj_model.jnt_type)[joints]
    ok = (types == mujoco.mjtJoint.mjJNT_HINGE) | (types == mujoco.mjtJoint.mjJNT_SLIDE)
    if not np.all(ok):
        raise ValueError("NEBWrapper needs actuated joints to be hinges or slides")
    return np.asarray(mj_model.jnt_qposadr)[joints]


def control_bounds(mj_model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    """The range MuJoCo clamps each actuator's ``ctrl`` to, ``(nu,)`` each (``+-inf``: none)."""
    limited = np.asarray(mj_model.actuator_ctrllimited, bool)
    if mj_model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CLAMPCTRL:
        limited = np.zeros_like(limited)
    ctrlrange = np.asarray(mj_model.actuator_ctrlrange, np.float32)
    lo = np.where(limited, ctrlrange[:, 0], -np.inf).astype(np.float32)
    hi = np.where(limited, ctrlrange[:, 1], np.inf).astype(np.float32)
    return lo, hi


def check_lookahead_actuators(mj_model: mujoco.MjModel) -> None:
    """Raise ``ValueError`` unless zero control gives zero actuator force on every actuator.

    That is what makes the zero candidate of the lookahead passivity layer admissible: no
    actuator dynamics (``dyntype`` none, so the force follows ``ctrl`` at once), no bias
    (``biastype`` none, so ``force = gain * ctrl``), and control and force ranges that
    contain 0 (motors, and any gain-only actuator).
    """
    bad = []
    lo, hi = control_bounds(mj_model)
    force_limited = np.asarray(mj_model.actuator_forcelimited, bool)
    forcerange = np.asarray(mj_model.actuator_forcerange)
    for i in range(mj_model.nu):
        name = mj_model.actuator(i).name or str(i)
        if mj_model.actuator_dyntype[i] != mujoco.mjtDyn.mjDYN_NONE:
            bad.append(f"{name}: has activation dynamics")
        if mj_model.actuator_biastype[i] != mujoco.mjtBias.mjBIAS_NONE:
            bad.append(f"{name}: has a bias force")
        if not lo[i] <= 0 <= hi[i]:
            bad.append(f"{name}: ctrlrange excludes 0")
        if force_limited[i] and not forcerange[i, 0] <= 0 <= forcerange[i, 1]:
            bad.append(f"{name}: forcerange excludes 0")
    if bad:
        raise ValueError(
            "TankConfig.passivity='lookahead' needs actuators whose force is 0 at zero "
            f"control (motors): {'; '.join(bad)}"
        )


def _mj_model(env: Env) -> mujoco.MjModel:
    inner = env.unwrapped
    if hasattr(inner, "mj_model"):
        return inner.mj_model
    sys = getattr(inner, "sys", None)
    if sys is not None and hasattr(sys, "mj_model"):
        return sys.mj_model
    raise ValueError(
        f"NEBWrapper: cannot find the MuJoCo model of {type(inner).__name__}: expose "
        "`mj_model` (MuJoCo Playground style) or `sys.mj_model` (brax PipelineEnv)"
    )


class NEBWrapper(Wrapper):
    """An energy tank between a policy and any brax-API MJX env.

    Args:
      env: the task environment; ``state.pipeline_state`` must be an ``mjx.Data`` (or have
        ``qpos`` and ``actuator_force``) and its actions must be the actuators' controls.
      tank: the tank's parameters; ``tank.mode`` picks Algorithm 2 or 3.
      potential: ``V(state)`` of the task, minimal at the target (Eq. 3.7).
      obs_slots: tank quantities appended to the observation, in order.
      on_depletion: in inference mode, ``"stop"`` ends the episode when the tank empties
        (Algorithm 3); ``"continue"`` keeps simulating with the controller decoupled (the
        obstacle demonstration of Fig. 4.9); ``"ignore"`` keeps the controller coupled and
        the episode going while the tank keeps accounting (its level may go below zero): an
        evaluation of what a policy does beyond its budget, "without early stopping"
        (Experiment 3). Learning mode always terminates.
      augment_obs, augment_reward: switch the observation and reward augmentation off (the
        tank still runs and still decouples), for ablations and overhead measurements.
      success_terminates: end the episode with ``tank.success_bonus`` when the task reports
        ``info["success"]`` (Algorithm 2's "task is completed successfully").

    Passivity (``tank.passivity``): ``"threshold"`` applies Eq. 3.10 and charges the step
    afterwards, so one action may draw more than ``E_t`` and leave the level below zero
    before the controller is decoupled (the thesis's "passivity across two time steps",
    Sec. 2.4). ``"lookahead"`` uses that an MJX step is a pure function: it steps the env
    with the full action, with ``alpha * clip(action, ctrlrange)`` for the scalings of
    :func:`nebjax.passivity.lookahead_scales`, and with zero control, charges each exactly
    as :func:`nebjax.tank.tank_step` does, and keeps the outcome (next state, tank, reward)
    of the largest ``alpha`` whose energy out is ``<= E_t``; so ``E_{t+1} >= 0`` always and
    the executed control is ``alpha * clip(action, ctrlrange)``, ``alpha`` in ``[0, 1]``:
    only ever shrunk, never flipped. ``alpha`` scales the clipped command because MuJoCo
    clamps ``ctrl`` to ``ctrlrange``: scaling an out-of-range action would change nothing
    until it re-entered the range. When the full action is admissible the step is the
    threshold step bit for bit (``data.ctrl`` then holds the unclipped action, as there).
    It costs ``2 + len(LOOKAHEAD_EXPONENTS)`` physics steps per step and needs actuators
    whose force is 0 at zero control (:func:`check_lookahead_actuators`). A non-finite
    action component is set to 0 as in threshold mode; its first one is charged the whole
    budget ``E_t`` (rather than each one), so the tank empties to exactly 0 and the finite
    components are applied only if they draw nothing. ``metrics["tank/action_scale"]`` is
    ``alpha`` (threshold mode: 1, or 0 while decoupled).

    A disabled tank (``tank.enabled = False``) only meters: the action goes to the env as
    given, nothing is appended to the observation or added to the reward, and no episode
    ends for the tank; ``state.info["tank"]`` and the ``tank/*`` metrics still account
    every step (the level may go below zero, and ``tank/depleted`` then says that an
    enabled tank would have emptied).

    Reward (``tank.reward``): ``"neb"`` is Algorithm 2's task reward plus the weighted
    ``R_energy``, level and ``R_tank`` terms (Eq. 3.11-3.13, 4.6). ``"hrl"`` (Sec. 7.2)
    replaces those three terms by the drive reduction ``D(H_t) - D(H_{t+1})`` (Eq. 7.2,
    :func:`nebjax.rewards.homeostatic_reward`) with the internal state
    :meth:`internal_state` (``H = E``), the set point :meth:`homeostatic_setpoint` and the
    exponents ``tank.hrl_n``, ``tank.hrl_m``: the reward is the task reward plus the drive
    reduction, and on the step that empties the tank (learning or inference mode) the task
    reward minus the depletion penalty, as in Algorithm 2. Ch. 7 frames HRL as a change of
    the reward "used for learning"; the task reward stays because the drive alone says
    nothing about the task (with ``K = 0`` it would only teach the agent to sit still).
    ``metrics["reward/hrl"]`` is the drive-reduction term (0 on that depletion step and in
    ``"neb"`` mode); the ``reward/energy``, ``reward/level`` and ``reward/tank`` metrics
    are 0 in ``"hrl"`` mode.
    """

    def __init__(
        self,
        env: Env,
        tank: TankConfig,
        potential: Callable[[State], jax.Array],
        obs_slots: Sequence[ObsSlot] = ("energy", "energy_out", "energy_in"),
        on_depletion: OnDepletion = "stop",
        augment_obs: bool = True,
        augment_reward: bool = True,
        success_terminates: bool = False,
    ):
        super().__init__(env)
        bad = [s for s in obs_slots if s not in OBS_SLOTS]
        if bad:
            raise ValueError(f"NEBWrapper: unknown obs_slots {bad}; known: {list(OBS_SLOTS)}")
        if on_depletion not in ON_DEPLETION:
            raise ValueError(
                f"NEBWrapper: on_depletion must be one of {ON_DEPLETION}, got {on_depletion!r}"
            )
        if on_depletion == "ignore" and tank.mode != "inference":
            raise ValueError("NEBWrapper: on_depletion='ignore' is for inference mode only")
        mj_model = _mj_model(env)
        self.num_actuators = int(mj_model.nu)
        self.tank = tank.validate(self.num_actuators)
        self.qpos_addresses = actuated_qpos_addresses(mj_model)
        # Joint torque = gear * actuator force (a joint transmission's moment arm): the tank is
        # charged in joint units, tau * dq and m tau^2, whatever the actuator's own units.
        self.gear = np.asarray(mj_model.actuator_gear[:, 0], np.float32)
        self.ctrl_low, self.ctrl_high = control_bounds(mj_model)
        try:
            check_lookahead_actuators(mj_model)
            self._lookahead_refusal = None
        except ValueError as e:
            self._lookahead_refusal = str(e)
        self._check_passivity()
        self.potential = potential
        self.obs_slots = tuple(obs_slots)
        self.on_depletion = on_depletion
        self.augment_obs = augment_obs
        self.augment_reward = augment_reward
        self.success_terminates = success_terminates

    def _check_passivity(self) -> None:
        # Also at trace time: with_tank(env, passivity="lookahead") bypasses __init__.
        if self.tank.passivity == "lookahead" and self._lookahead_refusal:
            raise ValueError(self._lookahead_refusal)
        if self.tank.passivity == "lookahead" and not self.tank.enabled:
            raise ValueError("NEBWrapper: passivity='lookahead' needs an enabled tank")

    @property
    def _metering(self) -> bool:
        """The tank only accounts: disabled, or its depletion ignored (see the class doc)."""
        return not self.tank.enabled or self.on_depletion == "ignore"

    @property
    def observation_size(self) -> int:
        n = self.num_actuators
        extra = sum(n if s.endswith("energy_out") else 1 for s in self.obs_slots)
        return self.env.observation_size + (extra if self._augments_obs else 0)

    @property
    def _augments_obs(self) -> bool:
        return self.augment_obs and self.tank.enabled

    def _q(self, state: State) -> jax.Array:
        return state.pipeline_state.qpos[self.qpos_addresses]

    def observe(self, obs: jax.Array, tank: TankState) -> jax.Array:
        """The task observation ``obs`` with this tank's ``obs_slots`` appended."""
        if not self._augments_obs:
            return obs
        c = self.tank
        ref = c.e_max if c.level_reference == "e_max" else c.e0
        values = {
            "energy": tank.energy,
            "prev_energy": tank.prev_energy,
            "energy_in": tank.energy_in,
            "prev_energy_in": tank.prev_energy_in,
            "energy_out": tank.energy_out,
            "prev_energy_out": tank.prev_energy_out,
            "energy_fraction": tank.energy / ref,
            "prev_energy_fraction": tank.prev_energy / ref,
        }
        parts = [jnp.atleast_1d(values[s]).astype(obs.dtype) for s in self.obs_slots]
        return jnp.concatenate([obs, *parts], axis=-1)

    def internal_state(self, tank: TankState) -> jax.Array:
        """The homeostatic state ``H`` of Eq. 7.1 for ``tank.reward = "hrl"``: ``H = E``, ``()``.

        The extension point for more internal variables: return them along a last axis,
        ``(N,)``, with :meth:`homeostatic_setpoint` of the same shape; the drive sums over
        that axis (:func:`nebjax.rewards.drive`).
        """
        return tank.energy

    def homeostatic_setpoint(self) -> jax.Array:
        """The optimal state ``H*``: ``Emax`` or ``E_0`` as ``tank.hrl_setpoint`` says, ``()``."""
        c = self.tank
        return jnp.asarray(c.e_max if c.hrl_setpoint == "e_max" else c.e0, jnp.float32)

    def _metrics(
        self, tank: TankState, decoupled: jax.Array, action_scale: jax.Array
    ) -> dict[str, jax.Array]:
        return {
            "tank/energy": tank.energy,
            "tank/energy_in": tank.energy_in,
            "tank/energy_out": jnp.sum(tank.energy_out),
            "tank/depleted": tank.depleted.astype(jnp.float32),
            "tank/decoupled": decoupled.astype(jnp.float32),
            "tank/episode_energy_out": tank.total_energy_out,
            "tank/episode_energy_in": tank.total_energy_in,
            "tank/episode_min_energy": tank.min_energy,
            "tank/episode_max_energy": tank.max_energy,
            "tank/episode_average_power": tank.mean_power_out(self.dt),
            "tank/action_scale": jnp.asarray(action_scale, jnp.float32),
        }

    @property
    def dt(self) -> float:
        return float(getattr(self.env.unwrapped, "dt", 1.0))

    def reset(self, rng: jax.Array) -> State:
        state = self.env.reset(rng)
        tank = tank_init(self.tank, self.num_actuators, jnp.float32)
        info = dict(state.info)
        info["tank"] = tank
        info["tank_potential"] = jnp.asarray(self.potential(state), jnp.float32)
        metrics = dict(state.metrics)
        metrics.update(self._metrics(tank, jnp.zeros((), bool), jnp.ones(())))
        for term in ("energy", "level", "tank", "depletion", "hrl"):
            metrics[f"reward/{term}"] = jnp.zeros(())
        return state.replace(obs=self.observe(state.obs, tank), info=info, metrics=metrics)

    def _passive_step(self, state: State, command: jax.Array, finite: jax.Array):
        """The env's step under the passivity layer (threshold or lookahead; none while
        metering) and the tank's accounting of it: the next state, potential and tank, and
        the scale the action was given (0 once decoupled)."""
        c, tank = self.tank, state.info["tank"]
        q_prev = self._q(state)
        potential_prev = state.info["tank_potential"]
        if c.passivity == "lookahead":
            # Only the first non-finite component is charged E_t, so E_{t+1} can be 0, not < 0.
            charged = ~finite & (jnp.cumsum(~finite, axis=-1) == 1)
        else:
            charged = ~finite

        def simulate(ctrl):
            nstate = self.env.step(state, ctrl)
            # Non-finite commands reach the tank as NaN torques: they charge the whole budget.
            force = nstate.pipeline_state.actuator_force * self.gear
            torque = jnp.where(charged, jnp.nan, force)
            potential_next = jnp.asarray(self.potential(nstate), jnp.float32)
            new_tank = tank_step(
                c, tank, torque, q_prev, self._q(nstate), potential_prev, potential_next
            )
            return (nstate, potential_next, new_tank), jnp.sum(new_tank.energy_out, axis=-1)

        if self._metering:  # the tank only accounts: the action goes through as given
            out, _ = simulate(command)
            return (*out, jnp.ones(()))
        if c.passivity == "lookahead":
            base = jnp.clip(command, self.ctrl_low, self.ctrl_high)
            scale, out = lookahead_passivity(simulate, command, tank.energy, scale_base=base)
            return (*out, scale)
        out, _ = simulate(passivity_layer(command, tank.energy))
        return (*out, jnp.where(is_empty(tank.energy), 0.0, 1.0))

    def _reward_terms(self, tank: TankState, new_tank: TankState):
        """A step's tank reward terms, each zero where unused: energy, level and tank (the
        weighted terms of Eqs. 4.6, 5.4 and 6.3), and the homeostatic reward (``reward="hrl"``)."""
        c = self.tank
        zero = jnp.zeros((), jnp.float32)
        if c.reward == "hrl":
            r_hrl = homeostatic_reward(
                self.internal_state(tank),
                self.internal_state(new_tank),
                self.homeostatic_setpoint(),
                c.hrl_n,
                c.hrl_m,
            ).astype(jnp.float32)
            return zero, zero, zero, r_hrl
        r_energy = c.energy_reward_weight * energy_reward(new_tank.energy_in, new_tank.energy_out)
        ref = c.e_max if c.level_reference == "e_max" else c.e0
        r_level = level_penalty(new_tank.energy, ref, c.level_reward_weight)
        r_tank = jnp.where(
            c.tank_reward_weight != 0,
            c.tank_reward_weight * tank_reward(new_tank.energy, c.e_max),
            0.0,
        )
        return r_energy, r_level, r_tank, zero

    def step(self, state: State, action: jax.Array) -> State:
        self._check_passivity()
        c = self.tank
        tank: TankState = state.info["tank"]
        finite = jnp.isfinite(action)
        command = jnp.where(finite, action, 0.0)
        nstate, potential_next, new_tank, scale = self._passive_step(state, command, finite)
        depleted = new_tank.depleted
        r_energy, r_level, r_tank, r_hrl = self._reward_terms(tank, new_tank)
        # The penalty is paid once, on the step that empties the tank.
        r_depletion = jnp.where(
            depleted & ~tank.depleted, -jnp.asarray(c.depletion_penalty, jnp.float32), 0.0
        )
        task_reward = nstate.reward
        success = jnp.asarray(nstate.info.get("success", False), bool) & ~depleted
        r_success = jnp.where(success & self.success_terminates, c.success_bonus, 0.0)
        if self.augment_reward and self.tank.enabled:
            # Algorithm 2: on depletion the reward is the task reward minus the penalty.
            shaped = (
                task_reward + r_hrl
                if c.reward == "hrl"
                else (task_reward + r_energy + r_level + r_tank)
            )
            reward = jnp.where(depleted, task_reward + r_depletion, shaped)
            reward = reward + r_success
        else:
            reward = task_reward

        terminal = c.mode == "learning" or self.on_depletion == "stop"
        done = nstate.done
        if terminal and not self._metering:
            done = jnp.maximum(done, depleted.astype(done.dtype))
        if self.success_terminates:
            done = jnp.maximum(done, success.astype(done.dtype))

        info = dict(nstate.info)
        info["tank"] = new_tank
        info["tank_potential"] = potential_next
        metrics = dict(nstate.metrics)
        decoupled = tank.depleted & (not self._metering)
        metrics.update(self._metrics(new_tank, decoupled, scale))
        metrics["reward/energy"] = jnp.where(depleted, 0.0, r_energy)
        metrics["reward/level"] = jnp.where(depleted, 0.0, r_level)
        metrics["reward/tank"] = jnp.where(depleted, 0.0, r_tank)
        metrics["reward/depletion"] = r_depletion
        metrics["reward/hrl"] = jnp.where(depleted, 0.0, r_hrl)
        return nstate.replace(
            obs=self.observe(nstate.obs, new_tank),
            reward=reward.astype(jnp.float32),
            done=done,
            metrics=metrics,
            info=info,
        )


class AutoResetWrapper(Wrapper):
    """Reset finished envs from a fresh key, keeping the terminal observation.

    brax's ``AutoResetWrapper`` restores only ``pipeline_state`` and ``obs`` from the first
    reset, so anything kept in ``info`` (the tank, a target's motion) would carry over into
    the next episode and every episode of an env would start the same. This one calls
    ``reset`` with a new key and replaces the whole state where ``done``; the step's true
    last observation stays in ``info["terminal_obs"]`` and ``info["truncation"]`` passes
    through. Put it outside brax's ``EpisodeWrapper``; batched (``VmapWrapper``) or not.
    """

    def reset(self, rng: jax.Array) -> State:
        state = self.env.reset(rng)
        info = dict(state.info)
        info["reset_rng"] = rng
        info["terminal_obs"] = state.obs
        return state.replace(info=info)

    def step(self, state: State, action: jax.Array) -> State:
        nstate = self.env.step(state, action)
        rng = state.info["reset_rng"]
        split = jax.vmap(jax.random.split) if rng.ndim > 1 else jax.random.split
        keys = split(rng)
        next_rng, reset_key = keys[..., 0, :], keys[..., 1, :]
        fresh = self.env.reset(reset_key)
        done = nstate.done.astype(bool)

        def where_done(new, old):
            d = jnp.reshape(done, done.shape + (1,) * (jnp.ndim(old) - done.ndim))
            return jnp.where(d, new, old)

        keep = {"truncation", "episode_done", "episode_metrics", "steps"}
        info = {k: v for k, v in nstate.info.items() if k in keep or k not in fresh.info}
        for k, v in fresh.info.items():
            if k not in keep and k in nstate.info:
                info[k] = jax.tree.map(where_done, v, nstate.info[k])
        if "steps" in info:
            info["steps"] = jnp.where(done, 0, info["steps"])
        info["terminal_obs"] = nstate.obs
        info["reset_rng"] = next_rng
        return nstate.replace(
            pipeline_state=jax.tree.map(where_done, fresh.pipeline_state, nstate.pipeline_state),
            obs=where_done(fresh.obs, nstate.obs),
            info=info,
        )


def with_tank(env: Env, **values) -> Env:
    """A copy of ``env`` (a chain of brax wrappers) whose :class:`NEBWrapper` has the tank
    fields ``values`` replaced; the originals are untouched.

    The values may be traced, so this is how one program vmaps over a tank parameter
    (``nebjax train --sweep k=5,10,15``): call it inside the vmapped function with that run's
    value. ``values`` are :class:`nebjax.TankConfig` field names (``feeding_coefficient``,
    not the CLI alias ``k``). Validation of traced values is skipped; check them concretely
    beforehand, e.g. ``dataclasses.replace(config, feeding_coefficient=v).validate()`` for
    each ``v``.
    """
    if isinstance(env, NEBWrapper):
        new = copy.copy(env)
        new.tank = dataclasses.replace(env.tank, **values)
        return new
    inner = getattr(env, "env", None)
    if inner is None:
        raise ValueError(f"with_tank: no NEBWrapper inside {type(env).__name__}")
    new = copy.copy(env)
    new.env = with_tank(inner, **values)
    return new

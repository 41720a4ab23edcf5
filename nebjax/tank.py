"""The virtual energy tank of the Neural Energy Budget framework (thesis Ch. 3).

Everything here is a pure, branch-free function of frozen pytree dataclasses, safe under
``jax.jit``, ``jax.vmap`` and ``jax.grad``. One tank update follows Algorithm 2/3:

1. ``A*_t = A_t if E_t > 0 else 0``                     (passivity layer, Eq. 3.10)
2. physics step with ``A*_t``, observe ``q_{t+1}`` and ``V(S_{t+1})``
3. ``E <- E_t - E_out_t``                               (Eq. 3.3-3.6)
4. only if ``E > 0``: ``E_in = clip(F(K P), 0, Emax - E)``  (Eq. 3.7-3.9)
5. ``E_{t+1} = E + E_in``; depleted iff ``E_{t+1} <= 0``.

Step 1 is :func:`nebjax.passivity.passivity_layer`, step 2 belongs to the environment; this
module implements steps 3-5 in :func:`tank_step`.

Non-finite inputs: a NaN or infinite torque or joint displacement of an actuator charges that
actuator the whole remaining budget, so the tank empties, the episode ends and the controller
is decoupled; every tank quantity stays finite. A NaN potential gives no energy in.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from nebjax.feeding import FeedingFn, LinearFeeding
from nebjax.fields import static_fields

Mode = Literal["learning", "inference"]
MODES = ("learning", "inference")
LevelReference = Literal["e_max", "e0"]
Passivity = Literal["threshold", "lookahead"]
PASSIVITIES = ("threshold", "lookahead")
RewardMode = Literal["neb", "hrl"]
REWARD_MODES = ("neb", "hrl")
Displacement = Literal["measured", "zero"]
DISPLACEMENTS = ("measured", "zero")


def is_empty(energy: jax.Array) -> jax.Array:
    """``E <= 0``, the tank singularity; NaN counts as empty.

    Levels below the smallest normal float count as empty too: XLA flushes subnormals to
    zero on CPU and GPU, so this keeps eager and jitted code in agreement.
    """
    energy = jnp.asarray(energy)
    dtype = energy.dtype if jnp.issubdtype(energy.dtype, jnp.floating) else jnp.float32
    return ~(energy >= jnp.finfo(dtype).tiny)


def _is_concrete(x) -> bool:
    """True for values we can validate now (not tracers or tree placeholders)."""
    if isinstance(x, (bool, int, float, np.ndarray, np.generic)):
        return True
    return isinstance(x, jax.Array) and not isinstance(x, jax.core.Tracer)


@struct.dataclass
class TankConfig:
    """Parameters of one energy tank.

    Numeric fields are pytree leaves, so a sweep over, say, ``feeding_coefficient`` is a
    ``jax.vmap`` over configs; the feeding function and the string settings (``mode``,
    ``level_reference``, ``passivity``, ``reward``, ``hrl_setpoint``: :data:`STATIC_FIELDS`)
    are static. Concrete values are validated when the config is built. ``passivity``,
    ``reward`` and the ``hrl_*`` fields are read by :class:`nebjax.wrapper.NEBWrapper` only;
    :func:`tank_step` ignores them.

    Attributes:
      e0: initial energy ``E_0 = c`` in J (Eq. 3.1); ``0 < e0 < e_max``.
      e_max: safety limit ``Emax`` in J; may be ``inf`` (no limit, pure-depletion papers).
      feeding_coefficient: energy coefficient ``K`` in J per unit of potential (Eq. 3.8).
      braking_coefficient: metabolic cost ``m`` of Eq. 3.4, scalar or ``(num_actuators,)``.
      torque_scale: factor applied to the actuator force before accounting, in both the
        motoring (``tau dq``) and the braking (``m tau^2``) branch; 1.0 is SI (N m, J).
        The thesis's Experiment 3 (HalfCheetah) used 0.01 (``tau' = gear ctrl / 100``,
        with ``m = 1`` on ``tau'``); the energies are then in those scaled units.
      depletion_penalty: ``N`` of Algorithm 2, subtracted once when the tank empties.
      success_bonus: ``P`` of Algorithm 2, paid by the env wrapper on success (see
        :class:`nebjax.wrapper.NEBWrapper` for when).
      energy_reward_weight: weight of ``R_energy = E_in - E_out``.
      level_reward_weight: ``c`` of the level penalty ``-c (1 - E / E_ref)``.
      tank_reward_weight: ``alpha_tank`` of ``R_tank = E - Emax`` (Eq. 3.12-3.13).
      feeding: the feeding function ``F`` (static).
      mode: ``"learning"`` terminates on depletion with the penalty; ``"inference"``
        decouples the controller (static).
      level_reference: ``E_ref`` of the level penalty, ``"e_max"`` (Eq. 4.6) or ``"e0"``
        (Eq. 6.3, where ``Emax`` is infinite) (static).
      passivity: the passivity layer, ``"threshold"`` (Eq. 3.10) or ``"lookahead"`` (static).
        With ``"threshold"`` ``A* = A`` while ``E_t > 0``, so one step may draw more than
        the tank holds and the level can end below zero; ``"lookahead"`` simulates scaled
        actions ``alpha A`` first and applies the largest whose energy out is ``<= E_t``, so
        the level never goes below zero (see :class:`nebjax.wrapper.NEBWrapper`).
      reward: the tank's reward terms, ``"neb"`` (Eq. 3.13, 4.6) or ``"hrl"`` (Eq. 7.2) (static).
        With ``"neb"`` the weighted energy, level and tank terms; ``"hrl"`` replaces them by
        the homeostatic drive reduction ``D(H_t) - D(H_{t+1})`` with ``H = E`` (Sec. 7.2).
        The task reward and the depletion penalty stay in both.
      hrl_n: exponent ``n`` of the drive ``D(H) = (sum |h* - h|^n)^(1/m)`` (Eq. 7.1), ``> 0``.
      hrl_m: exponent ``m`` of the drive (Eq. 7.1), ``> 0``.
      hrl_setpoint: the set point ``H*`` of the drive, ``"e_max"`` or ``"e0"`` (static).
        Sec. 7.2 sets ``H* = Emax``, which needs a finite ``e_max``.
      enabled: ``False`` makes the tank a meter (static): the wrapper still accounts every
        step's energy (its ``tank/*`` metrics), but applies the action as given, never
        decouples or ends an episode, and adds nothing to the observation or the reward.
        Training "without the tank" (Experiment 3's baseline) with the same accounting.
      displacement: ``"measured"`` charges the actuated joints' displacement
        ``q_{t+1} - q_t``; ``"zero"`` reproduces the defect of the thesis's Experiment 3 code,
        which read ``q_{t+1} - q_t = 0``, so only the braking branch ``m tau^2`` ever ran and
        the tank was a quadratic action cost (static; for comparison only).
    """

    e0: float | jax.Array = 7.0
    e_max: float | jax.Array = 10.0
    feeding_coefficient: float | jax.Array = 15.0
    braking_coefficient: float | jax.Array = 1.0
    torque_scale: float | jax.Array = 1.0
    depletion_penalty: float | jax.Array = 500.0
    success_bonus: float | jax.Array = 0.0
    energy_reward_weight: float | jax.Array = 1.0
    level_reward_weight: float | jax.Array = 0.0
    tank_reward_weight: float | jax.Array = 0.0
    feeding: FeedingFn = struct.field(pytree_node=False, default=LinearFeeding())
    mode: Mode = struct.field(pytree_node=False, default="learning")
    level_reference: LevelReference = struct.field(pytree_node=False, default="e_max")
    passivity: Passivity = struct.field(pytree_node=False, default="threshold")
    reward: RewardMode = struct.field(pytree_node=False, default="neb")
    hrl_n: float | jax.Array = 1.0
    hrl_m: float | jax.Array = 1.0
    hrl_setpoint: LevelReference = struct.field(pytree_node=False, default="e_max")
    enabled: bool = struct.field(pytree_node=False, default=True)
    displacement: Displacement = struct.field(pytree_node=False, default="measured")

    def __post_init__(self):
        self.validate(check_shapes=False)

    def validate(self, num_actuators: int | None = None, check_shapes: bool = True) -> TankConfig:
        """Raise ``ValueError`` naming the offending field; return ``self`` when valid.

        Values are checked element-wise, so a config whose leaves carry a leading sweep axis
        (see :func:`stack_configs`) is accepted at construction. ``check_shapes`` (done by
        :func:`tank_init` and the env wrapper, for one env) also requires scalar leaves and a
        ``braking_coefficient`` that is scalar or ``(num_actuators,)``. Fields holding tracers
        are skipped: they were validated before tracing.
        """
        self._check_settings()
        self._check_relations(self._numeric_values(num_actuators, check_shapes))
        return self

    def _check_settings(self) -> None:
        """The static (non-leaf) settings: names from their lists, a hashable feeding."""
        if self.mode not in MODES:
            raise ValueError(f"TankConfig.mode must be one of {MODES}, got {self.mode!r}")
        if self.level_reference not in ("e_max", "e0"):
            raise ValueError(
                f"TankConfig.level_reference must be 'e_max' or 'e0', got {self.level_reference!r}"
            )
        if self.passivity not in PASSIVITIES:
            raise ValueError(
                f"TankConfig.passivity must be one of {PASSIVITIES}, got {self.passivity!r}"
            )
        if self.reward not in REWARD_MODES:
            raise ValueError(
                f"TankConfig.reward must be one of {REWARD_MODES}, got {self.reward!r}"
            )
        if self.hrl_setpoint not in ("e_max", "e0"):
            raise ValueError(
                f"TankConfig.hrl_setpoint must be 'e_max' or 'e0', got {self.hrl_setpoint!r}"
            )
        if not isinstance(self.enabled, bool):
            raise ValueError(f"TankConfig.enabled must be True or False, got {self.enabled!r}")
        if self.displacement not in DISPLACEMENTS:
            raise ValueError(
                f"TankConfig.displacement must be one of {DISPLACEMENTS}, got {self.displacement!r}"
            )
        if not callable(self.feeding):
            raise ValueError(f"TankConfig.feeding must be callable, got {self.feeding!r}")
        try:
            hash(self.feeding)
        except TypeError as e:
            raise ValueError("TankConfig.feeding must be hashable (a frozen dataclass)") from e

    def _numeric_values(self, num_actuators: int | None, check_shapes: bool) -> dict:
        """Each concrete numeric field as a float64 array, checked for NaN, infinity (but
        ``e_max``) and, with ``check_shapes``, its shape."""
        values = {}
        for f in dataclasses.fields(self):
            if f.name in STATIC_FIELDS:
                continue
            v = getattr(self, f.name)
            if not _is_concrete(v):
                continue
            try:
                a = np.asarray(v, dtype=np.float64)
            except (TypeError, ValueError) as e:
                raise ValueError(f"TankConfig.{f.name} must be numeric, got {v!r}") from e
            if np.isnan(a).any():
                raise ValueError(f"TankConfig.{f.name} is NaN")
            if check_shapes and f.name == "braking_coefficient":
                wrong_size = num_actuators is not None and a.ndim == 1 and a.size != num_actuators
                if a.ndim > 1 or wrong_size:
                    want = f"shape ({num_actuators},)" if num_actuators else "1-D"
                    raise ValueError(
                        f"TankConfig.braking_coefficient must be a scalar or {want}, "
                        f"got shape {a.shape}"
                    )
            elif check_shapes and a.ndim != 0:
                raise ValueError(f"TankConfig.{f.name} must be a scalar, got shape {a.shape}")
            if f.name != "e_max" and np.isinf(a).any():
                raise ValueError(f"TankConfig.{f.name} must be finite, got {v}")
            values[f.name] = a
        return values

    def _check_relations(self, values: dict) -> None:
        """Signs, ``e0 < e_max``, and the settings an infinite ``e_max`` rules out."""
        e0, e_max = values.get("e0"), values.get("e_max")
        if e0 is not None and (e0 <= 0).any():
            raise ValueError(f"TankConfig.e0 must be > 0, got {e0}")
        if e_max is not None and (e_max <= 0).any():
            raise ValueError(f"TankConfig.e_max must be > 0, got {e_max}")
        if e0 is not None and e_max is not None and (e0 >= e_max).any():
            raise ValueError(f"TankConfig.e0 ({e0}) must be < e_max ({e_max})")
        for name in ("feeding_coefficient", "braking_coefficient", "depletion_penalty"):
            if name in values and (values[name] < 0).any():
                raise ValueError(f"TankConfig.{name} must be >= 0, got {values[name]}")
        if "torque_scale" in values and (values["torque_scale"] <= 0).any():
            raise ValueError(f"TankConfig.torque_scale must be > 0, got {values['torque_scale']}")
        for name in ("hrl_n", "hrl_m"):
            if name in values and (values[name] <= 0).any():
                raise ValueError(f"TankConfig.{name} must be > 0, got {values[name]}")
        if self.reward == "hrl" and self.hrl_setpoint == "e_max":
            if e_max is not None and np.isinf(e_max).any():
                raise ValueError(
                    "TankConfig.hrl_setpoint is 'e_max' but e_max is inf: the drive "
                    "|Emax - E|^n is infinite; use hrl_setpoint='e0'"
                )
        weight = values.get("level_reward_weight")
        if self.level_reference == "e_max" and e_max is not None and np.isinf(e_max).any():
            if weight is not None and (weight != 0).any():
                raise ValueError(
                    "TankConfig.level_reference is 'e_max' but e_max is inf: the level penalty "
                    "-c(1 - E/Emax) is constant; use level_reference='e0'"
                )


# The fields that are not pytree leaves (hashable settings, not swept by vmap).
STATIC_FIELDS = static_fields(TankConfig)


def stack_configs(configs: list[TankConfig]) -> TankConfig:
    """One config whose numeric leaves carry a leading axis of ``len(configs)``.

    ``jax.vmap`` over the result runs one tank per config (a hyper-parameter sweep). Each
    config is validated first (scalar leaves; ``braking_coefficient`` scalar or 1-D, not yet
    checked against an actuator count, which :func:`tank_init` does per config); the static
    fields (:data:`STATIC_FIELDS`: ``feeding``, ``mode``, ``level_reference``, ...) must be
    equal, and each numeric field must have the same shape in every config. Raises
    ``ValueError`` otherwise.
    """
    if not configs:
        raise ValueError("stack_configs needs at least one TankConfig")
    for c in configs:
        c.validate()
    statics = {tuple(getattr(c, name) for name in STATIC_FIELDS) for c in configs}
    if len(statics) != 1:
        raise ValueError(f"stack_configs: {', '.join(STATIC_FIELDS)} must be equal")
    for f in dataclasses.fields(TankConfig):
        if f.name in STATIC_FIELDS:
            continue
        shapes = {jnp.shape(getattr(c, f.name)) for c in configs}
        if len(shapes) != 1:
            raise ValueError(
                f"stack_configs: TankConfig.{f.name} has different shapes {sorted(shapes)}"
            )
    return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *configs)


@struct.dataclass
class TankState:
    """The tank's level, flows and per-episode totals. Shapes for one env; vmap adds a lead.

    Attributes:
      energy: ``E_t`` in J, ``()``.
      energy_in: ``E_in`` of the last update, ``()``.
      energy_out: ``E_out,i`` of the last update per actuator, ``(num_actuators,)``.
      prev_energy, prev_energy_in, prev_energy_out: the same one update earlier (for the
        observations of Eq. 5.3 and 6.2).
      depleted: ``E_t <= 0``: the controller is decoupled, ``()`` bool.
      total_energy_out, total_energy_in: J out and J in since reset, ``()``.
      steps: tank updates since reset, ``()`` int32.
      steps_decoupled: updates taken while decoupled, ``()`` int32.
      min_energy, max_energy: extreme levels since reset (``E_0`` included), ``()``.
    """

    energy: jax.Array
    energy_in: jax.Array
    energy_out: jax.Array
    prev_energy: jax.Array
    prev_energy_in: jax.Array
    prev_energy_out: jax.Array
    depleted: jax.Array
    total_energy_out: jax.Array
    total_energy_in: jax.Array
    steps: jax.Array
    steps_decoupled: jax.Array
    min_energy: jax.Array
    max_energy: jax.Array

    @property
    def energy_out_per_step(self) -> jax.Array:
        """Mean energy out per tank update since reset, in J per update (0 before any)."""
        return self.total_energy_out / jnp.maximum(self.steps, 1)

    def mean_power_out(self, control_period: float | jax.Array) -> jax.Array:
        """Mean power drawn since reset in W: total ``E_out`` over the time elapsed.

        This is Fig. 4.10's "average power" (energy used in a trial divided by its
        duration). ``control_period`` is the time one tank update covers, in s (the env's
        ``dt``: physics timestep times substeps), ``> 0``.
        """
        if _is_concrete(control_period) and not np.all(np.asarray(control_period) > 0):
            raise ValueError(f"mean_power_out: control_period must be > 0, got {control_period}")
        return self.energy_out_per_step / control_period


def tank_init(config: TankConfig, num_actuators: int, dtype=jnp.float32) -> TankState:
    """A full-of-``E_0`` tank with no flows yet (Eq. 3.1)."""
    config.validate(num_actuators)
    e0 = jnp.asarray(config.e0, dtype)
    zero = jnp.zeros((), dtype)
    zeros = jnp.zeros((num_actuators,), dtype)
    return TankState(
        energy=e0,
        energy_in=zero,
        energy_out=zeros,
        prev_energy=e0,
        prev_energy_in=zero,
        prev_energy_out=zeros,
        depleted=is_empty(e0),
        total_energy_out=zero,
        total_energy_in=zero,
        steps=jnp.zeros((), jnp.int32),
        steps_decoupled=jnp.zeros((), jnp.int32),
        min_energy=e0,
        max_energy=e0,
    )


def energy_out(
    torque: jax.Array,
    q_prev: jax.Array,
    q_next: jax.Array,
    braking_coefficient: float | jax.Array,
    budget: jax.Array | float = 0.0,
) -> jax.Array:
    """Energy drawn by each actuator over one control period, Eq. 3.3-3.5.

    Motoring (``tau * dq > 0``): ``tau * dq`` (Eq. 3.3, energy sampling under ZOH).
    Otherwise (braking, or no motion): the metabolic cost ``m * tau**2`` (Eq. 3.4).
    Both branches are ``>= 0``. The actuators whose torque, joint positions or result is not
    finite are charged ``max(budget, 0)``, the energy left in the tank, once between them (an
    equal share each), so a NaN torque or a diverged simulation (NaN or infinite ``q``)
    empties the tank instead of poisoning it, and the energy out counts the budget once.

    Args:
      torque: ``tau_t`` per actuator, ``(num_actuators,)``.
      q_prev, q_next: actuated joint positions ``q_t`` and ``q_{t+1}``, same shape.
      braking_coefficient: ``m``, scalar or per actuator.
      budget: the tank level ``E_t`` before the drain, ``()``.

    Returns:
      ``E_out,i`` per actuator, ``(num_actuators,)``, each ``>= 0`` and finite.
    """
    torque = jnp.asarray(torque)
    if jnp.shape(q_prev) != torque.shape or jnp.shape(q_next) != torque.shape:
        raise ValueError(
            f"energy_out: torque {torque.shape}, q_prev {jnp.shape(q_prev)} and q_next "
            f"{jnp.shape(q_next)} must have the same shape"
        )
    work = torque * (q_next - q_prev)
    motoring = work > 0
    braking_cost = braking_coefficient * jnp.square(torque)
    out = jnp.where(motoring, work, braking_cost)
    charge = jnp.broadcast_to(jnp.maximum(jnp.asarray(budget, out.dtype), 0.0), out.shape)
    # ``work > 0`` is False for NaN, so both branches must be screened for finiteness; a
    # non-finite q can hide behind a finite braking cost, so the inputs are screened too.
    finite = jnp.isfinite(out) & jnp.isfinite(torque) & jnp.isfinite(q_prev) & jnp.isfinite(q_next)
    # The whole budget is charged once, shared by the non-finite actuators (not once each).
    bad = jnp.sum(~finite, axis=-1, keepdims=True)
    return jnp.where(finite, jnp.maximum(out, 0.0), charge / jnp.maximum(bad, 1))


def energy_in(
    config: TankConfig,
    potential_prev: jax.Array,
    potential_next: jax.Array,
    drained_energy: jax.Array,
) -> jax.Array:
    """Energy entering the tank, Eq. 3.7-3.9 in Algorithm 2's order.

    ``F(K * (V(S_t) - V(S_{t+1})))``, given only while the drained level ``E_t - E_out`` is
    ``> 0``, clipped to ``[0, Emax - E]``. ``Emax = inf`` leaves it unbounded above.
    """
    scaled = config.feeding_coefficient * (potential_prev - potential_next)
    fed = config.feeding(scaled)
    headroom = jnp.maximum(config.e_max - drained_energy, 0.0)
    fed = jnp.clip(fed, 0.0, headroom)
    return jnp.where(~is_empty(drained_energy) & jnp.isfinite(fed), fed, 0.0).astype(
        jnp.result_type(drained_energy)
    )


def tank_step(
    config: TankConfig,
    state: TankState,
    torque: jax.Array,
    q_prev: jax.Array,
    q_next: jax.Array,
    potential_prev: jax.Array,
    potential_next: jax.Array,
) -> TankState:
    """One tank update, steps 3-5 of Algorithm 2/3 (Eq. 3.2-3.9).

    Args:
      config: the tank's parameters.
      state: the tank before the update (level ``E_t``).
      torque: actuator forces ``tau_t`` applied during the step (after the passivity
        layer), in the env's units, ``(num_actuators,)``; scaled by ``torque_scale`` here.
      q_prev, q_next: actuated joint positions before and after the physics step.
      potential_prev, potential_next: ``V(S_t)`` and ``V(S_{t+1})``.

    Returns:
      The tank after the update, with ``E_{t+1} <= Emax`` exactly, also in float32.
    """
    dtype = state.energy.dtype
    torque = jnp.asarray(torque, dtype) * jnp.asarray(config.torque_scale, dtype)
    q_prev = jnp.asarray(q_prev, dtype)
    q_next = q_prev if config.displacement == "zero" else jnp.asarray(q_next, dtype)
    if torque.shape != state.energy_out.shape:
        raise ValueError(
            f"tank_step: torque has shape {torque.shape}, the tank has "
            f"{state.energy_out.shape[0]} actuators"
        )
    m = jnp.asarray(config.braking_coefficient, dtype)
    e_out = energy_out(torque, q_prev, q_next, m, budget=state.energy)
    drained = state.energy - jnp.sum(e_out)
    e_in = energy_in(
        config, jnp.asarray(potential_prev, dtype), jnp.asarray(potential_next, dtype), drained
    )
    e_max = jnp.asarray(config.e_max, dtype)
    # The clip in energy_in makes E + E_in <= Emax in exact arithmetic; the min makes it hold
    # after float rounding too (E + (Emax - E) can round up by one ulp).
    energy = jnp.minimum(drained + e_in, e_max)
    depleted = is_empty(energy)
    return TankState(
        energy=energy,
        energy_in=e_in,
        energy_out=e_out,
        prev_energy=state.energy,
        prev_energy_in=state.energy_in,
        prev_energy_out=state.energy_out,
        depleted=depleted,
        total_energy_out=state.total_energy_out + jnp.sum(e_out),
        total_energy_in=state.total_energy_in + e_in,
        steps=state.steps + 1,
        steps_decoupled=state.steps_decoupled + state.depleted.astype(jnp.int32),
        min_energy=jnp.minimum(state.min_energy, energy),
        max_energy=jnp.maximum(state.max_energy, energy),
    )

"""nebjax: the Neural Energy Budget framework on JAX and MuJoCo-XLA.

Importing it (or ``envs``, ``train``) has no side effects; the command lines set up the
process first (:mod:`nebjax.entry`).
"""

from nebjax.feeding import (
    FeedingFn,
    LinearFeeding,
    PotentialFn,
    SaturatingFeeding,
    critic_potential,
    progress,
)
from nebjax.passivity import lookahead_passivity, lookahead_scales, passivity_layer
from nebjax.rewards import drive, energy_reward, homeostatic_reward, level_penalty, tank_reward
from nebjax.tank import (
    TankConfig,
    TankState,
    energy_in,
    energy_out,
    is_empty,
    stack_configs,
    tank_init,
    tank_step,
)

__all__ = [
    "FeedingFn",
    "LinearFeeding",
    "PotentialFn",
    "SaturatingFeeding",
    "TankConfig",
    "TankState",
    "critic_potential",
    "drive",
    "energy_in",
    "energy_out",
    "energy_reward",
    "homeostatic_reward",
    "is_empty",
    "level_penalty",
    "lookahead_passivity",
    "lookahead_scales",
    "passivity_layer",
    "progress",
    "stack_configs",
    "tank_init",
    "tank_reward",
    "tank_step",
]

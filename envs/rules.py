"""Success rules: what counts as a solved episode of a task, decided from an inference rollout.

Each registered task may own a rule (``EnvSpec.success_rule``, built from the task's config
and episode length); a task without one reports no success rate, and ``nebjax train
--stop_when_solved`` refuses it. A rule is a small frozen dataclass: ``metrics`` names the
per-step ``state.metrics`` entries it reads, and calling it on their ``(steps, episodes)``
traces (plus ``"tank/depleted"``, recorded for every rule) gives per-episode values, among
them the boolean ``"success_rate"``; the evaluation reports the mean of each as ``eval/NAME``.
"""

from __future__ import annotations

import dataclasses
from typing import Protocol

import jax
import jax.numpy as jnp


class SuccessRule(Protocol):
    metrics: tuple[str, ...]

    def __call__(self, trace: dict[str, jax.Array]) -> dict[str, jax.Array]: ...


@dataclasses.dataclass(frozen=True)
class ReachAndHold:
    """Reach the target early, then stay near it, without ever emptying the tank.

    An episode succeeds when (1) the tank never empties (Algorithm 3 ends such a trial);
    (2) within the first ``reach_by`` steps the distance first falls below
    ``reach_distance``; (3) the mean distance from that first touch to the episode's end is
    below ``hold_distance``.

    Per-episode values: ``success_rate``, ``reached_rate`` (condition 2 alone),
    ``final_distance`` and ``hold_distance`` (condition 3's mean; the whole episode's mean
    distance where it never reached).
    """

    reach_distance: float
    reach_by: int
    hold_distance: float
    metric: str = "distance"

    def __post_init__(self):
        if self.reach_by < 1:
            raise ValueError(f"ReachAndHold.reach_by must be >= 1, got {self.reach_by}")

    @property
    def metrics(self) -> tuple[str, ...]:
        return (self.metric,)

    def __call__(self, trace: dict[str, jax.Array]) -> dict[str, jax.Array]:
        distance = trace[self.metric]  # (steps, episodes)
        steps = distance.shape[0]
        near = distance < self.reach_distance
        reached = jnp.any(near[: self.reach_by], axis=0)
        first = jnp.where(reached, jnp.argmax(near, axis=0), 0)
        after = jnp.arange(steps)[:, None] >= first[None, :]
        held = jnp.sum(distance * after, axis=0) / jnp.sum(after, axis=0)
        never_empty = ~jnp.any(trace["tank/depleted"], axis=0)
        success = never_empty & reached & (held < self.hold_distance)
        return {
            "success_rate": success,
            "reached_rate": reached,
            "final_distance": distance[-1],
            "hold_distance": held,
        }


@dataclasses.dataclass(frozen=True)
class ForwardProgress:
    """How far and how well a locomotion policy runs; it decides no success.

    Per-episode values: ``forward_distance`` (the torso's ``x`` at the end minus its ``x``
    after the first step, in m) and ``gym_return`` (the sum of gym's reward
    ``dx/dt - 0.1 |A|^2`` from the task's ``reward/forward`` and ``reward/ctrl_cost``
    metrics, whatever reward the policy was trained on). ``reports_success`` is False, so
    ``--stop_when_solved`` refuses the task.
    """

    x_metric: str = "x"
    reports_success = False

    @property
    def metrics(self) -> tuple[str, ...]:
        return (self.x_metric, "reward/forward", "reward/ctrl_cost")

    def __call__(self, trace: dict[str, jax.Array]) -> dict[str, jax.Array]:
        x = trace[self.x_metric]  # (steps, episodes)
        return {
            "forward_distance": x[-1] - x[0],
            "gym_return": jnp.sum(trace["reward/forward"] - trace["reward/ctrl_cost"], axis=0),
        }

"""What a training run reports about itself: when each run solved, and what stopped it.

``nebjax train`` keeps one :class:`SolveTracker` over its evaluations and writes the outcome
into ``metrics.jsonl``: ``solved_wall_time`` on the row of the evaluation at which a run first
reaches the solve rate, and ``stopped_by`` on the run's last row. The benchmarks read these files
(:func:`read_outcome`) and never parse what the command prints.
"""

from __future__ import annotations

import dataclasses
import json
import os

import numpy as np

STOP_REASONS = ("solved", "max_seconds", "total_steps")

# Evaluation success rates are float32 means on the device: 180 of 200 episodes is
# 0.89999998, which a plain ``>= 0.9`` would count as a miss. Any real shortfall is at least
# one episode in the number evaluated, far above this slack.
RATE_SLACK = 1e-6


def reaches(success_rate, rate: float):
    """Whether an evaluation's success rate (a float32 mean) reaches ``rate``."""
    return np.asarray(success_rate, np.float64) >= rate - RATE_SLACK


@dataclasses.dataclass
class SolveTracker:
    """Per run, the wall-clock of its first evaluation at or above ``rate`` success.

    ``needed`` runs must have solved for :attr:`done` (0: all of them).
    """

    runs: int
    rate: float
    needed: int = 0
    solved_at: np.ndarray = dataclasses.field(init=False)

    def __post_init__(self):
        self.solved_at = np.full(self.runs, np.nan)

    def update(self, success_rate, wall_time: float) -> bool:
        """Record one evaluation (a rate per run); True if a run solved for the first time."""
        rate = np.broadcast_to(np.asarray(success_rate, np.float64), (self.runs,))
        newly = np.isnan(self.solved_at) & reaches(rate, self.rate)
        self.solved_at[newly] = wall_time
        return bool(newly.any())

    @property
    def solved(self) -> int:
        return int((~np.isnan(self.solved_at)).sum())

    @property
    def done(self) -> bool:
        return self.solved >= (self.needed or self.runs)

    def times(self) -> list[float | None]:
        """``solved_wall_time`` as ``metrics.jsonl`` records it: None for an unsolved run."""
        return [None if np.isnan(x) else float(x) for x in self.solved_at]


def read_rows(run_dir: str) -> list[dict]:
    """The run's ``metrics.jsonl`` rows (empty when it logged nothing)."""
    path = os.path.join(run_dir, "metrics.jsonl")
    if not os.path.exists(path):
        return []
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]


def read_config(run_dir: str) -> dict:
    """The run's saved ``config.json`` (its ``train``, ``learner``, ``tank`` and ``env``
    settings), as :func:`with_saved_physics` completes it. A file that is not a run's config
    (cut short, not JSON, not its groups) raises ``ValueError`` naming the file; the types of
    its values are checked where configs are built (:func:`train.flags.check_saved`)."""
    path = os.path.join(run_dir, "config.json")
    try:
        with open(path) as f:
            config = json.load(f)
    except json.JSONDecodeError as e:
        raise ValueError(f"{path} is not valid JSON ({e}): the file is damaged") from None
    groups = ("train", "learner", "tank", "env")
    if not isinstance(config, dict) or not all(isinstance(config.get(g, {}), dict) for g in groups):
        raise ValueError(f"{path} is not a run's config (its train, learner, tank, env groups)")
    try:
        return with_saved_physics(config)
    except ValueError as e:
        raise ValueError(
            f"{path}: its physics record: {e}: the file was edited or damaged"
        ) from None


def with_saved_physics(config: dict) -> dict:
    """The saved config with the physics its run was trained and evaluated on, so that a
    resumed or evaluated run keeps them after a preset's meaning changed.

    Its ``physics`` group (the written-out options each setting stood for,
    :meth:`train.api.RunConfig.record`) decides: a setting whose preset now stands for other
    options becomes a preset that stands for the recorded ones, or the options themselves
    (``envs.physics_setting``). A config without the group comes from before it existed:
    its presets are read as they meant then (``envs.registry.PHYSICS_BEFORE_RECORDED``), and
    an ``env`` without ``physics`` (from before the setting existed, when every task ran its
    MJCF's own options) gets ``physics: "mjcf"``."""
    import envs
    from envs.registry import physics_before_recorded

    env, train = config.get("env"), config.get("train", {})
    name = train.get("env") if isinstance(train, dict) else None
    if not (isinstance(env, dict) and name and _has_physics(name)):
        return config
    env = {**env}
    if "physics" not in env:
        env["physics"] = "mjcf"
    recorded = config.get("physics")
    settings = [("env", env, "physics"), ("eval", train, "eval_physics")]
    for key, group, field in settings:
        value = group.get(field)
        if not isinstance(value, str) or (field == "eval_physics" and not value):
            continue
        if isinstance(recorded, dict) and isinstance(recorded.get(key), str):
            group[field] = envs.physics_setting(name, value, recorded[key])
        elif not isinstance(recorded, dict):
            group[field] = physics_before_recorded(name, value)
    config["env"] = env
    return config


def _has_physics(env_name: str) -> bool:
    """Whether the task's settings have ``physics`` (a task of one's own may not)."""
    import envs

    try:
        return envs.physics_presets(env_name) is not None
    except ValueError:
        return False  # an unknown env is named where the run is built


def has_checkpoint(run_dir: str) -> bool:
    """Whether ``run_dir`` holds a complete checkpoint (a step folder; an interrupted write
    leaves only a temporary one), found without starting JAX: this process must not take
    the accelerator's memory before the training process does."""
    folder = os.path.join(run_dir, "checkpoints")
    return os.path.isdir(folder) and any(name.isdigit() for name in os.listdir(folder))


def cut_off(run_dir: str) -> int | None:
    """The last logged step of a training run stopped before its total steps (by
    ``--max_seconds`` or cut off) and not because it had solved the task; None for a
    finished run or where nothing was logged."""
    rows = read_rows(run_dir)
    if not rows or rows[-1].get("stopped_by") == "solved":
        return None
    total = read_config(run_dir)["train"]["total_steps"]
    return rows[-1]["step"] if rows[-1]["step"] < total else None


def read_outcome(run_dir: str) -> str | None:
    """What ended the run (one of :data:`STOP_REASONS`), or None if it did not finish."""
    for r in reversed(read_rows(run_dir)):
        if "stopped_by" in r:
            return r["stopped_by"]
    return None

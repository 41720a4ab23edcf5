"""The mass-parallel DDPG training loop: collect, insert, update, as one jitted ``lax.scan``.

One *iteration* steps all ``num_envs`` envs once (``num_envs`` env steps), inserts the
transitions into the replay buffer and takes ``updates_per_step`` gradient steps. A *chunk*
of iterations is one jitted scan; the host runs only between chunks (logging, evaluation,
checkpoints). ``--seeds N`` vmaps whole runs over a leading run axis; ``--sweep k=5,15``
adds one run per value of a tank field (``seeds`` each), ``--sweep learner.tau=0.005,0.05``
of a learner field, the value traced, not compiled in.
On a device mesh the envs and the buffer are sharded along the ``data`` axis and the
parameters replicated; XLA then averages the gradients over devices (the mesh is the only
place devices appear).
"""

from __future__ import annotations

import dataclasses
import functools
import os
import threading
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import State
from brax.envs.wrappers.training import EpisodeWrapper, VmapWrapper
from flax import struct
from jax.sharding import Mesh, NamedSharding, PartitionSpec

import envs
from envs.base import SOLVER_LOOPS, MjxEnv
from envs.registry import TANK_ALIASES
from nebjax.fields import traced_fields
from nebjax.tank import TankConfig
from nebjax.wrapper import AutoResetWrapper, with_tank
from train import programs as programs_mod
from train.backend import DISTRIBUTED_VARIABLES
from train.ddpg import DDPG, TRACEABLE, AgentState, LearnerConfig
from train.replay import (
    ReplayBuffer,
    Transition,
    buffer_init,
    buffer_insert,
    buffer_sample,
    buffer_sample_nstep,
)
from train.teacher import check_teacher, teacher_potential


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """What to train, how long, and how often to log, evaluate and checkpoint.

    Step counts are env steps summed over the parallel envs.

    Attributes:
      env: registered task to train on (``nebjax envs`` lists them).
      num_envs: parallel envs stepped together in one iteration.
      total_steps: env steps to train for, per run.
      seed: PRNG seed of the first run.
      seeds: independent runs vmapped in one program (seeds seed, seed+1, ...).
      log_every: env steps per logged chunk (one jitted scan of iterations).
      eval_every: env steps between inference evaluations; 0: never.
      eval_from: env step of the first evaluation, then one every ``eval_every``; 0: at
        ``eval_every``. A multiple of ``log_every``.
      eval_envs: episodes per evaluation.
      checkpoint_every: env steps between checkpoints; 0: only at the end.
      episode_length: steps per episode; 0: the env's registered length.
      max_seconds: stop (checkpoint, plots) after the chunk that passes this; 0: off.
      solve_rate: eval success rate that counts as solved (time-to-solve).
      stop_when_solved: stop once ``solved_seeds`` runs have reached ``solve_rate``.
      solved_seeds: with stop_when_solved, how many runs must have solved; 0: all.
      sweep: ``FIELD=V1,V2,...``: one vmapped run per value (x seeds) of a traced tank
        field (``k=5,15``) or learner field (``learner.actor_lr=1e-4,3e-4``).
      teacher: a run directory of the same env whose frozen critic is the tank's potential
        (teacher-critic feeding, Sec. 7.4); empty: the task's potential.
      teacher_run: which run (seed) of a multi-run teacher to take.
      eval_physics: the physics evaluation runs on (a preset of the task such as
        ``default``, or ``KEY=VALUE,...`` options; :mod:`envs.physics`); empty: the training
        env's. A run trained on a faster preset is judged on the budgeted physics this way.
      deterministic: make XLA choose only deterministic GPU kernels
        (``--xla_gpu_deterministic_ops``), so that a GPU run repeats bit for bit; the CPU
        is deterministic anyway. Takes effect only before JAX starts its backend (the
        ``nebjax`` command sets it first; in a notebook set ``XLA_FLAGS`` yourself).
      solver_loop: the constraint solver's outer loop as fixed passes or as MJX's
        ``while_loop`` (auto: the task's choice on an accelerator, the ``while_loop`` on a
        CPU); the same results either way, but a GPU waits on a ``while_loop`` at every
        iteration (:attr:`envs.base.MjxEnv.solver_loop`).
    """

    env: str = "reacher2d"
    num_envs: int = 1024
    total_steps: int = 2_048_000
    seed: int = 0
    seeds: int = 1
    log_every: int = 102_400
    eval_every: int = 512_000
    eval_from: int = 0
    eval_envs: int = 1000
    checkpoint_every: int = 512_000
    episode_length: int = 0
    max_seconds: float = 0.0
    solve_rate: float = 0.9
    stop_when_solved: bool = False
    solved_seeds: int = 0
    sweep: str = ""
    teacher: str = ""
    teacher_run: int = 0
    eval_physics: str = ""
    deterministic: bool = False
    solver_loop: str = "auto"

    def __post_init__(self):
        try:
            envs.spec(self.env)
        except ValueError as e:
            raise ValueError(f"--env: {e}") from None
        if self.solver_loop not in SOLVER_LOOPS:
            raise ValueError(
                f"--solver_loop must be one of {', '.join(SOLVER_LOOPS)}, got {self.solver_loop!r}"
            )
        positive = ("num_envs", "total_steps", "seeds", "log_every", "eval_envs")
        for name in positive:
            if getattr(self, name) < 1:
                raise ValueError(f"--{name} must be >= 1, got {getattr(self, name)}")
        if not 0.0 < self.solve_rate <= 1.0:
            raise ValueError(f"--solve_rate must be in (0, 1], got {self.solve_rate}")
        if self.stop_when_solved and not self.eval_every:
            raise ValueError("--stop_when_solved needs --eval_every > 0 (solved is an eval result)")
        if self.stop_when_solved and not envs.reports_success(self.env):
            raise ValueError(
                f"--stop_when_solved: env {self.env!r} has no success rule, so its evaluation "
                "reports no success rate to stop on"
            )
        self.sweep_values  # noqa: B018 (parses and validates --sweep)
        if self.teacher:
            check_teacher(self.teacher, self.env)
        if not 0 <= self.solved_seeds <= self.runs:
            raise ValueError(
                f"--solved_seeds must be in [0, {self.runs} runs], got {self.solved_seeds}"
            )
        if self.eval_from and not self.eval_every:
            raise ValueError("--eval_from needs --eval_every > 0 (it says when evaluations start)")
        nonnegative = ("eval_every", "eval_from", "checkpoint_every", "episode_length")
        for name in (*nonnegative, "max_seconds"):
            if not getattr(self, name) >= 0:  # NaN included
                raise ValueError(f"--{name} must be >= 0, got {getattr(self, name)}")
        if self.total_steps % self.num_envs:
            raise ValueError(
                f"--total_steps ({self.total_steps}) must be a multiple of --num_envs "
                f"({self.num_envs}): each iteration steps every env once"
            )
        if self.log_every % self.num_envs:
            raise ValueError(
                f"--log_every ({self.log_every}) must be a multiple of --num_envs ({self.num_envs})"
            )
        for name in ("eval_every", "eval_from", "checkpoint_every", "total_steps"):
            if getattr(self, name) % self.log_every:
                raise ValueError(
                    f"--{name} ({getattr(self, name)}) must be a multiple of --log_every "
                    f"({self.log_every})"
                )

    @property
    def sweep_group(self) -> str | None:
        """``"tank"`` or ``"learner"``: which config the swept field belongs to; None."""
        if not self.sweep:
            return None
        return "learner" if self.sweep.strip().startswith("learner.") else "tank"

    @property
    def sweep_field(self) -> str | None:
        """The swept field's name in its config (tank aliases such as ``k`` resolved), or
        None."""
        if not self.sweep:
            return None
        name = self.sweep.split("=", 1)[0].strip()
        if self.sweep_group == "learner":
            return name.removeprefix("learner.")
        name = name.removeprefix("tank.")
        return TANK_ALIASES.get(name, name)

    @property
    def sweep_values(self) -> tuple[float, ...]:
        """The swept values, ``()`` without a sweep."""
        if not self.sweep:
            return ()
        _, sep, values = self.sweep.partition("=")
        if self.sweep_group == "learner":
            fields = [f"learner.{f}" for f in TRACEABLE]
            ok = self.sweep_field in TRACEABLE
        else:
            fields = [*traced_fields(TankConfig), *sorted(TANK_ALIASES)]
            ok = self.sweep_field in fields
        if not sep or not ok:
            raise ValueError(
                f"--sweep must be FIELD=V1,V2,... with FIELD a numeric tank field or alias, or "
                f"a traceable learner field ({fields}), got {self.sweep!r}"
            )
        try:
            out = tuple(float(v) for v in values.split(","))
        except ValueError:
            raise ValueError(f"--sweep {self.sweep!r}: values must be numbers") from None
        return out

    @property
    def runs(self) -> int:
        """Runs vmapped in one program: ``seeds`` per swept value (value-major)."""
        return self.seeds * max(1, len(self.sweep_values))

    def evaluates_at(self, step: int) -> bool:
        """Whether an evaluation follows the chunk that ends at env step ``step``: at
        ``eval_from`` (or ``eval_every``) and every ``eval_every`` after it."""
        if not self.eval_every:
            return False
        first = self.eval_from or self.eval_every
        return step >= first and (step - first) % self.eval_every == 0

    @property
    def iterations_per_chunk(self) -> int:
        return self.log_every // self.num_envs

    @property
    def num_chunks(self) -> int:
        return self.total_steps // self.log_every


@struct.dataclass
class LoopState:
    """Everything a run carries between iterations; one pytree, checkpointed whole."""

    agent: AgentState
    env_state: State
    buffer: ReplayBuffer
    noise: jax.Array  # (num_envs, action_size): OU state
    episode_return: jax.Array  # (num_envs,)
    rng: jax.Array
    iteration: jax.Array  # ()
    sweep: jax.Array | None = None  # () this run's value of the swept tank field, if any


STAT_KEYS = (
    "episodes",
    "return_sum",
    "length_sum",
    "depleted",
    "episode_energy_out_sum",
    "episode_max_energy_sum",
    "truncated",
)


def make_env(config: TrainConfig, tank: dict | None = None, **overrides):
    """The training env: NEB task, time limit, vmap, fresh-key auto-reset."""
    spec = envs.spec(config.env)
    length = config.episode_length or spec.episode_length
    env = set_solver_loop(envs.make(config.env, tank=tank, **overrides), config)
    return AutoResetWrapper(VmapWrapper(EpisodeWrapper(env, length, 1))), env, length


def set_solver_loop(env, config: TrainConfig):
    """``env`` with ``config.solver_loop`` set on its task, an :class:`envs.base.MjxEnv`
    (``auto`` leaves the task's, or its class's, setting as it is); a ``ValueError`` where
    another setting is asked of a task whose physics is not traced through one."""
    task = getattr(env, "unwrapped", env)
    if config.solver_loop != "auto":
        if not isinstance(task, MjxEnv):
            raise ValueError(
                f"--solver_loop {config.solver_loop}: env {config.env!r} is not an "
                "envs.base.MjxEnv, whose physics the setting is for; leave it at auto"
            )
        task.solver_loop = config.solver_loop
    return env


@dataclasses.dataclass(frozen=True)
class Programs:
    """A run's compiled programs (:meth:`Trainer.compile_programs`): ``init()`` returns the
    placed first state, ``chunk(state)`` and ``evaluate(actor, eval_keys, sweep)`` run one
    chunk and one evaluation (None where the run never evaluates). ``timing`` holds each
    program's trace, lower and compile seconds as they finish."""

    init: Any
    chunk: Any
    evaluate: Any
    eval_keys: jax.Array
    timing: dict = dataclasses.field(default_factory=dict)


class _Compiling:
    """A program still compiling in a background thread: a call waits for it, then runs it
    (a failed compile raises its error here); ``after``, if given, is called once, after
    the first call that ran."""

    def __init__(self, future, after=None):
        self._future, self._after = future, after

    def __call__(self, *args):
        out = self._future.result()(*args)
        if self._after is not None:
            after, self._after = self._after, None
            after()
        return out


def _early_done(early, timing: dict):
    """A future of the chunk :func:`train.programs.take_early_chunk` handed over, which
    fills in its timing as the read ends (``chunk_program``: ``early``)."""
    import concurrent.futures

    timing["chunk_program"] = "early"
    done = concurrent.futures.Future()

    def finish(future):
        try:
            program, seconds = future.result()
        except BaseException as e:  # raised at the chunk's first call
            done.set_exception(e)
            return
        timing["chunk_compile_s"] = seconds
        timing["chunk_compiled_at"] = early.started + seconds
        done.set_result(program)

    early.future.add_done_callback(finish)
    return done


class _Deferred:
    """A program whose compile starts, in a thread of its own, at :meth:`start` or at the
    first call, whichever comes first; a call waits for it, then runs it. A process that
    ends before either compiles nothing; one that ends during the compile waits for it."""

    def __init__(self, compile_fn):
        self._compile, self._future, self._lock = compile_fn, None, threading.Lock()

    def start(self):
        import concurrent.futures

        with self._lock:
            if self._future is None:
                future = self._future = concurrent.futures.Future()

                def run():
                    try:
                        future.set_result(self._compile())
                    except BaseException as e:  # raised at the call
                        future.set_exception(e)

                threading.Thread(target=run, name="nebjax-compile-eval").start()
        return self._future

    def __call__(self, *args):
        return self.start().result()(*args)


def _episode_stats(nstate, done, truncated, episode_return) -> dict:
    """One iteration's sums over the episodes that ended in it (summed again per chunk)."""
    m = nstate.metrics
    length = nstate.info["episode_metrics"]["length"]
    return {
        "episodes": jnp.sum(done),
        "return_sum": jnp.sum(done * episode_return),
        "length_sum": jnp.sum(done * length),
        "depleted": jnp.sum(done * m["tank/depleted"]),
        "truncated": jnp.sum(truncated),
        "episode_energy_out_sum": jnp.sum(done * m["tank/episode_energy_out"]),
        "episode_max_energy_sum": jnp.sum(done * m["tank/episode_max_energy"]),
        "max_energy": jnp.max(m["tank/energy"]),
    }


class Trainer:
    """Builds the pure functions of one training run; holds no mutable state."""

    def __init__(
        self,
        config: TrainConfig,
        learner: LearnerConfig,
        tank: dict | None = None,
        env_overrides: dict | None = None,
        mesh: Mesh | None = None,
    ):
        self.config = config
        self.learner = learner
        overrides = dict(env_overrides or {})
        if config.teacher:
            overrides["potential"] = teacher_potential(
                config.teacher, config.env, config.teacher_run
            )
        self.env, self.neb_env, self.episode_length = make_env(config, tank, **overrides)
        self.env_overrides = overrides
        self._eval_overrides = dict(overrides, tank=tank)
        if config.eval_physics:
            self._eval_overrides["physics"] = config.eval_physics
        # Checked now; the evaluation env itself is built where its program is first traced
        # (:attr:`eval_env`), after the chunk's compile has started.
        eval_task = envs.task_config(
            config.env, **{k: v for k, v in self._eval_overrides.items() if k != "tank"}
        )
        for value in config.sweep_values:  # concrete checks; the traced copies skip them
            if config.sweep_group == "learner":
                dataclasses.replace(learner, **{config.sweep_field: value})
            else:
                dataclasses.replace(self.neb_env.tank, **{config.sweep_field: value}).validate(
                    self.neb_env.num_actuators
                )
        self.success_rule = envs.success_rule(config.env, eval_task, self.episode_length)
        self.obs_size = self.neb_env.observation_size
        self.action_size = self.neb_env.action_size
        self.ddpg = DDPG(learner, self.obs_size, self.action_size)
        self.mesh = mesh
        if mesh is not None:
            n = mesh.devices.size
            for name, value in (
                ("num_envs", config.num_envs),
                ("learner.buffer_capacity", learner.buffer_capacity),
            ):
                if value % n:
                    raise ValueError(f"--{name} ({value}) must be a multiple of the {n} devices")
        if learner.n_step > 1 and learner.buffer_capacity % config.num_envs:
            raise ValueError(
                f"--learner.n_step {learner.n_step} needs --learner.buffer_capacity "
                f"({learner.buffer_capacity}) to be a multiple of --num_envs ({config.num_envs})"
            )
        if learner.batch_size > learner.buffer_capacity:
            raise ValueError(
                f"--learner.batch_size ({learner.batch_size}) is larger than "
                f"--learner.buffer_capacity ({learner.buffer_capacity}): the buffer would never "
                "hold a batch, so the run would never learn"
            )
        if learner.buffer_capacity < config.num_envs:
            raise ValueError(
                f"--learner.buffer_capacity ({learner.buffer_capacity}) must be >= --num_envs "
                f"({config.num_envs})"
            )

    @classmethod
    def from_run(cls, run_dir: str, env: dict | None = None, **train) -> Trainer:
        """The trainer of a run directory's saved ``config.json``, with ``train`` replacing
        some of its :class:`TrainConfig` values (e.g. ``eval_envs``) and ``env`` some of its
        task settings (e.g. ``num_obstacles``)."""
        from train.result import read_config

        saved = read_config(run_dir)
        learner = {k: tuple(v) if isinstance(v, list) else v for k, v in saved["learner"].items()}
        return cls(
            TrainConfig(**{**saved["train"], **train}),
            LearnerConfig(**learner),
            tank=saved["tank"] or None,
            env_overrides={**saved["env"], **(env or {})},
        )

    @functools.cached_property
    def eval_env(self):
        """The evaluation env: the task in inference mode, on ``eval_physics`` where set, with
        the task's treatment of an empty tank (decouple and go on, by default)."""
        on_depletion = envs.spec(self.config.env).eval_on_depletion
        # Where it is first asked for inside a trace, its model is still made of concrete
        # arrays, not of that trace's values.
        with jax.ensure_compile_time_eval():
            env = envs.make(
                self.config.env, mode="inference", on_depletion=on_depletion, **self._eval_overrides
            )
            return set_solver_loop(env, self.config)

    # ---- state -------------------------------------------------------------------------
    def env_for(self, sweep: jax.Array | None):
        """The training env with this run's value of the swept tank field."""
        if sweep is None or self.config.sweep_group != "tank":
            return self.env
        return with_tank(self.env, **{self.config.sweep_field: sweep})

    def eval_env_for(self, sweep: jax.Array | None):
        """The evaluation env with this run's value of the swept tank field."""
        if sweep is None or self.config.sweep_group != "tank":
            return self.eval_env
        return with_tank(self.eval_env, **{self.config.sweep_field: sweep})

    def learner_for(self, sweep: jax.Array | None) -> tuple[LearnerConfig, DDPG]:
        """The learner's settings and DDPG with this run's value of a swept learner field
        (traced inside the vmapped program: Adam's step size, gamma, tau, reward scale, noise
        scales), or the run's own without a learner sweep."""
        if sweep is None or self.config.sweep_group != "learner":
            return self.learner, self.ddpg
        lc = dataclasses.replace(self.learner, **{self.config.sweep_field: sweep})
        return lc, DDPG(lc, self.obs_size, self.action_size)

    def tank_for(self, sweep: float | None = None):
        """The training env's tank config, with a concrete swept value if given."""
        if sweep is None or self.config.sweep_group != "tank":
            return self.neb_env.tank
        return dataclasses.replace(self.neb_env.tank, **{self.config.sweep_field: sweep})

    def run_sweep_values(self) -> np.ndarray | None:
        """Each run's swept value (value-major: ``seeds`` runs per value), or None."""
        values = self.config.sweep_values
        return np.repeat(np.asarray(values, np.float32), self.config.seeds) if values else None

    def params_like(self) -> dict:
        """Shapes of a checkpoint's ``params`` item for this run (see ``DDPG.params_like``)."""
        return self.ddpg.params_like(self.config.runs)

    def init(self, key: jax.Array, sweep: jax.Array | None = None) -> LoopState:
        k_agent, k_env, k_run = jax.random.split(key, 3)
        agent = self.ddpg.init(k_agent)
        env = self.env_for(sweep)
        env_state = env.reset(jax.random.split(k_env, self.config.num_envs))
        example = Transition(
            obs=jnp.zeros((self.obs_size,)),
            action=jnp.zeros((self.action_size,)),
            reward=jnp.zeros(()),
            next_obs=jnp.zeros((self.obs_size,)),
            terminated=jnp.zeros(()),
            done=jnp.zeros(()),
        )
        return LoopState(
            agent=agent,
            env_state=env_state,
            buffer=buffer_init(example, self.learner.buffer_capacity),
            noise=jnp.zeros((self.config.num_envs, self.action_size)),
            episode_return=jnp.zeros((self.config.num_envs,)),
            rng=k_run,
            iteration=jnp.zeros((), jnp.int32),
            sweep=sweep,
        )

    def sweep_argument(self) -> jax.Array | None:
        """The swept value as the programs take it: each run's value (a scalar for a single
        run), or None without a sweep."""
        sweep = self.run_sweep_values()
        if sweep is None:
            return None
        return jnp.asarray(sweep if self.config.runs > 1 else sweep[0])

    def over_runs(self, fn):
        """``fn`` of one run, vmapped over the runs where there are several."""
        return fn if self.config.runs == 1 else jax.vmap(fn)

    def _init_callable(self) -> tuple[Any, tuple]:
        """The initialiser of every run (vmapped where there are several) and its arguments
        (see :meth:`init_runs`)."""
        c = self.config
        if c.runs == 1:
            return self.init, (jax.random.PRNGKey(c.seed), self.sweep_argument())
        seeds = c.seed + np.arange(c.runs) % c.seeds
        keys = jax.vmap(jax.random.PRNGKey)(jnp.asarray(seeds))
        return self.over_runs(self.init), (keys, self.sweep_argument())

    def _init_program(self) -> tuple[Any, tuple]:
        """The jitted initialiser of every run and its arguments (see :meth:`init_runs`)."""
        fn, args = self._init_callable()
        return jax.jit(fn), args

    def init_runs(self) -> LoopState:
        """One state per run, stacked on a leading axis when there are several; sharded.

        Run ``r`` starts from ``PRNGKey(seed + r % seeds)``: with a sweep, every value gets
        the same seeds, so a value's run equals a plain run with that value and seed.
        """
        fn, args = self._init_program()
        return self.shard(fn(*args))

    def shardings(self, state: LoopState) -> LoopState:
        """Where each part of a state (arrays or shapes) lives: the envs (their states,
        exploration noise and returns) and the replay buffer's transitions are split along
        the mesh's ``data`` axis; parameters, optimiser states, keys and counters are
        replicated. Without a mesh everything is on the default device."""
        if self.mesh is None:
            device = jax.sharding.SingleDeviceSharding(jax.devices()[0])
            return jax.tree.map(lambda _: device, state)
        axis = 1 if self.config.runs > 1 else 0  # a leading run axis is never split
        replicated = NamedSharding(self.mesh, PartitionSpec())

        def split(x):
            spec = [None] * len(x.shape)
            spec[axis] = "data"
            return NamedSharding(self.mesh, PartitionSpec(*spec))

        def replicate(x):
            return replicated

        return state.replace(
            agent=jax.tree.map(replicate, state.agent),
            env_state=jax.tree.map(split, state.env_state),
            buffer=state.buffer.replace(
                data=jax.tree.map(split, state.buffer.data),
                position=replicated,
                size=replicated,
            ),
            noise=split(state.noise),
            episode_return=split(state.episode_return),
            rng=replicated,
            iteration=replicated,
            sweep=None if state.sweep is None else replicated,
        )

    def shard(self, state: LoopState) -> LoopState:
        """Place a state as :meth:`shardings` says.

        Without a mesh the state is committed to the default device, as the arrays of a
        restored checkpoint are: a fresh and a resumed run then call one program (an
        uncommitted and a committed argument lower to two programs, so a resumed run used to
        compile its chunk again and miss the compilation cache)."""
        return jax.device_put(state, self.shardings(state))

    def eval_keys(self, key: jax.Array) -> jax.Array:
        """The evaluation program's key argument: ``key``, split once per run when there are
        several, placed with the parameters (replicated on a mesh)."""
        keys = key if self.config.runs == 1 else jax.random.split(key, self.config.runs)
        place = jax.devices()[0] if self.mesh is None else NamedSharding(self.mesh, PartitionSpec())
        return jax.device_put(keys, place)

    def state_spec(self, shapes: LoopState) -> LoopState:
        """The state's shapes (the initialiser's output info) with the placements
        :meth:`shardings` gives: what the chunk and the evaluation are traced from."""
        return jax.tree.map(
            lambda s, p: jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=p, weak_type=s.weak_type),
            shapes,
            self.shardings(shapes),
        )

    def compile_programs(
        self, eval_key: jax.Array, evaluate: bool = True, stored: bool = True
    ) -> Programs:
        """The run's three programs (initialiser, chunk, evaluation), each compiled in a
        background thread as soon as it is traced; ``evaluate=False`` (a run that never
        evaluates) leaves the evaluation out, ``Programs.evaluate`` is then None.

        Tracing and lowering hold Python's lock, so they run one after another here, the
        chunk's first; XLA's compilation does not, so the chunk compiles while the
        initialiser and the evaluation are lowered and traced. The initialiser compiles beside
        the chunk, the evaluation once the first chunk has been dispatched, or at its own
        first call if that comes first (the first evaluation is due only after some chunks,
        while the first chunk waits for its own compile; a compile or a load from the cache
        beside the chunk's would delay it). The chunk and the evaluation are traced from the
        shapes and placements of the state (no state needs to exist).
        Each returned program blocks on first call until its compile is done.

        With JAX's compilation cache on and ``stored`` (the default), each program is read
        back from :mod:`train.programs`' store where a run of the same configuration left it,
        or exported and stored now: a later run skips the traces and lowerings; a chunk
        that ``nebjax train`` read back before the trainer existed
        (:func:`train.programs.take_early_chunk`) is taken as it is. Where the
        initialiser is not stored yet, the state's shapes come from a trace of it
        (``init_shapes_s``) and it is exported only once the chunk's compile has started.

        ``Programs.timing`` fills in as they go: each program's trace, lower and compile
        seconds and the clock time (``time.time()``) its compile ended; with the store, a
        program's ``{name}_trace_s`` (trace, lowering and export) or ``{name}_load_s`` (read
        back and lowered), and ``{name}_program``: ``exported``, ``stored`` or ``traced`` (not
        exportable: traced as without the store).
        """
        import concurrent.futures

        timing: dict[str, float] = {}

        def traced(name, fn, *args):
            t = time.time()
            out = fn.trace(*args)
            timing[f"{name}_trace_s"] = time.time() - t
            return out

        def lowered(name, tr):
            t = time.time()
            out = tr.lower()
            timing[f"{name}_lower_s"] = time.time() - t
            return out

        def compiled(name, lo):
            t = time.time()
            out = lo.compile()
            timing[f"{name}_compile_s"] = time.time() - t
            timing[f"{name}_compiled_at"] = time.time()
            return out

        store = programs_mod.ProgramStore.for_trainer(self) if stored else None

        def prepared(name, fn, args, donate, key=None):  # stored, or traced, exported, stored
            t = time.time()
            p = store.prepare(key or programs_mod.program_key(self, name), fn, args, donate)
            timing[f"{name}_{'load' if p.kind == 'stored' else 'trace'}_s"] = time.time() - t
            timing[f"{name}_program"] = p.kind
            return p

        def compiled_flat(name, p):
            return programs_mod.FlatProgram(compiled(name, p.lowered), p.out_tree)

        # The chunk's compile is the longest: it starts first, and every trace and lowering
        # (which hold Python's lock) runs here, none beside another in a thread.
        pool = concurrent.futures.ThreadPoolExecutor(2, thread_name_prefix="nebjax-compile")
        chunk_sent = None  # with an evaluation: starts its compile, once the chunk is sent
        init_fn, init_args = self._init_callable()
        if store is None:
            init = traced("init", jax.jit(init_fn), *init_args)
            state = self.state_spec(init.out_info)
            chunk = traced("chunk", self.chunk_fn(), state)
            chunk_done = pool.submit(compiled, "chunk", lowered("chunk", chunk))
            init_done = pool.submit(compiled, "init", lowered("init", init))
        else:
            # The state's shapes from the stored initialiser, else from a trace of it; the
            # initialiser is exported only once the chunk's compile has started.
            t = time.time()
            init_p = store.stored(programs_mod.program_key(self, "init"), init_args)
            if init_p is not None:
                timing["init_load_s"] = time.time() - t
                timing["init_program"] = init_p.kind
                out_tree, avals = init_p.out_tree, init_p.out_avals
                shapes = [
                    jax.ShapeDtypeStruct(a.shape, a.dtype, weak_type=a.weak_type) for a in avals
                ]
                init_out = jax.tree.unflatten(out_tree, shapes)
            else:
                init_out = jax.jit(init_fn).trace(*init_args).out_info
                timing["init_shapes_s"] = time.time() - t
            state = self.state_spec(init_out)
            chunk_key = programs_mod.program_key(self, "chunk")
            # nebjax train on an accelerator may have read its chunk back already, in the
            # thread that started the backend (train.backend, train.programs.load_early_chunk).
            from train.backend import EARLY, EARLY_DECIDED

            command = EARLY.get("command")
            early = programs_mod.take_early_chunk(
                chunk_key, programs_mod._specs(jax.tree.leaves((state,))), command, EARLY_DECIDED
            )
            if early is not None:  # read back from the cache before the trainer existed
                chunk_done = _early_done(early, timing)
            else:
                chunk_p = prepared("chunk", self.over_runs(self.chunk), (state,), True, chunk_key)
                chunk_done = pool.submit(compiled_flat, "chunk", chunk_p)
            programs_mod.note_early_chunk(store, chunk_key, command)
            if init_p is None:
                init_p = prepared("init", init_fn, init_args, False)
            init_done = pool.submit(compiled_flat, "init", init_p)
        keys = self.eval_keys(eval_key)
        if evaluate:
            eval_args = (state.agent.actor, keys, state.sweep)
            self.eval_env  # noqa: B018 (built here, outside a trace: its model is a constant)
            if store is None:
                ev = lowered("eval", traced("eval", self.evaluate_fn(), *eval_args))
                compile_eval = functools.partial(compiled, "eval", ev)
            else:
                ev_p = prepared("eval", self.over_runs(self.evaluate), eval_args, False)
                compile_eval = functools.partial(compiled_flat, "eval", ev_p)

            # Not beside the chunk's compile, which the first row waits for, and not before
            # the first chunk is dispatched: a load from the compilation cache then overlaps
            # the first chunk's run. An evaluation called first starts it.
            evaluate = _Deferred(compile_eval)
            chunk_sent = evaluate.start
        timing["traced_at"] = time.time()
        pool.shutdown(wait=False)
        return Programs(
            init=lambda: self.shard(init_done.result()(*init_args)),
            chunk=_Compiling(chunk_done, after=chunk_sent),
            evaluate=evaluate or None,
            eval_keys=keys,
            timing=timing,
        )

    # ---- one iteration -----------------------------------------------------------------
    def noise_scale(self, iteration: jax.Array, lc: LearnerConfig | None = None) -> jax.Array:
        lc = lc or self.learner
        if lc.noise_decay_steps == 0:
            return jnp.asarray(lc.noise_scale)
        frac = jnp.clip(iteration / lc.noise_decay_steps, 0.0, 1.0)
        return lc.noise_scale + frac * (lc.noise_final_scale - lc.noise_scale)

    def explore(self, ls: LoopState, obs: jax.Array, key: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Policy action plus per-env Gaussian or OU noise (Eq. 2.13), clipped to [-1, 1];
        with ``noise_spread`` each env has its own scale."""
        lc, ddpg = self.learner_for(ls.sweep)
        k_noise, k_uniform = jax.random.split(key)
        scale = self.noise_scale(ls.iteration, lc)
        n = ls.noise.shape[0]
        if self.learner.noise_spread != 0 or self.config.sweep_field == "noise_spread":
            position = jnp.linspace(-1.0, 1.0, n) if n > 1 else jnp.zeros((1,))
            scale = scale * (1.0 + lc.noise_spread * position)[:, None]
        white = jax.random.normal(k_noise, ls.noise.shape)
        if lc.noise == "ou":
            th = lc.ou_theta
            noise = (1 - th) * ls.noise + scale * jnp.sqrt(2 * th - th * th) * white
        else:
            noise = scale * white
        action = jnp.clip(ddpg.act(ls.agent.actor, obs) + noise, -1.0, 1.0)
        random = jax.random.uniform(k_uniform, action.shape, minval=-1.0, maxval=1.0)
        action = jnp.where(ls.iteration < lc.warmup_steps, random, action)
        return action, noise

    def sample(self, buffer, key: jax.Array, lc: LearnerConfig):
        """A minibatch from the replay buffer (one-step or n-step transitions) and its
        per-sample discount (None for one-step)."""
        with jax.named_scope("replay_sample"):
            if lc.n_step == 1:
                return buffer_sample(buffer, key, lc.batch_size), None
            return buffer_sample_nstep(
                buffer, key, lc.batch_size, lc.n_step, lc.gamma, self.config.num_envs
            )

    def update_step(
        self, agent, buffer, key: jax.Array, sweep: jax.Array | None = None
    ) -> tuple[Any, dict]:
        """One gradient step: a minibatch from the replay buffer, then
        :meth:`train.ddpg.DDPG.update`."""
        lc, ddpg = self.learner_for(sweep)
        return ddpg.update(agent, *self.sample(buffer, key, lc))

    def update_group(
        self, agent, buffer, keys: jax.Array, sweep: jax.Array | None = None
    ) -> tuple[Any, dict]:
        """``policy_delay`` gradient steps (one per key) with TD3's delayed policy update:
        the first ``policy_delay - 1`` update only the critic, the last is a whole
        :meth:`update_step` (critic, actor, targets). Losses are the group's means."""
        lc, ddpg = self.learner_for(sweep)

        def critic_step(agent, key):
            batch, discount = self.sample(buffer, key, lc)
            with jax.named_scope("critic_update"):
                return ddpg.update_critic(agent, batch, discount)

        agent, critic_losses = jax.lax.scan(critic_step, agent, keys[:-1])
        agent, losses = self.update_step(agent, buffer, keys[-1], sweep)
        losses["loss/critic"] = jnp.mean(jnp.append(critic_losses, losses["loss/critic"]))
        return agent, losses

    def iteration(self, ls: LoopState, _=None) -> tuple[LoopState, dict]:
        """One iteration: every env steps once (:meth:`collect`), then the learner's
        gradient steps (:meth:`learn`)."""
        ls, stats, k_upd = self.collect(ls)
        return self.learn(ls, stats, k_upd)

    def collect(self, ls: LoopState) -> tuple[LoopState, dict, jax.Array]:
        """The acting half of :meth:`iteration`: exploration, one env step, the replay
        insert. Returns the state (agent unchanged), the step's stats and the update key."""
        rng, k_act, k_upd = jax.random.split(ls.rng, 3)
        state = ls.env_state
        # Named scopes mark the phases in profiles (benchmarks/iteration_profile.py).
        with jax.named_scope("explore"):
            action, noise = self.explore(ls, state.obs, k_act)
        with jax.named_scope("env_step"):
            nstate = self.env_for(ls.sweep).step(state, action)
        truncated = nstate.info["truncation"]
        done = nstate.done
        terminated = done * (1.0 - truncated)
        # A done env's noise process restarts with its new episode.
        noise = noise * (1.0 - done)[:, None]
        transition = Transition(
            obs=state.obs,
            action=action,
            reward=nstate.reward,
            next_obs=nstate.info["terminal_obs"],
            terminated=terminated,
            done=done,
        )
        with jax.named_scope("replay_insert"):
            buffer = buffer_insert(ls.buffer, transition)

        episode_return = ls.episode_return + nstate.reward
        stats = _episode_stats(nstate, done, truncated, episode_return)
        episode_return = episode_return * (1.0 - done)
        ls = ls.replace(
            env_state=nstate, buffer=buffer, noise=noise, episode_return=episode_return, rng=rng
        )
        return ls, stats, k_upd

    def learn(self, ls: LoopState, stats: dict, k_upd: jax.Array) -> tuple[LoopState, dict]:
        """The learning half of :meth:`iteration`: ``updates_per_step`` gradient steps once
        the warm-up is over and the buffer holds a batch; the iteration count moves on."""
        buffer, stats = ls.buffer, dict(stats)
        learn = (ls.iteration + 1 >= self.learner.warmup_steps) & (
            buffer.size >= self.learner.batch_size
        )

        keys = jax.random.split(k_upd, self.learner.updates_per_step)
        # With a policy delay each scan step is a group of gradient steps (update_group).
        delay = self.learner.policy_delay
        step, xs = self.update_step, keys
        if delay > 1:
            step, xs = (
                self.update_group,
                keys.reshape((keys.shape[0] // delay, delay) + keys.shape[1:]),
            )
        new_agent, losses = jax.lax.scan(
            lambda agent, x: step(agent, buffer, x, ls.sweep), ls.agent, xs
        )
        agent = jax.tree.map(lambda n, o: jnp.where(learn, n, o), new_agent, ls.agent)
        stats["loss/critic"] = jnp.mean(losses["loss/critic"]) if keys.shape[0] else jnp.zeros(())
        stats["loss/actor"] = jnp.mean(losses["loss/actor"]) if keys.shape[0] else jnp.zeros(())
        stats["learning"] = learn.astype(jnp.float32)
        return ls.replace(agent=agent, iteration=ls.iteration + 1), stats

    def chunk(self, ls: LoopState) -> tuple[LoopState, dict]:
        """``iterations_per_chunk`` iterations in one scan; stats summed (max for levels)."""
        ls, stats = jax.lax.scan(self.iteration, ls, None, self.config.iterations_per_chunk)
        out = {k: jnp.sum(v) for k, v in stats.items() if k in STAT_KEYS}
        out["max_energy"] = jnp.max(stats["max_energy"])
        for k in ("loss/critic", "loss/actor", "learning"):
            out[k] = jnp.mean(stats[k])
        return ls, out

    def chunk_fn(self):
        """The jitted chunk, vmapped over runs when there are several."""
        return jax.jit(self.over_runs(self.chunk), donate_argnums=0)

    # ---- evaluation --------------------------------------------------------------------
    def evaluate(self, actor_params: dict, key: jax.Array, sweep: jax.Array | None = None) -> dict:
        """``eval_envs`` inference-mode episodes without noise (Algorithm 3; a decoupled arm
        keeps simulating to the episode's end).

        Always reported: mean return, the share of episodes whose tank ever emptied, the
        highest level and the mean energy out per episode. The task's success rule
        (:mod:`envs.rules`) adds ``eval/success_rate`` and its other per-episode values; a
        task without a rule reports none.
        """
        n, length = self.config.eval_envs, self.episode_length
        env = self.eval_env_for(sweep)
        rule = self.success_rule
        state = jax.vmap(env.reset)(jax.random.split(key, n))

        def body(state, _):
            action = self.ddpg.act(actor_params, state.obs)
            nstate = jax.vmap(env.step)(state, action)
            tank = nstate.info["tank"]
            rec = {k: nstate.metrics[k] for k in (rule.metrics if rule else ())}
            rec.update({"tank/depleted": tank.depleted, "tank/energy": tank.energy})
            return nstate, (rec, nstate.reward)

        state, (trace, reward) = jax.lax.scan(body, state, None, length)
        out = {
            "eval/return": jnp.mean(jnp.sum(reward, 0)),
            "eval/depleted_rate": jnp.mean(jnp.any(trace["tank/depleted"], axis=0)),
            "eval/max_energy": jnp.max(trace["tank/energy"]),
            "eval/energy_out": jnp.mean(state.info["tank"].total_energy_out),
        }
        if rule is not None:
            for name, value in rule(trace).items():
                out[f"eval/{name}"] = jnp.mean(value.astype(jnp.float32))
        return out

    def evaluate_fn(self):
        return jax.jit(self.over_runs(self.evaluate))


DETERMINISTIC_FLAG = "--xla_gpu_deterministic_ops=true"


def use_deterministic_ops() -> bool:
    """Add XLA's deterministic-ops flag to ``XLA_FLAGS``; True if JAX's backend had not
    started yet (only then does the flag take effect)."""
    from jax._src import xla_bridge

    flags = os.environ.get("XLA_FLAGS", "")
    if DETERMINISTIC_FLAG not in flags.split():
        os.environ["XLA_FLAGS"] = f"{flags} {DETERMINISTIC_FLAG}".strip()
    return not xla_bridge._backends


def maybe_initialize_distributed() -> bool:
    """Call ``jax.distributed.initialize()`` when a multi-host launch sets the usual variables.

    Recognised: ``JAX_COORDINATOR_ADDRESS`` (with ``JAX_NUM_PROCESSES`` and
    ``JAX_PROCESS_ID``), or a SLURM/Open MPI environment, which JAX detects by itself.
    """
    if not any(k in os.environ for k in DISTRIBUTED_VARIABLES):
        return False
    if "JAX_COORDINATOR_ADDRESS" in os.environ:
        jax.distributed.initialize(
            coordinator_address=os.environ["JAX_COORDINATOR_ADDRESS"],
            num_processes=int(os.environ.get("JAX_NUM_PROCESSES", "1")),
            process_id=int(os.environ.get("JAX_PROCESS_ID", "0")),
        )
    else:
        jax.distributed.initialize()
    return True


def make_mesh(num_devices: int | None = None) -> Mesh | None:
    """A 1-D ``data`` mesh over all (or the first ``num_devices``) devices; None for one."""
    devices = jax.devices()
    if num_devices is not None:
        if num_devices < 1:
            raise ValueError(f"--devices must be >= 1, got {num_devices}")
        if num_devices > len(devices):
            raise ValueError(f"--devices {num_devices}: only {len(devices)} visible")
        devices = devices[:num_devices]
    if len(devices) == 1:
        return None
    return Mesh(np.asarray(devices), ("data",))


def host_stats(stats: dict[str, Any]) -> dict[str, float]:
    """Per-chunk sums to per-episode means (on the host, after one device_get)."""
    s = jax.device_get(stats)
    episodes = np.maximum(np.asarray(s["episodes"], np.float64), 1)
    out = {
        "episodes": np.asarray(s["episodes"], np.float64),
        "return": np.asarray(s["return_sum"]) / episodes,
        "episode_length": np.asarray(s["length_sum"]) / episodes,
        "depleted_fraction": np.asarray(s["depleted"]) / episodes,
        "truncated_fraction": np.asarray(s["truncated"]) / episodes,
        "episode_energy_out": np.asarray(s["episode_energy_out_sum"]) / episodes,
        "episode_max_energy": np.asarray(s["episode_max_energy_sum"]) / episodes,
        "max_energy": np.asarray(s["max_energy"]),
        "loss/critic": np.asarray(s["loss/critic"]),
        "loss/actor": np.asarray(s["loss/actor"]),
    }
    return {k: (float(v) if np.ndim(v) == 0 else [float(x) for x in v]) for k, v in out.items()}

"""Where a Table 5.2 study's pushes end: the tank's budget of each run at given box masses.

    python -m benchmarks.push_energy --run benchmarks/results/table5.2-fast-h100 \
        --masses 0.2,2.0,3.0,3.5 --out benchmarks/results/table5.2-fast-h100/push_energy.json

``--run`` is a :mod:`benchmarks.affordance` ``--out`` folder (its ``soft_limit.json`` gives
each run's preferred side, its ``policies.msgpack`` and ``config.json`` the actors and the
task) or a finished training's folder with ``--sides``. For every run with a preferred side
and every mass ``M``, ``--episodes`` inference episodes with a box of ``M`` on that side and
0.2 kg on the other, under the study's action noise, as the study plays them. Per episode
its *end* is the first step that meets the task's success rule, or its last step; the file
gives, per run and mass, the means over episodes of:

- ``push``, ``round``: shares of episodes that succeed on the preferred side, the other side;
- ``depleted``: share of episodes whose tank empties before their end;
- ``lowest_level``: the tank's lowest level ``E_t`` up to the end (J);
- ``energy_out``, ``energy_in``: the tank's totals ``sum E_out`` (the drain, Eq. 3.3-3.6)
  and ``sum E_in`` (the potential's feeding, Eq. 3.7-3.9) up to the end (J);
- ``contact_steps``: steps up to the end after which the arm touches a box
  (:meth:`envs.arm1d.Arm1D.arm_touches`, the contacts of the step's last substep), and
  ``braking_contact_steps``, ``braking_contact_j``: those of them charged in the braking
  branch (``tau dq <= 0``, Eq. 3.4: ``m tau^2``), and what they were charged (J).

So it says whether the runs that push a heavy box do so with energy to spare (the tank does
not bind, and the limit is the motor's) or end with an empty tank.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

from benchmarks.affordance import LIGHT, episode_trace, load


def budget(trainer, actor, sweep, box_mass, key, noise: float) -> dict:
    """Per-episode outcome and tank budget of one run's policy on given masses.

    ``box_mass``: ``(episodes, 2)`` kg (the ``+pi/4`` box, then the ``-pi/4`` one). Returns
    ``(episodes,)`` arrays: ``success``, ``positive`` (success with ``q > 0``), ``depleted``
    (emptied before the end), ``lowest_level``, ``energy_out``, ``energy_in``.
    """
    import jax.numpy as jnp

    fields = ("energy", "total_energy_out", "total_energy_in")
    trace = episode_trace(trainer, actor, sweep, box_mass, key, noise, fields, extra=_charge)
    r = trainer.success_rule(trace)
    steps = trace["tank/energy"].shape[0]
    end = r["steps_to_target"] - 1  # the successful step, or the last one
    upto = jnp.arange(steps)[:, None] <= end[None]
    at_end = lambda x: jnp.take_along_axis(x, end[None], axis=0)[0]  # noqa: E731
    return {
        "success": r["success_rate"],
        "positive": r["positive_side_rate"],
        "depleted": jnp.any(trace["tank/depleted"] & upto, axis=0),
        "lowest_level": jnp.min(jnp.where(upto, trace["tank/energy"], jnp.inf), axis=0),
        "energy_out": at_end(trace["tank/total_energy_out"]),
        "energy_in": at_end(trace["tank/total_energy_in"]),
        "contact_steps": jnp.sum(trace["contact"] & upto, axis=0),
        "braking_contact_steps": jnp.sum(trace["braking"] & trace["contact"] & upto, axis=0),
        "braking_contact_j": jnp.sum(
            jnp.where(trace["braking"] & trace["contact"] & upto, trace["charged"], 0.0), axis=0
        ),
    }


def _charge(env, state, action, nstate) -> dict:
    """One env's step: whether the arm touches a box after it, what the tank charged for it,
    and whether in the braking branch (the executed torque, zero while decoupled, times the
    joint's motion not positive, and something charged)."""
    import jax.numpy as jnp

    q0, q1 = state.pipeline_state.qpos[0], nstate.pipeline_state.qpos[0]
    executed = jnp.where(state.info["tank"].depleted, 0.0, jnp.clip(action[0], -1.0, 1.0))
    charged = jnp.sum(nstate.info["tank"].energy_out)
    return {
        "contact": jnp.any(env.unwrapped.arm_touches(nstate.pipeline_state)),
        "charged": charged,
        "braking": (executed * (q1 - q0) <= 0) & (charged > 0),
    }


def measure(trainer, actors, sweep, sides, masses, episodes: int, noise: float, key) -> dict:
    """Every run's :func:`budget` at every mass, in one jitted program: ``(runs, masses)``
    means per quantity (``push``/``round`` on the run's ``sides``, +1 or -1)."""
    import jax

    runs = len(sides)
    values = np.zeros(runs, np.float32) if sweep is None else np.asarray(sweep, np.float32)
    has_sweep = trainer.config.sweep_field is not None

    def one(actor, value, box_mass, key):
        return budget(trainer, actor, value if has_sweep else None, box_mass, key, noise)

    play = jax.jit(jax.vmap(jax.vmap(one), in_axes=(None, None, 0, 0)))
    m = np.asarray(masses, np.float32)[:, None]  # (masses, 1)
    light = np.full_like(m, LIGHT)
    pos, neg = np.stack([m, light], -1), np.stack([light, m], -1)  # (masses, 1, 2)
    pair = np.where((np.asarray(sides) > 0)[None, :, None], pos, neg)  # (masses, runs, 2)
    box_mass = np.repeat(pair[:, :, None], episodes, axis=2)
    keys = jax.random.split(key, len(masses) * runs).reshape(len(masses), runs, -1)
    out = {
        k: np.asarray(v) for k, v in jax.device_get(play(actors, values, box_mass, keys)).items()
    }
    side = np.asarray(sides)[None, :, None]
    on_side = np.where(side > 0, out["positive"], out["success"] & ~out["positive"])
    means = {
        "push": on_side,
        "round": out["success"] & ~on_side,
        **{k: out[k] for k in ("depleted", "lowest_level", "energy_out", "energy_in")},
        **{k: out[k] for k in ("contact_steps", "braking_contact_steps", "braking_contact_j")},
    }
    return {k: v.astype(np.float64).mean(2).T for k, v in means.items()}  # (runs, masses)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--run", required=True, help="a benchmarks.affordance --out folder")
    p.add_argument("--out", required=True, help="the JSON file to write")
    p.add_argument("--masses", default="0.2,2.0,3.0,3.5", help="kg, comma-separated")
    p.add_argument(
        "--sides", default="", help="each run's preferred side, +1/-1 (default: soft_limit.json)"
    )
    p.add_argument("--episodes", type=int, default=16, help="episodes per (run, mass)")
    p.add_argument("--noise", type=float, default=0.05, help="action noise std, as the study")
    p.add_argument("--actor", choices=("best", "final"), default="best")
    p.add_argument("--seed", type=int, default=0)
    return p


def _check(p: argparse.ArgumentParser, args: argparse.Namespace) -> tuple[list, list]:
    """The masses and each run's side; ``p.error`` on any bad flag, before JAX starts."""
    try:
        masses = [float(x) for x in args.masses.split(",") if x]
    except ValueError:
        p.error(f"--masses: {args.masses!r} is not comma-separated numbers")
    if not masses or not all(0 < x <= 10 for x in masses):
        p.error(f"--masses must be in (0, 10] kg, got {args.masses!r}")
    if args.episodes < 1:
        p.error(f"--episodes must be >= 1, got {args.episodes}")
    if not args.noise >= 0:
        p.error(f"--noise must be >= 0, got {args.noise}")
    if args.sides:
        try:
            sides = [int(x) for x in args.sides.split(",")]
        except ValueError:
            p.error(f"--sides: {args.sides!r} is not comma-separated +1/-1")
    else:
        path = os.path.join(args.run, "soft_limit.json")
        if not os.path.exists(path):
            p.error(f"{path} is missing: give --sides")
        sides = [r["preferred_side"] for r in json.load(open(path))["runs"]]
    if not all(s in (-1, 0, 1) for s in sides):
        p.error(f"--sides must be +1, -1 or 0 (no side: skipped), got {sides}")
    if not any(sides):
        p.error("--sides: no run has a preferred side (all 0), so there is nothing to play")
    return masses, sides


def main(argv=None) -> int:
    p = _parser()
    args = p.parse_args(argv)
    masses, sides = _check(p, args)
    import jax

    from benchmarks.common import device_info, write_json

    trainer, actors, sweep, steps = load(args.run, args.actor)
    if len(sides) != len(steps):
        p.error(f"{len(sides)} sides for the run's {len(steps)} runs")
    kept = [i for i, s in enumerate(sides) if s != 0]
    pick = lambda x: x[np.asarray(kept)]  # noqa: E731
    t0 = time.time()
    means = measure(
        trainer,
        jax.tree.map(pick, actors),
        None if sweep is None else pick(np.asarray(sweep)),
        [sides[i] for i in kept],
        masses,
        args.episodes,
        args.noise,
        jax.random.PRNGKey(args.seed),
    )
    runs = []
    for j, i in enumerate(kept):
        runs.append(
            {
                "run": i,
                "k": None if sweep is None else float(np.asarray(sweep)[i]),
                "preferred_side": sides[i],
                **{name: [float(x) for x in v[j]] for name, v in means.items()},
            }
        )
    write_json(
        args.out,
        {
            "device": device_info(),
            "command": "python -m benchmarks.push_energy " + " ".join(argv or sys.argv[1:]),
            "run_dir": args.run,
            "actor": args.actor,
            "masses_kg": masses,
            "episodes": args.episodes,
            "noise": args.noise,
            "seconds": time.time() - t0,
            "runs": runs,
        },
    )
    for r in runs:
        cells = ", ".join(
            f"{m:g} kg: push {r['push'][j]:.0%} lowest {r['lowest_level'][j]:.2f} J "
            f"out {r['energy_out'][j]:.2f} in {r['energy_in'][j]:.2f}"
            for j, m in enumerate(masses)
        )
        print(f"run {r['run']} (K={r['k']}): {cells}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

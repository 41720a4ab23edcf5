"""What sets the reacher's average power (Fig. 4.10): the actions' size, not the learner.

    python -m benchmarks.power_budget --out FILE.json [--run REPRODUCE_DIR/fig4.10]

The power of Fig. 4.10 is a trial's energy out over its duration. This rolls the NEB reacher
of the Fig. 4.10 item (stationary targets, ``K = 1000``, so that the tank hardly ever binds)
out under actions that no policy chose, each for ``--episodes`` episodes of 200 steps, and
gives each setting's average power (W) and the share of episodes whose tank emptied (an
empty tank stops the motors, so a setting that empties it draws less than its actions
would):

- ``zero`` plus Gaussian noise of scale ``s`` (clipped to the action range, as training
  explores): the exploration's own power;
- ``uniform``: actions drawn uniformly from the range (random warm-up);
- ``bang-bang``: each joint at full torque, its sign drawn each step.

With ``--run`` (the item's folder: its ``metrics.jsonl``) it also gives the item's power per
K in its first logged chunk, where the thesis reads its "around 4 W in the beginning", and
over the last half of training, where the item averages.
"""

from __future__ import annotations

import argparse
import os

import jax
import jax.numpy as jnp
import numpy as np

import envs
from benchmarks.common import device_info, write_json

# The thesis's average power for K = 1000 "in the beginning" of learning (Fig. 4.10), W.
THESIS_POWER_W = 4.0
# Action settings: (name, kind, scale).
SETTINGS = (
    ("noise 0.2", "gauss", 0.2),
    ("noise 0.5", "gauss", 0.5),
    ("noise 1.0", "gauss", 1.0),
    ("uniform", "uniform", 1.0),
    ("bang-bang", "sign", 1.0),
)


KINDS = ("gauss", "uniform", "sign")


def _actions(kind: jax.Array, scale: jax.Array, key, shape) -> jax.Array:
    """Actions of kind ``KINDS[kind]`` (traced, so that every setting runs one program)."""
    gauss = jnp.clip(scale * jax.random.normal(key, shape), -1.0, 1.0)
    uniform = scale * jax.random.uniform(key, shape, minval=-1.0, maxval=1.0)
    sign = scale * jnp.sign(jax.random.normal(key, shape))
    return jnp.where(kind == 0, gauss, jnp.where(kind == 1, uniform, sign))


def rollouts(settings, episodes: int, steps: int = 200, k: float = 1000.0) -> dict:
    """Per setting ``(name, kind, scale)``, the average power (W) and the share of emptied
    tanks over ``episodes`` episodes of the Fig. 4.10 reacher under those actions."""
    env = envs.make("reacher2d", tank={"k": k}, omega_max=0.0)
    reset, step = jax.vmap(env.reset), jax.vmap(env.step)

    @jax.jit
    def episode(kind, scale, key):
        k_reset, k_act = jax.random.split(key)
        state = reset(jax.random.split(k_reset, episodes))

        def body(carry, key):
            state, energy = carry
            action = _actions(kind, scale, key, (episodes, env.action_size))
            state = step(state, action)
            return (state, energy + jnp.sum(state.info["tank"].energy_out, -1)), None

        (state, energy), _ = jax.lax.scan(
            body, (state, jnp.zeros(episodes)), jax.random.split(k_act, steps)
        )
        return energy, state.info["tank"].depleted

    out = {}
    for name, kind, scale in settings:
        energy, depleted = jax.device_get(
            episode(KINDS.index(kind), jnp.float32(scale), jax.random.PRNGKey(0))
        )
        out[name] = {
            "power_w": float(np.mean(energy) / (steps * env.dt)),
            "emptied_share": float(np.mean(depleted)),
        }
    return out


def chunk_power(rows: list[dict], runs: int, dt: float) -> np.ndarray:
    """``(chunks, runs)`` average power (W) of each logged chunk's finished episodes: their
    energy out over their duration (episode length x control period ``dt``)."""

    def per_run(value):  # a single-run log holds one value for every run
        return np.broadcast_to(np.asarray(value, np.float64), (runs,))

    return np.stack(
        [
            per_run(r["episode_energy_out"]) / np.maximum(per_run(r["episode_length"]) * dt, 1e-9)
            for r in rows
        ]
    )


def item_power(run_dir: str) -> dict:
    """The Fig. 4.10 item's power per K: its first logged chunk and its last half."""
    from train.result import read_config, read_rows

    rows, config = read_rows(run_dir), read_config(run_dir)
    seeds = config["train"]["seeds"]
    sweep = config["train"].get("sweep", "")
    if not sweep.startswith("k="):
        raise ValueError(
            f"{run_dir}: not a Fig. 4.10 run (a --sweep k=...), its sweep is {sweep!r}"
        )
    values = [float(v) for v in sweep.split("=", 1)[1].split(",")]
    dt = envs.make("reacher2d", neb=False).dt
    power = chunk_power(rows, seeds * len(values), dt)
    out = {}
    for i, value in enumerate(values):
        part = power[:, i * seeds : (i + 1) * seeds]
        out[f"{value:g}"] = {
            "first_chunk_w": part[0].tolist(),
            "first_chunk_steps": rows[0]["step"],
            "last_half_w": part[len(rows) // 2 :].mean(0).tolist(),
            "highest_chunk_w": float(part.max()),
        }
    return out


def summary_lines(rec: dict) -> list[str]:
    s = rec["settings"]
    lines = [
        "Actions no policy chose, K = 1000: "
        + ", ".join(
            f"{name} {v['power_w']:.2f} W"
            + (f" ({100 * v['emptied_share']:.0f}% emptied the tank)" if v["emptied_share"] else "")
            for name, v in s.items()
        )
        + "."
    ]
    near = [name for name, v in s.items() if v["power_w"] >= 0.75 * THESIS_POWER_W]
    lines.append(
        f"Within a quarter of the thesis's {THESIS_POWER_W:g} W early in learning: "
        + (", ".join(near) if near else "none of them")
        + "."
    )
    for k, v in rec.get("item", {}).items():
        lines.append(
            f"The item at K = {k}: "
            + ", ".join(f"{x:.2f}" for x in v["first_chunk_w"])
            + f" W over its first {v['first_chunk_steps']:,} env steps per seed (noise at its "
            f"largest), {np.mean(v['last_half_w']):.2f} W over the last half of training, "
            f"{v['highest_chunk_w']:.2f} W in its highest chunk."
        )
    return lines


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--episodes", type=int, default=256)
    p.add_argument("--run", default="", help="the Fig. 4.10 item's folder (its metrics.jsonl)")
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error(f"--episodes must be >= 1, got {args.episodes}")
    if args.run and not os.path.exists(os.path.join(args.run, "metrics.jsonl")):
        p.error(f"--run {args.run}: no metrics.jsonl there")
    item = None
    if args.run:  # read (and refused) before anything is compiled
        try:
            item = item_power(args.run)
        except ValueError as e:
            p.error(f"--run: {e}")
    rec = {
        "device": device_info(),
        "episodes": args.episodes,
        "settings": rollouts(SETTINGS, args.episodes),
    }
    if item is not None:
        rec["item"] = item
    rec["summary"] = summary_lines(rec)
    print("\n".join(rec["summary"]))
    write_json(args.out, rec)


if __name__ == "__main__":
    main()

"""Why Table 5.2's soft mass limit need not rise with K: the arm's physics against its tank.

    python -m benchmarks.push_budget --out FILE.json [--push_energy push_energy.json]

Everything here is MuJoCo C (float64) on the task's own model (``envs/assets/arm1d.xml``, the
``+pi/4`` box of the given mass, the other 1 kg) and the tank's own accounting
(:func:`nebjax.tank.tank_step` with the task's :class:`nebjax.TankConfig`, K replaced):

- ``motor_limit_kg``: the heaviest box the arm pushes out of its way at constant full torque
  and still reaches the target within an episode (bisection to 0.02 kg).
- ``braking_charge_j``: what one control step in the braking branch costs at full torque,
  ``m tau_max^2`` (Eq. 3.4), against ``Emax``: a stall or a recoil off a heavy box.
- per mass, the constant-full-torque push (``pushes``): whether it reaches the target, the
  arm angles at which it touches the box first and last, the work the push cannot avoid
  (the joint's frictionloss over the arm's travel to the target plus the box's sliding
  friction ``mu M g`` times the distance the box slid; ``friction_work_j``), what the tank
  charges it up to its last step touching the box (``clear_energy_j``; the braking-branch
  steps among those touching it: ``braking_steps_in_contact`` of ``contact_steps``) and,
  per K, what the potential feeds over the contact span (``contact_feed_j``) and the step
  at which the task's tank, started at ``E0``, empties (``depleted_at_step``, None if it
  does not before the target).
- per K, the feeding over the arm's whole travel to the target, ``K (D(0) - D(q_target))``
  (at most ``Emax`` can be held at once).
- with ``--push_energy`` (a :mod:`benchmarks.push_energy` file of the trained actors), the
  measured pushes' energy and lowest level per K and mass, and the share of their charge
  that braking-branch steps touching the box took (``braking_contact_share``).

So the file says where the limit comes from: the motor (an efficient push of a box the motor
can move costs less than the tank holds) or the tank (the push costs more than ``E0`` plus
what K feeds), and how little of the budget K moves over a push.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os

import jax.numpy as jnp
import mujoco
import numpy as np

import envs
from benchmarks.common import device_info, write_json
from envs.arm1d import Arm1D, full_torque_push, push_limit
from nebjax.tank import energy_out, tank_init, tank_step

GRAVITY = 9.81
# The masses (kg) whose full-torque pushes are recorded: the U(0.2, 4) draw's range.
MASSES = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0)


def charges(push: dict, braking_coefficient: float) -> dict:
    """What the tank charges a recorded push up to the last step touching the box (Eq.
    3.3-3.4, :func:`nebjax.tank.energy_out`), and how much of it in the braking branch."""
    touching = np.flatnonzero(push["contact"])
    end = int(touching[-1]) + 1 if len(touching) else 0
    rec = {"clear_energy_j": 0.0, "braking_steps_in_contact": 0, "braking_j_in_contact": 0.0}
    for q0, q1, tau, touch in zip(
        push["q_prev"][:end],
        push["q_next"][:end],
        push["torque"][:end],
        push["contact"][:end],
        strict=True,
    ):
        charged = float(
            energy_out(
                jnp.asarray([tau]), jnp.asarray([q0]), jnp.asarray([q1]), braking_coefficient
            )[0]
        )
        rec["clear_energy_j"] += charged
        if touch and tau * (q1 - q0) <= 0:  # the m tau^2 branch
            rec["braking_steps_in_contact"] += 1
            rec["braking_j_in_contact"] += charged
    rec["contact_steps"] = int(np.sum(push["contact"]))
    return rec


def tank_along(env: Arm1D, push: dict, tank) -> dict:
    """The task's tank along a recorded push until it empties: the step it empties (None if
    it never does before the target) and its lowest level before that."""
    state = tank_init(tank, 1)
    lowest = float(state.energy)
    for t, (q0, q1, tau) in enumerate(
        zip(push["q_prev"], push["q_next"], push["torque"], strict=True)
    ):
        state = tank_step(
            tank,
            state,
            jnp.asarray([tau]),
            jnp.asarray([q0]),
            jnp.asarray([q1]),
            env.distance(q0),
            env.distance(q1),
        )
        if bool(state.depleted):
            return {"depleted_at_step": t, "lowest_level_j": lowest}
        lowest = min(lowest, float(state.energy))
    return {"depleted_at_step": None, "lowest_level_j": lowest}


def push_record(env: Arm1D, mass: float, ks, base_tank) -> dict:
    """One mass's full-torque push: its contact span, the work it cannot avoid, what the tank
    charges it to clear the box, and per K what the potential feeds over the contact span
    and whether the tank empties on the way."""
    push = full_torque_push(env, mass)
    touching = np.flatnonzero(push["contact"])
    mu = float(env.mj_model.geom_friction[env.box_geoms[0], 0])
    travel = abs(env.config.target_angle)  # the arm's travel from q = 0 to the target
    friction_work = float(env.mj_model.dof_frictionloss[0]) * travel
    friction_work += mu * mass * GRAVITY * push["box_path"]
    q_a = float(push["q_prev"][touching[0]]) if len(touching) else None
    q_b = float(push["q_next"][touching[-1]]) if len(touching) else None
    drop = float(env.distance(q_a) - env.distance(q_b)) if len(touching) else 0.0
    rec = {
        "mass_kg": mass,
        "reached": push["reached"],
        "contact_from_rad": q_a,
        "contact_to_rad": q_b,
        "box_path_m": push["box_path"],
        "friction_work_j": friction_work,
        **charges(push, float(base_tank.braking_coefficient)),
        "per_k": {},
    }
    for k in ks:
        tank = dataclasses.replace(base_tank, feeding_coefficient=k)
        rec["per_k"][str(k)] = {"contact_feed_j": k * drop, **tank_along(env, push, tank)}
    return rec


def measured(push_energy_file: str) -> dict:
    """Per K and mass, the trained actors' measured pushes on their preferred side (means over
    the runs that pushed there): energy out and in, and the lowest level."""
    data = json.load(open(push_energy_file))
    out: dict = {}
    for run in data["runs"]:
        for i, mass in enumerate(data["masses_kg"]):
            if run["push"][i] <= 0:
                continue
            cell = out.setdefault(str(run["k"]), {}).setdefault(str(mass), [])
            # Files written before push_energy counted contacts have no braking figures.
            braking = [run.get(f, [np.nan] * (i + 1))[i] for f in MEASURED_BRAKING]
            cell.append(
                [run["energy_out"][i], run["energy_in"][i], run["lowest_level"][i], *braking]
            )
    names = ("energy_out_j", "energy_in_j", "lowest_level_j", *MEASURED_BRAKING)
    rec = {
        k: {
            m: dict(zip(names, np.mean(v, 0).round(3).tolist(), strict=True), runs=len(v))
            for m, v in masses.items()
        }
        for k, masses in out.items()
    }
    for masses in rec.values():
        for c in masses.values():
            if not all(np.isfinite(c[f]) for f in MEASURED_BRAKING):
                for f in MEASURED_BRAKING:
                    del c[f]
            else:  # the share of the push's charge that braking steps at contact took
                c["braking_contact_share"] = round(
                    c["braking_contact_j"] / c["energy_out_j"] if c["energy_out_j"] > 0 else 0.0,
                    3,
                )
    return rec


# benchmarks.push_energy's counts of the steps touching a box (means over episodes).
MEASURED_BRAKING = ("contact_steps", "braking_contact_steps", "braking_contact_j")


def budget(masses, ks, push_energy_file: str = "") -> dict:
    env = Arm1D()
    tank = envs.spec("arm1d_push").tank
    tau_max = float(env.mj_model.actuator_gainprm[0, 0]) * float(
        env.mj_model.actuator_ctrlrange[0, 1]
    )
    travel_feed = float(env.distance(0.0) - env.distance(env.config.target_angle))
    rec = {
        "model": {
            "arm_mass_kg": float(env.mj_model.body_mass[env.mj_model.body("arm").id]),
            "tau_max_nm": tau_max,
            "frictionloss_nm": float(env.mj_model.dof_frictionloss[0]),
            "e0_j": float(tank.e0),
            "e_max_j": float(tank.e_max),
            "friction": float(env.mj_model.geom_friction[env.box_geoms[0], 0]),
            "cone": "elliptic"
            if env.mj_model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
            else "pyramidal",
        },
        "motor_limit_kg": push_limit(env),
        "braking_charge_j": float(tank.braking_coefficient) * tau_max**2,
        "travel_feed_j": {str(k): k * travel_feed for k in ks},
        "pushes": [push_record(env, float(m), ks, tank) for m in masses],
    }
    if push_energy_file:
        rec["measured"] = measured(push_energy_file)
    return rec


def summary_lines(rec: dict) -> list[str]:
    """The figures a report states, one sentence each."""
    mdl, ks = rec["model"], list(rec["travel_feed_j"])
    lines = [
        f"At constant full torque ({mdl['tau_max_nm']:.0f} N m, {mdl['frictionloss_nm']} N m "
        f"lost to the joint's friction, {mdl['cone']} cone) the arm pushes a box of at most "
        f"{rec['motor_limit_kg']:.2f} kg out of its way.",
        f"One braking-branch step at full torque is charged {rec['braking_charge_j']:.0f} J, "
        f"more than Emax = {mdl['e_max_j']:.0f} J: a stall or a recoil empties the tank.",
        "Over the arm's whole travel the potential feeds "
        + ", ".join(f"{v:.1f} J at K = {k}" for k, v in rec["travel_feed_j"].items())
        + f" (the tank starts at {mdl['e0_j']:.0f} J).",
    ]
    near = [p for p in rec["pushes"] if p["contact_from_rad"] is not None and p["reached"]]
    if near:
        feeds = {k: [p["per_k"][k]["contact_feed_j"] for p in near] for k in ks}
        lo, hi = ks[0], ks[-1]
        gap = max(b - a for a, b in zip(feeds[lo], feeds[hi], strict=True))
        lines.append(
            f"While the arm touches the box, K = {hi} feeds at most {gap:.2f} J more than "
            f"K = {lo} (full-torque pushes of {near[0]['mass_kg']}-{near[-1]['mass_kg']} kg)."
        )
        lines.append(
            "The work a push cannot avoid (joint friction over the travel, the box's sliding "
            "friction): "
            + ", ".join(f"{p['friction_work_j']:.1f} J at {p['mass_kg']} kg" for p in near)
            + "; a full-torque push is charged "
            + ", ".join(f"{p['clear_energy_j']:.1f} J" for p in near)
            + " up to its last step touching the box."
        )
        lines.append(
            "Of a full-torque push's steps touching the box, "
            + ", ".join(
                f"{p['braking_steps_in_contact']} of {p['contact_steps']} at {p['mass_kg']} kg"
                for p in near
            )
            + " are charged in the braking branch; the tank empties on the way at "
            + "; ".join(
                f"K = {k}: "
                + (
                    ", ".join(
                        f"{p['mass_kg']}"
                        for p in near
                        if p["per_k"][k]["depleted_at_step"] is not None
                    )
                    or "none"
                )
                + " kg"
                for k in ks
            )
            + "."
        )
    lines += _measured_lines(rec)
    return lines


# Table 5.2 of the thesis: the soft mass limit (kg) per K.
THESIS_LIMITS = {"1.5": 2.5, "2.0": 2.6, "2.5": 3.0}


def _measured_lines(rec: dict) -> list[str]:
    """The trained actors' pushes, and what the thesis's limits would need of them."""
    lines = []
    for k, cells in rec.get("measured", {}).items():
        lines.append(
            f"The trained actors' pushes at K = {k}: "
            + ", ".join(
                f"{c['energy_out_j']:.1f} J out, lowest level {c['lowest_level_j']:.1f} J at "
                f"{m} kg ({c['runs']} run{'s' * (c['runs'] != 1)})"
                for m, c in cells.items()
            )
            + "."
        )
        if all("braking_contact_share" in c for c in cells.values()):
            lines.append(
                f"Of those pushes' charge at K = {k}, the braking-branch steps touching the box "
                "took "
                + ", ".join(
                    f"{c['braking_contact_share']:.0%} ({c['braking_contact_steps']:.1f} of "
                    f"{c['contact_steps']:.1f} steps in contact) at {m} kg"
                    for m, c in cells.items()
                )
                + "."
            )
    heavy = {
        k: min(c["lowest_level_j"] for m, c in cells.items() if float(m) >= 2.0)
        for k, cells in rec.get("measured", {}).items()
        if any(float(m) >= 2.0 for m in cells)
    }
    if heavy:
        lines.append(
            "For the thesis's limits ("
            + ", ".join(f"{v} kg at K = {k}" for k, v in THESIS_LIMITS.items())
            + ") the tank would have to run dry in the actors' pushes, but their pushes of boxes "
            "of 2 kg and more end with at least "
            + ", ".join(f"{v:.1f} J (K = {k})" for k, v in heavy.items())
            + " in it: each would have to cost that much more, or the tank start that much "
            "lower than E0."
        )
    return lines


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--masses", default=",".join(f"{m:g}" for m in MASSES))
    p.add_argument("--ks", default="1.5,2.0,2.5")
    p.add_argument("--push_energy", default="", help="a benchmarks.push_energy file")
    args = p.parse_args(argv)
    try:
        masses = [float(x) for x in args.masses.split(",")]
        ks = [float(x) for x in args.ks.split(",")]
    except ValueError:
        p.error("--masses and --ks take numbers separated by commas")
    if any(not (m > 0 and math.isfinite(m)) for m in masses) or any(not k > 0 for k in ks):
        p.error("--masses and --ks must be positive")
    if args.push_energy and not os.path.exists(args.push_energy):
        p.error(f"--push_energy {args.push_energy}: no such file")
    rec = {"device": device_info(), **budget(masses, ks, args.push_energy)}
    rec["summary"] = summary_lines(rec)
    print("\n".join(rec["summary"]))
    write_json(args.out, rec)


if __name__ == "__main__":
    main()

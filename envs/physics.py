"""Physics options: MuJoCo's integrator and constraint-solver settings, applied over a
task's MJCF ``<option>`` before the model goes to MJX.

A task's ``physics`` setting is a preset name from the task's table (``"default"``,
``"fast"``, ``"exact"``, ...) or options written out, ``"iterations=4,ls_iterations=8"``.
Written-out options start from the MJCF's own (``<option>`` in ``envs/assets``). The
options are those of ``mjOption`` that change how the same model is simulated:

- ``integrator``: ``euler``, ``rk4`` or ``implicitfast``;
- ``iterations``, ``ls_iterations``: the constraint solver's outer and line-search
  iterations (MJX runs its line search as a fixed-length scan, so under ``vmap`` every
  step pays ``iterations x ls_iterations`` of them; the outer loop stops early only when
  every env of the batch has converged);
- ``tolerance``, ``ls_tolerance``: the solver's stopping tolerances;
- ``solver``: ``newton`` or ``cg``;
- ``jacobian``: ``dense``, ``sparse`` or ``auto``;
- ``disable``: MuJoCo disable flags joined by ``+`` (``warmstart+eulerdamp``).

``EXACT`` is MuJoCo's default solver settings (100 iterations of 50 line-search steps,
tolerance 1e-8): the reference every task's parity budget is measured against, in MuJoCo C
and float64 (``benchmarks/physics.py``).
"""

from __future__ import annotations

import mujoco

EXACT = "iterations=100,ls_iterations=50,tolerance=1e-8,ls_tolerance=0.01"

_ENUMS = {
    "integrator": ("mjtIntegrator", "mjINT_", {"euler", "rk4", "implicitfast", "implicit"}),
    "solver": ("mjtSolver", "mjSOL_", {"newton", "cg", "pgs"}),
    "jacobian": ("mjtJacobian", "mjJAC_", {"dense", "sparse", "auto"}),
}
_INTS = ("iterations", "ls_iterations")
_FLOATS = ("tolerance", "ls_tolerance")
KEYS = (*_ENUMS, *_INTS, *_FLOATS, "disable")


def parse(options: str) -> dict[str, object]:
    """``"k=v,k=v"`` to ``{k: v}``, values checked and converted; a ``ValueError`` naming the
    bad part otherwise. ``""`` is ``{}`` (the MJCF's own options)."""
    out: dict[str, object] = {}
    for part in filter(None, (p.strip() for p in options.split(","))):
        key, sep, value = part.partition("=")
        key, value = key.strip(), value.strip()
        if not sep or key not in KEYS:
            raise ValueError(f"physics option {part!r}: expected KEY=VALUE with KEY in {KEYS}")
        if key in _ENUMS:
            allowed = _ENUMS[key][2]
            if value.lower() not in allowed:
                raise ValueError(f"physics option {key}={value!r}: one of {sorted(allowed)}")
            out[key] = value.lower()
        elif key in _INTS:
            try:
                out[key] = int(value)
            except ValueError:
                raise ValueError(f"physics option {key}={value!r}: an integer") from None
            if out[key] < 1:
                raise ValueError(f"physics option {key}={value!r}: must be >= 1")
        elif key in _FLOATS:
            try:
                out[key] = float(value)
            except ValueError:
                raise ValueError(f"physics option {key}={value!r}: a number") from None
            if not out[key] >= 0:
                raise ValueError(f"physics option {key}={value!r}: must be >= 0")
        else:
            flags = [f for f in value.lower().split("+") if f]
            known = {
                n.removeprefix("mjDSBL_").lower()
                for n in mujoco.mjtDisableBit.__members__
                if n not in ("mjNDISABLE", "mjDSBL_ALL")
            }
            bad = [f for f in flags if f not in known]
            if bad:
                raise ValueError(f"physics option disable: unknown flag(s) {bad}; {sorted(known)}")
            out[key] = tuple(flags)
    return out


def resolve(physics: str, presets: dict[str, str]) -> dict[str, object]:
    """A task's ``physics`` setting (a preset name or written-out options) as options."""
    if physics in presets:
        return parse(presets[physics])
    if "=" not in physics and physics.strip():
        raise ValueError(
            f"physics {physics!r}: a preset ({', '.join(presets)}) or options KEY=VALUE,... "
            f"with KEY in {KEYS}"
        )
    return parse(physics)


def apply(model: mujoco.MjModel, options: dict[str, object]) -> mujoco.MjModel:
    """Set ``options`` on ``model.opt`` in place and return the model."""
    opt = model.opt
    for key, value in options.items():
        if key in _ENUMS:
            enum, prefix, _ = _ENUMS[key]
            setattr(opt, key, int(getattr(mujoco, enum).__members__[prefix + value.upper()]))
        elif key == "disable":
            bits = 0
            for flag in value:
                bits |= int(mujoco.mjtDisableBit.__members__["mjDSBL_" + flag.upper()])
            opt.disableflags = bits
        else:
            setattr(opt, key, value)
    return model


def describe(model: mujoco.MjModel) -> dict[str, object]:
    """The options of ``model`` that :func:`apply` sets, as a record."""
    opt = model.opt
    names = {}
    for key, (enum, prefix, _) in _ENUMS.items():
        value = int(getattr(opt, key))
        names[key] = next(
            n.removeprefix(prefix).lower()
            for n, v in getattr(mujoco, enum).__members__.items()
            if int(v) == value
        )
    disabled = [
        n.removeprefix("mjDSBL_").lower()
        for n, v in mujoco.mjtDisableBit.__members__.items()
        if int(opt.disableflags) & int(v) and n not in ("mjNDISABLE", "mjDSBL_ALL")
    ]
    return {
        **names,
        "iterations": int(opt.iterations),
        "ls_iterations": int(opt.ls_iterations),
        "tolerance": float(opt.tolerance),
        "ls_tolerance": float(opt.ls_tolerance),
        "disable": "+".join(disabled),
        "timestep": float(opt.timestep),
    }

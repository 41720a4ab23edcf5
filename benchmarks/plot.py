"""Log-log plot of env-steps/s against num_envs for each variant of one result file."""

from __future__ import annotations

import json
import sys

LABELS = {
    "engine": "bare mjx.step (engine limit)",
    "task": "task env, no tank",
    "neb": "NEB env",
    "neb_augmented": "NEB env, tank in obs + reward",
    "neb_training": "NEB env + time limit + auto-reset",
}


def throughput_plot(result: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    rows = result["throughput"]
    for v, label in LABELS.items():
        pts = [
            (r["num_envs"], r[v]["env_steps_per_second"])
            for r in rows
            if "env_steps_per_second" in r.get(v, {})
        ]
        if pts:
            x, y = zip(*pts, strict=True)
            ax.plot(x, y, marker="o", label=label)
    peers = (
        ("mujoco_c", ":", "MuJoCo C, same model, 1 thread"),
        ("gymnasium", "--", "gymnasium Reacher-v5, 1 env"),
    )
    for name, style, label in peers:
        peer = result.get("peers", {}).get(name, {})
        if "env_steps_per_second" in peer:
            ax.axhline(peer["env_steps_per_second"], ls=style, c="gray", label=label)
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xlabel("parallel envs")
    ax.set_ylabel("env steps / s")
    ax.set_title(f"{result['env']} on {result['device']}", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    throughput_plot(json.load(open(sys.argv[1])), sys.argv[2])

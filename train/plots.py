"""PNG plots of a run: return per episode (Fig. 4.6), tank level vs Emax and energy used
(Fig. 4.7), and an inference rollout's tank level over time (Fig. 4.8)."""

from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from train.result import read_rows  # noqa: E402


def training_plots(run_dir: str, emax: float) -> None:
    rows = read_rows(run_dir)
    step = np.array([r["step"] for r in rows])
    ret = np.array([np.mean(r["return"]) for r in rows])
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(step, ret)
    ax.set_xlabel("env steps")
    ax.set_ylabel("mean episode return")
    ax.set_title("Training return (Fig. 4.6)")
    fig.tight_layout()
    fig.savefig(os.path.join(run_dir, "return.png"), dpi=120)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(
        step,
        [np.mean(r["episode_max_energy"]) for r in rows],
        label="max tank level per episode (mean)",
    )
    ax.plot(step, [np.max(r["max_energy"]) for r in rows], label="max tank level, any step")
    ax.plot(
        step, [np.mean(r["episode_energy_out"]) for r in rows], label="energy used per episode (J)"
    )
    if np.isfinite(emax):
        ax.axhline(emax, color="k", ls="--", label="Emax")
    ax.set_xlabel("env steps")
    ax.set_ylabel("J")
    ax.set_title("Tank level vs energy used (Fig. 4.7)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(os.path.join(run_dir, "tank.png"), dpi=120)
    plt.close(fig)


def rollout_plot(
    trainer,
    actor_params,
    path: str,
    seed: int = 0,
    length: int | None = None,
    sweep: float | None = None,
) -> None:
    """One inference episode: tank level, energy used so far and target distance vs time."""
    from train.episode import inference_episode

    records, env = inference_episode(trainer, actor_params, seed, length, sweep)
    level, used, dist = records["energy"], records["total_energy_out"], records["distance"]
    length = len(level)
    t = np.arange(1, length + 1) * env.dt
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(t, level, label="tank level E (J)")
    ax.plot(t, used, label="energy used so far (J)")
    ax.axhline(float(trainer.tank_for(sweep).e_max), color="k", ls="--", label="Emax")
    ax2 = ax.twinx()
    ax2.plot(t, dist, color="tab:green", alpha=0.6, label="distance (m)")
    ax2.set_ylabel("distance to target (m)")
    ax.set_xlabel("time (s)")
    ax.legend(fontsize=7, loc="upper left")
    ax.set_title("Inference rollout (Fig. 4.8)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)

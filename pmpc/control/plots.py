"""Figures of the closed-loop replication (thesis figures 5-1..5-4 in one PNG)."""

from __future__ import annotations

import numpy as np

__all__ = ["plot_replicate"]


def plot_replicate(trace, qp, summary: dict, path: str) -> None:
    """Speeds, gaps against d_safe, accelerations and iterations per step."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.arange(len(trace.iterations)) * trace.dt
    fig, ax = plt.subplots(4, 1, figsize=(9, 11), sharex=True)
    for i in range(trace.speeds.shape[1]):
        ax[0].plot(t, trace.speeds[:, i], label="leader" if i == 0 else f"follower {i}")
    ax[0].axhline(qp.params.v_platoon, color="k", ls=":", lw=1, label="v_platoon")
    ax[0].set_ylabel("speed [m/s]")
    ax[0].legend(fontsize=8, ncol=3)
    gaps = trace.gaps
    for i in range(gaps.shape[1]):
        ax[1].plot(t, gaps[:, i], label=f"gap {i + 1}-{i + 2}")
    ax[1].axhline(qp.params.d_safe, color="k", ls=":", lw=1, label="d_safe")
    ax[1].set_ylabel("gap [m]")
    ax[1].legend(fontsize=8, ncol=3)
    for i in range(trace.accels.shape[1]):
        ax[2].plot(t, trace.accels[:, i])
    ax[2].set_ylabel("acceleration [m/s²]")
    ax[3].step(t, trace.iterations, where="post")
    ax[3].set_ylabel("iterations / step")
    ax[3].set_xlabel("time [s]")
    ax[0].set_title(
        f"{summary['vehicles']} vehicles, {summary['solver']}: {summary['iterations_total']} iterations "
        f"(max {summary['iterations_max']}), min gap {summary['min_gap_m']:.4f}"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

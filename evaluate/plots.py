"""Figures of episodes in the style of the paper's Fig. 4-5."""

from __future__ import annotations

from merge_env.config import MergeRampConfig
from merge_env.metrics import conflict_distance
from train.rollouts import EpisodeRecord


def episode_figure(record: EpisodeRecord, config: MergeRampConfig, title: str = ""):
    """Positions, speeds and conflict distance against time, CAV and HDV together (a matplotlib
    ``Figure``)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # matplotlib: only when drawing
    from matplotlib.figure import Figure

    t = record.times
    z1, v1, z2, v2 = record.states[:, 0], record.states[:, 1], record.states[:, 3], record.states[:, 4]
    fig = Figure(figsize=(7.0, 7.5), constrained_layout=True)
    FigureCanvasAgg(fig)
    ax_z, ax_v, ax_d = fig.subplots(3, 1, sharex=True)
    ax_z.plot(t, z1, label="CAV (main road)", color="tab:blue")
    ax_z.plot(t, z2, label="HDV (ramp)", color="tab:orange")
    ax_z.axhline(config.conflict_point, color="red", ls=":", lw=1, label="conflict point")
    ax_z.set_ylabel("position z (m)")
    ax_z.legend(loc="upper left", fontsize=8)
    ax_v.plot(t, v1, color="tab:blue")
    ax_v.plot(t, v2, color="tab:orange")
    ax_v.set_ylabel("speed v (m/s)")
    ax_d.plot(t, conflict_distance(z1, z2, config.conflict_point), color="k")
    ax_d.axhline(config.r_safe, color="tab:orange", ls="--", lw=1, label=f"r_safe = {config.r_safe:g} m")
    ax_d.axhline(config.r_collision, color="red", ls="--", lw=1, label=f"r_collision = {config.r_collision:g} m")
    ax_d.set_ylabel("conflict distance d (m)")
    ax_d.set_xlabel("time (s)")
    ax_d.set_ylim(bottom=0.0)
    ax_d.legend(loc="upper right", fontsize=8)
    for ax in (ax_z, ax_v, ax_d):
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title, fontsize=10)
    return fig

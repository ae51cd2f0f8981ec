"""Figures of a flight from its .tlog: 3-D path, tracking errors, attitude, PWM per motor."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .record import Track, read_tlog

__all__ = ["plot_track", "plot_log"]


def plot_track(track: Track, out: str | Path, title: str = "") -> Path:
    """Draw the four panels of a flight into `out` (PNG); return the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(12, 8))
    ax3 = fig.add_subplot(2, 2, 1, projection="3d")
    # Plot east, north, up so the picture reads like a map with altitude.
    p = track.pos_ned
    if len(p):
        ax3.plot(p[:, 1], p[:, 0], -p[:, 2], label="vehicle")
    if len(track.target_ned):
        q = track.target_ned
        ax3.plot(q[:, 1], q[:, 0], -q[:, 2], "--", label="target")
    ax3.set_xlabel("east (m)")
    ax3.set_ylabel("north (m)")
    ax3.set_zlabel("up (m)")
    ax3.legend()

    ax = fig.add_subplot(2, 2, 2)
    if len(p) and len(track.target_ned):
        for i, name in enumerate(("north", "east", "down")):
            tgt = np.interp(track.t_pos, track.t_target, track.target_ned[:, i])
            ax.plot(track.t_pos, p[:, i] - tgt, label=name)
    ax.set_xlabel("simulated time (s)")
    ax.set_ylabel("position - target (m)")
    ax.legend()

    ax = fig.add_subplot(2, 2, 3)
    for i, name in enumerate(("roll", "pitch", "yaw")):
        ax.plot(track.t_att, np.degrees(track.att[:, i]), label=name)
    ax.set_xlabel("simulated time (s)")
    ax.set_ylabel("attitude (deg)")
    ax.legend()

    ax = fig.add_subplot(2, 2, 4)
    for i in range(4):
        ax.plot(track.t_pwm, track.pwm[:, i], label=f"motor {i + 1}")
    ax.set_xlabel("simulated time (s)")
    ax.set_ylabel("PWM (us)")
    ax.legend()
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_log(path: str | Path, out: str | Path | None = None) -> Path:
    """Figures from a .tlog; `out` defaults to the log's name with .png."""
    path = Path(path)
    return plot_track(read_tlog(path), out or path.with_suffix(".png"), title=path.name)

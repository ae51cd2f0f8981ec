"""Figures like the paper's Fig. 3-5: 3-D path, position and attitude tracking, control inputs."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from .scenarios import ScenarioResult  # noqa: E402

__all__ = ["plot_result"]

_UNITS = {"u_mu": "N", "u_phi": "N m", "u_theta": "N m", "u_psi": "N m"}


def plot_result(result: ScenarioResult, path: str, title: str | None = None) -> None:
    """Write a 3 x 4 figure of one run to `path` (PNG): path, x/y/z, phi/theta/psi, inputs."""
    t = result.t
    cfg = result.config
    fig = plt.figure(figsize=(16, 10), constrained_layout=True)
    gs = fig.add_gridspec(3, 4)
    ax3 = fig.add_subplot(gs[0, 0], projection="3d")
    ax3.plot(result.column("x_d"), result.column("y_d"), result.column("z_d"), "k--", lw=1,
             label="reference")
    ax3.plot(result.column("x"), result.column("y"), result.column("z"), "C0", lw=1.2,
             label="vehicle")
    ax3.set_xlabel("x (m)")
    ax3.set_ylabel("y (m)")
    ax3.set_zlabel("z (m)")
    ax3.legend(loc="upper left", fontsize=8)
    panels = [(gs[0, 1], "x", "m"), (gs[0, 2], "y", "m"), (gs[0, 3], "z", "m"),
              (gs[1, 0], "phi", "rad"), (gs[1, 1], "theta", "rad"), (gs[1, 2], "psi", "rad")]
    for spec, name, unit in panels:
        ax = fig.add_subplot(spec)
        ax.plot(t, result.column(name + "_d"), "k--", lw=1, label=f"{name}_d")
        ax.plot(t, result.column(name), "C0", lw=1, label=name)
        ax.set_xlabel("t (s)")
        ax.set_ylabel(f"{name} ({unit})")
        ax.legend(fontsize=8)
    ax = fig.add_subplot(gs[1, 3])
    for i, name in enumerate(("s_x", "s_y", "s_z", "s_phi", "s_theta", "s_psi")):
        ax.plot(t, result.column(name), f"C{i}", lw=0.8, label=name)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("sliding variables s")
    ax.legend(fontsize=7, ncol=2)
    for j, name in enumerate(("u_mu", "u_phi", "u_theta", "u_psi")):
        ax = fig.add_subplot(gs[2, j])
        ax.plot(t, result.column(name), "C3", lw=0.6, label="commanded")
        ax.plot(t, result.column("U" + name[1:]), "C0", lw=0.6, label="applied (mixer)")
        ax.set_xlabel("t (s)")
        ax.set_ylabel(f"{name} ({_UNITS[name]})")
        ax.legend(fontsize=8)
    fig.suptitle(title or (f"{result.scenario}: {cfg.controller}"
                           f"{' (' + cfg.surface + ' surface)' if cfg.controller == 'fosmc' else ''}"
                           f", alpha = {cfg.alpha}, dt = {cfg.dt} s, {result.status.name}"))
    fig.savefig(path, dpi=110)
    plt.close(fig)

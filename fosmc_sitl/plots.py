"""Figures like the paper's Fig. 3-5: 3-D path, position and attitude tracking, control inputs."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from .scenarios import ScenarioResult  # noqa: E402

__all__ = ["plot_result"]

_UNITS = {"u_mu": "N", "u_phi": "N m", "u_theta": "N m", "u_psi": "N m"}


def plot_result(result, path: str, title: str | None = None) -> None:
    """Write a 3 x 4 figure to `path` (PNG): path, x/y/z, phi/theta/psi, sliding variables,
    inputs. `result`: one run (a ScenarioResult), or several of one scenario (fosmc-sim
    --compare, demo) drawn over each other, one colour each, named by controller."""
    fig, title = _figure(result, title)
    fig.savefig(path, dpi=110, metadata={"Title": title})   # what a test can read back
    plt.close(fig)


def _figure(result, title: str | None = None):
    runs = [result] if isinstance(result, ScenarioResult) else list(result)
    first = runs[0]
    many = len(runs) > 1
    colour = {id(r): f"C{k}" for k, r in enumerate(runs)}

    def label(r, what):
        return f"{r.config.controller}" if many else what
    fig = plt.figure(figsize=(16, 10), constrained_layout=True)
    gs = fig.add_gridspec(3, 4)
    ax3 = fig.add_subplot(gs[0, 0], projection="3d")
    ax3.plot(first.column("x_d"), first.column("y_d"), first.column("z_d"), "k--", lw=1,
             label="reference")
    for r in runs:
        ax3.plot(r.column("x"), r.column("y"), r.column("z"), colour[id(r)], lw=1.2,
                 label=label(r, "vehicle"))
    ax3.set_xlabel("x (m)")
    ax3.set_ylabel("y (m)")
    ax3.set_zlabel("z (m)")
    ax3.legend(loc="upper left", fontsize=8)
    panels = [(gs[0, 1], "x", "m"), (gs[0, 2], "y", "m"), (gs[0, 3], "z", "m"),
              (gs[1, 0], "phi", "rad"), (gs[1, 1], "theta", "rad"), (gs[1, 2], "psi", "rad")]
    for spec, name, unit in panels:
        ax = fig.add_subplot(spec)
        ax.plot(first.t, first.column(name + "_d"), "k--", lw=1, label=f"{name}_d")
        for r in runs:
            ax.plot(r.t, r.column(name), colour[id(r)], lw=1, label=label(r, name))
        ax.set_xlabel("t (s)")
        ax.set_ylabel(f"{name} ({unit})")
        ax.legend(fontsize=8)
    ax = fig.add_subplot(gs[1, 3])
    for k, r in enumerate(runs):   # one colour per variable, one line style per run
        for i, name in enumerate(("s_x", "s_y", "s_z", "s_phi", "s_theta", "s_psi")):
            ax.plot(r.t, r.column(name), f"C{i}", lw=0.8, ls=("-", "--", ":", "-.")[k % 4],
                    label=f"{r.config.controller} {name}" if many else name)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("sliding variables s")
    ax.legend(fontsize=6 if many else 7, ncol=2)
    for j, name in enumerate(("u_mu", "u_phi", "u_theta", "u_psi")):
        ax = fig.add_subplot(gs[2, j])
        if many:   # what the vehicle got, one run a colour
            for r in runs:
                ax.plot(r.t, r.column("U" + name[1:]), colour[id(r)], lw=0.6,
                        label=f"{r.config.controller} applied (mixer)")
        else:
            ax.plot(first.t, first.column(name), "C3", lw=0.6, label="commanded")
            ax.plot(first.t, first.column("U" + name[1:]), "C0", lw=0.6,
                    label="applied (mixer)")
        ax.set_xlabel("t (s)")
        ax.set_ylabel(f"{name} ({_UNITS[name]})")
        ax.legend(fontsize=8)
    title = title or (f"{first.scenario}: " + " vs ".join(
        f"{r.config.controller}"
        f"{' (' + r.config.surface + ' surface)' if r.config.controller == 'fosmc' else ''}"
        f"{' ' + r.status.name if many else ''}" for r in runs)
        + f", alpha = {first.config.alpha}, dt = {first.config.dt} s"
        + ("" if many else f", {first.status.name}"))
    fig.suptitle(title)
    return fig, title

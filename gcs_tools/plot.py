"""Figures of a flight from its .tlog (3-D path, tracking errors, attitude, PWM per motor) or
from the vehicle's onboard .npz log (the paper's panels at the control rate, and a second figure
of rotor forces and PWM per motor)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from vehicle.logs import RAW_SUFFIXES, check_file, read_raw_header

from .record import Track, read_tlog

__all__ = ["plot_track", "plot_onboard", "plot_log", "check_file"]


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


def plot_onboard(path: str | Path, out: str | Path) -> list[Path]:
    """Figures of an onboard log (.npz, or the raw STEM.onboard.json/.f64 a killed vehicle
    leaves): the science's panels (path, x/y/z, attitude, sliding
    variables, inputs) and, beside it, rotor forces and PWM per motor (<out>-motors.png)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from fosmc_sitl.plots import plot_result
    from fosmc_sitl.scenarios import ScenarioResult
    from fosmc_sitl.sim import REC_COLUMNS, ExitStatus, LoopConfig

    from vehicle.logs import load_onboard

    d, meta = load_onboard(path)
    missing = [c for c in REC_COLUMNS if c not in d]
    if missing:
        raise ValueError(f"{path}: not an onboard log of this version (no {', '.join(missing)})")
    if len(d["time_boot"]) < 2:
        raise ValueError(f"{path}: holds {len(d['time_boot'])} rows, nothing to plot")
    log = np.column_stack([d[c] for c in REC_COLUMNS])
    log[:, REC_COLUMNS.index("t")] = d["time_boot"]
    cfg = LoopConfig(alpha=meta.get("alpha", 0.6), controller=meta.get("controller", "fosmc"))
    out = Path(out)
    plot_result(ScenarioResult("onboard", cfg, ExitStatus.OK, log), str(out),
                title=f"{Path(path).name} (references as the vehicle computed them)")
    fig, axes = plt.subplots(2, 1, figsize=(12, 7), sharex=True)
    for i in range(4):
        axes[0].plot(d["time_boot"], d[f"f_{i + 1}"], lw=0.8, label=f"motor {i + 1}")
        axes[1].plot(d["time_boot"], d[f"pwm_{i + 1}"], lw=0.8, label=f"motor {i + 1}")
    axes[0].set_ylabel("rotor force (N)")
    axes[1].set_ylabel("PWM (us)")
    axes[1].set_xlabel("simulated time since boot (s)")
    for ax in axes:
        ax.legend(fontsize=8)
    fig.tight_layout()
    motors = out.with_name(f"{out.stem}-motors{out.suffix}")
    fig.savefig(motors, dpi=110)
    plt.close(fig)
    return [out, motors]


def plot_log(path: str | Path, out: str | Path | None = None) -> list[Path]:
    """Figures from a .tlog or an onboard .npz; `out` defaults to the log's name with .png."""
    path = Path(path)
    if path.name.endswith(RAW_SUFFIXES):
        read_raw_header(path)      # before matplotlib and the science are imported
        out = Path(out) if out else path.with_name(path.name.split(".onboard.")[0] + ".png")
        return plot_onboard(path, out)
    check_file(path)
    out = Path(out) if out else path.with_suffix(".png")
    if path.suffix == ".npz":
        return plot_onboard(path, out)
    track = read_tlog(path)         # any file reads as a tlog: one without messages
    if len(track.t_pos) == 0 and len(track.t_att) == 0:
        if path.suffix != ".tlog":
            raise ValueError(f"{path}: not a .tlog or an onboard log "
                             "(.npz, .onboard.json/.f64)")
        raise ValueError(f"{path}: no LOCAL_POSITION_NED or ATTITUDE in it, nothing to plot")
    return [plot_track(track, out, title=path.name)]

"""The paper's spiral flown through MAVLink: the README's main job and `fosmc-gcs compare`.

    fly_spirals(("fosmc", "twisting")) -> [SpiralFlight, SpiralFlight]

starts a vehicle process (`python -m vehicle`, --log-dir in a work folder), connects on its API
link as MAVSDK would, arms, takes off to 1.5 m, moves to the spiral's start and streams the
spiral x = sin(0.15 t), y = 2 cos(0.2 t), z = 1.5 + 0.1 t (paper frame: x east, y north, z up)
as OFFBOARD position setpoints with velocity and acceleration feed-forward, at 50 Hz of wall
time, each computed for the
vehicle's simulated time. Then it lands, stops the vehicle and reads the onboard log (every
control period). Several controllers fly one after another on the same vehicle, switched by
its FOS_CTRL parameter between flights. Metrics are those of the science package: positions against the analytic
spiral, attitude against the references the vehicle computed, inputs as applied.
"""
from __future__ import annotations

import math
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fosmc_sitl.references import spiral_trajectory
from fosmc_sitl.scenarios import ScenarioResult
from fosmc_sitl.sim import REC_COLUMNS, ExitStatus, LoopConfig

from vehicle.ports import instance_ports

from .children import spawn
from .link import GroundError, GroundLink, VehicleExited, api_address, free_instance

__all__ = ["SpiralFlight", "fly_spirals", "free_instance", "stop_process"]

CONTROLLER_PARAM = {"fosmc": 0, "twisting": 1}  # FOS_CTRL

def leave_running(instance: int) -> str:
    """How to fly a vehicle of this instance yourself: its ports from vehicle.ports (from
    instance 10 on they are not PX4's 14540+N)."""
    p = instance_ports(instance)
    i = f" -i {instance}" if instance else ""
    return (f"To fly a vehicle yourself, leave one running:  .venv/bin/fosmc-sitl{i}   "
            "(add --speedup 5)\n"
            f"  QGroundControl: just start it (the vehicle sends to UDP {p.gcs_remote}, as PX4 "
            "SITL does)\n"
            f"  MAVSDK:         udpin://0.0.0.0:{p.api_remote}   (.venv/bin/pip install mavsdk)\n"
            f"  MAVProxy:       mavproxy.py --master=udpin:127.0.0.1:{p.api_remote}   "
            "(.venv/bin/pip install MAVProxy)\n"
            f"  fosmc-gcs:      .venv/bin/fosmc-gcs fly tests/data/square.plan"
            + (f" --instance {instance}" if instance else ""))

SPIRAL = spiral_trajectory()
START_ENU = tuple(float(v) for v in SPIRAL.position(0.0))


def _spiral_rates(t: float):
    """First and second time derivatives of the spiral in the paper frame (m/s, m/s^2)."""
    ax = [SPIRAL.x, SPIRAL.y, SPIRAL.z]
    vel = tuple(a.slope + a.amplitude * a.omega * math.cos(a.omega * t + a.phase) for a in ax)
    acc = tuple(-a.amplitude * a.omega**2 * math.sin(a.omega * t + a.phase) for a in ax)
    return vel, acc


@dataclass
class SpiralFlight:
    """One spiral flown through MAVLink: the log as a ScenarioResult (t from the spiral's
    start) and where the files are."""

    result: ScenarioResult
    tlog: Path
    onboard: Path
    wall_seconds: float
    instance: int = 0


def _enu_to_ned(v):
    return (v[1], v[0], -v[2])


def _start_vehicle(instance: int, speedup: float, alpha: float, log_dir: Path, out):
    cmd = [sys.executable, "-m", "vehicle", "--instance", str(instance), "--speedup",
           str(speedup), "--alpha", str(alpha), "--log-dir", str(log_dir)]
    return spawn(cmd, stdout=out, stderr=subprocess.STDOUT)


def _say(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def stop_process(proc, grace: float = 15.0) -> None:
    """SIGTERM `proc` (a subprocess.Popen) and wait `grace` s for it (the vehicle packs its
    logs on SIGTERM), then kill it."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(grace)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def _stream_until(gl: GroundLink, setpoint, done, timeout: float, what: str) -> None:
    """Send setpoint(sim_time) at 50 Hz of wall time until done() holds."""
    last = [0.0]

    def tick():
        now = time.monotonic()
        if now - last[0] >= 0.02:
            last[0] = now
            north, east, down, yaw, vel, acc = setpoint(gl.sim_now())
            gl.send_position_target(north, east, down, yaw, vel, acc)

    gl.streaming(tick)
    try:
        gl.wait(done, timeout, what)
    finally:
        gl.streaming(None)


def _fly(gl: GroundLink, duration: float, timeout: float) -> tuple[float, float]:
    """Take off, fly the spiral for `duration` simulated s, land; return (t0, t1) of the
    spiral in the vehicle's time_boot seconds."""
    gl.wait_health(timeout=timeout)
    gl.arm()
    gl.takeoff()
    gl.wait(lambda: (gl.position_ned() or (0, 0, 0))[2] < -0.95 * START_ENU[2], timeout,
            "takeoff to 1.5 m")
    start = _enu_to_ned(START_ENU)
    hold = (*start, math.pi / 2, None, None)  # yaw_ned pi/2 = psi 0 (facing east, paper's x)
    sent = [0]

    def hold_sp(_t):
        sent[0] += 1
        return hold

    _stream_until(gl, hold_sp, lambda: sent[0] >= 10, 10.0, "the setpoint stream to start")
    gl.set_mode("OFFBOARD")
    arrived: list[float] = []

    def at_start():
        p = gl.position_ned()
        if p is not None and math.dist(p, start) < 0.02 and not arrived:
            arrived.append(gl.sim_time())
        return bool(arrived) and gl.sim_time() - arrived[0] >= 2.0

    _stream_until(gl, hold_sp, at_start, timeout, "arrival at the spiral's start")
    t0 = gl.sim_time() + 0.2  # the first spiral setpoint is for a moment just ahead

    def spiral_sp(t):
        tau = max(t - t0, 0.0)
        n, e, d = _enu_to_ned(SPIRAL.position(tau))
        vel, acc = _spiral_rates(tau)
        return n, e, d, math.pi / 2, _enu_to_ned(vel), _enu_to_ned(acc)

    _stream_until(gl, spiral_sp, lambda: gl.sim_time() >= t0 + duration, timeout,
                  f"{duration} s of spiral")
    t1 = t0 + duration
    gl.land()
    gl.wait_landed_disarmed(timeout=timeout)
    return t0, t1


def _result(onboard: Path, t0: float, t1: float, cfg: LoopConfig) -> ScenarioResult:
    d = np.load(onboard)
    tb = d["time_boot"]
    sel = (tb >= t0) & (tb <= t1)
    if np.count_nonzero(sel) < 2:
        raise GroundError(f"onboard log {onboard} holds no samples of the spiral "
                          f"({t0:.2f}..{t1:.2f} s)")
    log = np.column_stack([d[c][sel] for c in REC_COLUMNS])
    tau = tb[sel] - t0
    log[:, REC_COLUMNS.index("t")] = tau
    ref = SPIRAL.position(tau)
    for k, ax in enumerate(("x", "y", "z")):
        log[:, REC_COLUMNS.index(ax + "_d")] = ref[:, k]
    log[:, REC_COLUMNS.index("psi_d")] = 0.0
    return ScenarioResult("spiral-mavlink", cfg, ExitStatus.OK, log)


def fly_spirals(controllers=("fosmc",), alpha: float = 0.6, duration: float = 60.0,
                speedup: float = 10.0, work_dir: str | Path | None = None,
                instance: int | None = None, timeout: float = 240.0) -> list[SpiralFlight]:
    """Start a vehicle, fly the spiral once per controller through MAVLink, stop the vehicle.

    timeout: wall seconds for each phase (a fresh clone compiles the loop on first start).
    """
    for c in controllers:
        if c not in CONTROLLER_PARAM:
            raise GroundError(f"controller {c!r} is not one of {', '.join(CONTROLLER_PARAM)}")
    wall0 = time.monotonic()
    work = Path(work_dir) if work_dir else Path(tempfile.mkdtemp(prefix="fosmc-demo-"))
    work.mkdir(parents=True, exist_ok=True)
    n = free_instance() if instance is None else instance
    log_dir = work / f"logs-i{n}"
    vehicle_out = open(work / f"vehicle-i{n}.txt", "wb")
    gl = GroundLink.connect(api_address(n), progress=_say, boot_timeout=timeout)
    proc = _start_vehicle(n, speedup, alpha, log_dir, vehicle_out)
    gl.watch(proc, vehicle_out.name)
    windows = []
    try:
        gl.wait_heartbeat(timeout=timeout)
        gl.wait_health(timeout=timeout)
        gl.param_set("MIS_TAKEOFF_ALT", START_ENU[2])
        for c in controllers:
            got = gl.param_set("FOS_CTRL", CONTROLLER_PARAM[c])
            if got != CONTROLLER_PARAM[c]:
                raise GroundError(f"the vehicle kept FOS_CTRL = {got} instead of {c}")
            windows.append((c, *_fly(gl, duration, timeout), time.monotonic()))
    except VehicleExited:
        raise
    except GroundError as e:
        raise GroundError(f"{e}; vehicle output in {vehicle_out.name}") from None
    finally:
        gl.close()
        stop_process(proc)
        vehicle_out.close()
    onboard = next(iter(sorted(log_dir.glob("*.npz"))), None)
    tlog = next(iter(sorted(log_dir.glob("*.tlog"))), None)
    if onboard is None or tlog is None:
        raise GroundError(f"the vehicle left no logs in {log_dir}")
    flights, start = [], wall0
    for c, t0, t1, wall_end in windows:
        cfg = LoopConfig(alpha=alpha, controller=c)
        flights.append(SpiralFlight(_result(onboard, t0, t1, cfg), tlog, onboard,
                                    wall_end - start, n))
        start = wall_end
    return flights


def late_from(duration: float) -> float:
    """Where the metrics start: t >= 20 s of fosmc-sim's 60 s spiral (its first third, the
    transient after the start, left out), or the first third of a shorter spiral."""
    return min(20.0, duration / 3.0)


def main_demo(out_png: str = "fosmc-spiral-mavlink.png", **kw) -> int:
    """The README's main job: fly the spiral with FO-SMC, print metrics, write the figure."""
    from fosmc_sitl.cli import metrics_table
    from fosmc_sitl.plots import plot_result

    late = late_from(kw.get("duration", 60.0))
    flight, = fly_spirals(("fosmc",), **kw)
    m = flight.result.metrics(late_from=late)
    print(f"spiral through MAVLink, FO-SMC, alpha {flight.result.config.alpha}: "
          f"{flight.result.t[-1]:.0f} s simulated in {flight.wall_seconds:.1f} s of wall time")
    print(f"metrics over t >= {late:g} s (positions against the analytic spiral):")
    print(metrics_table([("FO-SMC", m)]))
    plot_result(flight.result, out_png, title="Spiral flown through MAVLink (FO-SMC)")
    print(f"figure: {out_png}\nlogs: {flight.tlog} (open with mavlogdump.py or MAVExplorer), "
          f"{flight.onboard}")
    print(leave_running(flight.instance))
    return 0


def main_compare(out_png: str = "fosmc-compare.png", **kw) -> int:
    """Fly the same spiral with FO-SMC and twisting (FOS_CTRL) and print both tables."""
    from fosmc_sitl.cli import metrics_table
    from fosmc_sitl.plots import plot_result

    late = late_from(kw.get("duration", 60.0))
    flights = dict(zip(("fosmc", "twisting"), fly_spirals(("fosmc", "twisting"), **kw)))
    named = [("FO-SMC" if c == "fosmc" else "twisting", f.result.metrics(late_from=late))
             for c, f in flights.items()]
    print(f"spiral through MAVLink, metrics over t >= {late:g} s:")
    print(metrics_table(named))
    stem = Path(out_png)
    for c, f in flights.items():
        path = stem.with_name(f"{stem.stem}-{c}{stem.suffix}")
        plot_result(f.result, str(path), title=f"Spiral through MAVLink ({c})")
        print(f"figure: {path}")
    return 0

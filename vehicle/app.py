"""One simulated vehicle: the modules wired over one connection, and the loop that paces them.

Each tick (a whole number of control periods: about 1 ms of wall time, at most 10 ms of
simulated time, so 1 ms at --speedup 1 and 10 ms from --speedup 10 and at max):

    receive and dispatch everything waiting   (link -> commands, params, offboard, commander)
    commander.update(state) -> Reference       (modes, failsafes, landed detection)
    plant.step(tick)                           (the science, compiled)
    battery.update(t, armed, thrust)           (the simulated battery, at 10 Hz)
    telemetry.update()                         (due streams), flush the links

and the tick is released when the wall clock reaches its simulated time / speedup; while
waiting the links are served, so commands are answered within one wait.
"""
from __future__ import annotations

import logging
import math
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .battery import Battery
from .clock import LAG_BINS, SimClock
from .commander import Commander
from .commands import CommandService
from .frames import LocalTangentPlane
from .link import Connection, LinkConfig, mavlink
from .missions import MissionRunner, MissionService
from .offboard import Offboard
from .params import ParamService
from .state import VehicleState
from .telemetry import Telemetry

__all__ = ["VehicleOptions", "Vehicle", "PX4_HOME"]

log = logging.getLogger("vehicle")

PX4_HOME = (47.397742, 8.545594, 488.0)
SPIN = 2e-4     # s of wall time spent polling instead of sleeping before each release
# s of simulated time between battery updates: 10 Hz, in step with the 10 Hz actuator streams so
# that both use one fetch of the mixer's outputs (every tick would cost ~6% at --speedup max);
# the charge is linear in time, so the period only sets the 0.1 s resolution of arming.
BATTERY_PERIOD = 0.1


@dataclass
class VehicleOptions:
    """Everything the command line can set; defaults are PX4 SITL's where PX4 has one."""

    instance: int = 0
    speedup: float | None = 1.0          # None: as fast as possible
    alpha: float = 0.6
    dt: float = 1e-3                     # s, control period
    tick: float | None = None            # s of simulated time per iteration; None: auto
    controller: str = "fosmc"
    surface: str = "corrected"
    home: tuple[float, float, float] = PX4_HOME
    bind: str = "127.0.0.1"
    gcs_port: int | None = None          # bind port; None: 18570 + instance
    api_port: int | None = None          # bind port; None: 14580 + instance
    gcs_remote: tuple[str, int] | None = ("127.0.0.1", 14550)
    api_remote: tuple[str, int] | None = None   # None here means 127.0.0.1:14540+instance
    api_remote_off: bool = False
    log_dir: Path | None = None
    duration: float | None = None        # s of simulated time, then exit
    params: dict[str, float] = field(default_factory=dict)
    signing_key: Path | None = None      # MAVLink 2 signing key file (vehicle/signing.py)

    @property
    def sysid(self) -> int:
        return 1 + self.instance


class _BootHeartbeat(threading.Thread):
    """Heartbeats (MAV_STATE_BOOT) while the compiled plant loads, so clients see us at once."""

    def __init__(self, conn: Connection):
        super().__init__(name="boot-heartbeat", daemon=True)
        self.conn = conn
        self.done = threading.Event()

    def beat(self) -> None:
        self.conn.send(self.conn.packer.heartbeat_encode(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0, mavlink.MAV_STATE_BOOT))
        self.conn.flush()

    def run(self) -> None:
        while not self.done.wait(1.0):
            self.beat()


class Vehicle:
    """The vehicle process's contents; `run()` flies until stopped."""

    def __init__(self, opts: VehicleOptions):
        self.opts = opts
        self.t_start = time.perf_counter()
        n = opts.instance
        api_remote = None if opts.api_remote_off else (opts.api_remote or ("127.0.0.1", 14540 + n))
        self.conn = Connection([
            LinkConfig("gcs", (opts.bind, opts.gcs_port or 18570 + n), opts.gcs_remote),
            LinkConfig("api", (opts.bind, opts.api_port or 14580 + n), api_remote),
        ], sysid=opts.sysid)
        boot = _BootHeartbeat(self.conn)
        boot.beat()
        self.first_heartbeat_s = time.perf_counter() - self.t_start
        boot.start()
        try:
            self._build()
        except BaseException:
            boot.done.set()
            boot.join()
            self.conn.close()
            raise
        boot.done.set()
        boot.join()
        self.ready_s = time.perf_counter() - self.t_start
        self._stop = threading.Event()

    def _build(self) -> None:
        from .param_defs import build_table     # these two import the science (numba): after
        from .plant import Plant                # the first heartbeat is out
        opts = self.opts
        from .signing import Signing            # first, so that boot heartbeats are signed
        self.signing = Signing(self.conn, opts.signing_key, armed=lambda: self.plant.armed,
                               now=lambda: self.clock.t)
        self.ltp = LocalTangentPlane(*opts.home)
        self.plant = Plant(alpha=opts.alpha, dt=opts.dt, controller=opts.controller,
                           surface=opts.surface)
        self.plant.reset((0.0, 0.0, 0.0), 0.0)
        self.plant.armed = False
        self.tick_steps = tick_steps(opts)
        self.clock = SimClock(opts.dt, opts.speedup)
        self.state: VehicleState = self.plant.state()
        self.commands = CommandService(self.conn)
        self.offboard = Offboard(self.conn, self.clock, self)
        self.table = build_table(self.plant)
        # The mission protocol answers QGC's connect-time downloads (mission, fence, rally) and
        # stores uploads; the runner flies them in AUTO.MISSION for the commander.
        self.missions = MissionService(self.conn)
        self.mission_runner = MissionRunner(self.missions, self.ltp)
        self.commander = Commander(self.commands, self.clock, self.table, self.offboard,
                                   self.ltp, self.state, self.report, self._set_armed,
                                   self.mission_runner)
        self.param_service = ParamService(self.conn, self.table)
        self.battery = Battery(self.table)
        self.telemetry = Telemetry(self.conn, self.commands, self.clock, self)
        self.conn.use_params(self.table, lambda: self.clock.t)   # peers' timeout, budgets
        for name, value in opts.params.items():
            if name not in self.table:
                raise ValueError(f"--param {name}: no such parameter (see PARAM_REQUEST_LIST)")
            self.table.set(name, value)
        self._last_nonfinite = self._last_refused = -math.inf
        self._actuators, self._actuators_at = None, -1
        self.tlog = self.onboard_log = None
        if opts.log_dir is not None:
            self._open_logs(opts)

    def _open_logs(self, opts: VehicleOptions) -> None:
        """--log-dir: <stem>.log (events), <stem>.tlog (every frame, simulated Unix time) and
        <stem>.npz (the onboard loop at the control rate); see vehicle/logs.py."""
        from fosmc_sitl.sim import REC_COLUMNS
        from .logs import OnboardLog, TlogWriter, log_stem
        stem = log_stem(opts.log_dir, opts.instance)
        handler = logging.FileHandler(stem.with_suffix(".log"))
        handler.setFormatter(logging.Formatter("%(asctime)s %(name)s %(levelname)s %(message)s"))
        logging.getLogger().addHandler(handler)
        self.tlog = TlogWriter(stem.with_suffix(".tlog"), lambda: self.clock.unix_usec)
        self.conn.tap = self.tlog.write
        columns = ["time_boot"] + list(REC_COLUMNS) + ["mode", "armed"]
        self.onboard_log = OnboardLog(stem, columns, _units(columns), {
            "alpha": opts.alpha, "dt": opts.dt, "controller": opts.controller,
            "surface": opts.surface, "instance": opts.instance, "sysid": opts.sysid,
            "speedup": "max" if opts.speedup is None else opts.speedup,
            "home": list(opts.home)})
        log.info("logging to %s.{log,tlog,npz}", stem)

    # -- callbacks for the commander --------------------------------------------------------------
    def report(self, severity: int, text: str) -> None:
        """A STATUSTEXT to every link and a log line."""
        log.log(logging.WARNING if severity <= mavlink.MAV_SEVERITY_WARNING else logging.INFO,
                "[t=%.2f] %s", self.clock.t, text)
        self.conn.statustext(severity, text)

    def actuators(self):
        """The mixer's outputs now (fetched from the plant at most once per tick)."""
        if self._actuators_at != self.clock.steps or self._actuators is None:
            self._actuators = self.plant.actuators()
            self._actuators_at = self.clock.steps
        return self._actuators

    def _set_armed(self, on: bool) -> None:
        # On the ground the science keeps the controller's fractional memory cleared until
        # liftoff, so arming needs no reset here.
        self.plant.armed = on
        self.state = self.plant.state()

    # -- the loop -----------------------------------------------------------------------------------
    def stop(self) -> None:
        self._stop.set()

    def run(self) -> None:
        clock, conn, tick = self.clock, self.conn, self.tick_steps
        dt_tick = tick * clock.dt
        end_steps = None if self.opts.duration is None else round(self.opts.duration / clock.dt)
        log.info("sysid %d ready after %.2f s (first heartbeat at %.3f s); speedup %s",
                 self.opts.sysid, self.ready_s, self.first_heartbeat_s,
                 "max" if clock.speedup is None else f"{clock.speedup:g}")
        if clock.speedup is None or clock.speedup > 10:
            log.warning("MAVSDK streams offboard setpoints at 20 Hz of wall time: at this speedup "
                        "that is %s of simulated time, so OFFBOARD will fail safe after "
                        "COM_OF_LOSS_T=%g s; raise it (--param COM_OF_LOSS_T=...) to fly offboard",
                        "well under 1 Hz" if clock.speedup is None
                        else f"{20 / clock.speedup:.2g} Hz", self.table["COM_OF_LOSS_T"])
        # select() wakes 0.05-0.2 ms late: within a control period at 1x, but one or two of
        # them from 5x up. There, sleep until just before each release and poll for the rest.
        spin = SPIN if clock.speedup is not None and clock.speedup >= 2.0 else 0.0
        clock.start()        # every stream is due at the end of the first tick
        while not self._stop.is_set():
            if end_steps is not None and clock.steps >= end_steps:
                break
            budget = clock.wait_budget(clock.steps + tick)
            while budget > 0.0 and not self._stop.is_set():
                if budget > spin:
                    conn.wait(budget - spin)
                conn.poll()
                conn.flush()
                budget = clock.wait_budget(clock.steps + tick)
            lag = clock.check_lag(clock.steps + tick)     # how late this tick is released
            if lag is not None:
                self.report(mavlink.MAV_SEVERITY_WARNING,
                            f"SIM cannot keep up with {clock.speedup:g}x"
                            + (f": {lag.achieved:.1f}x over the last "
                               f"{clock.report_every:g} s" if lag.achieved else ""))
            conn.poll()
            ref = self.commander.update(self.state, dt_tick)
            try:
                self.plant.set_reference(ref)
            except ValueError as exc:     # a safety net: references are validated upstream
                if self.clock.t - self._last_refused >= 1.0:
                    self._last_refused = self.clock.t
                    self.report(mavlink.MAV_SEVERITY_ERROR, f"Reference refused: {exc}")
            if self.onboard_log is None:
                status = self.plant.step(tick)
            else:
                status, rec = self.plant.run(tick)
                boot = (clock.steps + 1 + np.arange(rec.shape[0])) * clock.dt
                mode = np.full(rec.shape[0], float(self.commander.custom_mode))
                armed = np.full(rec.shape[0], 1.0 if self.plant.armed else 0.0)
                self.onboard_log.append(np.column_stack([boot, rec, mode, armed]))
            clock.advance(tick)
            self.state = self.plant.state()
            if status.name != "OK":
                self._plant_status(status)
            if clock.t >= self.battery.t + BATTERY_PERIOD - 1e-9:
                self.battery.update(clock.t, self.plant.armed, self.actuators().thrust_fraction)
            self.telemetry.update()
            self.missions.update()
            conn.flush()
        self.close()

    def _plant_status(self, status) -> None:
        if status.name == "NONFINITE_CONTROL":     # still flying on the last finite command
            if self.clock.t - self._last_nonfinite >= 1.0:
                self._last_nonfinite = self.clock.t
                self.report(mavlink.MAV_SEVERITY_WARNING, "Controller output non-finite: held")
            return
        s = self.state
        self.commander.plant_failed(status.value)
        x = float(s.position[0]) if math.isfinite(s.position[0]) else 0.0
        y = float(s.position[1]) if math.isfinite(s.position[1]) else 0.0
        self.plant.reset((x, y, 0.0), 0.0)
        self.plant.armed = False
        self.state = self.plant.state()

    def close(self) -> None:
        c = self.clock
        hist = ", ".join(f"<={e}: {n}" for e, n in zip(LAG_BINS, c.lag_histogram)) + \
            f", more: {c.lag_histogram[-1]}"
        log.info("stopped at t=%.2f s sim; pacing: worst lead %.4f s, worst lag %.4f s, "
                 "%d of %d ticks released more than one control period off (by control "
                 "periods %s; fell behind %d times); %d bad frames, %d refused by signing, "
                 "%d handler errors",
                 c.t, c.worst_lead, c.worst_lag, c.off_by_more_than_dt, c.releases, hist,
                 c.fell_behind,
                 sum(lk.rx_bad for lk in self.conn.links), self.signing.refused,
                 self.conn.handler_errors)
        self.signing.close()
        self.conn.close()
        if self.tlog is not None:
            self.tlog.close()
            out = self.onboard_log.close()
            log.info("onboard log written to %s", out)


def _units(columns: list[str]) -> dict[str, str]:
    units = {}
    for c in columns:
        base = c[:-2] if c.endswith("_d") else c
        if c in ("t", "time_boot"):
            units[c] = "s"
        elif base in ("x", "y", "z"):
            units[c] = "m"
        elif base in ("phi", "theta", "psi"):
            units[c] = "rad"
        elif c in ("u_mu", "U_mu"):
            units[c] = "N"
        elif c.startswith(("u_", "U_")):
            units[c] = "N m"
        elif c.startswith("f_"):
            units[c] = "N"
        elif c.startswith("pwm_"):
            units[c] = "us"
        elif c == "mode":
            units[c] = "PX4 custom_mode"
        else:
            units[c] = ""
    return units


def tick_steps(opts: VehicleOptions) -> int:
    """Control periods per loop iteration: about 1 ms of wall time, between 1 period and 10 ms.

    Short ticks keep simulated time close to speedup x wall time; 10 ms is enough for every
    stream (ATTITUDE at 100 Hz) and keeps the per-iteration cost small at high speedups.
    """
    if opts.tick is not None:
        n = round(opts.tick / opts.dt)
        if n < 1 or not math.isclose(n * opts.dt, opts.tick, rel_tol=1e-9):
            raise ValueError(f"tick {opts.tick} s must be a whole number (>= 1) of control "
                             f"periods ({opts.dt} s)")
        return n
    longest = max(1, round(0.01 / opts.dt))
    if opts.speedup is None:
        return longest
    return max(1, min(longest, round(opts.speedup * 1e-3 / opts.dt)))


def install_signal_handlers(vehicle: Vehicle) -> None:
    def _handler(signum, frame):
        vehicle.stop()
    signal.signal(signal.SIGTERM, _handler)
    signal.signal(signal.SIGINT, _handler)

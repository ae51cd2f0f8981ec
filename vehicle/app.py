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

import contextvars
import dataclasses
import logging
import math
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .battery import Battery
from .clock import LAG_BINS, SimClock
from .commander import Commander
from .commands import CommandService
from .failures import Failures
from .frames import LocalTangentPlane
from .ftp import FtpService
from .link import Connection, LinkConfig, mavlink
from .log_transfer import LogTransfer
from .manual import Sticks
from .missions import MissionRunner, MissionService, item_out_of_range
from .offboard import Offboard
from .ports import LAYOUT, gcs_remote, instance_ports, sysid_of
from .params import ParamService
from .personality import personality
from .stream_rates import StreamRates
from .state import NedState
from .telemetry import Sources, Telemetry

__all__ = ["VehicleOptions", "Vehicle", "PX4_HOME", "Stopped", "BootStop",
           "install_boot_signal_handlers", "install_signal_handlers"]

log = logging.getLogger("vehicle")

# Whose code runs now, for the log lines of a swarm: the Swarm sets a vehicle's label around
# each of its calls, so every module's lines (`%(vehicle)s`, see VehicleLabel) say which
# vehicle; "" for a single vehicle and for the swarm's own lines.
LOG_VEHICLE: contextvars.ContextVar[str] = contextvars.ContextVar("fosmc_vehicle", default="")


class VehicleLabel(logging.Filter):
    """Gives each record `vehicle`: the label of the vehicle that logged it ("" alone), and,
    with `only`, keeps the records of that vehicle and of nobody in particular (a swarm
    vehicle's own .log)."""

    def __init__(self, only: str | None = None):
        super().__init__()
        self.only = only

    def filter(self, record: logging.LogRecord) -> bool:
        record.vehicle = label = LOG_VEHICLE.get()
        return self.only is None or label in ("", self.only)

PX4_HOME = (47.397742, 8.545594, 488.0)
SPIN = 2e-4     # s of wall time spent polling instead of sleeping before each release
# s of simulated time between battery updates: 10 Hz, in step with the 10 Hz actuator streams so
# that both use one fetch of the mixer's outputs (every tick would cost ~6% at --speedup max);
# the charge is linear in time, so the period only sets the 0.1 s resolution of arming.
BATTERY_PERIOD = 0.1
# s of wall time streams may wait to share a datagram when ticks come faster than that (above
# 10x): at --speedup max one datagram then carries a dozen ticks' frames instead of one send per
# tick; only streams wait, never a reply or a STATUSTEXT (link.Link.flush). At 10x and below every
# tick sends, as before.
FLUSH_HOLD = 1e-3
# s of simulated and of wall time between log flushes (whichever comes first): a SIGKILL
# loses at most this much of the .tlog and the onboard log.
LOG_FLUSH_PERIOD = 1.0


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
    # ports.LAYOUT: 127.0.0.1:14550, off from instance 254 (ports.gcs_remote); None: off
    gcs_remote: tuple[str, int] | None = LAYOUT
    api_remote: tuple[str, int] | None = None   # None here means 127.0.0.1:14540+instance
    api_remote_off: bool = False
    log_dir: Path | None = None
    duration: float | None = None        # s of simulated time, then exit
    params: dict[str, float] = field(default_factory=dict)
    signing_key: Path | None = None      # MAVLink 2 signing key file (vehicle/signing.py)
    personality: str = "px4"             # px4 or ardupilot (vehicle/personality.py)

    @property
    def sysid(self) -> int:
        return sysid_of(self.instance)


# What a command sent while the loop loads is told (with MAV_RESULT_TEMPORARILY_REJECTED).
BOOT_REASON = "booting: compiling the flight loop, first run only"
# Commands answered while booting: they only ask for information or set stream rates.
BOOT_COMMANDS = (
    mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
    mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
    mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, mavlink.MAV_CMD_GET_HOME_POSITION,
)


class _Boot(threading.Thread):
    """The links while vehicles boot (HEARTBEAT system_status MAV_STATE_BOOT, as PX4).

    Heartbeats at 1 Hz of wall time from the moment a connection is added, so clients see the
    vehicle at once. Once a vehicle's services exist (`serve(conn)`), its connection is also
    received and dispatched: parameters, missions and requested messages are answered, and
    every other command is refused TEMPORARILY_REJECTED with BOOT_REASON
    (CommandService.hold), while the main thread loads, or on a first run compiles, the flying
    loop. Numba's compiler lets this thread run at least every 0.4 s (measured), well inside
    the 3 s after which MAVSDK drops a vehicle. One thread serves every vehicle of a swarm
    until all of them are built.
    """

    def __init__(self):
        super().__init__(name="boot", daemon=True)
        self.done = threading.Event()
        self._lock = threading.Lock()
        self._beating: list[Connection] = []
        self._autopilot: dict[int, int] = {}     # id(conn) -> HEARTBEAT autopilot
        self._serving: list[Connection] = []
        self._labels: dict[int, str] = {}        # id(conn) -> LOG_VEHICLE while serving it

    def add(self, conn: Connection, autopilot: int = mavlink.MAV_AUTOPILOT_PX4) -> None:
        """Heartbeat on `conn` from now on (one at once), as `autopilot` (the personality's)."""
        self._autopilot[id(conn)] = autopilot
        self._beat(conn)
        with self._lock:
            self._beating.append(conn)

    def serve(self, conn: Connection, label: str = "") -> None:
        """Receive and dispatch `conn` from now on; what it logs carries `label` (a swarm
        vehicle's log_label: this thread is not the Swarm's, which sets it for its own calls)."""
        self._labels[id(conn)] = label
        with self._lock:
            self._serving.append(conn)

    def remove(self, conn: Connection) -> None:
        with self._lock:
            self._beating = [c for c in self._beating if c is not conn]
            self._serving = [c for c in self._serving if c is not conn]

    def _beat(self, conn: Connection) -> None:
        conn.send(conn.packer.heartbeat_encode(
            mavlink.MAV_TYPE_QUADROTOR, self._autopilot[id(conn)],
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0, mavlink.MAV_STATE_BOOT))
        conn.flush()

    def run(self) -> None:
        next_beat = time.monotonic() + 1.0
        while not self.done.is_set():
            with self._lock:
                beating, serving = list(self._beating), list(self._serving)
            wait = max(0.0, min(0.05, next_beat - time.monotonic()))
            if len(serving) == 1:
                serving[0].wait(wait)
            else:
                self.done.wait(wait if not serving else min(wait, 0.01))
            for conn in serving:
                LOG_VEHICLE.set(self._labels.get(id(conn), ""))
                conn.poll()
                conn.flush()
            LOG_VEHICLE.set("")
            if time.monotonic() >= next_beat and not self.done.is_set():
                next_beat += 1.0
                for conn in beating:
                    self._beat(conn)

    def finish(self) -> None:
        self.done.set()
        if self.is_alive():
            self.join()


class Vehicle:
    """The vehicle process's contents; `run()` flies until stopped."""

    def __init__(self, opts: VehicleOptions, clock: SimClock | None = None,
                 boot: _Boot | None = None):
        """clock, boot: shared by the vehicles of a swarm (vehicle.swarm), which then calls
        ready() once all are built; alone, the vehicle makes its own and is ready on return."""
        self.opts = opts
        self.log_label = f"sysid {opts.sysid} (i{opts.instance}) "   # in a swarm's lines
        self.t_start = time.perf_counter()
        ports = instance_ports(opts.instance)
        api_remote = None if opts.api_remote_off else (
            opts.api_remote or ("127.0.0.1", ports.api_remote))
        self.personality = personality(opts.personality)
        links = [
            LinkConfig("gcs", (opts.bind, opts.gcs_port or ports.gcs_bind),
                       gcs_remote(opts.instance, opts.gcs_remote)),
            LinkConfig("api", (opts.bind, opts.api_port or ports.api_bind), api_remote),
        ]
        if self.personality.serial_ports:     # ArduPilot SITL's TCP SERIAL0..2 (ports.py)
            links += [LinkConfig(f"serial{k}", (opts.bind, port), None, tcp=True)
                      for k, port in enumerate(ports.serial)]
        self.conn = Connection(links, sysid=opts.sysid)
        own_boot = boot is None
        boot = _Boot() if own_boot else boot
        boot.add(self.conn, self.personality.autopilot)
        self.first_heartbeat_s = time.perf_counter() - self.t_start
        if own_boot:
            boot.start()
        self.tlog = self.onboard_log = self._log_handler = None
        self._stop = threading.Event()
        try:
            self._build(clock)
            self.commands.hold(BOOT_REASON, BOOT_COMMANDS)
            boot.serve(self.conn, "" if own_boot else self.log_label)   # a swarm's: labelled
            # The one slow step (seconds on a first run): the link is served meanwhile.
            self.plant.warm_up()
        except BaseException:
            boot.finish() if own_boot else boot.remove(self.conn)
            self.close_logs()
            self.conn.close()
            raise
        if own_boot:
            boot.finish()
            self.ready()

    def ready(self) -> None:
        """Boot is over (the boot thread no longer serves this vehicle): take commands."""
        self.commands.release()
        self.ready_s = time.perf_counter() - self.t_start

    def _build(self, clock: SimClock | None = None) -> None:
        from .param_defs import build_table     # these two import the science (numba): after
        from .plant import Plant                # the first heartbeat is out
        opts = self.opts
        from .signing import Signing            # first, so that boot heartbeats are signed
        self.signing = Signing(self.conn, opts.signing_key, armed=lambda: self.plant.armed,
                               now=lambda: self.clock.t)
        self.ltp = LocalTangentPlane(*opts.home)
        self.plant = Plant(alpha=opts.alpha, dt=opts.dt, controller=opts.controller,
                           surface=opts.surface)
        from fosmc_sitl.sim import ExitStatus
        self._status_ok = ExitStatus.OK
        self.plant.reset((0.0, 0.0, 0.0), 0.0)
        self.plant.armed = False
        self.tick_steps = tick_steps(opts)
        self.clock = SimClock(opts.dt, opts.speedup) if clock is None else clock
        self.state: NedState = self.plant.state()
        self.commands = CommandService(self.conn)
        self.offboard = Offboard(self.conn, self.clock, lambda: self.state)
        self.table = build_table(self.plant, sysid=opts.sysid)
        # The mission protocol answers QGC's connect-time downloads (mission, fence, rally) and
        # stores uploads; the runner flies them in AUTO.MISSION for the commander.
        self.missions = MissionService(self.conn, home=(
            (lambda: self.ltp.to_global(*self.commander.home.position))
            if self.personality.mission_home_item else None),
            reach=lambda it: item_out_of_range(it, self.ltp, self.commander.home.position[2]),
            ardupilot=self.personality.ardupilot_missions)
        self.battery = Battery(self.table)
        self.failures = Failures(self.commands, self.table,
                                 lambda eff: self.plant.update(motor_efficiency=eff),
                                 self.battery, self.report)
        self.commander = Commander(self.commands, self.clock, self.table, self.offboard,
                                   self.ltp, self.state, self.report, self._set_armed,
                                   self.missions, MissionRunner(self.ltp), self.battery,
                                   gps_ok=lambda: self.failures.gps_ok,
                                   personality=self.personality,
                                   sticks=Sticks(self.conn, self.clock, self.table),
                                   lift_speed=self._lift_speed)
        # global targets: PX4's offboard (MAVSDK set_position_global) and ArduPilot's GUIDED
        self.offboard.take_global(
            self.ltp.to_local, lambda: self.ltp.alt - self.commander.home.position[2])
        for a in self.personality.aliases:        # ArduPilot's names for PX4's parameters
            a.add_to(self.table)
        if self.personality.extra_params is not None:
            for p in self.personality.extra_params(opts.sysid):
                self.table.add(p)
        for name, value in self.personality.defaults:
            self.table.set(name, value)
        self.param_service = ParamService(self.conn, self.table, self.personality.c_cast)
        self.log_transfer = LogTransfer(self.conn)     # an empty list: no onboard logs
        # MAVProxy asks @PARAM/param.pck over MAVLink FTP first: a NAK sends it to
        # PARAM_REQUEST_LIST at once instead of after its FTP timeout (vehicle/ftp.py).
        self.ftp = FtpService(self.conn)
        self.telemetry = Telemetry(self.conn, self.commands, self.clock, Sources(
            state=lambda: self.state, actuators=self.actuators, battery=self.battery,
            status=self.commander, ltp=self.ltp, mission_current=self.missions.current_message,
            gps_ok=lambda: self.failures.gps_ok, specific_force=self.plant.specific_force),
            personality=self.personality)
        if self.personality.stream_groups:        # ArduPilot's SRn_* and REQUEST_DATA_STREAM
            self.stream_rates = StreamRates(self.conn, self.table, self.telemetry,
                                            self.personality.stream_groups)
        self.conn.use_params(self.table, self.clock.now)   # peers' timeout, budgets
        for name, value in opts.params.items():
            if name not in self.table:
                raise ValueError(f"--param {name}: no such parameter (see PARAM_REQUEST_LIST)")
            self.table.set(name, value)
        self._last_nonfinite = self._last_refused = -math.inf
        self._actuators, self._actuators_at = None, -1
        self.stream_hold = 0.0       # wall s streams may wait for a datagram (publish)
        if opts.log_dir is not None:
            self._open_logs(opts)

    def _open_logs(self, opts: VehicleOptions) -> None:
        """--log-dir: <stem>.log (events), <stem>.tlog (every frame, simulated Unix time) and
        <stem>.npz (the onboard loop at the control rate); see vehicle/logs.py."""
        from .logs import OnboardLog, TlogWriter, log_stem
        stem = log_stem(opts.log_dir, opts.instance)
        handler = logging.FileHandler(stem.with_suffix(".log"))
        handler.setFormatter(logging.Formatter("%(asctime)s %(name)s %(levelname)s %(message)s"))
        handler.addFilter(VehicleLabel(only=self.log_label))   # a swarm's others: their own
        logging.getLogger().addHandler(handler)
        self._log_handler = handler
        self.tlog = TlogWriter(stem.with_suffix(".tlog"), lambda: self.clock.unix_usec)
        self.conn.tap = self.tlog.write
        columns = ["time_boot"] + list(self.plant.columns) + ["mode", "armed"]
        self.onboard_log = OnboardLog(stem, columns, _units(columns), {
            "alpha": opts.alpha, "dt": opts.dt, "controller": opts.controller,
            "surface": opts.surface, "instance": opts.instance, "sysid": opts.sysid,
            "speedup": "max" if opts.speedup is None else opts.speedup,
            "home": list(opts.home)})
        log.info("logging to %s.{log,tlog,npz}", stem)

    # -- callbacks for the commander --------------------------------------------------------------
    def _lift_speed(self, limit: float) -> None:
        """The loop's horizontal speed limit (m/s) set to `limit` without touching
        MPC_XY_VEL_MAX (the ArduPilot personality's DO_CHANGE_SPEED: Commander._lift_speed)."""
        limits = self.plant.loop.config.limits
        self.plant.update(limits=dataclasses.replace(limits, max_speed_xy=float(limit)))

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
        self.begin()
        self.stream_hold = self.flush_hold(tick)
        paced = clock.paced
        while not self._stop.is_set():
            if end_steps is not None and clock.steps >= end_steps:
                break
            if paced:
                budget = clock.wait_budget(clock.steps + tick)
                while budget > 0.0 and not self._stop.is_set():
                    if budget > spin:
                        conn.wait(budget - spin)
                    conn.poll()
                    conn.flush()
                    budget = clock.wait_budget(clock.steps + tick)
                lag = clock.check_lag(clock.steps + tick)     # how late this tick is released
                if lag is not None:
                    self.report_lag(lag)
            self.control(tick)
            clock.advance(tick)
            self.publish()
        self.close()

    # -- one tick, in the two halves a swarm interleaves with its shared clock ------------------
    def begin(self) -> None:
        """Called once when the clock starts."""
        self._flushed = (self.clock.t, time.monotonic())

    def flush_hold(self, tick: int) -> float:
        """How long (wall s) a paced loop of `tick` periods lets streams wait for a datagram
        (`stream_hold`): FLUSH_HOLD when ticks come faster than that, else 0."""
        clock = self.clock
        fast = clock.speedup is None or tick * clock.dt / clock.speedup < FLUSH_HOLD
        return FLUSH_HOLD if fast else 0.0

    def report_lag(self, lag) -> None:
        self.report(mavlink.MAV_SEVERITY_WARNING,
                    f"SIM cannot keep up with {self.clock.speedup:g}x"
                    + (f": {lag.achieved:.1f}x over the last "
                       f"{self.clock.report_every:g} s" if lag.achieved else ""))

    def control(self, tick: int, poll: bool = True) -> None:
        """Receive (unless the caller already did), decide, and fly `tick` control periods;
        the clock is advanced by the caller, then publish()."""
        self.decide(tick, poll)
        if self.onboard_log is None:
            self.flown(self.plant.step(tick))
        else:
            self.flown(*self.plant.run(tick))

    def decide(self, tick: int, poll: bool = True) -> None:
        """Receive (unless the caller already did) and set the loop's reference for the next
        `tick` control periods (a swarm then flies every vehicle in one batch)."""
        clock = self.clock
        if poll:
            self.conn.poll()
        ref = self.commander.update(self.state, tick * clock.dt)
        try:
            self.plant.set_reference(ref)
        except ValueError as exc:     # a safety net: references are validated upstream
            if clock.t - self._last_refused >= 1.0:
                self._last_refused = clock.t
                self.report(mavlink.MAV_SEVERITY_ERROR, f"Reference refused: {exc}")

    def flown(self, status, rec=None) -> None:
        """The loop flew: its status and, with --log-dir, its record rows (before the clock
        advances)."""
        self._status = status
        if rec is not None and self.onboard_log is not None:
            clock = self.clock
            boot = (clock.steps + 1 + np.arange(rec.shape[0])) * clock.dt
            mode = np.full(rec.shape[0], float(self.commander.custom_mode))
            armed = np.full(rec.shape[0], 1.0 if self.plant.armed else 0.0)
            self.onboard_log.append(np.column_stack([boot, rec, mode, armed]))

    def publish(self) -> None:
        """After the clock advanced: the new state, failures, battery, streams, logs.
        Streams may wait `stream_hold` wall s to share a datagram (Link.flush): the paced
        loops set it (flush_hold); anything stepping by hand leaves 0, all sent at once."""
        clock = self.clock
        self.state = self.plant.state()
        if self._status is not self._status_ok:
            self._plant_status(self._status)
        if clock.t >= self.battery.t + BATTERY_PERIOD - 1e-9:
            self.battery.update(clock.t, self.plant.armed, self.actuators().thrust_fraction)
        self.telemetry.update()
        self.missions.update()
        self.conn.flush(self.stream_hold)
        if self.tlog is not None and (clock.t - self._flushed[0] >= LOG_FLUSH_PERIOD
                                      or time.monotonic() - self._flushed[1]
                                      >= LOG_FLUSH_PERIOD):
            self.flush_logs()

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
        try:
            self.conn.flush()        # what streams still held
        except OSError:
            pass
        self.signing.close()
        self.conn.close()
        self.close_logs()

    def close_logs(self) -> None:
        """Pack the onboard log into its .npz, close the .tlog and the event log."""
        if self.tlog is not None:
            self.tlog.close()
            out = self.onboard_log.close()
            log.info("onboard log written to %s", out)
        if self._log_handler is not None:    # the root logger outlives this vehicle
            logging.getLogger().removeHandler(self._log_handler)
            self._log_handler.close()
            self._log_handler = None

    def flush_logs(self) -> None:
        """Write what the logs hold to disk, so a SIGKILL loses at most the time since."""
        if self.tlog is not None:
            self.tlog.flush()
            self.onboard_log.flush()
        self._flushed = (self.clock.t, time.monotonic())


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
    stream (ATTITUDE at 100 Hz) and keeps the per-iteration cost small at high speedups. A
    tick given is refused above 10 ms (one control period when that is longer): streams are
    checked once per tick (vehicle/telemetry.py), and --duration is checked between ticks.
    """
    if not 0.0 < opts.dt <= 0.02:     # LoopConfig's rule, said before any link binds
        raise ValueError(f"dt={opts.dt!r} s is outside the accepted range (0, 0.02]")
    longest = max(1, round(0.01 / opts.dt))
    if opts.tick is not None:
        n = round(opts.tick / opts.dt) if math.isfinite(opts.tick / opts.dt) else 0
        if n < 1 or not math.isclose(n * opts.dt, opts.tick, rel_tol=1e-9):
            raise ValueError(f"tick {opts.tick} s must be a whole number (>= 1) of control "
                             f"periods ({opts.dt} s)")
        if n > longest:
            raise ValueError(f"tick {opts.tick} s: at most {longest * opts.dt:g} s (streams "
                             "are checked once per tick, and 100 Hz needs 10 ms)")
        return n
    if opts.speedup is None:
        return longest
    return max(1, min(longest, round(opts.speedup * 1e-3 / opts.dt)))


class Stopped(BaseException):
    """SIGTERM or SIGINT arrived before the loop flew (while booting): stop at once.

    Numba writes each compiled function's cache files under a temporary name and renames them,
    so stopping mid-compile leaves every finished function cached and none half-written: the
    next start is never worse off than a cold one."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


BOOT_STOP_GRACE = 5.0    # wall s a stop while booting may take before the process just exits


class BootStop:
    """What install_boot_signal_handlers saw: `signum` of the first SIGTERM or SIGINT while
    booting, None before one."""

    def __init__(self):
        self.signum: int | None = None

    def line(self) -> str:
        return f"fosmc-sitl: stopped by {signal.Signals(self.signum).name} while booting"


def install_boot_signal_handlers() -> BootStop:
    """Until the vehicle exists, SIGTERM and SIGINT raise Stopped in the main thread; the
    BootStop returned records the signal.

    The Stopped does not always come out as itself. A signal that lands while numba's
    compiler runs a ctypes callback (llvmlite's object-cache notification) raises it inside
    the callback, which ctypes reports and swallows; the compile then fails with an error of
    its own ("no compiled object yet"). The caller therefore treats any error raised after
    a boot stop as that stop (BootStop.signum). Numba can also hold on to a Stopped and
    compile on: a watchdog then ends the process after BOOT_STOP_GRACE s. Its cache files
    are written under temporary names and renamed, so even that exit leaves no half-written
    file."""
    stop = BootStop()

    def _handler(signum, frame):
        if stop.signum is None:
            stop.signum = signum

        def _exit():
            print(stop.line(), file=sys.stderr, flush=True)
            os._exit(128 + stop.signum)
        watchdog = threading.Timer(BOOT_STOP_GRACE, _exit)
        watchdog.daemon = True
        watchdog.start()
        raise Stopped(signum)
    signal.signal(signal.SIGTERM, _handler)
    signal.signal(signal.SIGINT, _handler)
    return stop


def install_signal_handlers(vehicle: Vehicle) -> None:
    """Once it flies, SIGTERM and SIGINT stop the loop, which then closes the logs."""
    def _handler(signum, frame):
        vehicle.stop()
    signal.signal(signal.SIGTERM, _handler)
    signal.signal(signal.SIGINT, _handler)

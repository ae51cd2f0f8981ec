"""A ground-side connection to one vehicle over pymavlink: the core the other tools share.

    with GroundLink.connect(instance=0) as gl:      # or GroundLink.connect("udpin:127.0.0.1:14540")
        gl.wait_heartbeat()
        gl.wait_health()
        gl.arm()
        gl.set_mode("TAKEOFF")

Every wait is bounded in wall seconds and raises GroundError with what was awaited and what
was last seen. Waits that are about the vehicle's own progress are also given in simulated
seconds (from the vehicle's time_boot_ms), so a script behaves the same at any speedup.
"""
from __future__ import annotations

import math
import socket
import struct
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable

from pymavlink import mavutil

from vehicle.ports import bind_error, instance_ports
from vehicle.limits import FORCE_ARM_MAGIC

__all__ = ["GroundError", "VehicleExited", "GroundLink", "api_address", "gcs_address", "instance_ports_free",
           "free_instance", "PX4_MODES"]

mavlink = mavutil.mavlink

_INT_PARAM_TYPES = {mavlink.MAV_PARAM_TYPE_INT32, mavlink.MAV_PARAM_TYPE_UINT32,
                    mavlink.MAV_PARAM_TYPE_INT16, mavlink.MAV_PARAM_TYPE_UINT16,
                    mavlink.MAV_PARAM_TYPE_INT8, mavlink.MAV_PARAM_TYPE_UINT8}

# Reading what is queued, before a state read or a request (GroundLink.drain):
DRAIN_WALL = 0.5        # wall s at most per drain, for a vehicle that sends faster than we read
KEPT = 2000             # messages drained for a state read kept for poll(); the oldest go first
# A jump of more than GAP_SIM simulated s between two timestamped messages in a row means the
# socket's receive buffer overflowed and the kernel dropped what came between (ATTITUDE alone
# comes at 100 Hz). A state read then waits for a message of its type newer than the gap, at
# most REFRESH_SIM simulated s (HEARTBEAT's period).
GAP_SIM = 1.0
REFRESH_SIM = 1.0
REFRESH_WALL = 3.0

# PX4 custom modes (main, sub) by the names pymavlink and PX4 use.
PX4_MODES = {name: (main, sub) for name, (_, main, sub) in mavutil.px4_map.items()}


class GroundError(RuntimeError):
    """A ground-side operation failed: the message says what was expected and what was seen."""


class VehicleExited(GroundError):
    """The vehicle process this link waits for has exited (a refused option: code 2)."""

    def __init__(self, message: str, returncode: int):
        super().__init__(message)
        self.returncode = returncode


def _last_lines(path, count: int = 1) -> list[str]:
    """The last `count` non-empty lines of a child's output file ([] if none or unreadable)."""
    try:
        with open(path, "rb") as f:
            f.seek(0, 2)
            f.seek(max(0, f.tell() - 4096 * count))
            lines = [ln.strip() for ln in f.read().decode(errors="replace").splitlines()]
    except OSError:
        return []
    return [ln for ln in lines if ln][-count:]


def api_address(instance: int = 0) -> str:
    """Where a vehicle's offboard/API link sends (PX4: UDP 14540 + instance for 0..9; see
    vehicle.ports for the rest); we listen there."""
    return f"udpin:127.0.0.1:{instance_ports(int(instance)).api_remote}"


def instance_ports_free(instance: int) -> bool:
    """True when the ports of instance N can be bound on loopback now: its three UDP ports (the
    vehicle's GCS bind, API bind and its API client's port) and the TCP SERIAL ports the
    ardupilot personality listens on (vehicle.ports), so that neither a vehicle left running
    nor a real ArduPilot SITL started with -I N is taken for free."""
    p = instance_ports(instance)
    return (all(bind_error(socket.SOCK_DGRAM, "127.0.0.1", port) is None for port in p.own)
            and all(bind_error(socket.SOCK_STREAM, "127.0.0.1", port) is None
                    for port in p.serial))


def free_instance(first: int = 0, last: int = 99) -> int:
    """The lowest instance N in [first, last] whose ports are free (instance_ports_free)."""
    for n in range(first, last + 1):
        if instance_ports_free(n):
            return n
    raise GroundError(f"no free vehicle instance in {first}..{last}: ports in use")


def gcs_address(instance: int = 0) -> str:
    """Where a vehicle's GCS link listens (PX4: UDP 18570 + instance); we send to it."""
    return f"udpout:127.0.0.1:{instance_ports(int(instance)).gcs_bind}"


@dataclass
class CommandResult:
    command: int
    result: int

    @property
    def accepted(self) -> bool:
        return self.result == mavlink.MAV_RESULT_ACCEPTED

    @property
    def name(self) -> str:
        return mavlink.enums["MAV_RESULT"][self.result].name if self.result in \
            mavlink.enums["MAV_RESULT"] else str(self.result)


class GroundLink:
    """One MAVLink connection to one vehicle, acting as a GCS (sysid 255 by default).

    conn: the pymavlink connection. target: (sysid, compid) of the vehicle, learned from its
    first autopilot heartbeat. Latest messages by type: `msg(name)`.

    A link left unread (a test that sleeps, a loop busy elsewhere) fills its socket's receive
    buffer within a second and the kernel then drops what the vehicle sends. So the state reads
    (msg, armed, mode, position_ned, ...) first take in what is queued, keeping the messages for
    poll(), and after such a loss wait for one newer than it; and every request (command,
    param_get, param_set, mission transfers) first drains the queue, so that its answer is not
    dropped behind stale telemetry, and is sent again if no answer comes.
    """

    def __init__(self, conn, source_system: int = 255, heartbeat_period: float = 1.0,
                 progress: Callable[[str], None] | None = None, boot_timeout: float = 300.0,
                 signing_key: bytes | None = None):
        """progress: called with a line whenever the link starts waiting for something the
        user should know about (the vehicle booting). boot_timeout: wall s to wait for a
        booting vehicle (a first run compiles its loop: 10-30 s on 2 cores).
        signing_key: the vehicle's 32-byte MAVLink 2 key; every frame is then signed, and
        frames the vehicle sends unsigned (or with another key) are dropped."""
        self.conn = conn
        if signing_key is not None:
            if len(signing_key) != 32:
                raise ValueError(f"signing_key: {len(signing_key)} bytes, expected 32")
            # mavutil builds a new parser (without the key) when the first MAVLink 2 byte
            # arrives; switch to MAVLink 2 first so that the key stays where it is put.
            conn.auto_mavlink_version(b"\xfd")
            conn.setup_signing(bytes(signing_key), sign_outgoing=True)
        self.progress = progress
        self.boot_timeout = boot_timeout
        self.source_system = source_system
        self.target: tuple[int, int] | None = None
        self.autopilot: int | None = None   # MAV_AUTOPILOT of the target's heartbeat
        self.statustexts: list[str] = []
        self._chunks: tuple[int, dict[int, str]] | None = None   # a chunked text's (id, parts)
        self._latest: dict[str, object] = {}
        self._kept: deque = deque(maxlen=KEPT)   # drained for a state read, not yet polled
        self._stale: set[str] = set()     # types whose newest message is older than a loss
        self._gap_t: float | None = None  # sim s of the first message after the newest loss
        self._last_t: float | None = None  # sim s of the newest timestamped message
        self._hb_period = heartbeat_period
        self._last_hb = 0.0
        self._tick: Callable[[], None] | None = None
        self._ticking = False
        self._clock: tuple[float, float] | None = None   # (sim s, wall s) of the newest sample
        self._clock_ref: tuple[float, float] = (0.0, 0.0)
        self._rate: float | None = None
        self._child = None                # (Popen, output path) of watch()
        self._child_checked = 0.0

    # --- connection ---------------------------------------------------------------------

    @classmethod
    def connect(cls, address: str | None = None, instance: int = 0, **kw) -> "GroundLink":
        """Open `address` (pymavlink syntax), or the API link of PX4-style instance N."""
        address = address or api_address(instance)
        conn = mavutil.mavlink_connection(address, source_system=kw.pop("source_system", 255),
                                          source_component=mavlink.MAV_COMP_ID_MISSIONPLANNER,
                                          dialect="common", autoreconnect=True)
        return cls(conn, **kw)

    def watch(self, proc, output=None, name: str = "the vehicle process",
              lines: int = 1) -> None:
        """Fail every wait on this link (VehicleExited: "`name` exited with code 2" or
        "... exited (signal 9)", with the last `lines` lines of `output`, the file the child
        writes to) as soon as `proc` (a subprocess.Popen: the vehicle this link talks to) has
        exited: a vehicle that refused an option or was killed is not waited for until a
        timeout."""
        self._child = (proc, output, name, lines)

    def _check_child(self) -> None:
        now = time.monotonic()
        if self._child is None or now - self._child_checked < 0.05:
            return
        self._child_checked = now
        proc, output, name, count = self._child
        rc = proc.poll()
        if rc is None:
            return
        said = _last_lines(output, count) if output is not None else []
        how = f"(signal {-rc})" if rc < 0 else f"with code {rc}"
        if count == 1 or not said:
            tail = f": {said[0]}" if said else ""
        else:
            tail = "; its last console lines:\n" + "\n".join(f"  {ln}" for ln in said)
        raise VehicleExited(f"{name} exited {how}{tail}", rc)

    def close(self) -> None:
        self.conn.close()

    def __enter__(self) -> "GroundLink":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- receiving ----------------------------------------------------------------------

    def msg(self, name: str, fresh: bool = True):
        """The newest message of type `name` from the vehicle, or None.

        fresh: first take in what is queued (catch_up), so that a link left unread answers with
        the vehicle's state now, not with what it sent seconds ago. False: only what has been
        received (for a streaming tick, which must not read)."""
        if fresh:
            self.catch_up(name)
        return self._latest.get(name)

    def catch_up(self, name: str | None = None) -> None:
        """Take in every message queued now (kept for poll, which returns them in order). If
        messages were lost since the newest `name` (the receive buffer overflowed), also wait
        for a newer one: at most REFRESH_SIM simulated s, REFRESH_WALL wall s."""
        self._read_queued(keep=True)
        if name is None or name not in self._stale:
            return
        t_end = time.monotonic() + REFRESH_WALL
        while name in self._stale and self.sim_time() < self._gap_t + REFRESH_SIM \
                and time.monotonic() < t_end:
            self._keep_alive()
            self._run_tick()        # an offboard stream must not pause while we wait
            m = self._receive(self.conn.recv_match(blocking=True, timeout=0.05))
            if m is not None:
                self._kept.append(m)
        self._stale.discard(name)

    def drain(self) -> int:
        """Take in everything queued now and drop it as messages (state is kept: the newest of
        each type): the next message poll() returns arrived after this call. Before a request,
        so that its answer is not dropped by a full receive buffer or matched by a stale one.
        Returns how many messages were read."""
        self._kept.clear()
        return self._read_queued(keep=False)

    def _read_queued(self, keep: bool) -> int:
        """Read what is queued without blocking (at most DRAIN_WALL s); keep: for poll()."""
        n = 0
        t_end = time.monotonic() + DRAIN_WALL
        while time.monotonic() < t_end:
            raw = self.conn.recv_match(blocking=False)
            if raw is None:
                break
            n += 1
            m = self._receive(raw)
            if keep and m is not None:
                self._kept.append(m)
        return n

    def sim_time(self) -> float:
        """The vehicle's simulated time in seconds (from its newest timestamped message)."""
        best = 0.0
        for name in ("ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "SYSTEM_TIME"):
            m = self._latest.get(name)
            if m is not None:
                best = max(best, m.time_boot_ms / 1000.0)
        return best

    def sim_now(self) -> float:
        """The vehicle's simulated time now: the newest timestamp carried forward at the
        measured rate of simulated to wall seconds (its speedup), for setpoints that must be
        computed for the moment they arrive."""
        if self._clock is None:
            return self.sim_time()
        (t_sim, t_wall), rate = self._clock, self._rate
        return t_sim + (time.monotonic() - t_wall) * rate

    def _track_clock(self, m) -> None:
        t_sim, t_wall = m.time_boot_ms / 1000.0, time.monotonic()
        if self._clock is not None and t_sim > self._clock[0]:
            # Rate over spans of at least 0.2 s of wall time, smoothed.
            ref_sim, ref_wall = self._clock_ref
            if t_wall - ref_wall >= 0.2:
                rate = (t_sim - ref_sim) / (t_wall - ref_wall)
                self._rate = rate if self._rate is None else 0.7 * self._rate + 0.3 * rate
                self._clock_ref = (t_sim, t_wall)
        else:
            self._clock_ref = (t_sim, t_wall)
        if self._rate is None:
            self._rate = 1.0
        self._clock = (t_sim, t_wall)

    def poll(self, timeout: float = 0.05):
        """Receive one message (or None after `timeout` wall seconds), keep GCS heartbeats going.
        Raises VehicleExited once a watched vehicle process has exited (watch)."""
        self._keep_alive()
        self._run_tick()
        if self._kept:
            return self._kept.popleft()
        return self._receive(self.conn.recv_match(blocking=True, timeout=timeout))

    def _keep_alive(self) -> None:
        self._check_child()
        now = time.monotonic()
        if now - self._last_hb >= self._hb_period:
            self._last_hb = now
            self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                                         0, 0, mavlink.MAV_STATE_ACTIVE)

    def _run_tick(self) -> None:
        if self._tick is not None and not self._ticking:   # a tick that reads state: once
            self._ticking = True
            try:
                self._tick()
            finally:
                self._ticking = False

    def _receive(self, m):
        """Take in one received message (the newest of its type, the vehicle's clock, its
        text); return it, or None if it is not the vehicle's."""
        if m is None:
            return None
        mtype = m.get_type()
        if mtype == "BAD_DATA":
            return None
        if self.target is None and mtype == "HEARTBEAT" and m.type != mavlink.MAV_TYPE_GCS \
                and m.autopilot != mavlink.MAV_AUTOPILOT_INVALID:
            self.target = (m.get_srcSystem(), m.get_srcComponent())
            self.conn.target_system, self.conn.target_component = self.target
        if self.target is not None and m.get_srcSystem() != self.target[0]:
            return None
        if mtype == "HEARTBEAT" and self.target is not None \
                and m.get_srcComponent() == self.target[1] \
                and m.autopilot != mavlink.MAV_AUTOPILOT_INVALID:
            self.autopilot = m.autopilot
        t = getattr(m, "time_boot_ms", None)
        if t is not None:
            t /= 1000.0
            if self._last_t is not None and t - self._last_t > GAP_SIM:
                self._stale = set(self._latest)     # all older than what was lost
                self._gap_t = t
            self._last_t = t
        self._stale.discard(mtype)
        self._latest[mtype] = m
        if mtype == "ATTITUDE":
            self._track_clock(m)
        if mtype == "STATUSTEXT":
            self._take_text(m)
        return m

    def _take_text(self, m) -> None:
        """Keep a STATUSTEXT's text as a whole line in `statustexts`. MAVLink 2 sends a text
        longer than 50 characters in chunks of one id (not 0), numbered by chunk_seq; a chunk
        shorter than 50 characters (NUL-terminated) is the last. A chunked text left open is
        closed by the next text of another id (its end lost, or a length of 50 * k)."""
        chunk_id = getattr(m, "id", 0)
        if self._chunks is not None and self._chunks[0] != chunk_id:
            self._close_text()
        if not chunk_id:
            self.statustexts.append(m.text)
            return
        if self._chunks is None:
            self._chunks = (chunk_id, {})
        self._chunks[1][m.chunk_seq] = m.text
        if len(m.text) < 50:
            self._close_text()

    def _open_text(self) -> str:
        parts = self._chunks[1]
        return "".join(parts[seq] for seq in sorted(parts))

    def _close_text(self) -> None:
        self.statustexts.append(self._open_text())
        self._chunks = None

    def last_text(self, none: str = "no STATUSTEXT") -> str:
        """The vehicle's newest STATUSTEXT (the reason of a refusal or a failsafe), or `none`:
        a chunked text whole (its chunks so far while its last has not come)."""
        if self._chunks is not None:
            return self._open_text()
        return self.statustexts[-1] if self.statustexts else none

    def heartbeat_age(self) -> float:
        """Wall seconds since the vehicle's newest HEARTBEAT arrived (inf before the first).
        MAVSDK and QGroundControl take a vehicle for lost after 3 s without one."""
        hb = self._latest.get("HEARTBEAT")
        return math.inf if hb is None else time.time() - hb._timestamp

    def signed(self) -> bool:
        """Whether the vehicle's newest HEARTBEAT came signed (MAVLink 2 incompat flag 1):
        a vehicle that signs drops what a link without its key sends."""
        hb = self._latest.get("HEARTBEAT")
        return hb is not None and bool(hb.get_header().incompat_flags
                                       & mavlink.MAVLINK_IFLAG_SIGNED)

    def wait(self, predicate: Callable[[], bool], timeout: float, what: str,
             sim_timeout: float | None = None) -> None:
        """Poll until predicate() holds; raise GroundError after `timeout` wall seconds or
        `sim_timeout` simulated seconds, whichever comes first."""
        t_end = time.monotonic() + timeout
        sim_end = None if sim_timeout is None else self.sim_time() + sim_timeout
        while not predicate():
            if time.monotonic() > t_end or (sim_end is not None and self.sim_time() > sim_end):
                raise GroundError(f"timed out waiting for {what} (last vehicle text: "
                                  f"{self.last_text()!r})")
            self.poll()

    def wait_message(self, name: str | tuple[str, ...], timeout: float = 5.0, condition=None):
        """Wait for the next message of type `name` (or any of a tuple of names) satisfying
        `condition(msg)` if given; raise GroundError after `timeout` wall seconds."""
        names = (name,) if isinstance(name, str) else tuple(name)
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            m = self.poll()
            if m is not None and m.get_type() in names and (condition is None or condition(m)):
                return m
        raise GroundError(f"no {' or '.join(names)} within {timeout} s")

    def wait_heartbeat(self, timeout: float = 10.0, ready: bool = True) -> tuple[int, int]:
        """Wait for the vehicle's first autopilot heartbeat; return its (sysid, compid).

        ready: also wait (up to boot_timeout) until it has booted (wait_ready)."""
        self.wait(lambda: self.target is not None, timeout, "an autopilot HEARTBEAT")
        if ready:
            self.wait_ready()
        return self.target

    @property
    def booting(self) -> bool:
        """The vehicle's newest heartbeat says MAV_STATE_BOOT (PX4 and we: not yet flying)."""
        hb = self.msg("HEARTBEAT")
        return hb is not None and hb.system_status == mavlink.MAV_STATE_BOOT

    def wait_ready(self, timeout: float | None = None) -> None:
        """Wait until the vehicle's heartbeat leaves MAV_STATE_BOOT (STANDBY: it can be
        commanded), telling `progress` what it waits for."""
        if not self.booting:
            return
        if self.progress is not None:
            self.progress(f"waiting for vehicle {self.target[0]} to boot (MAV_STATE_BOOT; on a "
                          "first run it compiles its flight loop)...")
        t0 = time.monotonic()
        self.wait(lambda: not self.booting, self.boot_timeout if timeout is None else timeout,
                  "the vehicle to finish booting (MAV_STATE_BOOT)")
        if self.progress is not None:
            self.progress(f"vehicle {self.target[0]} ready after {time.monotonic() - t0:.1f} s")

    # --- state --------------------------------------------------------------------------

    @property
    def armed(self) -> bool:
        hb = self.msg("HEARTBEAT")
        return bool(hb and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def mode(self) -> str:
        """PX4 mode name from the newest heartbeat, as pymavlink names it ("OFFBOARD", ...)."""
        hb = self.msg("HEARTBEAT")
        return mavutil.interpret_px4_mode(hb.base_mode, hb.custom_mode) if hb else "UNKNOWN"

    @property
    def landed_state(self) -> int:
        m = self.msg("EXTENDED_SYS_STATE")
        return m.landed_state if m else mavlink.MAV_LANDED_STATE_UNDEFINED

    def position_ned(self) -> tuple[float, float, float] | None:
        m = self.msg("LOCAL_POSITION_NED")
        return (m.x, m.y, m.z) if m else None

    def healthy(self) -> bool:
        """MAVSDK's health_all_ok: gyro, accel, mag and GPS present, enabled, healthy + home."""
        s = self.msg("SYS_STATUS")
        need = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_GPS)
        if s is None or self.msg("HOME_POSITION") is None:
            return False
        return all((f & need) == need for f in (s.onboard_control_sensors_present,
                                                s.onboard_control_sensors_enabled,
                                                s.onboard_control_sensors_health))

    def wait_health(self, timeout: float = 15.0) -> None:
        """Wait until the vehicle reports healthy sensors and a home position."""
        if self.msg("HOME_POSITION") is None:
            self.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION,
                         check=False)
        self.wait(self.healthy, timeout, "healthy sensors and a HOME_POSITION")

    # --- commands -----------------------------------------------------------------------

    def command(self, command: int, *params: float, timeout: float = 1.5, retries: int = 3,
                check: bool = True) -> CommandResult:
        """Send COMMAND_LONG and wait for its COMMAND_ACK (retrying as MAVSDK does)."""
        if self.target is None:
            raise GroundError("no vehicle yet: call wait_heartbeat() first")
        self.wait_ready()
        p = list(params) + [0.0] * (7 - len(params))
        for attempt in range(retries + 1):
            self.drain()
            self.conn.mav.command_long_send(*self.target, command, attempt, *p)
            try:
                ack = self.wait_message("COMMAND_ACK", timeout,
                                        condition=lambda m: m.command == command)
            except GroundError:
                continue
            res = CommandResult(command, ack.result)
            if res.result == mavlink.MAV_RESULT_IN_PROGRESS:
                ack = self.wait_message("COMMAND_ACK", 10 * timeout,
                                        condition=lambda m: m.command == command
                                        and m.result != mavlink.MAV_RESULT_IN_PROGRESS)
                res = CommandResult(command, ack.result)
            if res.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED and self.booting:
                self.wait_ready()       # sent just before its heartbeat said BOOT: try again
                continue
            if check and not res.accepted:
                raise GroundError(f"command {command} refused: {res.name} "
                                  f"{self.last_text('')}".strip())
            return res
        raise GroundError(f"no COMMAND_ACK for command {command} after {retries + 1} tries")

    def set_mode(self, name: str) -> CommandResult:
        """Switch to a PX4 mode by name ("POSCTL", "OFFBOARD", "MISSION", "TAKEOFF", ...)."""
        if name not in PX4_MODES:
            raise GroundError(f"unknown PX4 mode {name!r}; known: {', '.join(sorted(PX4_MODES))}")
        main, sub = PX4_MODES[name]
        flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            flags |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        return self.command(mavlink.MAV_CMD_DO_SET_MODE, flags, main, sub)

    def arm(self, force: bool = False) -> CommandResult:
        return self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, FORCE_ARM_MAGIC if force else 0)

    def disarm(self, force: bool = False) -> CommandResult:
        return self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE_ARM_MAGIC if force else 0)

    def takeoff(self, altitude: float = math.nan) -> CommandResult:
        nan = math.nan
        return self.command(mavlink.MAV_CMD_NAV_TAKEOFF, nan, nan, nan, nan, nan, nan, altitude)

    def land(self) -> CommandResult:
        nan = math.nan
        return self.command(mavlink.MAV_CMD_NAV_LAND, nan, nan, nan, nan, nan, nan, nan)

    def wait_landed_disarmed(self, timeout: float = 60.0, sim_timeout: float | None = None):
        """Disarmed, and on the ground by EXTENDED_SYS_STATE where the vehicle streams it
        (ArduCopter sends it only on request: there, disarmed after landing is the sign)."""
        def down() -> bool:
            state = self.landed_state
            return not self.armed and state in (mavlink.MAV_LANDED_STATE_ON_GROUND,
                                                mavlink.MAV_LANDED_STATE_UNDEFINED)
        self.wait(down, timeout, "landed and disarmed", sim_timeout)

    # --- parameters ---------------------------------------------------------------------

    @property
    def c_cast(self) -> bool:
        """Whether the vehicle carries integer parameters C-cast (the float is the integer's
        value: ArduPilot, as pymavlink and MAVProxy take it) rather than bytewise (the int32's
        four bytes in the float: PX4). From its heartbeat's autopilot."""
        return self.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA

    def _know_autopilot(self, timeout: float = 5.0) -> None:
        """Wait for the target's heartbeat (a link given its target before one came): how the
        vehicle encodes parameters depends on its autopilot."""
        if self.autopilot is None:
            self.wait(lambda: self.autopilot is not None, timeout,
                      "an autopilot HEARTBEAT (its autopilot says how parameters are encoded)")

    def param_value(self, m) -> float:
        """The number a PARAM_VALUE carries: integer types bytewise in the float from PX4,
        C-cast from ArduPilot (c_cast)."""
        if m.param_type in _INT_PARAM_TYPES and not self.c_cast:
            return float(struct.unpack("<i", struct.pack("<f", m.param_value))[0])
        return float(m.param_value)

    def param_encode(self, value: float, param_type: int) -> float:
        """The float that carries `value` of type `param_type` in a PARAM_SET to this vehicle
        (the inverse of param_value)."""
        if param_type in _INT_PARAM_TYPES and not self.c_cast:
            return struct.unpack("<f", struct.pack("<i", int(value)))[0]
        return float(int(value)) if param_type in _INT_PARAM_TYPES else float(value)

    def param_get(self, name: str, timeout: float = 2.0, retries: int = 3) -> float:
        """A parameter's value, PARAM_REQUEST_READ sent up to 1 + `retries` times, `timeout`
        wall s each (MAVSDK and QGC also send it again)."""
        m = self._param_read(name, timeout, retries)
        self._know_autopilot()
        return self.param_value(m)

    def param_set(self, name: str, value: float, timeout: float = 2.0, retries: int = 3) -> float:
        """Set a parameter; return the value the vehicle reports back (unchanged if refused).

        The parameter's type is read first, so integers go out as the vehicle's autopilot
        expects (bytewise to PX4, C-cast to ArduPilot: param_encode). Each request is sent up
        to 1 + `retries` times, `timeout` wall s each."""
        cur = self._param_read(name, timeout, retries)
        self._know_autopilot()
        raw = self.param_encode(value, cur.param_type)
        m = self._request(lambda: self.conn.mav.param_set_send(*self.target, name.encode(), raw,
                                                               cur.param_type),
                          "PARAM_VALUE", lambda m: m.param_id == name, timeout, retries,
                          f"for PARAM_SET {name}")
        return self.param_value(m)

    def _param_read(self, name: str, timeout: float, retries: int):
        return self._request(lambda: self.conn.mav.param_request_read_send(
                                 *self.target, name.encode(), -1),
                             "PARAM_VALUE", lambda m: m.param_id == name, timeout, retries,
                             f"for {name}")

    def _request(self, send: Callable[[], None], answer: str, condition, timeout: float,
                 retries: int, what: str):
        """send() until a message `answer` satisfying `condition` comes, up to 1 + `retries`
        times, `timeout` wall s each, each after a drain (stale input dropped)."""
        if self.target is None:
            raise GroundError("no vehicle yet: call wait_heartbeat() first")
        for _ in range(retries + 1):
            self.drain()
            send()
            try:
                return self.wait_message(answer, timeout, condition=condition)
            except GroundError:
                continue
        raise GroundError(f"no {answer} {what} after {retries + 1} tries of {timeout} s")

    # --- offboard -----------------------------------------------------------------------

    def send_position_target(self, north: float, east: float, down: float, yaw: float,
                             velocity: tuple[float, float, float] | None = None,
                             acceleration: tuple[float, float, float] | None = None) -> None:
        """One SET_POSITION_TARGET_LOCAL_NED (LOCAL_NED): position + yaw, with optional
        velocity and acceleration feed-forward (m/s, m/s^2, NED)."""
        mask = 2552  # position + yaw (MAVSDK's set_position_ned)
        if velocity is not None:
            mask &= ~(8 | 16 | 32)
        if acceleration is not None:
            mask &= ~(64 | 128 | 256)
        vx, vy, vz = velocity or (0.0, 0.0, 0.0)
        ax, ay, az = acceleration or (0.0, 0.0, 0.0)
        self.conn.mav.set_position_target_local_ned_send(
            int(self.sim_time() * 1000) & 0xFFFFFFFF, *self.target,
            mavlink.MAV_FRAME_LOCAL_NED, mask, north, east, down, vx, vy, vz,
            ax, ay, az, yaw, 0.0)

    def streaming(self, tick: Callable[[], None] | None) -> None:
        """Call `tick` on every poll (e.g. to stream offboard setpoints); None stops it."""
        self._tick = tick

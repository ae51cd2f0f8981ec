"""The telemetry microservice: message streams at rates in simulated time, on request.

Default rates are PX4's onboard-link rates (mavlink_main.cpp, MAVLINK_MODE_ONBOARD) on every
link. Each link keeps its own schedule, as PX4 does: MAV_CMD_SET_MESSAGE_INTERVAL (511) changes
a rate only on the link it came from (-1 disables, 0 restores the default) and
MAV_CMD_GET_MESSAGE_INTERVAL (510) answers that link's MESSAGE_INTERVAL.
MAV_CMD_REQUEST_MESSAGE (512) sends any message below once, the legacy
MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES (520) sends AUTOPILOT_VERSION. TIMESYNC requests are
answered with simulated time in nanoseconds; PING requests are echoed to their sender.

ODOMETRY, HIGHRES_IMU, GPS_GLOBAL_ORIGIN and FLIGHT_INFORMATION are streams that are off until
a client asks (SET_MESSAGE_INTERVAL, REQUEST_MESSAGE): PX4's onboard link streams ODOMETRY at
30 Hz, HIGHRES_IMU at 50 Hz and GPS_GLOBAL_ORIGIN at 1 Hz (on change), but a default stream
here would cost every link and every flight record its bytes (ODOMETRY is 246 bytes a frame,
7.4 kB/s per peer at 30 Hz: half again the 14.8 kB/s of the default streams).
The local origin is fixed by --home: the SET_GPS_GLOBAL_ORIGIN message is refused with a
STATUSTEXT, MAV_CMD_DO_SET_GLOBAL_ORIGIN (611) with DENIED and the same text.
HIGHRES_IMU is the plant's, without noise or bias: the accelerometer its specific force (the
thrust and disturbance force per mass, the ground's reaction at rest) in the body FRD frame,
the gyroscope its body rates; the magnetometer a fixed simple field (MAG_FIELD_NED: no
declination, no model of the Earth's) rotated into the body; pressures, pressure altitude and
temperature the standard atmosphere's at the altitude AMSL, diff_pressure the dynamic
pressure of the ground speed (still air).

With the ArduPilot personality (vehicle/personality.py) the vehicle also serves the messages
of ArduCopter's stream groups that have honest values here, streamed in their group and sent
on request (ARDUPILOT_MESSAGES): EKF_STATUS_REPORT (EXTRA3; the estimate is the truth, so every
variance is 0 and the flags are the good ones of a GPS-aided EKF, 831, while the GPS has a
fix, and without it attitude, vertical velocity and position, constant-position mode: 165),
VIBRATION (EXTRA3; 0 and no clipping: the simulated IMU does not vibrate),
NAV_CONTROLLER_OUTPUT (EXT_STAT: the attitude flown as nav roll/pitch, the reference's yaw as
nav bearing, bearing and horizontal distance to the current waypoint, the mission item's
point, home in a return, else the reference's; altitude error the reference's altitude above
the vehicle's, cross-track error the vehicle's distance across the reference's velocity),
RC_CHANNELS (RC_CHAN: no RC here, so ArduPilot's no-receiver message: chancount 0, channels 0,
RSSI 255 unknown), AHRS2 (EXTRA1: the attitude and position), RAW_IMU and SCALED_PRESSURE
(RAW_SENS: HIGHRES_IMU's accelerometer in mG, gyroscope in mrad/s, magnetometer in mgauss,
standard-atmosphere pressure and temperature, no differential pressure: no airspeed sensor).
What ArduCopter sends and this vehicle does not (POWER_STATUS, MEMINFO ...:
Personality.unserved) is refused by REQUEST_MESSAGE and SET_MESSAGE_INTERVAL with the reason
as a STATUSTEXT. ArduPilot's banner (Personality.banner) goes out on every PARAM_REQUEST_LIST
and on MAV_CMD_DO_SEND_BANNER.

Streams are checked once per tick, so the highest achievable rate is one message per tick
(100 Hz with 10 ms ticks, the longest the loop uses); a schedule that accumulates its period
keeps the average rate exact for any rate below that.

Each link has a budget in bytes per simulated second (MAV_0_RATE, MAV_1_RATE; PX4's MAV_x_RATE).
When the requested streams, sent to every live peer of the link, would need more than
link.STREAM_SHARE of it, every stream but HEARTBEAT is slowed by one factor (as PX4's
update_rate_mult); SET_MESSAGE_INTERVAL and GET_MESSAGE_INTERVAL answer the interval in force.
"""
from __future__ import annotations

import logging
import math
import struct
from dataclasses import dataclass
from typing import Callable

from pymavlink.dialects.v20 import ardupilotmega as _apm

from .clock import SimClock
from .commands import Command, CommandService, Result, accepted, denied, unsupported
from .framing import encode, message_class
from .frames import rotation_from_euler, wrap_pi
from .link import STREAM_SHARE, Connection, Link, mavlink
from .nav import NavState
from .personality import PX4, Personality
from .state import NedState

__all__ = ["Telemetry", "Sources", "DEFAULT_RATES", "CAPABILITIES", "ARDUPILOT_MESSAGES"]

log = logging.getLogger("vehicle.telemetry")

# What this vehicle implements as PX4 (vehicle/personality.py holds each identity's set).
CAPABILITIES = PX4.capabilities

# Hz of simulated time. PX4 onboard-link defaults; ACTUATOR_OUTPUT_STATUS and GPS_RAW_INT are not
# in that list and get the rates PX4's normal link uses for comparable messages.
DEFAULT_RATES = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 5.0,
    "ATTITUDE": 100.0,
    "ATTITUDE_QUATERNION": 50.0,
    "LOCAL_POSITION_NED": 30.0,
    "GLOBAL_POSITION_INT": 50.0,
    "GPS_RAW_INT": 5.0,
    "HOME_POSITION": 0.5,
    "EXTENDED_SYS_STATE": 5.0,
    "POSITION_TARGET_LOCAL_NED": 10.0,
    "SERVO_OUTPUT_RAW": 10.0,
    "ACTUATOR_OUTPUT_STATUS": 10.0,
    "VFR_HUD": 10.0,
    "SYSTEM_TIME": 1.0,
    "BATTERY_STATUS": 0.5,
    "TIMESYNC": 10.0,
    "MISSION_CURRENT": 1.0,    # PX4 ~1 Hz, and on every change (missions.py)
    # PX4's onboard rate; sent only while orbiting (the commander's `orbit`), as PX4 sends it
    # only while FlightTaskOrbit publishes orbit_status
    "ORBIT_EXECUTION_STATUS": 5.0,
    # Off until asked (0 Hz): see the module docstring.
    "ODOMETRY": 0.0,
    "HIGHRES_IMU": 0.0,
    "GPS_GLOBAL_ORIGIN": 0.0,
    "FLIGHT_INFORMATION": 0.0,
}

# Messages served only with a personality whose stream groups name them (ArduPilot's): off
# until their group's rate says otherwise (see the module docstring).
ARDUPILOT_MESSAGES = ("EKF_STATUS_REPORT", "VIBRATION", "NAV_CONTROLLER_OUTPUT", "RC_CHANNELS",
                      "AHRS2", "RAW_IMU", "SCALED_PRESSURE")

_SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
            | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
            | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
            | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
            | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
            | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_AHRS
            | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY)
_PREARM = mavlink.MAV_SYS_STATUS_PREARM_CHECK

# POSITION_TARGET_LOCAL_NED type_mask for "position + yaw" and "position + velocity + yaw"; a
# reference with a yaw rate (ORBIT, offboard yaw-rate setpoints, POSCTL's yaw stick) clears
# _TM_YAW_RATE_IGNORE, as PX4's stream clears it for a finite yawspeed setpoint (the ArduPilot
# personality keeps it set, as before).
_TM_YAW_RATE_IGNORE = 2048
_TM_POS_YAW = 64 | 128 | 256 | 512 | _TM_YAW_RATE_IGNORE | 8 | 16 | 32
_TM_POS_VEL_YAW = 64 | 128 | 256 | 512 | _TM_YAW_RATE_IGNORE

MAX_PLANNED_HZ = 100.0   # one message per 10 ms tick: the most a stream gets at any tick length
PX4_COMPAT = (1, 15, 0)    # the PX4 release whose MAVLink behaviour is followed (REFERENCE §4)

_INT32_MAX = 2**31 - 1    # MESSAGE_INTERVAL.interval_us is an int32
_NAN_COVARIANCE = [math.nan] * 21    # ODOMETRY: first element NaN = covariance unknown
# HIGHRES_IMU's magnetometer: a simple field in NED (gauss), the same everywhere: 0.2 G north,
# 0.4 G down (about a mid-latitude field's, 63 deg inclination), no declination.
MAG_FIELD_NED = (0.2, 0.0, 0.4)
_IMU_FIELDS = (1 << 13) - 1    # fields_updated: acc, gyro, mag (bits 0-8), abs and diff
#                                pressure, pressure_alt, temperature (9-12)
# MAVLink's command for SET_GPS_GLOBAL_ORIGIN (common.xml 2025; newer than pymavlink's dialect)
MAV_CMD_DO_SET_GLOBAL_ORIGIN = 611
_ORIGIN_FIXED = "Global origin refused: fixed by --home"
# EKF_STATUS_REPORT flags (ardupilotmega EKF_STATUS_FLAGS): a GPS-aided estimate, and one
# without a fix (attitude, vertical velocity and position, constant-position mode)
_EKF_GOOD = (_apm.EKF_ATTITUDE | _apm.EKF_VELOCITY_HORIZ | _apm.EKF_VELOCITY_VERT
             | _apm.EKF_POS_HORIZ_REL | _apm.EKF_POS_HORIZ_ABS | _apm.EKF_POS_VERT_ABS
             | _apm.EKF_PRED_POS_HORIZ_REL | _apm.EKF_PRED_POS_HORIZ_ABS)
_EKF_NO_FIX = (_apm.EKF_ATTITUDE | _apm.EKF_VELOCITY_VERT | _apm.EKF_POS_VERT_ABS
               | _apm.EKF_CONST_POS_MODE)
_G = 9.80665              # m/s^2 per g (RAW_IMU's milli-g)
MAV_CMD_DO_SEND_BANNER = 42428    # ardupilotmega
# Streams left out of the link budget's plan: sent only in one mode (ORBIT_EXECUTION_STATUS,
# 5 Hz of 40 bytes while orbiting), they would slow every other stream of a tight link all
# the time for what is not sent, and change no flight without them.
_UNPLANNED = frozenset({"ORBIT_EXECUTION_STATUS"})


@dataclass
class _Stream:
    """A message the vehicle streams: how to build it and its default rate."""

    name: str
    msg_id: int
    build: Callable[[], object]
    default_hz: float
    longest: float = math.inf  # s of sim time; a cap on the period (HEARTBEAT below 1x)


@dataclass
class _Slot:
    """One stream's schedule on one link (PX4 keeps message intervals per link)."""

    stream: _Stream
    period: float = 0.0       # s of sim time; 0 = disabled
    next_due: float = 0.0
    in_force: float = 0.0     # the period after the link's budget scaling

    def __post_init__(self):
        # read by every tick's schedule: one attribute instead of two
        self.msg_id = self.stream.msg_id
        self.build = self.stream.build

    def set_rate(self, hz: float, now: float) -> None:
        self.period = min(1.0 / hz, self.stream.longest) if hz > 0 else 0.0
        self.in_force = self.period
        self.next_due = now


@dataclass(frozen=True)
class Sources:
    """What telemetry reports, each as narrow as it can be.

    state(): the vehicle now (NedState); actuators(): the mixer's outputs (state.Actuators);
    battery: the simulated battery (battery.Battery); status: the commander's public view
    (base_mode, custom_mode, system_status, landed_state, armable, home, reference); ltp: the
    local frame's origin (frames.LocalTangentPlane); mission_current(): MISSION_CURRENT now."""

    state: Callable[[], NedState]
    actuators: Callable[[], object]
    battery: object
    status: object
    ltp: object
    mission_current: Callable[[], object]
    gps_ok: Callable[[], bool] = lambda: True     # False: no fix (injected GPS failure)
    # the accelerometer's reading in NED, m/s^2 (Plant.specific_force); None: none to report
    specific_force: Callable[[], tuple] | None = None


_UNBUILT = object()


class Telemetry:
    """Builds every message the vehicle reports and streams them on schedule."""

    def __init__(self, conn: Connection, commands: CommandService, clock: SimClock,
                 sources: "Sources", version: tuple[int, int, int] = (0, 1, 0),
                 personality: Personality = PX4):
        """`sources`: what the streams report (each one only what it needs); `personality`:
        the autopilot HEARTBEAT and AUTOPILOT_VERSION name (vehicle/personality.py)."""
        self.conn = conn
        self.personality = personality
        self.clock = clock
        self.src = sources
        self.version = version
        builders = {
            "HEARTBEAT": self.heartbeat, "SYS_STATUS": self.sys_status,
            "ATTITUDE": self.attitude, "ATTITUDE_QUATERNION": self.attitude_quaternion,
            "LOCAL_POSITION_NED": self.local_position_ned,
            "GLOBAL_POSITION_INT": self.global_position_int, "GPS_RAW_INT": self.gps_raw_int,
            "HOME_POSITION": self.home_position, "EXTENDED_SYS_STATE": self.extended_sys_state,
            "POSITION_TARGET_LOCAL_NED": self.position_target_local_ned,
            "SERVO_OUTPUT_RAW": self.servo_output_raw,
            "ACTUATOR_OUTPUT_STATUS": self.actuator_output_status, "VFR_HUD": self.vfr_hud,
            "SYSTEM_TIME": self.system_time, "BATTERY_STATUS": self.battery_status,
            "TIMESYNC": self.timesync_request,
            "MISSION_CURRENT": sources.mission_current,
            "ODOMETRY": self.odometry, "HIGHRES_IMU": self.highres_imu,
            "GPS_GLOBAL_ORIGIN": self.gps_global_origin,
            "FLIGHT_INFORMATION": self.flight_information,
            "ORBIT_EXECUTION_STATUS": self.orbit_execution_status,
        }
        grouped = {m for g in personality.stream_groups for m in g.messages}
        for name in ARDUPILOT_MESSAGES:
            if name in grouped:
                builders[name] = getattr(self, name.lower())
        ids = {name: message_class(name).id for name in builders}
        self.streams = [_Stream(name, ids[name], builders[name],
                                personality.default_hz(name, DEFAULT_RATES.get(name, 0.0)))
                        for name in builders]
        # why a message this autopilot would send is not served (Personality.unserved)
        self._unserved = {message_class(name).id: why for name, why in personality.unserved}
        if clock.speedup is not None and clock.speedup < 1.0:
            # Slower than real time, 1 Hz of simulated time would be slower than the 3 s
            # after which MAVSDK and QGC drop a vehicle: keep heartbeats at 1 Hz of wall time.
            next(s for s in self.streams if s.name == "HEARTBEAT").longest = clock.speedup
        self._by_id = {s.msg_id: s for s in self.streams}
        self._slots = {}
        self._plans = {}      # link -> (what the plan was made for, the factor)
        self._rates_version = 0   # counts rate changes, so that a plan is redone only then
        self._schedule_version = -1   # _schedule: (link, [earliest due, enabled slots])
        self._schedule = []
        for link in conn.links:
            slots = {s.msg_id: _Slot(s) for s in self.streams}
            for slot in slots.values():
                slot.set_rate(slot.stream.default_hz, 0.0)
            self._slots[link] = slots
        # Messages that exist only on request.
        self._on_request = {mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self.autopilot_version}
        self.build_errors = 0
        self._global_of = None
        self._global_cache = (0.0, 0.0, 0.0)
        # FLIGHT_INFORMATION, as the commander's status shows it tick by tick: the flight
        # number (armings since boot), arming, takeoff (us) and landing (ms) times since boot.
        self._flight_armed = False
        self._flight_phase = 0        # 0 disarmed, 1 armed on the ground, 2 in the air, 3 landed
        #                               (armed; a new takeoff goes back to 2)
        self._flights = 0
        self._armed_us = self._takeoff_us = self._landing_ms = 0
        commands.register(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, self._cmd_set_interval)
        commands.register(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, self._cmd_get_interval)
        commands.register(mavlink.MAV_CMD_REQUEST_MESSAGE, self._cmd_request_message)
        commands.register(mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, self._cmd_request_caps)
        commands.register(mavlink.MAV_CMD_GET_HOME_POSITION, self._cmd_get_home)
        conn.subscribe("TIMESYNC", self._on_timesync)
        conn.subscribe("PING", self._on_ping)
        commands.register(MAV_CMD_DO_SET_GLOBAL_ORIGIN, lambda cmd: denied(_ORIGIN_FIXED))
        conn.subscribe("SET_GPS_GLOBAL_ORIGIN", self._on_set_origin)
        if personality.banner:
            conn.subscribe("PARAM_REQUEST_LIST", self._on_param_list)
            commands.register(MAV_CMD_DO_SEND_BANNER, self._cmd_send_banner)

    # -- schedule ----------------------------------------------------------------------------
    def update(self) -> None:
        """Send every stream that is due at the current simulated time, link by link (a
        link's due messages queued at once); a message due on both links is built once."""
        now = self.clock.t + 1e-9
        conn = self.conn
        built = None
        if self.src.status.armed != self._flight_armed or self._flight_phase:
            self._observe_flight()
        conn.expire_peers()
        if self._schedule_version != self._rates_version:
            self._reschedule()
        for link, due in self._schedule:
            if now < due[0]:         # nothing due on this link yet: the common tick at 1x
                continue
            addrs = link.destinations()
            if not addrs:
                continue
            self._plan(link, len(addrs))
            earliest = math.inf
            out = []
            for slot in due[1]:
                next_due = slot.next_due
                if now < next_due:
                    if next_due < earliest:
                        earliest = next_due
                    continue
                msg_id = slot.msg_id
                if built is None:
                    built = {}
                msg = built.get(msg_id, _UNBUILT)
                if msg is _UNBUILT:
                    try:
                        msg = built[msg_id] = slot.build()
                    except (ValueError, OverflowError, struct.error) as exc:   # a non-finite state
                        self.build_errors += 1
                        if self.build_errors <= 10:
                            log.error("cannot build %s: %s", slot.stream.name, exc)
                        slot.next_due += slot.period
                        earliest = min(earliest, slot.next_due)
                        continue
                if msg is not None:      # None: nothing to report now (no position, no fix)
                    out.append(msg)
                period = slot.in_force
                next_due += period
                if next_due < now - period:   # after a rate change or a stall
                    next_due = now + period
                slot.next_due = next_due
                if next_due < earliest:
                    earliest = next_due
            due[0] = earliest
            if out:
                conn.stream(out, link, addrs)

    def _observe_flight(self) -> None:
        """FLIGHT_INFORMATION's times, from the commander's status: arming, then takeoff (not
        landed while armed), then landing (landed again), and after a landing without disarm
        a new takeoff (a touch-and-go): its time, and the landing time 0 again, as PX4's
        commander sets vehicle_status.takeoff_time at every takeoff it detects while armed
        (the arming time and the flight number stay: there was no new arming). Called only
        when armed changed or while armed: a tick disarmed reads one attribute, an armed one
        also `landed`."""
        c = self.src.status
        armed = c.armed
        if armed != self._flight_armed:
            self._flight_armed = armed
            if armed:       # takeoff and landing reset on arming (the message's definition)
                self._flights += 1
                self._armed_us = self.clock.time_usec
                self._takeoff_us = self._landing_ms = 0
                self._flight_phase = 1
            else:
                self._flight_phase = 0
            return
        if self._flight_phase != 2 and not c.landed:     # phase 1 or 3: a takeoff
            self._takeoff_us = self.clock.time_usec
            self._landing_ms = 0
            self._flight_phase = 2
        elif self._flight_phase == 2 and c.landed:
            self._landing_ms = self.clock.time_boot_ms
            self._flight_phase = 3

    def _reschedule(self) -> None:
        """After a rate change: each link's enabled streams, every one checked next update."""
        self._schedule = [(link, [-math.inf, [sl for sl in slots.values() if sl.period]])
                          for link, slots in self._slots.items()]
        self._schedule_version = self._rates_version

    def _plan(self, link: Link, n_dest: int) -> float:
        """Scale the link's streams into its budget; returns the factor (1: as requested)."""
        slots = self._slots[link]
        key = (n_dest, link.budget, link.signing_on, self._rates_version)
        plan = self._plans.get(link)
        if plan is not None and plan[0] == key:
            return plan[1]
        extra = 12 + 2 + (13 if link.signing_on else 0)     # header, CRC, signature
        fixed = wanted = 0.0
        for sl in slots.values():
            if sl.period == 0.0 or sl.stream.name in _UNPLANNED:
                continue
            size = _class_of(sl.stream.msg_id).unpacker.size + extra
            # No stream goes out more than once per tick (at least 100 Hz): plan no more.
            rate = n_dest * size / max(sl.period, 1.0 / MAX_PLANNED_HZ)
            if sl.stream.name == "HEARTBEAT":
                fixed += rate
            else:
                wanted += rate
        room = max(STREAM_SHARE * link.budget - fixed, 0.0)
        factor = 1.0 if wanted <= room else max(room / wanted, 1e-6)
        for sl in slots.values():
            scale = 1.0 if sl.stream.name == "HEARTBEAT" else factor
            sl.in_force = max(sl.period, 1.0 / MAX_PLANNED_HZ) / scale if sl.period else 0.0
        if factor < 1.0 and (plan is None or plan[1] >= 1.0):
            log.warning("%s link: streams need %.0f B/s for %d peer(s), over %.0f%% of its "
                        "budget %.0f B/s: slowed to %.0f%%", link.name, wanted + fixed, n_dest,
                        100 * STREAM_SHARE, link.budget, 100 * factor)
        self._plans[link] = (key, factor)
        return factor

    def interval_us(self, msg_id: int, link: Link) -> int:
        """The interval in force for `msg_id` on `link` (after budget scaling), -1 if off."""
        self._plan(link, max(1, len(link.destinations())))
        slot = self._slots[link][msg_id]
        return -1 if slot.period == 0.0 else min(round(slot.in_force * 1e6), _INT32_MAX)

    # -- commands ----------------------------------------------------------------------------
    def _cmd_set_interval(self, cmd: Command):
        msg_id, interval = cmd.p1, cmd.p2
        if not (math.isfinite(msg_id) and math.isfinite(interval)):
            return denied("Message interval: NaN message id or interval")
        if interval > _INT32_MAX:       # MESSAGE_INTERVAL could not even say it
            return denied(f"Message interval {interval:g} us invalid: at most {_INT32_MAX}")
        slot = self._slots[cmd.link].get(int(msg_id))
        if slot is None:
            return unsupported(self._unserved.get(int(msg_id), ""))
        self._rates_version += 1
        if interval == -1:
            slot.set_rate(0.0, self.clock.t)
        elif interval == 0:
            slot.set_rate(slot.stream.default_hz, self.clock.t)
        elif interval > 0:
            slot.set_rate(1e6 / max(interval, 1.0), self.clock.t)
        else:
            return denied(f"Message interval {interval:g} us invalid: use -1, 0 or > 0")
        # Answer honestly: the interval in force, which the link's budget may have stretched.
        link, msg_id = cmd.link, int(msg_id)
        in_force = self.interval_us(msg_id, link)
        reason = ""
        if slot.period and in_force > round(slot.period * 1e6) + 1:
            reason = (f"{slot.stream.name}: {in_force} us in force "
                      f"({link.name} link budget {link.budget:.0f} B/s)")
        return Result(mavlink.MAV_RESULT_ACCEPTED, reason, lambda: self.conn.send(
            encode.message_interval(msg_id, in_force), link))

    def _cmd_get_interval(self, cmd: Command):
        msg_id = int(cmd.p1) if math.isfinite(cmd.p1) else -1
        if msg_id not in self._by_id:
            return unsupported(self._unserved.get(msg_id, ""))
        link = cmd.link
        return accepted(lambda: self.conn.send(
            encode.message_interval(msg_id, self.interval_us(msg_id, link)),
            link))

    def _cmd_request_message(self, cmd: Command):
        msg_id = int(cmd.p1) if math.isfinite(cmd.p1) else -1
        build = self._on_request.get(msg_id)
        if build is None and msg_id in self._by_id:
            build = self._by_id[msg_id].build
        if build is None:
            return unsupported(self._unserved.get(msg_id, ""))
        msg = build()
        if msg is None:          # nothing to report now (a position without a GPS fix)
            return Result(mavlink.MAV_RESULT_FAILED,
                          f"{_class_of(msg_id).msgname}: nothing to report now")
        link = cmd.link
        return accepted(lambda: self.conn.send(msg, link))

    def _cmd_request_caps(self, cmd: Command):
        link = cmd.link
        if cmd.p1 != 1:
            return accepted()
        return accepted(lambda: self.conn.send(self.autopilot_version(), link))

    def _cmd_get_home(self, cmd: Command):
        link = cmd.link
        return accepted(lambda: self.conn.send(self.home_position(), link))

    def set_rates(self, link: Link, names, hz: float) -> None:
        """Stream each message of `names` at `hz` (simulated; 0: off) on `link`, from now
        (ArduPilot's SRn_* and REQUEST_DATA_STREAM: vehicle/stream_rates.py)."""
        slots = self._slots[link]
        for name in names:
            slots[message_class(name).id].set_rate(hz, self.clock.t)
        self._rates_version += 1

    def _on_timesync(self, msg, link: Link) -> None:
        if msg.tc1 == 0:   # a request: answer with our (simulated) time in ns
            self.conn.send(encode.timesync(self.clock.time_usec * 1000, msg.ts1),
                           link)

    def _on_ping(self, msg, link: Link) -> None:
        if msg.target_system == 0 and msg.target_component == 0:   # a request: echo it back
            self.conn.send(encode.ping(msg.time_usec, msg.seq, msg.get_srcSystem(),
                                       msg.get_srcComponent()), link)

    def banner(self) -> list[str]:
        """The personality's banner lines, "{own}" this project's version as in
        AUTOPILOT_VERSION's flight_custom_version (where ArduPilot has its git hash)."""
        own = self._own_version().rstrip(b"\0").decode()
        return [line.format(own=own) for line in self.personality.banner]

    def _send_banner(self, link: Link) -> None:
        for line in self.banner():
            self.conn.statustext(mavlink.MAV_SEVERITY_INFO, line, link)

    def _on_param_list(self, msg, link: Link) -> None:
        # ArduPilot's handle_param_request_list sends the banner first (GCS_Param.cpp)
        if self.conn.is_for_us(msg):
            self._send_banner(link)

    def _cmd_send_banner(self, cmd: Command):
        link = cmd.link
        return accepted(lambda: self._send_banner(link))

    def _on_set_origin(self, msg, link: Link) -> None:
        # PX4 takes a new origin only before its estimator has one, and answers nothing but
        # the GPS_GLOBAL_ORIGIN stream; here the origin is --home from the first tick.
        if self.conn.is_for_us(msg):
            self.conn.statustext(mavlink.MAV_SEVERITY_WARNING, _ORIGIN_FIXED, link)

    # -- message builders --------------------------------------------------------------------
    @property
    def _s(self) -> NedState:
        return self.src.state()

    # The four pose streams (ATTITUDE at 100 Hz, ATTITUDE_QUATERNION, GLOBAL_POSITION_INT at
    # 50 Hz, LOCAL_POSITION_NED at 30 Hz) are most of what a tick sends: each reads the state
    # and the time once, straight from its source, with no helper calls per field.

    def heartbeat(self):
        c = self.src.status
        return encode.heartbeat(
            mavlink.MAV_TYPE_QUADROTOR, self.personality.autopilot, c.base_mode, c.custom_mode,
            c.system_status)

    def sys_status(self):
        c = self.src.status
        present = _SENSORS | _PREARM | mavlink.MAV_SYS_STATUS_GEOFENCE
        health = (_SENSORS & ~(0 if self.src.gps_ok() else mavlink.MAV_SYS_STATUS_SENSOR_GPS)) \
            | (_PREARM if c.armable else 0) \
            | (0 if c.fence_breached else mavlink.MAV_SYS_STATUS_GEOFENCE)
        enabled = present
        if self.personality.ardupilot_modes:
            # AC_Fence's sys_status_present / _enabled: the fences FENCE_TYPE configures, on
            # with FENCE_ENABLE 1 and an action (not report only); a breach is only seen then
            if not c.fence_present:
                present &= ~mavlink.MAV_SYS_STATUS_GEOFENCE
                health |= mavlink.MAV_SYS_STATUS_GEOFENCE
            enabled = present if c.fence_status_enabled \
                else present & ~mavlink.MAV_SYS_STATUS_GEOFENCE
        b = self.src.battery
        return encode.sys_status(
            present, enabled, health, 0, round(b.voltage * 1000), _ca(b.current),
            _percent(b.remaining), 0, 0, 0, 0, 0, 0)

    def attitude(self):
        s = self.src.state()
        p, q, r = s.rates
        return encode.attitude(self.clock.time_boot_ms, s.roll, s.pitch, s.yaw, p, q, r)

    def attitude_quaternion(self):
        s = self.src.state()
        w, x, y, z = s.quaternion
        p, q, r = s.rates
        return encode.attitude_quaternion(self.clock.time_boot_ms, w, x, y, z, p, q, r)

    def local_position_ned(self):
        src = self.src
        if not src.gps_ok():
            return None
        s = src.state()
        x, y, z = s.position
        vx, vy, vz = s.velocity
        return encode.local_position_ned(self.clock.time_boot_ms, x, y, z, vx, vy, vz)

    def _global(self, s):
        """(lat, lon, alt) of state s, computed once per state."""
        if self._global_of is not s:
            self._global_of = s
            self._global_cache = self.src.ltp.to_global(*s.position)
        return self._global_cache

    def global_position_int(self):
        src = self.src
        if not src.gps_ok():
            return None
        s = src.state()
        lat, lon, alt = self._global(s)
        vx, vy, vz = s.velocity
        return encode.global_position_int(
            self.clock.time_boot_ms, round(lat * 1e7), round(lon * 1e7), round(alt * 1000),
            round((src.status.home.position[2] - s.position[2]) * 1000),
            _cm(vx), _cm(vy), _cm(vz), _heading_cdeg(s.yaw))

    def gps_raw_int(self):
        s = self._s
        lat, lon, alt = self._global(s)
        vel = round(s.ground_speed * 100)
        cog = (round(math.degrees(math.atan2(s.velocity[1], s.velocity[0])) * 100) % 36000
               if vel > 0 else 65535)
        if not self.src.gps_ok():
            return encode.gps_raw_int(
                self.clock.time_usec, mavlink.GPS_FIX_TYPE_NO_FIX, 0, 0, 0, 65535, 65535, 0,
                65535, 0, 0, 0, 0, 0, 0)
        return encode.gps_raw_int(
            self.clock.time_usec, mavlink.GPS_FIX_TYPE_3D_FIX, round(lat * 1e7), round(lon * 1e7),
            round(alt * 1000), 70, 100, min(vel, 65534), cog, 16,
            round(alt * 1000), 300, 500, 100, 0)

    def home_position(self):
        home = self.src.status.home
        x, y, z = home.position
        lat, lon, alt = self.src.ltp.to_global(x, y, z)
        return encode.home_position(
            round(lat * 1e7), round(lon * 1e7), round(alt * 1000), x, y, z, (1.0, 0.0, 0.0, 0.0),
            0.0, 0.0, 0.0, self.clock.time_usec)

    def extended_sys_state(self):
        return encode.extended_sys_state(
            mavlink.MAV_VTOL_STATE_UNDEFINED, self.src.status.landed_state)

    def position_target_local_ned(self):
        ref = self.src.status.reference
        x, y, z = ref.position
        if ref.velocity is None:
            mask, (vx, vy, vz) = _TM_POS_YAW, (0.0, 0.0, 0.0)
        else:
            mask, (vx, vy, vz) = _TM_POS_VEL_YAW, ref.velocity
        yaw_rate = 0.0
        if ref.yaw_rate is not None and not self.personality.ardupilot_modes:   # PX4's
            mask, yaw_rate = mask & ~_TM_YAW_RATE_IGNORE, ref.yaw_rate
        return encode.position_target_local_ned(
            self.clock.time_boot_ms, mavlink.MAV_FRAME_LOCAL_NED, mask, x, y, z, vx, vy, vz,
            0.0, 0.0, 0.0, ref.yaw, yaw_rate)

    def servo_output_raw(self):
        pwm = self.src.actuators().pwm
        return encode.servo_output_raw(
            self.clock.time_usec & 0xFFFFFFFF, 0, _pwm(pwm[0]), _pwm(pwm[1]), _pwm(pwm[2]),
            _pwm(pwm[3]), 0, 0, 0, 0)

    def actuator_output_status(self):
        pwm = self.src.actuators().pwm
        values = [float(pwm[i]) for i in range(4)] + [0.0] * 28
        return encode.actuator_output_status(self.clock.time_usec, 4, values)

    def vfr_hud(self):
        s = self._s
        _, _, alt = self._global(s)
        return encode.vfr_hud(
            s.ground_speed, s.ground_speed, _heading_cdeg(s.yaw) // 100,
            round(100.0 * min(max(self.src.actuators().thrust_fraction, 0.0), 1.0)), alt,
            -s.velocity[2])

    def system_time(self):
        return encode.system_time(self.clock.unix_usec, self.clock.time_boot_ms)

    def battery_status(self):
        b = self.src.battery
        cells = b.config.cells
        # 65535: no such cell; the pack voltage is the sum of the cells shown.
        voltages = [round(b.cell_voltage * 1000)] * cells + [65535] * (10 - cells)
        left = b.time_remaining
        return encode.battery_status(
            0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767, voltages,
            _ca(b.current), round(b.consumed_mah), round(b.energy_j / 100.0),   # hJ
            _percent(b.remaining), 0 if left is None else max(1, round(left)),   # 0: no estimate
            int(b.charge_state))

    def odometry(self):
        """As PX4's ODOMETRY stream: pose in LOCAL_NED, velocity in the body FRD frame (the
        child frame), covariances unknown (NaN), PX4's own estimator."""
        src = self.src
        if not src.gps_ok():
            return None
        s = src.state()
        # v_body = R^T v_ned, R the body-to-NED rotation of the attitude
        vx, vy, vz = (rotation_from_euler(s.roll, s.pitch, s.yaw).T @ s.velocity).tolist()
        n, e, d = s.position
        p, q, r = s.rates
        return encode.odometry(
            self.clock.time_usec, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD,
            n, e, d, s.quaternion, vx, vy, vz, p, q, r, _NAN_COVARIANCE, _NAN_COVARIANCE,
            0, mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT)

    def highres_imu(self):
        """The plant's IMU in the body FRD frame (the module docstring has what each field
        is): accelerometer m/s^2 (about (0, 0, -9.81) at hover), gyroscope rad/s,
        magnetometer gauss, pressures hPa, pressure altitude m, temperature degC."""
        src = self.src
        if src.specific_force is None:
            return None
        s = src.state()
        rt = rotation_from_euler(s.roll, s.pitch, s.yaw).T     # NED to body: R^T
        ax, ay, az = (rt @ src.specific_force()).tolist()
        mx, my, mz = (rt @ MAG_FIELD_NED).tolist()
        p, q, r = s.rates
        _, _, alt = self._global(s)
        pressure, kelvin = _standard_atmosphere(alt)
        vn, ve, vd = s.velocity
        dynamic = 0.5 * pressure / (_R_AIR * kelvin) * (vn * vn + ve * ve + vd * vd)
        return encode.highres_imu(
            self.clock.time_usec, ax, ay, az, p, q, r, mx, my, mz, pressure / 100.0,
            dynamic / 100.0, alt, kelvin - 273.15, _IMU_FIELDS, 0)

    def gps_global_origin(self):
        """The local frame's origin (--home), set at boot: time_usec is the boot's UTC."""
        ltp = self.src.ltp
        return encode.gps_global_origin(round(ltp.lat * 1e7), round(ltp.lon * 1e7),
                                        round(ltp.alt * 1000), int(self.clock.unix_at_boot * 1e6))

    def flight_information(self):
        """Times since boot, as the message defines them (its *_utc names notwithstanding):
        arming (us), takeoff (us), landing (ms), 0 until they happen and reset on arming (a
        takeoff after a landing without disarm: the new takeoff's time, landing 0 again);
        flight_uuid is the flight number, armings since boot (PX4 counts in COM_FLIGHT_UUID)."""
        return encode.flight_information(self.clock.time_boot_ms, self._armed_us,
                                         self._takeoff_us, self._flights, self._landing_ms)

    def orbit_execution_status(self):
        """As PX4's stream of FlightTaskOrbit's orbit_status: the radius signed (+ clockwise),
        the centre's lat/lon (degE7) in MAV_FRAME_GLOBAL and the circle's altitude AMSL; None
        (nothing sent) when not orbiting."""
        orbit = getattr(self.src.status, "orbit", None)
        if orbit is None:
            return None
        radius, x, y, z = orbit
        lat, lon, alt = self.src.ltp.to_global(x, y, z)
        return encode.orbit_execution_status(self.clock.time_usec, radius,
                                             mavlink.MAV_FRAME_GLOBAL, round(lat * 1e7),
                                             round(lon * 1e7), alt)

    def timesync_request(self):
        return encode.timesync(0, self.clock.time_usec * 1000)

    def autopilot_version(self):
        # flight_sw_version (major<<24 | minor<<16 | patch<<8 | type, 255 = release) names the
        # PX4 release whose MAVLink behaviour this vehicle follows: QGC's PX4 plugin raises a
        # modal "upgrade your firmware" below 1.4.1, and 0 reads as "unknown" (-1.-1.-1).
        # This project's own version travels in flight_custom_version as ASCII.
        # With the ArduPilot personality the ArduCopter release it follows (personality.py).
        major, minor, patch = self.personality.firmware or PX4_COMPAT
        sw = (major << 24) | (minor << 16) | (patch << 8) | 255
        own = self._own_version()
        uid = 0x464F534D_00000000 | self.conn.sysid    # "FOSM", unique per instance
        return encode.autopilot_version(
            self.personality.capabilities, sw, 0, 0, 0, list(own), [0] * 8, [0] * 8, 0, 0, uid)

    def _own_version(self) -> bytes:
        """This project's version as 8 ASCII bytes ("fosmc010"), zero-padded."""
        return ("fosmc" + "".join(str(v) for v in self.version)).encode()[:8].ljust(8, b"\0")

    # -- ArduPilot's messages (ARDUPILOT_MESSAGES; the module docstring says what each is) --
    def ekf_status_report(self):
        flags = _EKF_GOOD if self.src.gps_ok() else _EKF_NO_FIX
        return encode.ekf_status_report(flags, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    def vibration(self):
        return encode.vibration(self.clock.time_usec, 0.0, 0.0, 0.0, 0, 0, 0)

    def nav_controller_output(self):
        s = self.src.state()
        c = self.src.status
        ref = c.reference
        goal = getattr(c.mode, "goal", None) if c.nav is NavState.AUTO_MISSION else None
        if c.nav is NavState.AUTO_RTL:
            goal = c.home.position
        gx, gy, _ = goal if goal is not None else ref.position
        n, e, d = s.position
        dn, de = gx - n, gy - e
        dist = math.hypot(dn, de)
        bearing = round(math.degrees(math.atan2(de, dn))) % 360 if dist > 0.0 else 0
        xtrack = 0.0
        if ref.velocity is not None:
            vn, ve, _ = ref.velocity
            speed = math.hypot(vn, ve)
            if speed > 0.0:       # the vehicle's offset from the reference across its track
                xtrack = ((n - ref.position[0]) * ve - (e - ref.position[1]) * vn) / speed
        return encode.nav_controller_output(
            math.degrees(s.roll), math.degrees(s.pitch), round(math.degrees(wrap_pi(ref.yaw))),
            bearing, min(round(dist), 65535), d - ref.position[2], 0.0, xtrack)

    def rc_channels(self):
        return encode.rc_channels(self.clock.time_boot_ms, 0, *([0] * 18), 255)

    def ahrs2(self):
        s = self.src.state()
        if not self.src.gps_ok():
            return encode.ahrs2(s.roll, s.pitch, s.yaw, 0.0, 0, 0)
        lat, lon, alt = self._global(s)
        return encode.ahrs2(s.roll, s.pitch, s.yaw, alt, round(lat * 1e7), round(lon * 1e7))

    def raw_imu(self):
        """HIGHRES_IMU's readings in RAW_IMU's units, as ArduPilot scales them: mG, mrad/s,
        mgauss, and the temperature in cdegC."""
        imu = self.highres_imu()
        if imu is None:
            return None
        m = imu.message()
        acc = [_int16(1000.0 * a / _G) for a in (m.xacc, m.yacc, m.zacc)]
        gyro = [_int16(1000.0 * w) for w in (m.xgyro, m.ygyro, m.zgyro)]
        mag = [_int16(1000.0 * b) for b in (m.xmag, m.ymag, m.zmag)]
        return encode.raw_imu(m.time_usec, *acc, *gyro, *mag, 0, _int16(100.0 * m.temperature))

    def scaled_pressure(self):
        _, _, alt = self._global(self.src.state())
        pressure, kelvin = _standard_atmosphere(alt)
        return encode.scaled_pressure(self.clock.time_boot_ms, pressure / 100.0, 0.0,
                                      _int16(100.0 * (kelvin - 273.15)), 0)


def _class_of(msg_id: int):
    """pymavlink's class of `msg_id`: common's, else ArduPilot's dialect's."""
    cls = mavlink.mavlink_map.get(msg_id)
    return cls if cls is not None else _apm.mavlink_map[msg_id]


def _int16(v: float) -> int:
    """A value rounded into int16, saturated."""
    return max(-32768, min(32767, round(v)))


_R_AIR = 287.05287     # J/(kg K), dry air (ISA)


def _standard_atmosphere(alt: float) -> tuple[float, float]:
    """(pressure Pa, temperature K) of the ISA troposphere at `alt` m above mean sea level:
    15 degC and 101325 Pa at sea level, -6.5 K per km (the formula PX4's baro altitude
    inverts)."""
    kelvin = 288.15 - 0.0065 * alt
    return 101325.0 * (kelvin / 288.15) ** 5.255877, kelvin


def _heading_cdeg(yaw: float) -> int:
    """A NED yaw (rad) to the 0..35999 cdeg heading of GLOBAL_POSITION_INT and VFR_HUD."""
    return round(math.degrees(yaw) * 100.0) % 36000


def _cm(v: float) -> int:
    """m/s to the int16 cm/s of GLOBAL_POSITION_INT, saturated."""
    c = round(v * 100.0)      # compared, not max(min()): three a GLOBAL_POSITION_INT, 50 Hz
    return c if -32767 <= c <= 32767 else (32767 if c > 0 else -32767)


def _ca(amps: float) -> int:
    """A to the int16 cA of SYS_STATUS and BATTERY_STATUS, saturated."""
    return max(0, min(32767, round(amps * 100.0)))


def _percent(fraction: float) -> int:
    """State of charge 0..1 to MAVLink's battery_remaining %, to the nearest per cent (as
    recent PX4; older releases round up)."""
    return max(0, min(100, round(fraction * 100.0)))


def _pwm(v: float) -> int:
    return max(0, min(65535, round(float(v)))) if math.isfinite(v) else 0

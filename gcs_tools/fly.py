"""Fly a mission end to end and summarise it: the engine behind `fosmc-gcs fly`.

    summary = fly_mission(gl, items, offboard=False, progress=True)
    print(summary.table())

AUTO.MISSION: upload, arm, switch to MISSION, follow MISSION_CURRENT / MISSION_ITEM_REACHED,
wait until landed and disarmed (or the last item reached for missions that end in the air).
`offboard=True` flies the same navigation items as streamed SET_POSITION_TARGET_LOCAL_NED
setpoints instead: takeoff by command, each waypoint held until within its acceptance radius for
its hold time (simulated seconds), in the order the vehicle would fly them (DO_JUMP loops
unrolled: mission.visit_order), then NAV_LAND. A waypoint's yaw (param4, degrees) is sent;
without one the heading is held.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

from pymavlink import mavutil

from .link import GroundError, GroundLink
from vehicle.frames import LocalTangentPlane

from .mission import MissionItem, upload, visit_order

mavlink = mavutil.mavlink

__all__ = ["FlightSummary", "fly_mission", "home_of", "global_to_ned", "not_px4", "LOST_AFTER"]

# Wall seconds without a vehicle HEARTBEAT after which the flight is failed: MAVSDK's rule for
# dropping a system (its heartbeats come at 1 Hz of wall time at any speedup).
LOST_AFTER = 3.0


@dataclass
class FlightSummary:
    """What a flight did: durations in simulated seconds, errors in metres, tilt in degrees.

    arrival_errors: (seq, m) per waypoint / LOITER_TIME item. In AUTO.MISSION the closest
    approach while the item was current (a fly-through waypoint is left at its acceptance
    radius); offboard, the distance after the hold."""

    ok: bool
    reason: str
    duration: float = 0.0
    arrival_errors: list[tuple[int, float]] = field(default_factory=list)
    max_tilt_deg: float = 0.0
    energy_proxy: float = 0.0

    def table(self) -> str:
        if not self.ok:
            return f"flight: FAILED ({self.reason})"
        lines = [f"flight: OK ({self.reason})",
                 f"duration          {self.duration:9.2f} s (simulated)",
                 f"max tilt          {self.max_tilt_deg:9.2f} deg",
                 f"energy proxy      {self.energy_proxy:9.2f} s (integral of mean throttle)"]
        for seq, err in self.arrival_errors:
            lines.append(f"item {seq:3d} arrival error {err:8.3f} m")
        return "\n".join(lines)


def home_of(gl: GroundLink, timeout: float = 5.0) -> tuple[float, float, float]:
    """The vehicle's home (lat, lon in degrees, alt AMSL in metres)."""
    m = gl.msg("HOME_POSITION")
    if m is None:
        gl.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
        m = gl.wait_message("HOME_POSITION", timeout)
    return m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1000.0


def not_px4(gl: GroundLink) -> str | None:
    """Why `fly` will not fly this vehicle (its HEARTBEAT's autopilot is not PX4: the modes and
    mission conventions it uses are PX4's), or None."""
    hb = gl.msg("HEARTBEAT")
    if hb is None or hb.autopilot == mavlink.MAV_AUTOPILOT_PX4:
        return None
    enum = mavlink.enums["MAV_AUTOPILOT"]
    name = enum[hb.autopilot].name if hb.autopilot in enum else str(hb.autopilot)
    return (f"vehicle {hb.get_srcSystem()} is {name} (HEARTBEAT autopilot {hb.autopilot}): "
            f"fly flies PX4 vehicles only (MAV_AUTOPILOT_PX4, "
            f"{mavlink.MAV_AUTOPILOT_PX4}); nothing uploaded or commanded")


def _watchdog(gl: GroundLink, also=None):
    """A tick for GroundLink.streaming that fails the flight (GroundError) once the vehicle's
    heartbeat is LOST_AFTER wall seconds old, then calls `also` (a setpoint stream).

    The tick runs before each receive: after a pause of the ground itself (more than 0.5 s
    between polls: a loaded host, a slow step) the age counts from the end of the pause, so
    that the heartbeats queued meanwhile are read before the vehicle is taken for lost."""
    last = [time.monotonic(), time.monotonic()]       # the previous tick, the last resume

    def tick():
        now = time.monotonic()
        if now - last[0] > 0.5:
            last[1] = now
        last[0] = now
        age = min(gl.heartbeat_age(), now - last[1])
        if age > LOST_AFTER:
            raise GroundError(f"lost the vehicle: no HEARTBEAT for {gl.heartbeat_age():.1f} s "
                              "(wall)")
        if also is not None:
            also()
    return tick


def global_to_ned(home, lat: float, lon: float, up: float) -> tuple[float, float, float]:
    """Local NED (m) of a point given in degrees and metres above home (the vehicle's
    projection, vehicle.frames.LocalTangentPlane)."""
    return LocalTangentPlane(*home).to_local(lat, lon, home[2] + up)


class _Monitor:
    """Accumulates max tilt and the throttle integral from the telemetry the link receives."""

    def __init__(self, gl: GroundLink):
        self.gl, self.max_tilt, self.energy = gl, 0.0, 0.0
        self._t = None

    def update(self) -> None:
        att, servo = self.gl.msg("ATTITUDE"), self.gl.msg("SERVO_OUTPUT_RAW")
        if att is not None:
            tilt = math.degrees(math.acos(max(-1.0, min(1.0, math.cos(att.roll) * math.cos(att.pitch)))))
            self.max_tilt = max(self.max_tilt, tilt)
        if servo is not None:
            t = servo.time_usec / 1e6
            if self._t is not None and t > self._t:
                pwm = [servo.servo1_raw, servo.servo2_raw, servo.servo3_raw, servo.servo4_raw]
                thr = sum(max(0.0, (p - 1000) / 1000.0) for p in pwm) / 4.0
                self.energy += thr * (t - self._t)
            self._t = t


def _position_error(gl: GroundLink, target_ned) -> float:
    p = gl.position_ned()
    return math.dist(p, target_ned) if p is not None else math.inf


_AMSL_FRAMES = (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT)


def _targets(items: list[MissionItem], home):
    """Local NED targets of the navigation items that have a position, by sequence number."""
    out = {}
    for seq, it in enumerate(items):
        if it.command in (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_LOITER_TIME):
            up = it.z - home[2] if it.frame in _AMSL_FRAMES else it.z
            out[seq] = global_to_ned(home, it.x, it.y, up)
    return out


def fly_mission(gl: GroundLink, items: list[MissionItem], offboard: bool = False,
                progress: bool = True, timeout: float = 600.0) -> FlightSummary:
    """Fly `items` on the connected vehicle; never raises for a failed flight, reports it
    (a vehicle that is not PX4 is refused before anything is sent: not_px4)."""
    why = not_px4(gl)
    if why is not None:
        return FlightSummary(False, why)
    gl.streaming(_watchdog(gl))
    try:
        gl.wait_health()
        home = home_of(gl)
        mon = _Monitor(gl)
        t_start = gl.sim_time()
        if offboard:
            errors = _fly_offboard(gl, items, home, mon, progress, timeout)
        else:
            errors = _fly_auto(gl, items, home, mon, progress, timeout)
        return FlightSummary(True, "mission complete", gl.sim_time() - t_start, errors,
                             mon.max_tilt, mon.energy)
    except GroundError as e:
        return FlightSummary(False, str(e))
    finally:
        gl.streaming(None)


def _bar(total: int, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, unit="item", disable=not enabled, leave=False)


def _fly_auto(gl, items, home, mon, progress, timeout):
    """AUTO.MISSION. A waypoint's arrival error is its closest approach while it was the
    current item, up to the first position sample after its MISSION_ITEM_REACHED: the vehicle
    judges arrival on its own state, and the last sample before the announcement can be one
    stream period (33 ms at LOCAL_POSITION_NED's 30 Hz) older than the arrival.

    The flight fails (GroundError) as soon as the vehicle disarms, or leaves MISSION once seen
    armed in it, before the mission is finished (MISSION_CURRENT's state COMPLETE, or its
    last item reached): a mission item it cannot fly makes it hold in LOITER, then disarm."""
    upload(gl, items)
    targets = _targets(items, home)
    gl.arm()
    gl.set_mode("MISSION")
    closest: dict[int, float] = {}
    reached: list[int] = []
    closing: set[int] = set()     # reached, waiting for one more position sample
    ends_on_ground = items[-1].command in (mavlink.MAV_CMD_NAV_LAND,
                                           mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)
    t_end = time.monotonic() + timeout
    finished = disarmed = seen_mission = False

    def failed(what: str) -> GroundError:
        return GroundError(f"{what} before the mission finished ({len(reached)} of {len(items)} "
                           f"items reached; last vehicle text: {gl.last_text()!r})")
    # a DO_JUMP is never announced as reached (PX4), nor is an item a second time
    with _bar(sum(it.command != mavlink.MAV_CMD_DO_JUMP for it in items), progress) as bar:
        while True:
            m = gl.poll()
            mon.update()
            typ = m.get_type() if m is not None else None
            if typ == "LOCAL_POSITION_NED":
                p = (m.x, m.y, m.z)
                active = next((k for k in targets if k not in reached), None)
                for k in closing | ({active} if active is not None else set()):
                    closest[k] = min(closest.get(k, math.inf), math.dist(p, targets[k]))
                closing.clear()
            elif typ == "MISSION_ITEM_REACHED" and m.seq not in reached:
                reached.append(m.seq)
                bar.update(1)
                if m.seq in targets:
                    closing.add(m.seq)
            elif typ == "MISSION_CURRENT" and seen_mission \
                    and m.mission_state == mavlink.MISSION_STATE_COMPLETE:
                finished = True     # latched: disarming after the landing rewinds it to item 0
            elif typ == "HEARTBEAT":
                # polled after the ACKs of arm and set_mode, so it shows their result or what
                # came after: a disarmed one is a disarm, another mode a takeover, even one too
                # quick for an armed MISSION heartbeat to show first
                disarmed = not gl.armed
                seen_mission = True
            finished |= len(items) - 1 in reached
            done_air = not ends_on_ground and finished and not closing
            done_ground = ends_on_ground and finished and not gl.armed \
                and gl.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
            if done_air or done_ground:
                return [(k, closest.get(k, math.inf)) for k in targets if k in reached]
            if not finished and disarmed:
                raise failed("the vehicle disarmed")
            if not finished and seen_mission and gl.mode != "MISSION":
                # the newest HEARTBEAT may have come in while something else read the link
                # (the monitor, a wait): a disarmed one is still a disarm, not a takeover
                raise failed("the vehicle disarmed" if not gl.armed
                             else f"vehicle left the mission: mode {gl.mode}")
            if time.monotonic() > t_end:
                raise GroundError(f"mission not finished after {timeout} s "
                                  f"({len(reached)} of {len(items)} items reached)")


def _fly_offboard(gl, items, home, mon, progress, timeout):
    targets = _targets(items, home)
    visits = [seq for seq in visit_order(items) if seq in targets]
    takeoff = next((it for it in items if it.command == mavlink.MAV_CMD_NAV_TAKEOFF), None)
    takeoff_alt = None
    if takeoff is not None:  # metres above home; NAV_TAKEOFF's param 7 is AMSL
        takeoff_alt = takeoff.z - home[2] if takeoff.frame in _AMSL_FRAMES else takeoff.z
    errors: list[tuple[int, float]] = []
    current = {"sp": None}
    last_send, sent = [0.0], [0]
    at_offboard = [None]     # the newest HEARTBEAT once OFFBOARD was accepted

    def check_offboard():
        # a heartbeat newer than the ACK of OFFBOARD shows its result or what came after
        hb = gl.msg("HEARTBEAT", fresh=False)
        if at_offboard[0] is None or hb is at_offboard[0]:
            return
        what = "the vehicle disarmed" if not gl.armed else \
            f"vehicle left offboard: mode {gl.mode}" if gl.mode != "OFFBOARD" else None
        if what is not None:
            raise GroundError(f"{what} before the flight finished ({len(errors)} of "
                              f"{len(visits)} points reached; last vehicle text: "
                              f"{gl.last_text()!r})")

    def stream():
        check_offboard()
        now = time.monotonic()
        if current["sp"] is not None and now - last_send[0] >= 0.05:  # 20 Hz like MAVSDK
            last_send[0] = now
            sent[0] += 1
            gl.send_position_target(*current["sp"])

    gl.arm()
    if takeoff_alt is not None:
        gl.takeoff(home[2] + takeoff_alt)
        gl.wait(lambda: (gl.position_ned() or (0, 0, 0))[2] < -0.9 * takeoff_alt, timeout,
                f"takeoff to {takeoff_alt} m")
    p = gl.position_ned()
    yaw = gl.msg("ATTITUDE").yaw if gl.msg("ATTITUDE") else 0.0
    current["sp"] = (p[0], p[1], p[2], yaw)
    gl.streaming(_watchdog(gl, stream))
    try:
        # PX4 refuses OFFBOARD until setpoints are streaming: send a few first.
        gl.wait(lambda: sent[0] >= 5, 5.0, "the setpoint stream to start")
        gl.set_mode("OFFBOARD")
        at_offboard[0] = gl.msg("HEARTBEAT", fresh=False)
        with _bar(len(visits), progress) as bar:
            for seq in visits:
                it, ned = items[seq], targets[seq]
                hold = it.params[0]  # hold time for NAV_WAYPOINT, loiter time for LOITER_TIME
                radius = it.params[1] if it.params[1] > 0 else 0.1
                # param4 is a heading in degrees for a waypoint; LOITER_TIME's is an exit flag
                given = it.command == mavlink.MAV_CMD_NAV_WAYPOINT and math.isfinite(it.params[3])
                y = math.radians(it.params[3]) if given else yaw
                current["sp"] = (*ned, y)
                gl.wait(lambda: (mon.update(), _position_error(gl, ned) <= radius)[1], timeout,
                        f"arrival at item {seq} within {radius} m")
                t_hold = gl.sim_time() + hold
                gl.wait(lambda: (mon.update(), gl.sim_time() >= t_hold)[1], timeout,
                        f"hold at item {seq}")
                errors.append((seq, _position_error(gl, ned)))
                bar.update(1)
    finally:
        gl.streaming(_watchdog(gl))
    if items[-1].command in (mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH):
        if items[-1].command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            gl.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)
        else:
            gl.land()
        gl.wait(lambda: (mon.update(), not gl.armed
                         and gl.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND)[1],
                timeout, "landed and disarmed")
    return errors

"""The offboard microservice: SET_POSITION_TARGET_LOCAL_NED in, a Reference out.

type_mask bits (set = ignore): X 1, Y 2, Z 4, VX 8, VY 16, VZ 32, AX 64, AY 128, AZ 256,
FORCE 512, YAW 1024, YAW_RATE 2048. Per axis: a position (with the velocity as feed-forward
when both are given), else a velocity (integrated into the position reference), else an
acceleration (PX4's acceleration setpoint, MAVSDK's set_acceleration_ned: integrated into the
reference's velocity, from the vehicle's velocity when the axis began so, and that into its
position), else hold. Yaw: an angle (held: a rate given with it is not fed forward), else
a rate (integrated, and fed forward: the heading turns with it without the command filter's
lag, as PX4 feeds its yawspeed setpoint forward), else hold (PX4, given neither,
takes the heading it has as its yaw setpoint, as with MAVSDK's acceleration setpoint, which
ignores both: the same while the vehicle holds its heading). An acceleration on an axis that
also has a position or a velocity is fed forward with it (the science's reference shaping then
follows a curved setpoint stream without lag). Force setpoints (FORCE with an acceleration)
and a type_mask that ignores everything are refused.

A reference moved by a velocity or an acceleration leads the vehicle by at most CARROT_LEAD
(carrot_step), an integrated acceleration's velocity leads the vehicle's by at most
VELOCITY_LEAD (nothing winds up while the speed limits hold the vehicle back), its speed is at
most MAX_SPEED per axis, and it stops, without feed-forward, at
the limits POSCTL's held point has (limits.py: MAX_ALTITUDE up, MAX_HORIZONTAL from the
origin), saying so once a stretch ("Offboard: held at ..."); an integrated acceleration also
stops at the ground.

Frames: LOCAL_NED (1) as is; LOCAL_OFFSET_NED (7) position relative to the vehicle;
BODY_NED (8) and BODY_OFFSET_NED (9) rotated by the current heading, position relative to the
vehicle (MAVSDK's body velocity uses 8 with forward, right, down).

SET_POSITION_TARGET_GLOBAL_INT (taken once `take_global` is called, as the vehicle does for
both personalities: PX4's offboard and ArduPilot's GUIDED) is the same setpoint with lat_int/lon_int (degE7) and alt in frames GLOBAL_INT (5,
AMSL), GLOBAL_RELATIVE_ALT_INT (6) and GLOBAL_TERRAIN_ALT_INT (11, the ground is flat: as 6);
it is turned into LOCAL_NED and checked as above.

A setpoint with a non-finite used field, or out of range, is refused with a STATUSTEXT (at most
one per simulated second) and the last valid one stays in force. The setpoints PX4 also takes
but this vehicle does not fly (SET_ATTITUDE_TARGET: attitude, body rates and thrust;
SET_ACTUATOR_CONTROL_TARGET) are refused the same way: they never count as setpoints, so the
COM_OF_LOSS_T failsafe acts on a stream of them. Arrival times are simulated
time: the commander's COM_OF_LOSS_T failsafe reads `last_valid_time`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .clock import SimClock
from .limits import MAX_ALTITUDE, MAX_HORIZONTAL, hold_in_range
from .link import Connection, Link, mavlink
from .state import Reference, NedState

__all__ = ["Setpoint", "Offboard", "parse_setpoint", "carrot_step"]

IGNORE_X, IGNORE_Y, IGNORE_Z = 1, 2, 4
IGNORE_VX, IGNORE_VY, IGNORE_VZ = 8, 16, 32
IGNORE_AX, IGNORE_AY, IGNORE_AZ = 64, 128, 256
FORCE = 512
IGNORE_YAW, IGNORE_YAW_RATE = 1024, 2048

MAX_SPEED = 30.0            # m/s, any axis
MAX_YAW_RATE = 2.0 * math.pi  # rad/s
MAX_ACCELERATION = 20.0     # m/s^2, any axis
CARROT_LEAD = 2.0           # m: a velocity reference may lead the vehicle by at most this
VELOCITY_LEAD = 1.0         # m/s: an integrated acceleration may lead the vehicle's velocity so
# PX4's offboard setpoint messages that are not flown here (refused with a STATUSTEXT)
UNFLOWN = ("SET_ATTITUDE_TARGET", "SET_ACTUATOR_CONTROL_TARGET")


def carrot_step(carrot: float, v: float, dt: float, position: float) -> float:
    """One axis of a velocity reference's point: moved v * dt, at most CARROT_LEAD from the
    vehicle's `position` (offboard velocity setpoints, POSCTL's sticks)."""
    lead = carrot + v * dt - position
    return position + max(-CARROT_LEAD, min(CARROT_LEAD, lead))


@dataclass(frozen=True)
class Setpoint:
    """A validated setpoint in LOCAL_NED; NaN marks what is not controlled."""

    position: tuple[float, float, float]
    velocity: tuple[float, float, float]
    yaw: float
    yaw_rate: float
    acceleration: tuple[float, float, float] = (math.nan, math.nan, math.nan)


class SetpointError(ValueError):
    pass


def parse_setpoint(msg, state: NedState) -> Setpoint:
    """A SET_POSITION_TARGET_LOCAL_NED as a LOCAL_NED Setpoint, or SetpointError saying why."""
    mask = msg.type_mask
    frame = msg.coordinate_frame
    if frame not in (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
                     mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED):
        raise SetpointError(f"frame {frame} unsupported: use 1, 7, 8 or 9")
    pos = [math.nan if mask & bit else v
           for bit, v in ((IGNORE_X, msg.x), (IGNORE_Y, msg.y), (IGNORE_Z, msg.z))]
    vel = [math.nan if mask & bit else v
           for bit, v in ((IGNORE_VX, msg.vx), (IGNORE_VY, msg.vy), (IGNORE_VZ, msg.vz))]
    acc = [math.nan if mask & bit else v
           for bit, v in ((IGNORE_AX, msg.afx), (IGNORE_AY, msg.afy), (IGNORE_AZ, msg.afz))]
    acc_used = any(not (mask & bit) for bit in (IGNORE_AX, IGNORE_AY, IGNORE_AZ))
    yaw = math.nan if mask & IGNORE_YAW else msg.yaw
    yaw_rate = math.nan if mask & IGNORE_YAW_RATE else msg.yaw_rate
    for name, used, value in (("x", not mask & IGNORE_X, msg.x), ("y", not mask & IGNORE_Y, msg.y),
                              ("z", not mask & IGNORE_Z, msg.z),
                              ("vx", not mask & IGNORE_VX, msg.vx),
                              ("vy", not mask & IGNORE_VY, msg.vy),
                              ("vz", not mask & IGNORE_VZ, msg.vz),
                              ("afx", not mask & IGNORE_AX and not mask & FORCE, msg.afx),
                              ("afy", not mask & IGNORE_AY and not mask & FORCE, msg.afy),
                              ("afz", not mask & IGNORE_AZ and not mask & FORCE, msg.afz),
                              ("yaw", not mask & IGNORE_YAW, msg.yaw),
                              ("yaw_rate", not mask & IGNORE_YAW_RATE, msg.yaw_rate)):
        if used and not math.isfinite(value):
            raise SetpointError(f"{name} is {value}")
    if acc_used and mask & FORCE:
        raise SetpointError("force setpoints unsupported")
    if not acc_used and all(math.isnan(v) for v in pos + vel) and math.isnan(yaw) \
            and math.isnan(yaw_rate):
        raise SetpointError(f"type_mask {mask} ignores everything")
    if frame in (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED):
        pos[:2] = _body_to_local(pos[0], pos[1], state.yaw)
        vel[:2] = _body_to_local(vel[0], vel[1], state.yaw)
        acc[:2] = _body_to_local(acc[0], acc[1], state.yaw)
    if frame != mavlink.MAV_FRAME_LOCAL_NED:
        pos = [p + float(state.position[i]) for i, p in enumerate(pos)]
    for i, p in enumerate(pos[:2]):
        if math.isfinite(p) and abs(p) > MAX_HORIZONTAL:
            raise SetpointError(f"{'xy'[i]} = {p:.1f} m beyond {MAX_HORIZONTAL:.0f} m")
    if math.isfinite(pos[2]) and not (-MAX_ALTITUDE <= pos[2] <= 0.0):
        raise SetpointError(f"z = {pos[2]:.2f} m outside [{-MAX_ALTITUDE:.0f}, 0] (NED, ground 0)")
    for i, v in enumerate(vel):
        if math.isfinite(v) and abs(v) > MAX_SPEED:
            raise SetpointError(f"v{'xyz'[i]} = {v:.1f} m/s beyond {MAX_SPEED:.0f} m/s")
    if math.isfinite(yaw_rate) and abs(yaw_rate) > MAX_YAW_RATE:
        raise SetpointError(f"yaw_rate {yaw_rate:.2f} rad/s beyond {MAX_YAW_RATE:.2f}")
    for i, a in enumerate(acc):
        if math.isfinite(a) and abs(a) > MAX_ACCELERATION:
            raise SetpointError(f"af{'xyz'[i]} = {a:.1f} m/s^2 beyond {MAX_ACCELERATION:.0f}")
    return Setpoint(tuple(pos), tuple(vel), yaw, yaw_rate, tuple(acc))


class Offboard:
    """Receives setpoints and, while the commander is in OFFBOARD, turns them into references."""

    def __init__(self, conn: Connection, clock: SimClock, state: Callable[[], NedState]):
        """`state()`: the vehicle's state now (body frames are rotated by its heading)."""
        self.conn = conn
        self.clock = clock
        self._state = state
        self.setpoint: Setpoint | None = None
        self.last_valid_time = -math.inf   # s, simulated
        self.received = 0
        self.refused = 0
        self.acc_fed = 0   # setpoints whose acceleration was fed forward
        self.accepted = 0  # valid setpoints: a velocity moves the loop's point on from each
        self._last_report = -math.inf
        self._carrot = np.zeros(3)
        self._carrot_yaw = 0.0
        self._acc_velocity = [math.nan] * 3   # m/s, axes flying an acceleration only
        self._at_limit = False                # the last reference was stopped at a limit
        conn.subscribe("SET_POSITION_TARGET_LOCAL_NED", self._on_setpoint)
        for name in UNFLOWN:
            conn.subscribe(name, self._on_unflown)

    def take_global(self, to_local: Callable[[float, float, float], tuple],
                    home_alt: Callable[[], float]) -> None:
        """Also take SET_POSITION_TARGET_GLOBAL_INT: `to_local(lat, lon, alt_amsl)` gives
        LOCAL_NED (frames.LocalTangentPlane.to_local), `home_alt()` the AMSL altitude that
        relative altitudes are above."""
        self._to_local, self._home_alt = to_local, home_alt
        self.conn.subscribe("SET_POSITION_TARGET_GLOBAL_INT", self._on_global)

    def _on_global(self, msg, link: Link) -> None:
        if not self.conn.is_for_us(msg):
            return
        frames = {mavlink.MAV_FRAME_GLOBAL_INT: 0.0,
                  mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: None,
                  mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: None}
        if msg.coordinate_frame not in frames:
            self._refuse(f"frame {msg.coordinate_frame} unsupported: use 5, 6 or 11", link)
            return
        lat, lon = msg.lat_int * 1e-7, msg.lon_int * 1e-7
        alt = msg.alt if msg.coordinate_frame == mavlink.MAV_FRAME_GLOBAL_INT \
            else msg.alt + self._home_alt()
        mask = msg.type_mask
        x = y = z = 0.0
        if not mask & (IGNORE_X | IGNORE_Y | IGNORE_Z):
            if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0 and math.isfinite(alt)):
                self._refuse(f"({lat:g}, {lon:g}, {alt:g}) is not a lat, lon, alt", link)
                return
            x, y, z = self._to_local(lat, lon, alt)
        elif mask & (IGNORE_X | IGNORE_Y | IGNORE_Z) != (IGNORE_X | IGNORE_Y | IGNORE_Z):
            self._refuse("lat, lon and alt must be used together or not at all", link)
            return
        self._on_setpoint(_LocalOf(msg, x, y, z), link)

    def _limit(self, moved: list[bool], ff: list[float], aff: list[float]) -> None:
        """Stop the axes a velocity or an acceleration moved at POSCTL's limits (MAX_ALTITUDE,
        MAX_HORIZONTAL from the origin), without feed-forward there; say so once a stretch."""
        stopped = [(k, f"the {MAX_ALTITUDE:.0f} m altitude limit" if k == 2
                    else f"{MAX_HORIZONTAL:.0f} m from the origin")
                   for k in hold_in_range(self._carrot, moved)]
        for i, _ in stopped:
            ff[i] = aff[i] = 0.0
            if not math.isnan(self._acc_velocity[i]):
                self._acc_velocity[i] = 0.0
        if stopped and not self._at_limit:
            self.conn.statustext(mavlink.MAV_SEVERITY_WARNING,
                                 f"Offboard: held at {stopped[0][1]}")
        self._at_limit = bool(stopped)

    def _refuse(self, reason: str, link: Link) -> None:
        self.received += 1
        self.refused += 1
        if self.clock.t - self._last_report >= 1.0:
            self._last_report = self.clock.t
            self.conn.statustext(mavlink.MAV_SEVERITY_WARNING,
                                 f"Offboard setpoint refused: {reason}", link)

    def _on_unflown(self, msg, link: Link) -> None:
        if self.conn.is_for_us(msg):
            self._refuse(f"{msg.get_type()} unsupported (position, velocity, acceleration "
                         "and yaw setpoints only)", link)

    def streaming(self, timeout: float) -> bool:
        """A valid setpoint arrived within the last `timeout` simulated seconds."""
        return self.clock.t - self.last_valid_time <= timeout

    def _on_setpoint(self, msg, link: Link) -> None:
        if not self.conn.is_for_us(msg):
            return
        self.received += 1
        try:
            sp = parse_setpoint(msg, self._state())
        except SetpointError as exc:
            self.refused += 1
            if self.clock.t - self._last_report >= 1.0:
                self._last_report = self.clock.t
                self.conn.statustext(mavlink.MAV_SEVERITY_WARNING,
                                     f"Offboard setpoint refused: {exc}", link)
            return
        if any(math.isfinite(a) for a in sp.acceleration):
            self.acc_fed += 1
        self.setpoint = sp
        self.accepted += 1      # the stamp of its references
        self.last_valid_time = self.clock.t

    def begin(self, state: NedState) -> None:
        """Entering OFFBOARD: uncontrolled axes hold where the vehicle is now."""
        self._carrot = np.array(state.position, dtype=float)
        self._carrot_yaw = state.yaw
        self._acc_velocity = [math.nan] * 3
        self._at_limit = False

    def reference(self, state: NedState, dt: float) -> Reference:
        """The reference for the next `dt` simulated seconds from the latest setpoint."""
        sp = self.setpoint
        if sp is None:
            return Reference(tuple(self._carrot), self._carrot_yaw)
        ff = [0.0, 0.0, 0.0]
        aff = [0.0, 0.0, 0.0]
        any_ff = any_aff = False
        moved = [False, False, False]   # by a velocity or an acceleration, not to a position
        for i in range(3):
            p, v, a = sp.position[i], sp.velocity[i], sp.acceleration[i]
            if math.isfinite(a) and (math.isfinite(p) or math.isfinite(v)):
                aff[i] = a
                any_aff = True
            if math.isfinite(p):
                self._carrot[i] = p
                if math.isfinite(v):
                    ff[i] = v
                    any_ff = True
            elif math.isfinite(v):
                self._carrot[i] = carrot_step(self._carrot[i], v, dt, float(state.position[i]))
                ff[i] = v
                any_ff = moved[i] = True
            elif math.isfinite(a):
                # an acceleration only: the velocity from the vehicle's when the axis began so
                w = self._acc_velocity[i]
                v_now = float(state.velocity[i])
                w = (v_now if math.isnan(w) else w) + a * dt
                # no wind-up while the vehicle cannot follow (its speed limit): a braking
                # command then acts within VELOCITY_LEAD / |a| instead of the whole stretch
                w = min(v_now + VELOCITY_LEAD, max(v_now - VELOCITY_LEAD, w))
                if abs(w) >= MAX_SPEED:          # at the speed cap: no more acceleration
                    w, a = math.copysign(MAX_SPEED, w), 0.0
                self._acc_velocity[i] = w
                self._carrot[i] = carrot_step(self._carrot[i], w, dt, float(state.position[i]))
                ff[i], aff[i] = w, a
                any_ff = any_aff = moved[i] = True
                continue
            self._acc_velocity[i] = math.nan     # not (or no longer) an acceleration only
        if self._carrot[2] > 0.0:
            self._carrot[2] = 0.0
            if not math.isnan(self._acc_velocity[2]):   # landed on it: nothing winds up
                self._acc_velocity[2] = ff[2] = aff[2] = 0.0
        if any(moved):
            self._limit(moved, ff, aff)
        else:
            self._at_limit = False
        yaw_rate = None
        if math.isfinite(sp.yaw):
            # an angle is held, its rate not fed forward: the loop turns its yaw point at a
            # rate until the next reference, and a repeated setpoint sends none (Plant skips
            # repeats), so yaw 1.0 with yaw_rate 0.5 would turn for as long as it is held
            self._carrot_yaw = sp.yaw
        elif math.isfinite(sp.yaw_rate):
            yaw_rate = sp.yaw_rate
            self._carrot_yaw = _wrap(self._carrot_yaw + yaw_rate * dt)
        return Reference(tuple(float(c) for c in self._carrot), self._carrot_yaw,
                         tuple(ff) if (any_ff or any_aff) else None,
                         tuple(aff) if any_aff else None, yaw_rate, self.accepted)


class _LocalOf:
    """A SET_POSITION_TARGET_GLOBAL_INT read as the LOCAL_NED message parse_setpoint takes."""

    def __init__(self, msg, x: float, y: float, z: float):
        self._msg = msg
        self.x, self.y, self.z = x, y, z
        self.coordinate_frame = mavlink.MAV_FRAME_LOCAL_NED

    def __getattr__(self, name):
        return getattr(self._msg, name)


def _body_to_local(fwd: float, right: float, yaw: float) -> list[float]:
    """A horizontal body (forward, right) vector in north, east; one given component means the
    other is 0, none given means none."""
    if math.isnan(fwd) and math.isnan(right):
        return [math.nan, math.nan]
    fwd = 0.0 if math.isnan(fwd) else fwd
    right = 0.0 if math.isnan(right) else right
    c, s = math.cos(yaw), math.sin(yaw)
    return [c * fwd - s * right, s * fwd + c * right]


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi

"""ORBIT (PX4's POSCTL/ORBIT, entered by MAV_CMD_DO_ORBIT): circle a centre at a radius, a
tangential speed and an altitude, as PX4's FlightTaskOrbit flies it.

Two phases, as PX4's: the approach, from where the mode was entered along the line to the
closest point of the circle (radially outward when the vehicle is at the centre: along its
heading) at up to MPC_XY_CRUISE, facing the centre; then the circle, the reference moving on it
at the tangential speed (+ clockwise seen from above, PX4's sign of the radius). Nothing steps:
the approach's velocity changes by at most RAMP_ACCEL per second (it slows down onto the circle
along sqrt(2 a d)), the speed on the circle ramps up at RAMP_ACCEL from what it was, the
altitude moves at up to MPC_Z_VEL_MAX with the same ramp, and the heading turns at up to
MPC_YAWRAUTO_MAX. Velocity and acceleration go to the controller as feed-forward, and on the
circle the heading's rate too (PX4's yawspeed setpoint v/r, facing the centre or along the
circle; MPC_YAWRAUTO_MAX while turning onto it; none while holding a heading), so the heading
turns with the circle instead of trailing it by the command filter's lag. A new
DO_ORBIT while orbiting changes the circle from where the reference is, with its velocity.

Headings (MAVLink's ORBIT_YAW_BEHAVIOUR): 0 the front to the centre (PX4's default,
MC_ORBIT_YAW_MOD 0), 1 the heading held when the command came, 3 the front along the circle
(tangent, the way it flies). 5 (unchanged) keeps the current one; 2 (uncontrolled) and 4 (RC
controlled) are refused by the commander: this controller always holds a heading, and there is
no RC here.
"""
from __future__ import annotations

import math
from typing import Mapping

from ..frames import wrap_pi
from ..state import NedState, Reference
from .base import Mode, NavState, Situation

__all__ = ["Orbit", "YAW_TO_CENTRE", "YAW_INITIAL", "YAW_TANGENT", "YAW_UNCHANGED",
           "RADIUS_MIN", "RADIUS_MAX", "SPEED_MAX", "CENTRIPETAL_MAX", "DEFAULT_SPEED",
           "RAMP_ACCEL"]

# ORBIT_YAW_BEHAVIOUR values flown here
YAW_TO_CENTRE, YAW_INITIAL, YAW_TANGENT, YAW_UNCHANGED = 0, 1, 3, 5
RADIUS_MIN = 1.0          # m, FlightTaskOrbit's _radius_min
RADIUS_MAX = 1000.0       # m, PX4's MC_ORBIT_RAD_MAX default (not a parameter here)
SPEED_MAX = 10.0          # m/s, FlightTaskOrbit's _velocity_max
CENTRIPETAL_MAX = 2.0     # m/s^2, FlightTaskOrbit's _acceleration_max: v <= sqrt(a r)
DEFAULT_SPEED = 1.0       # m/s, PX4's speed for a DO_ORBIT without one (clockwise)
RAMP_ACCEL = 1.0          # m/s^2 the reference's velocity changes by at most
_ON_CIRCLE = 1e-6         # m: the reference is on the new circle, no approach


def _toward(value: float, rate: float, target: float, limit: float, accel: float,
            dt: float) -> tuple[float, float]:
    """One axis moved for dt toward `target`: its rate ramped by at most accel*dt toward the
    speed that still stops there (sqrt(2 a d), at most `limit`); (value, rate) after."""
    d = target - value
    if abs(d) <= max(abs(rate) * dt, 1e-9) and abs(rate) <= 2.0 * accel * dt:
        return target, 0.0
    want = math.copysign(min(limit, math.sqrt(2.0 * accel * abs(d))), d)
    rate += max(-accel * dt, min(accel * dt, want - rate))
    return value + rate * dt, rate


class Orbit(Mode):
    nav = NavState.ORBIT

    def __init__(self, params: Mapping[str, float]):
        super().__init__()
        self.params = params
        self.centre = (0.0, 0.0)     # LOCAL_NED north, east (m)
        self.z = 0.0                 # LOCAL_NED down of the circle (m)
        self.radius = RADIUS_MIN     # m, > 0
        self.speed = DEFAULT_SPEED   # m/s tangential, + clockwise from above
        self.yaw_behaviour = YAW_TO_CENTRE
        self.heading = 0.0           # rad: the heading YAW_INITIAL holds
        self._p = (0.0, 0.0)         # the reference's north, east (m) and velocity (m/s)
        self._v = (0.0, 0.0)
        self._vz = 0.0
        self._out = (1.0, 0.0)       # unit vector from the centre when the reference is on it
        self._circling = False
        self._theta = 0.0            # rad, bearing of the reference from the centre
        self._s = 0.0                # m/s along the circle (+ clockwise)

    def enter(self, state: NedState, at: Reference | None) -> Reference | None:
        ref = super().enter(state, at)
        x, y, z = ref.position
        self._p, self.z = (x, y), z
        vel = ref.velocity or (0.0, 0.0, 0.0)
        self._v, self._vz = (vel[0], vel[1]), vel[2]
        self._circling = False
        return Reference(ref.position, ref.yaw, ref.velocity)

    def command(self, centre: tuple[float, float], z: float, radius: float, speed: float,
                yaw_behaviour: int, heading: float) -> None:
        """After enter(), or while orbiting: fly this circle (radius m > 0, speed m/s signed,
        + clockwise), from where the reference is now with its velocity."""
        if self._circling:         # the reference's velocity on the old circle, carried over
            s, th = self._s, self._theta
            self._v = (-s * math.sin(th), s * math.cos(th))
        self.centre, self.z, self.radius, self.speed = centre, z, radius, speed
        self.yaw_behaviour, self.heading = yaw_behaviour, heading
        dx, dy = self._p[0] - centre[0], self._p[1] - centre[1]
        rho = math.hypot(dx, dy)
        self._out = (dx / rho, dy / rho) if rho > 1e-9 else (math.cos(heading),
                                                                 math.sin(heading))
        if self._circling and abs(rho - radius) <= _ON_CIRCLE:
            self._theta = math.atan2(dy, dx)          # same circle: only the speed changes
        else:
            self._circling = False

    @property
    def circling(self) -> bool:
        """On the circle (the approach is over)."""
        return self._circling

    def reference(self, s: Situation) -> Reference:
        dt, prev = s.dt, s.prev
        cx, cy = self.centre
        r, a = self.radius, RAMP_ACCEL
        z, vz = _toward(prev.position[2], self._vz, self.z, self.params["MPC_Z_VEL_MAX"], a,
                        dt)
        self._vz = vz
        if not self._circling:
            x, y = self._p
            dx, dy = x - cx, y - cy
            rho = math.hypot(dx, dy)
            ux, uy = (dx / rho, dy / rho) if rho > 1e-9 else self._out
            tx, ty = cx + r * ux, cy + r * uy           # the closest point of the circle
            ex, ey = tx - x, ty - y
            dist = math.hypot(ex, ey)
            vx, vy = self._v
            if dist <= max(math.hypot(vx, vy) * dt, 1e-9):
                self._circling = True                   # on the circle: go round from here
                self._theta = math.atan2(uy, ux)
                self._s = -vx * math.sin(self._theta) + vy * math.cos(self._theta)
            else:
                want = min(self.params["MPC_XY_CRUISE"], math.sqrt(2.0 * a * dist)) / dist
                wx, wy = ex * want - vx, ey * want - vy
                dv = math.hypot(wx, wy)
                k = min(1.0, a * dt / dv) if dv > 0.0 else 0.0
                vx, vy = vx + wx * k, vy + wy * k
                self._p, self._v = (x + vx * dt, y + vy * dt), (vx, vy)
                yaw = self._slew(prev.yaw, math.atan2(-dy, -dx) if rho > 0.1 else prev.yaw,
                                 dt)
                acc = ((wx * k) / dt, (wy * k) / dt, 0.0) if dt > 0 else (0.0, 0.0, 0.0)
                return Reference((self._p[0], self._p[1], z), yaw, (vx, vy, vz), acc)
        ds = max(-a * dt, min(a * dt, self.speed - self._s))
        self._s += ds
        sp = self._s
        self._theta = wrap_pi(self._theta + sp / r * dt)
        c, sn = math.cos(self._theta), math.sin(self._theta)
        self._p = (cx + r * c, cy + r * sn)
        self._v = (-sp * sn, sp * c)
        turning = sp / r            # rad/s: the bearing's rate, the heading's once it follows
        if self.yaw_behaviour == YAW_INITIAL:
            want, turning = self.heading, None
        elif self.yaw_behaviour == YAW_TANGENT:
            want = self._theta + math.copysign(math.pi / 2, sp if sp else self.speed)
        else:
            want = self._theta + math.pi                # the front to the centre
        top, off = math.radians(self.params["MPC_YAWRAUTO_MAX"]), wrap_pi(want - prev.yaw)
        if turning is not None and abs(off) > top * dt:   # still turning onto it, at the limit
            turning = math.copysign(top, off)
        yaw = self._slew(prev.yaw, want, dt)
        at = ds / dt if dt > 0 else 0.0
        cen = sp * sp / r
        return Reference((self._p[0], self._p[1], z), yaw, (self._v[0], self._v[1], vz),
                         (-cen * c - at * sn, -cen * sn + at * c, 0.0), turning)

    def _slew(self, yaw: float, want: float, dt: float) -> float:
        """`yaw` turned toward `want` by at most MPC_YAWRAUTO_MAX for dt."""
        step = math.radians(self.params["MPC_YAWRAUTO_MAX"]) * dt
        d = wrap_pi(want - yaw)
        return wrap_pi(yaw + max(-step, min(step, d)))

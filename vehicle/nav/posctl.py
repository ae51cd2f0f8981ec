"""POSCTL: hold a point as AUTO.LOITER does, moved by MANUAL_CONTROL sticks (manual.py) as
PX4's FlightTaskManualPosition moves it.

Without sticks (none ever sent, or older than COM_RC_LOSS_T: "Manual control lost", said once)
the mode is the loiter it always was. With sticks, each axis past PX4's deadzone (MPC_HOLD_DZ
0.1, with PX4's default expo 0.6, MPC_XY_MAN_EXPO / MPC_Z_MAN_EXPO / MPC_YAW_EXPO) is a velocity
setpoint in the heading frame: pitch forward, roll right up to MPC_XY_VEL_MAX, throttle up
and down up to MPC_Z_VEL_MAX (PX4's MPC_VEL_MANUAL, MPC_Z_VEL_MAX_UP/_DN are this vehicle's
one speed limit per axis), yaw up to MPC_YAWRAUTO_MAX (PX4: MPC_MAN_Y_MAX). The held point
moves with the velocity (at most CARROT_LEAD ahead of the vehicle, as an offboard velocity
does) and stays where it is once the stick is centred. On the ground only the throttle acts:
above 65 % (PX4's FlightTaskManualAltitude::_checkTakeoff) it takes off; below, it stays landed.
"""
from __future__ import annotations

import math
from typing import Callable, Mapping

from ..frames import wrap_pi
from ..limits import MAX_ALTITUDE, hold_in_range
from ..link import mavlink
from ..manual import CENTRED, Sticks
from ..offboard import carrot_step
from ..state import NedState, Reference
from .base import NavState, Situation
from .loiter import Loiter

__all__ = ["Posctl", "HOLD_DEADZONE", "STICK_EXPO", "TAKEOFF_THROTTLE"]

HOLD_DEADZONE = 0.1      # PX4's MPC_HOLD_DZ default
STICK_EXPO = 0.6         # PX4's MPC_XY_MAN_EXPO, MPC_Z_MAN_EXPO and MPC_YAW_EXPO defaults
TAKEOFF_THROTTLE = 0.3   # zero-centred throttle (-1..1) above which a landed vehicle takes off


def expo_deadzone(v: float, expo: float = STICK_EXPO, dz: float = HOLD_DEADZONE) -> float:
    """PX4's math::expo_deadzone: 0 inside the deadzone, then expo over the rest of -1..1."""
    if abs(v) <= dz:
        return 0.0
    v = (v - math.copysign(dz, v)) / (1.0 - dz)
    return (1.0 - expo) * v + expo * v * v * v


class Posctl(Loiter):
    def __init__(self, sticks: Sticks | None, params: Mapping[str, float],
                 report: Callable[[int, str], None]):
        super().__init__(NavState.POSCTL)
        self.sticks = sticks
        self.params = params
        self._report = report
        self._fresh = False          # the sticks were fresh at the last tick
        self._taking_off = False     # throttle raised on the ground: climbing out

    def enter(self, state: NedState, at: Reference | None) -> Reference | None:
        self._fresh = self.sticks is not None and self.sticks.fresh()
        self._taking_off = False
        return super().enter(state, at)

    def loss_reported(self) -> None:
        """The failsafe said "Manual control lost" and acted (NAV_RCL_ACT): not again here."""
        self._fresh = False

    def reference(self, s: Situation):
        sticks = self.sticks
        if sticks is None or sticks.input is None:
            return super().reference(s)
        fresh = sticks.fresh()
        if self._fresh and not fresh:
            self._report(mavlink.MAV_SEVERITY_CRITICAL, "Manual control lost")
        self._fresh = fresh
        st = sticks.input if fresh else CENTRED
        pitch, roll = expo_deadzone(st.pitch), expo_deadzone(st.roll)
        climb, yaw_stick = expo_deadzone(st.throttle), expo_deadzone(st.yaw)
        if not s.landed or not s.armed:      # airborne, or disarmed before it lifted off
            self._taking_off = False
        elif st.throttle > TAKEOFF_THROTTLE and s.armed:
            self._taking_off = True
        if (s.landed and not self._taking_off) or (
                pitch == 0.0 and roll == 0.0 and climb == 0.0 and yaw_stick == 0.0):
            ref = super().reference(s)           # landed, or centred: hold the point
            return ref if ref.velocity is None else Reference(ref.position, ref.yaw)
        self._goal = None                         # the sticks take over a reposition
        self._turn_left = 0.0
        prev, pos = s.prev, s.state.position
        yaw = prev.yaw
        c, sn = math.cos(yaw), math.sin(yaw)
        vxy = self.params["MPC_XY_VEL_MAX"]
        if s.landed:
            pitch = roll = yaw_stick = 0.0       # climbing out: straight up
        vel = ((c * pitch - sn * roll) * vxy, (sn * pitch + c * roll) * vxy,
               -climb * self.params["MPC_Z_VEL_MAX"])
        carrot = list(prev.position)
        for i, v in enumerate(vel):
            if v != 0.0:
                carrot[i] = carrot_step(carrot[i], v, s.dt, float(pos[i]))
        # within the vehicle's range (limits.out_of_range), as every other target is
        carrot[2] = min(carrot[2], 0.0)
        if 0 in hold_in_range(carrot):
            vel = (0.0, 0.0, vel[2])
        rate = math.radians(self.params["MPC_YAWRAUTO_MAX"]) * yaw_stick
        # the rate fed forward (PX4's yawspeed), so that the heading keeps up with the point
        return Reference(tuple(carrot), wrap_pi(yaw + rate * s.dt),
                         (vel[0], vel[1], vel[2] if -MAX_ALTITUDE < carrot[2] < 0.0 else 0.0),
                         yaw_rate=rate if rate != 0.0 else None)

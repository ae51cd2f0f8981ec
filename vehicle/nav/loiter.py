"""AUTO.LOITER and POSCTL: hold a point, set on entry (moved by DO_REPOSITION)."""
from __future__ import annotations

import math

from ..frames import wrap_pi
from ..state import NedState, Reference
from .base import Mode, NavState, Situation, approach

__all__ = ["Loiter"]


class Loiter(Mode):
    """Holds the reference it was entered with (or where the vehicle was). POSCTL flies the
    same: without sticks there is nothing to change the point.

    A reposition under a cruise speed (DO_CHANGE_SPEED) below MPC_XY_VEL_MAX is flown to its
    point at that speed (fly_to), as a mission's waypoint is; otherwise the point is taken at
    once and the science's shaping approaches it at MPC_XY_VEL_MAX."""

    def __init__(self, nav: NavState = NavState.AUTO_LOITER):
        super().__init__()
        self.nav = nav
        self._goal: Reference | None = None
        self._speed = math.inf
        self._turn_left = 0.0        # rad still to turn (signed: + clockwise from above)
        self._turn_rate = 0.0        # rad/s

    def enter(self, state: NedState, at: Reference | None) -> Reference | None:
        self._goal = None
        self._turn_left = 0.0
        return super().enter(state, at)

    def turn(self, by: float, rate: float) -> None:
        """After enter(): turn the held heading by `by` rad (signed, + clockwise) at `rate`
        rad/s, holding the point (ArduCopter's CONDITION_YAW in GUIDED)."""
        self._turn_left, self._turn_rate = by, rate

    def fly_to(self, goal: Reference, speed: float) -> None:
        """After enter(): move the held point to `goal` at `speed` m/s horizontally."""
        self._goal, self._speed = goal, speed

    def reference(self, s: Situation):
        if self._turn_left != 0.0:
            step = math.copysign(min(abs(self._turn_left), self._turn_rate * s.dt),
                                 self._turn_left)
            self._turn_left -= step
            prev = s.prev
            return Reference(prev.position, wrap_pi(prev.yaw + step))
        goal = self._goal
        if goal is None:
            return s.prev
        ref = approach(s.prev, goal.position, goal.yaw, self._speed, s.dt, math.inf)
        if ref.position == goal.position:
            self._goal = None                 # arrived: hold the goal itself from now on
            return goal
        return ref

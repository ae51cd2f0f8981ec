"""AUTO.RTL: climb to RTL_RETURN_ALT (or stay higher), fly home at that altitude, land there.

With the ArduPilot personality (base.ArduCopterDescent) it holds over home for RTL_LOIT_TIME
first and comes down as ArduCopter's LAND does, or, with RTL_ALT_FINAL above 0, only down to
that altitude, where it holds (ArduCopter's FINAL_DESCENT: the mode stays RTL, nothing lands);
PX4's descends at once at MPC_LAND_SPEED."""
from __future__ import annotations

import math
from enum import Enum
from typing import Mapping

from ..state import NedState, Reference
from .base import Descent, Mode, NavState, Situation, descend, hold

__all__ = ["Rtl", "RtlPhase", "RTL_ARRIVED_WITHIN"]

RTL_ARRIVED_WITHIN = 0.5   # m: a phase's target counts as reached this close


class RtlPhase(Enum):
    CLIMB = 1
    RETURN = 2
    DESCEND = 3
    LOITER = 4      # over home before DESCEND (ArduCopter's LoiterAtHome, RTL_LOIT_TIME)
    FINAL = 5       # down to RTL_ALT_FINAL over home and hold there (ArduCopter's FINAL_DESCENT)
    PATH = 6        # back along a recorded path (ArduCopter's SMART_RTL: follow)


class Rtl(Mode):
    """Also flies a mission's RETURN_TO_LAUNCH item (MissionMode holds one of its own)."""

    nav = NavState.AUTO_RTL

    def __init__(self, params: Mapping[str, float], descent: Descent | None = None):
        super().__init__()
        self.params = params
        self.descent = Descent(params) if descent is None else descent
        self.phase = RtlPhase.CLIMB
        self.altitude = 0.0      # m: the return altitude above the ground plane
        self._home_at = 0.0      # simulated s the vehicle arrived over home
        self._path: list = []    # SMART_RTL: the points still to fly back through

    @property
    def landing(self) -> bool:
        return self.phase is RtlPhase.DESCEND

    def start(self, state: NedState) -> None:
        """Begin at the climb, to at least RTL_RETURN_ALT and never lower than now."""
        self.phase = RtlPhase.CLIMB
        self.altitude = max(state.altitude, self.params["RTL_RETURN_ALT"])

    def enter(self, state: NedState, at: Reference | None) -> Reference:
        self.finished = False
        self._path = []
        self.start(state)
        return hold(state)

    def follow(self, path) -> None:
        """After enter(): fly back through `path` (LOCAL_NED points, m; smart_rtl.SmartPath's
        way back, home last) instead of climbing and returning straight, each point reached
        within NAV_ACC_RAD (ArduCopter's WPNAV_RADIUS), then come down as RTL does over home,
        with no loiter (ArduCopter's SMART_RTL)."""
        self._path = list(path)
        self.phase = RtlPhase.PATH

    def reference(self, s: Situation) -> Reference:
        ref, state = s.prev, s.state
        hx, hy, hz = s.home
        if self.phase is RtlPhase.CLIMB:
            target = (ref.position[0], ref.position[1], hz - self.altitude)
            if state.altitude >= self.altitude - RTL_ARRIVED_WITHIN:
                self.phase = RtlPhase.RETURN
            return Reference(target, ref.yaw)
        if self.phase is RtlPhase.RETURN:
            target = (hx, hy, hz - self.altitude)
            if math.hypot(state.position[0] - hx, state.position[1] - hy) < RTL_ARRIVED_WITHIN:
                if self.descent.loiter_time() > 0.0:
                    self.phase, self._home_at = RtlPhase.LOITER, s.t
                else:
                    self.phase = self._down()
            return Reference(target, ref.yaw)
        if self.phase is RtlPhase.LOITER:
            if s.t - self._home_at >= self.descent.loiter_time():
                self.phase = self._down()
            return Reference(ref.position, ref.yaw)
        if self.phase is RtlPhase.PATH:
            target = self._path[0]
            if math.dist(tuple(state.position), target) < self.params["NAV_ACC_RAD"]:
                self._path.pop(0)
                if not self._path:
                    self.phase = self._down()
            return Reference(target, ref.yaw)
        if self.phase is RtlPhase.FINAL:
            floor = hz - self.descent.final_altitude()      # NED z of the final altitude
            if ref.position[2] >= floor:                    # there (or below it): hold it
                return Reference((ref.position[0], ref.position[1], floor), ref.yaw)
            down = descend(ref, s.dt, self.descent.speed(-ref.position[2]))
            if down.position[2] >= floor:
                return Reference((ref.position[0], ref.position[1], floor), ref.yaw)
            return down
        return descend(ref, s.dt, self.descent.speed(-ref.position[2]))

    def _down(self) -> RtlPhase:
        """What follows the return (and the loiter over home): land, or the final descent."""
        return RtlPhase.DESCEND if self.descent.final_altitude() is None else RtlPhase.FINAL

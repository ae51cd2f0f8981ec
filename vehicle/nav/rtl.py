"""AUTO.RTL: climb to RTL_RETURN_ALT (or stay higher), fly home at that altitude, land there.

PX4's (rtl_direct, PX4 >= 1.14: RTL_LAND_DELAY's default 0) descends over home at
MPC_LAND_SPEED; with RTL_LAND_DELAY other than 0 it stops at RTL_DESCEND_ALT (or the return
altitude, when lower), holds there RTL_LAND_DELAY s, then lands; -1 holds for ever ("RTL:
completed, loitering"). With 0 the descent is not stopped: PX4 passes its loiter altitude
without waiting, and here both legs fly at MPC_LAND_SPEED (PX4 flies the first at
MPC_Z_V_AUTO_DN), so the flight is the one straight descent it always was.

With the ArduPilot personality (base.ArduCopterDescent) it holds over home for RTL_LOIT_TIME
first and comes down as ArduCopter's LAND does, or, with RTL_ALT_FINAL above 0, only down to
that altitude, where it holds (ArduCopter's FINAL_DESCENT: the mode stays RTL, nothing lands;
the same hold as PX4's RTL_LAND_DELAY -1, base.ArduCopterDescent.land_delay)."""
from __future__ import annotations

import math
from enum import Enum
from typing import Callable, Mapping

from ..state import NedState, Reference
from .base import Descent, Mode, NavState, Situation, descend, hold

__all__ = ["Rtl", "RtlPhase", "RTL_ARRIVED_WITHIN"]

RTL_ARRIVED_WITHIN = 0.5   # m: a phase's target counts as reached this close
INFO = 6                   # MAV_SEVERITY_INFO (PX4's mavlink_log_info)


class RtlPhase(Enum):
    CLIMB = 1
    RETURN = 2
    DESCEND = 3
    LOITER = 4      # over home before DESCEND (ArduCopter's LoiterAtHome, RTL_LOIT_TIME)
    # down to the hold altitude (PX4's RTL_DESCEND_ALT, ArduCopter's RTL_ALT_FINAL), not
    # landing yet; then held there (PX4's RTL_LAND_DELAY s, -1 and ArduCopter's: for ever)
    LOITER_DOWN = 5
    LOITER_HOLD = 6
    PATH = 7        # back along a recorded path (ArduCopter's SMART_RTL: follow)


class Rtl(Mode):
    """Also flies a mission's RETURN_TO_LAUNCH item (MissionMode holds one of its own)."""

    nav = NavState.AUTO_RTL

    def __init__(self, params: Mapping[str, float], descent: Descent | None = None,
                 report: Callable[[int, str], None] | None = None):
        super().__init__()
        self.params = params
        self.descent = Descent(params) if descent is None else descent
        self._report = report        # (MAV_SEVERITY, text): "RTL: completed, loitering"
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
        if self.phase is RtlPhase.LOITER_DOWN:
            floor = hz - self.descent.hold_altitude(self.altitude)     # NED z of the hold
            down = descend(ref, s.dt, self.descent.speed(-ref.position[2]))
            if down.position[2] < floor:
                return down
            if state.position[2] >= floor - RTL_ARRIVED_WITHIN:
                self.phase, self._home_at = RtlPhase.LOITER_HOLD, s.t
                text = self.descent.loiter_text
                if self.descent.land_delay() < 0.0 and text and self._report is not None:
                    self._report(INFO, text)
            return Reference((ref.position[0], ref.position[1], floor), ref.yaw)
        if self.phase is RtlPhase.LOITER_HOLD:
            delay = self.descent.land_delay()
            if delay >= 0.0 and s.t - self._home_at >= delay:
                self.phase = RtlPhase.DESCEND
            return Reference(ref.position, ref.yaw)
        if self.phase is RtlPhase.PATH:
            target = self._path[0]
            if math.dist(tuple(state.position), target) < self.params["NAV_ACC_RAD"]:
                self._path.pop(0)
                if not self._path:
                    self.phase = self._down()
            return Reference(target, ref.yaw)
        return descend(ref, s.dt, self.descent.speed(-ref.position[2]))

    def _down(self) -> RtlPhase:
        """The phase after arriving over home (and its loiter there): the landing, or with a
        land delay other than 0 the descent to the hold altitude first."""
        return RtlPhase.DESCEND if self.descent.land_delay() == 0.0 else RtlPhase.LOITER_DOWN

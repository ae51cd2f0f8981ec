"""AUTO.MISSION: fly the stored mission item by item.

The runner (missions.MissionRunner) says which action the current item asks for and which
items were reached; this mode flies the action and hands the progress to the mission store
(MISSION_CURRENT, MISSION_ITEM_REACHED). Leaving the mode pauses; entering it again resumes at
the current item. The end lands if the last item is LAND or RTL, else holds there.
"""
from __future__ import annotations

import logging
import math
from typing import Callable, Mapping

from ..frames import wrap_pi
from ..link import mavlink
from ..missions import Current, Done, Goto, Land, MissionRunner, MissionService, Reached, \
    ReturnToLaunch, Takeoff, action_out_of_range
from ..state import NedState, Reference
from .base import Descent, Mode, NavState, Situation, approach, descend, hold
from .rtl import Rtl, RtlPhase

__all__ = ["MissionMode"]

log = logging.getLogger("vehicle.nav.mission")


class MissionMode(Mode):
    nav = NavState.AUTO_MISSION

    def __init__(self, runner: MissionRunner, store: MissionService,
                 params: Mapping[str, float], report: Callable[[int, str], None],
                 descent: Descent | None = None, cruise: str = "MPC_XY_CRUISE"):
        super().__init__()
        self.runner, self.store, self.params, self._report = runner, store, params, report
        self.descent = Descent(params) if descent is None else descent   # LAND items
        self.cruise = cruise          # the parameter legs fly at without DO_CHANGE_SPEED
        self.rtl = Rtl(params, self.descent, report)        # flies RETURN_TO_LAUNCH items
        self.started = False          # flown (or paused) since the last upload or restart
        self._seq = -1                # the item the fields below belong to
        self._origin = (0.0, 0.0, 0.0)
        self._landing = False
        self._taking_off = False
        # LOCAL_NED point the current item flies to (NAV_CONTROLLER_OUTPUT's waypoint), None
        # while there is none (a hold, the mission's end)
        self.goal: tuple[float, float, float] | None = None

    @property
    def taking_off(self) -> bool:
        return self._taking_off

    @property
    def landing(self) -> bool:
        return self._landing

    @property
    def mission_finished(self) -> bool:
        return bool(self.store.items) and self.store.current >= len(self.store.items)

    def restart(self) -> None:
        """From the first item again (a new upload, or flying a finished mission again)."""
        self.runner.restart()
        self.store.rewind()
        self._seq = -1
        self.started = False

    def enter(self, state: NedState, at: Reference | None) -> Reference | None:
        """Resume at the current item, from the reference in force."""
        self.finished = False
        self.runner.start()
        self._seq = -1
        self.started = True
        return at

    def reference(self, s: Situation) -> Reference:
        if not s.armed:
            return s.prev
        state, ref = s.state, s.prev
        step = self.runner.update(self.store.items, self.store.current, state.position, s.t,
                                  s.landed, s.home[2], acceptance=self.params["NAV_ACC_RAD"],
                                  yaw_mode=int(self.params["MPC_YAW_MODE"]))
        for event in step.events:
            if isinstance(event, Reached):
                self.store.item_reached(event.seq)
            elif isinstance(event, Current):
                self.store.move_to(event.seq)
        action, seq = step.action, self.store.current
        if seq != self._seq:                   # a new item starts here
            self._seq = seq
            self._origin = tuple(float(v) for v in state.position)
            self._landing = False
            if isinstance(action, ReturnToLaunch):
                self.rtl.start(state)
            if isinstance(action, Done):
                self._report(mavlink.MAV_SEVERITY_INFO, "Mission finished"
                             + (", landed" if s.landed else ", holding"))
        ox, oy, _ = self._origin
        self._taking_off = isinstance(action, Takeoff)
        self.goal = _goal_of(action, ox, oy, s.home)
        bad = action_out_of_range(action)
        if bad:
            log.warning("mission item %d: %s", seq, bad)
            self._report(mavlink.MAV_SEVERITY_CRITICAL,    # one STATUSTEXT: under 50 chars
                         f"Mission item {seq} out of range: holding")
            self.finished = True                # the commander holds here in AUTO.LOITER
            return hold(state)
        if isinstance(action, Takeoff):
            return Reference((ox, oy, s.home[2] - action.altitude), ref.yaw)
        if isinstance(action, Goto):
            x, y, z = action.position
            yaw = wrap_pi(action.yaw) if math.isfinite(action.yaw) else ref.yaw
            if s.landed:                       # no takeoff item: climb here first (as PX4)
                return Reference((ox, oy, z), yaw)
            return self._toward(ref, (x, y, z), yaw, action.speed, s.dt)
        if isinstance(action, Land):
            x = ox if math.isnan(action.north) else action.north
            y = oy if math.isnan(action.east) else action.east
            yaw = wrap_pi(action.yaw) if math.isfinite(action.yaw) else ref.yaw
            if not self._landing:              # fly to the land point at this altitude first
                if math.hypot(state.position[0] - x, state.position[1] - y) \
                        > self.params["NAV_ACC_RAD"]:
                    return self._toward(ref, (x, y, ref.position[2]), yaw, self.runner.speed,
                                        s.dt)
                self._landing = True
                ref = Reference((x, y, ref.position[2]), yaw)
            return descend(Reference(ref.position, yaw), s.dt,
                           self.descent.speed(-ref.position[2]))
        if isinstance(action, ReturnToLaunch):
            self._landing = self.rtl.phase is RtlPhase.DESCEND
            return self.rtl.reference(s)
        return Reference(ref.position, ref.yaw)   # Done: hold (on the ground after LAND/RTL)

    def _toward(self, ref: Reference, target, yaw: float, speed: float | None,
                dt: float) -> Reference:
        """`target` approached at `speed` (DO_CHANGE_SPEED), else at the cruise parameter
        (MPC_XY_CRUISE; ArduPilot's WPNAV_SPEED, MPC_XY_VEL_MAX here)."""
        if speed is None:
            speed = self.params[self.cruise]
        return approach(ref, target, yaw, speed, dt, self.params["MPC_XY_VEL_MAX"])


def _goal_of(action, ox: float, oy: float, home) -> tuple[float, float, float] | None:
    """Where `action` flies to (LOCAL_NED): the takeoff's point above where it started, the
    waypoint, the landing point (its ground: home's altitude), home for a return."""
    if isinstance(action, Takeoff):
        return (ox, oy, home[2] - action.altitude)
    if isinstance(action, Goto):
        return tuple(float(v) for v in action.position)
    if isinstance(action, Land):
        return (ox if math.isnan(action.north) else action.north,
                oy if math.isnan(action.east) else action.east, home[2])
    if isinstance(action, ReturnToLaunch):
        return tuple(float(v) for v in home)
    return None

"""The commander: arming, the intended flight mode, and the one switch every mode change goes
through (PX4's commander). What each mode flies is the navigator's (nav/), when a failsafe acts is
failsafe.py's, whether the vehicle flies is the land detector's (land_detector.py).

Modes are PX4's navigation states with PX4's custom_mode numbers (main << 16 | sub << 24):

    POSCTL        3/0   hold the position where the mode was entered, moved by MANUAL_CONTROL
                        sticks (nav/posctl.py; without sticks it holds)
    ORBIT         3/1   circle a point (nav/orbit.py), entered by MAV_CMD_DO_ORBIT only, armed
                        and flying (_cmd_orbit); left as any mode is, by a mode change
    OFFBOARD      6/0   follow SET_POSITION_TARGET_LOCAL_NED (offboard.py)
    AUTO.TAKEOFF  4/2   climb to the takeoff altitude above the current point, then AUTO.LOITER
    AUTO.LOITER   4/3   hold a point (set on entry, moved by DO_REPOSITION)
    AUTO.MISSION  4/4   fly the stored mission (nav/mission.py). Entered by DO_SET_MODE /
                        SET_MODE 4/4 or MISSION_START (param1: the first item); refused
                        without a mission; DO_SET_MISSION_CURRENT moves the current item, in
                        flight too. Disarming after a finished mission resets it to item 0 (PX4).
    AUTO.RTL      4/5   climb to RTL_RETURN_ALT, fly home, land there (RTL_LAND_DELAY)
    AUTO.LAND     4/6   descend at MPC_LAND_SPEED; landed -> disarm after COM_DISARM_LAND

With the ArduPilot personality the custom_mode numbers are ArduCopter's, mapped onto these
modes by vehicle/personality.py (the mode a client asked for is shown while it is flown).

Armed and never taking off, the vehicle disarms after COM_DISARM_PRFLT. All times are simulated
seconds (the one wall-clock guard is the data-link grace, failsafe.py).

The commander never touches the link or the plant directly: it reads a NedState, returns a
Reference, and acts through two callables given at construction (report, set_armed).
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, replace
from typing import Callable

from . import failsafe
from .battery import Battery, ChargeState
from .clock import SimClock
from .commands import LATLON_FRAMES, Command, CommandService, Result, accepted, denied, \
    rejected, unsupported
from .failsafe import Failsafe
from .frames import LocalTangentPlane, wrap_pi
from .geofence import Geofence
from .land_detector import LandDetector, LandEvent
from .limits import FORCE_ARM_MAGIC, MAX_ALTITUDE, MAX_HORIZONTAL, is_lat_lon, out_of_range
from .link import mavlink
from .manual import Sticks
from .missions import MissionRunner, MissionService
from .nav import (Land, Loiter, MissionMode, Mode, NavState, OffboardMode, Orbit, Posctl, Rtl,
                  Situation, Takeoff, custom_mode_of, hold, nav_state_of)
from .nav import orbit as orbit_nav
from .nav.smart_rtl import SmartPath
from .offboard import Offboard
from .params import ParamTable
from .personality import ARDUCOPTER_MODES, ARDUCOPTER_NAMES, GUIDED_TIMEOUT, NEEDS_POSITION, PX4, \
    Personality
from .state import NedState, Reference

__all__ = ["Commander", "NavState", "custom_mode_of", "nav_state_of"]

log = logging.getLogger("vehicle.commander")

_BY_MODE = {s.value: s for s in NavState}
# deg/s CONDITION_YAW turns at when its param2 is 0 (ArduCopter's ATC_SLEW_YAW default, 60 deg/s)
CONDITION_YAW_RATE = 60.0
# ArduCopter modes it does not arm in (Mode::allows_arming; AUTO with AUTO_OPTIONS 0)
_NOT_ARMABLE = {ARDUCOPTER_MODES[n]: n for n in ("AUTO", "RTL", "SMART_RTL", "LAND", "BRAKE")}
_SMART_RTL = ARDUCOPTER_MODES["SMART_RTL"]
# s between the repeats of a failing ArduCopter pre-arm check while disarmed (AP_Arming's
# PREARM_DISPLAY_PERIOD)
PREARM_DISPLAY_PERIOD = 30.0
# AP_Arming's ArmingChecks bits of the checks this vehicle runs (ARMING_CHECK)
ARMING_CHECK_ALL, ARMING_CHECK_BATTERY = 1, 256
# m/s: the fastest DO_CHANGE_SPEED flown with the ArduPilot personality (the science's
# MPC_XY_VEL_MAX range), and the slowest (AC_WPNav's WPNAV_WP_SPEED_MIN, 20 cm/s)
SPEED_LIFT_MAX, WPNAV_WP_SPEED_MIN = 20.0, 0.2
_MODE_NAMES = {1: "MANUAL", 2: "ALTCTL", 5: "ACRO", 7: "STABILIZED", 8: "RATTITUDE"}
# the ArduPilot personality's answer to MAV_CMD_DO_ORBIT (STATUSTEXT: under 50 characters)
_NO_ORBIT = "DO_ORBIT unsupported: ArduCopter has CIRCLE mode"
# ORBIT_YAW_BEHAVIOUR values refused, and why
_ORBIT_YAW_REFUSED = {2: "uncontrolled: a heading is always held",
                      4: "RC controlled: there is no RC here"}


def _arming_denied(reason: str) -> Result:
    """An arming refusal, its reason at CRITICAL as PX4's mavlink_log_critical sends them."""
    return Result(mavlink.MAV_RESULT_DENIED, reason, severity=mavlink.MAV_SEVERITY_CRITICAL)


@dataclass
class Home:
    """Home in LOCAL_NED (m); the local origin itself stays where the vehicle booted."""

    position: tuple[float, float, float]


class Commander:
    """Arming, modes, failsafes; turns the vehicle's situation into a Reference each tick."""

    def __init__(self, commands: CommandService, clock: SimClock, params: ParamTable,
                 offboard: Offboard, ltp: LocalTangentPlane, state: NedState,
                 report: Callable[[int, str], None], set_armed: Callable[[bool], None],
                 missions: MissionService | None = None, runner: MissionRunner | None = None,
                 battery: Battery | None = None, gps_ok: Callable[[], bool] = lambda: True,
                 personality: Personality = PX4, sticks: Sticks | None = None,
                 lift_speed: Callable[[float], None] | None = None):
        self.clock = clock
        # the loop's horizontal speed limit set to a value other than MPC_XY_VEL_MAX's (the
        # ArduPilot personality's DO_CHANGE_SPEED: _lift_speed); None: never lifted
        self._set_speed_limit = lift_speed
        self.personality = personality
        self._sticks = sticks                  # MANUAL_CONTROL in (None: not taken here)
        self._asked_mode: int | None = None   # ArduCopter mode last asked for (personality)
        # ArduCopter mode shown on the ground after landing in it (or entering it landed):
        # ArduCopter stays in LAND/RTL/AUTO when it disarms; the navigator holds meanwhile
        self._landed_mode: int | None = None
        self._guided_valid = 0                 # valid setpoints counted by _guided
        self.params = params
        self._fs_params: tuple = (None, None)    # (table version, failsafe.Params)
        self.offboard = offboard
        self.ltp = ltp
        self._report = report
        self._set_armed = set_armed
        self.armed = False
        self.nav = NavState.AUTO_LOITER
        self.detector = LandDetector()
        self.failsafe = Failsafe.NONE
        self._failsafe_at = 0.0
        self._delayed: failsafe.Action | None = None   # held first (COM_FAIL_ACT_T), then flown
        self._descend = False      # the failsafe's AUTO.LAND is PX4's Descend (no position)
        self.home = Home((float(state.position[0]), float(state.position[1]),
                          float(state.position[2])))
        self.reference = hold(state)
        self._state = state
        # What the failsafes and the modes look at: one of each, refreshed in place every tick
        # (evaluate() and Mode.reference only read them while called, and keep nothing of
        # them), not two objects built and dropped 100 times a simulated second.
        self._inputs = failsafe.Inputs(0.0, self.nav, False, True)
        self._situation = Situation(state, 0.0, self.reference, 0.0, False, True,
                                    self.home.position)
        self._armed_at = 0.0
        self.battery = battery
        self._gps_ok = gps_ok
        self.geofence = Geofence(ltp)
        self._fence_generation = 0
        self._fence_warned = False
        self._fence_acted: tuple = ()     # (GF_ACTION, kind of breach) acted on
        self.terminated = False       # flight termination: latched until the vehicle restarts
        self._battery_warned = 1      # MAV_BATTERY_CHARGE_STATE announced since arming
        # ArduPilot: simulated s since the charge is below (low, critical), None: it is not
        self._battery_below: list[float | None] = [None, None]
        self._prearm_check_at = 0.0   # ArduPilot: next 1 Hz pre-arm check while disarmed
        self._prearm_said_at = -math.inf
        self._speed_lift: tuple = (None, None)    # ArduPilot: (limit lifted to, table version)
        # ArduCopter's SmartRTL path, recorded while armed (None: the PX4 personality)
        self._smart = SmartPath(params, report) if personality.ardupilot_modes else None
        self.missions = missions
        self._mission_generation = 0 if missions is None else missions.generation
        descent = personality.descent(params)     # how LAND and RTL come down
        self.mission = None if missions is None else MissionMode(
            runner or MissionRunner(ltp), missions, params, report, descent,
            personality.mission_speed)
        self.modes: dict[NavState, Mode] = {
            NavState.POSCTL: Posctl(sticks, params, report), NavState.AUTO_LOITER: Loiter(),
            NavState.OFFBOARD: OffboardMode(offboard), NavState.AUTO_TAKEOFF: Takeoff(),
            NavState.AUTO_LAND: Land(params, descent),
            NavState.AUTO_RTL: Rtl(params, descent, report),
            NavState.ORBIT: Orbit(params)}
        if self.mission is not None:
            self.modes[NavState.AUTO_MISSION] = self.mission
        for cmd_id, handler in (
                (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, self._cmd_arm),
                (mavlink.MAV_CMD_DO_FLIGHTTERMINATION, self._cmd_terminate),
                (mavlink.MAV_CMD_NAV_TAKEOFF, self._cmd_takeoff),
                (mavlink.MAV_CMD_NAV_LAND, self._cmd_land),
                (mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, self._cmd_rtl),
                (mavlink.MAV_CMD_DO_SET_MODE, self._cmd_set_mode),
                (mavlink.MAV_CMD_DO_REPOSITION, self._cmd_reposition),
                (mavlink.MAV_CMD_DO_CHANGE_SPEED, self._cmd_change_speed),
                (mavlink.MAV_CMD_DO_SET_HOME, self._cmd_set_home),
                (mavlink.MAV_CMD_MISSION_START, self._cmd_mission_start),
                (mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, self._cmd_set_mission_current)):
            commands.register(cmd_id, handler)
        # PX4 flies DO_ORBIT; ArduCopter has no such command (it circles in its CIRCLE mode)
        commands.register(mavlink.MAV_CMD_DO_ORBIT, self._cmd_orbit if not personality.guided
                          else lambda cmd: unsupported(_NO_ORBIT))
        if personality.guided:       # ArduCopter's; PX4 answers MAV_CMD_CONDITION_YAW UNSUPPORTED
            commands.register(mavlink.MAV_CMD_CONDITION_YAW, self._cmd_condition_yaw)
            if missions is not None:
                missions.guided_item = self._guided_item
        self._sysid = commands.conn.sysid
        self._commands_conn = commands.conn
        self._gcs_seen_at: float | None = None
        self._gcs_seen_wall = 0.0
        self.link_lost = False
        commands.conn.subscribe("SET_MODE", self._on_set_mode)
        commands.conn.subscribe("HEARTBEAT", self._on_heartbeat)

    # -- what the link reports ---------------------------------------------------------------
    @property
    def mode(self) -> Mode:
        return self.modes[self.nav]

    @property
    def landed(self) -> bool:
        return self.detector.landed

    @property
    def custom_mode(self) -> int:
        if self._landed_mode is not None:
            return self._landed_mode
        return self.personality.custom_mode(self.nav, self._asked_mode)

    @property
    def base_mode(self) -> int:
        return self.personality.base_mode(self.custom_mode, self.armed)

    @property
    def system_status(self) -> int:
        if self.terminated:
            return mavlink.MAV_STATE_FLIGHT_TERMINATION
        if self.failsafe is not Failsafe.NONE:
            return mavlink.MAV_STATE_CRITICAL
        return mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY

    @property
    def landed_state(self) -> int:
        if self.landed:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.mode.taking_off:
            return mavlink.MAV_LANDED_STATE_TAKEOFF    # PX4: a takeoff setpoint, also in MISSION
        if self.mode.landing:
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR

    @property
    def fence_breached(self) -> bool:
        """Outside the geofence now (SYS_STATUS clears its GEOFENCE health bit)."""
        return self._fence_warned

    @property
    def fence_enabled(self) -> bool:
        """The geofence acts on a breach (GF_ACTION not 0; ArduPilot's FENCE_ENABLE)."""
        return self.params["GF_ACTION"] != 0

    @property
    def fence_present(self) -> bool:
        """SYS_STATUS's geofence present bit: always with PX4; with the ArduPilot personality
        AC_Fence::present (FENCE_TYPE's fences configured: Geofence.present)."""
        if not self.personality.ardupilot_modes:
            return True
        self._fence_zones()
        return self.geofence.present(self.params)

    @property
    def fence_status_enabled(self) -> bool:
        """SYS_STATUS's geofence enabled bit with the ArduPilot personality
        (AC_Fence::sys_status_enabled): present, FENCE_ENABLE 1 and FENCE_ACTION not 0
        (report only, GF_ACTION 1 here)."""
        return self.params["GF_ACTION"] not in (0, 1) and self.fence_present

    @property
    def armable(self) -> bool:
        return self._arm_refusal() is None

    # -- the tick ------------------------------------------------------------------------------
    def update(self, state: NedState, dt: float) -> Reference:
        """Advance the state machine to now; the Reference for the next `dt` simulated seconds."""
        self._state = state
        now = self.clock.t
        self._check_mission_store()
        if self.personality.guided:
            self._guided()
        if self.personality.ardupilot_modes:
            self._arducopter(now)
        action = failsafe.evaluate(self._failsafe_inputs(now), self._failsafe_params())
        if action is not None:
            self._apply(action)
        if self._smart is not None and self.armed and self._asked_mode != _SMART_RTL:
            self._smart.record(now, state.position)
        if self.armed:
            event = self.detector.update(state, now, -self.reference.position[2])
            if event is LandEvent.LANDED:
                self._report(mavlink.MAV_SEVERITY_INFO, "Landing detected")
            self._auto_disarm(now)
        mode = self.modes[self.nav]
        s = self._situation
        s.state, s.dt, s.prev = state, dt, self.reference
        s.t, s.armed, s.landed = now, self.armed, self.detector.landed
        s.home = self.home.position
        ref = mode.reference(s)
        self.reference = ref
        if mode.finished:
            if isinstance(mode, Takeoff):
                self._report(mavlink.MAV_SEVERITY_INFO, "Takeoff complete")
            self._switch(mode.then, at=ref)
        self._publish_mission_state()
        return ref

    def _arducopter(self, now: float) -> None:
        """ArduCopter's own each tick: failing pre-arm checks said again every
        PREARM_DISPLAY_PERIOD while disarmed (checked at 1 Hz, as AP_Arming::update), and the
        loop's speed limit lifted for a DO_CHANGE_SPEED above WPNAV_SPEED."""
        if not self.armed and now >= self._prearm_check_at:
            self._prearm_check_at = now + 1.0
            why = self._arducopter_prearm()
            if why is not None and now - self._prearm_said_at >= PREARM_DISPLAY_PERIOD:
                self._prearm_said_at = now
                self._report(mavlink.MAV_SEVERITY_CRITICAL, why)
        if self.personality.speed_lift and self._set_speed_limit is not None:
            self._lift_speed()

    def _lift_speed(self) -> None:
        """The ArduPilot personality's DO_CHANGE_SPEED (command or mission item) above
        MPC_XY_VEL_MAX (WPNAV_SPEED): ArduCopter flies it (AC_WPNav::set_speed_xy is not
        capped by WPNAV_SPEED), so while it applies in AUTO or a hold (repositions) the loop's
        horizontal limit is that speed, at most SPEED_LIFT_MAX ("capped" said once); otherwise
        MPC_XY_VEL_MAX's own. Set again after any parameter change (which sets the limit
        from MPC_XY_VEL_MAX)."""
        limit = self.params["MPC_XY_VEL_MAX"]
        speed = self.cruise_speed
        if (speed is not None and speed > limit and self.armed
                and self.nav in (NavState.AUTO_MISSION, NavState.AUTO_LOITER)):
            if speed > SPEED_LIFT_MAX and self._speed_lift[0] != SPEED_LIFT_MAX:
                self._report(mavlink.MAV_SEVERITY_WARNING,
                             f"Speed {speed:g} m/s capped at {SPEED_LIFT_MAX:g} (vehicle limit)")
            want = min(speed, SPEED_LIFT_MAX)
        else:
            want = None
        version = getattr(self.params, "version", None)
        if (want, version) == self._speed_lift or (want is None and self._speed_lift[0] is None):
            return
        self._set_speed_limit(limit if want is None else want)
        self._speed_lift = (want, getattr(self.params, "version", None))

    def _failsafe_params(self) -> failsafe.Params:
        """The failsafe parameters, read again only after a parameter changed."""
        version = getattr(self.params, "version", None)
        if version is None or version != self._fs_params[0]:
            p = failsafe.Params.of(self.params)
            if self.personality is not PX4:    # ArduPilot acts at once: no hold first
                p = replace(p, COM_FAIL_ACT_T=0.0)
            self._fs_params = (version, p)
        return self._fs_params[1]

    def _failsafe_inputs(self, now: float) -> failsafe.Inputs:
        """The failsafes' view now: every field of the one Inputs refreshed (each tick, 100 Hz
        at --speedup max), the wall clock read only when a GCS was ever heard (nothing else
        reads it)."""
        i = self._inputs
        i.t, i.nav, i.armed = now, self.nav, self.armed
        i.landed = self.detector.landed
        i.landing = self.modes[self.nav].landing
        i.mode = self.custom_mode if self.personality.ardupilot_modes else None
        i.active, i.active_since = self.failsafe, self._failsafe_at
        if self.failsafe is Failsafe.NONE:
            self._delayed = None           # taken over (a mode change) or over: nothing held
        i.delayed, i.fence_acted = self._delayed, self._fence_acted
        # GUIDED has its own setpoint timeout (_guided), never PX4's offboard failsafe
        i.offboard_last = now if self.personality.guided else self.offboard.last_valid_time
        i.gcs_seen = gcs_seen = self._gcs_seen_at
        i.gcs_silent_wall = 0.0 if gcs_seen is None else time.monotonic() - self._gcs_seen_wall
        i.link_lost = self.link_lost
        battery = self.battery
        if battery is None:
            i.battery = 1
        elif self.personality.ardupilot_modes:
            i.battery = self._arducopter_battery_level(now)
            i.battery_volts, i.battery_mah = battery.voltage, battery.consumed_mah
        else:
            i.battery = int(battery.charge_state)
        i.battery_warned, i.gps_ok = self._battery_warned, self._gps_ok()
        i.descending = (self._descend and self.nav is NavState.AUTO_LAND
                        and self.failsafe is not Failsafe.NONE)
        i.fence, i.fence_warned = self._fence_breach(), self._fence_warned
        sticks = self._sticks
        i.manual_lost = sticks is not None and sticks.input is not None and not sticks.fresh()
        return i

    def _arducopter_battery_level(self, now: float) -> int:
        """The battery level ArduCopter's failsafe sees (AP_BattMonitor_Backend::
        update_failsafes): LOW or CRITICAL once the voltage was below BATT_LOW_VOLT or
        BATT_CRT_VOLT (the charge below BAT_LOW_THR, BAT_CRIT_THR, which they set) for more
        than BATT_LOW_TIMER s, each level timed on its own; BATT_LOW_TIMER 0: never. PX4's
        emergency level is ArduPilot's critical. The capacity levels (BATT_LOW_MAH,
        BATT_CRT_MAH) count at once, as ArduPilot's: the higher of the two is the level."""
        raw = min(int(self.battery.charge_state), ChargeState.CRITICAL)
        timer = self.params["BATT_LOW_TIMER"]
        level = ChargeState.OK
        for k, lvl in enumerate((ChargeState.LOW, ChargeState.CRITICAL)):
            if raw < lvl:
                self._battery_below[k] = None
                continue
            since = self._battery_below[k]
            if since is None:
                self._battery_below[k] = since = now
            if timer > 0 and now - since > timer:
                level = lvl
        return int(max(level, self._arducopter_capacity_level()))

    def _apply(self, action: failsafe.Action) -> None:
        """Carry out what the failsafe decided (one action per tick)."""
        if action.link_lost is not None:
            self.link_lost = action.link_lost
        if action.battery_warned is not None:
            self._battery_warned = action.battery_warned
        if action.fence_warned is not None:
            self._fence_warned = action.fence_warned
        if action.fence_acted is not None:
            self._fence_acted = action.fence_acted
        # A hold first asked for: a new one (none held before, as a GF_ACTION raised during a
        # fence hold) counts COM_FAIL_ACT_T from now, not from when the failsafe engaged; a
        # new cause during one in force lets that hold go on (PX4's _current_delay).
        holds = action.delayed is not failsafe.KEEP and action.delayed is not None
        held_first = holds and self._delayed is None
        holding_on = holds and self._delayed is not None
        if action.delayed is not failsafe.KEEP:
            self._delayed = action.delayed
        texts = action.texts
        if self.personality.failsafe_texts is not None:
            texts = self.personality.failsafe_texts(texts, self._failsafe_params().NAV_DLL_ACT)
        for severity, text in texts[:1]:
            self._report(severity, text)
        if action.failsafe is Failsafe.MANUAL:
            self.modes[NavState.POSCTL].loss_reported()
        if action.nav is not None:
            self._descend = action.descend
            self._switch(action.nav)
            if action.mode is not None:      # RTL from SMART_RTL: shown RTL, not SMART_RTL
                self._asked_mode = action.mode
        if action.failsafe is not self.failsafe or held_first:
            self.failsafe = action.failsafe
            if not holding_on:
                self._failsafe_at = self.clock.t
        for severity, text in texts[1:]:
            self._report(severity, text)
        if action.terminate and self.armed:
            self._terminate()
        elif action.disarm and self.armed:
            self._disarm({Failsafe.DATALINK: "Disarmed: data link lost",
                          Failsafe.MANUAL: "Disarmed: manual control lost",
                          Failsafe.BATTERY: "Disarmed: battery failsafe"}.get(
                              action.failsafe, "Disarmed: offboard lost"))

    def _guided(self) -> None:
        """ArduCopter GUIDED: a new setpoint while holding in GUIDED, flying, is followed
        (OFFBOARD, shown GUIDED); velocity setpoints stopping for GUIDED_TIMEOUT stop the
        vehicle where it is. A position setpoint needs no timeout: it holds there."""
        valid = self.offboard.received - self.offboard.refused
        new = valid != self._guided_valid
        self._guided_valid = valid
        if self.nav is NavState.OFFBOARD:
            sp = self.offboard.setpoint
            positioned = sp is not None and all(math.isfinite(p) for p in sp.position)
            if not positioned and not self.offboard.streaming(GUIDED_TIMEOUT):
                self._report(mavlink.MAV_SEVERITY_INFO,
                             f"GUIDED: no setpoint for {GUIDED_TIMEOUT:g} s, stopping")
                self._switch(NavState.AUTO_LOITER)
        elif (new and self._asked_mode == ARDUCOPTER_MODES["GUIDED"] and self.armed
              and not self.landed and self.nav in (NavState.AUTO_LOITER, NavState.POSCTL)):
            self._switch(NavState.OFFBOARD)

    def _fence_breach(self) -> str | None:
        """Why the vehicle is outside the geofence now (None: inside, or not armed; with the
        ArduPilot personality also while FENCE_ENABLE is 0: AC_Fence checks nothing then)."""
        if not self.armed or (self.personality.ardupilot_modes and not self.fence_enabled):
            return None
        return self._fence_refusal(self._state.position)

    def _fence_zones(self) -> None:
        """The geofence's zones from the fence list stored now."""
        if self.missions is not None and self.missions.fence_generation != self._fence_generation:
            self._fence_generation = self.missions.fence_generation
            self.geofence.load(self.missions.fence)

    def _fence_refusal(self, position) -> str | None:
        """Why `position` (LOCAL_NED, m) is outside the geofence in force, or None."""
        self._fence_zones()
        return self.geofence.breach(position, self.home.position, self.params)

    def _on_heartbeat(self, msg, link) -> None:
        if msg.type == mavlink.MAV_TYPE_GCS and msg.get_srcSystem() != self._sysid:
            self._gcs_seen_at = self.clock.t
            self._gcs_seen_wall = time.monotonic()

    def _auto_disarm(self, now: float) -> None:
        detector = self.detector
        if not detector.landed:
            return
        if detector.took_off:
            limit = self.params["COM_DISARM_LAND"]
            if limit > 0 and now - detector.landed_at >= limit:
                self._disarm("Disarmed after landing")
        else:
            limit = self.params["COM_DISARM_PRFLT"]
            if limit > 0 and now - self._armed_at >= limit:
                self._disarm("Disarmed: no takeoff after arming")

    # -- the mission store -----------------------------------------------------------------------
    def _check_mission_store(self) -> None:
        """A new mission (or a clear) was stored since the last tick: it starts from item 0."""
        if self.missions is None or self.missions.generation == self._mission_generation:
            return
        self._mission_generation = self.missions.generation
        self.mission.restart()
        if self.nav is NavState.AUTO_MISSION:
            if self.missions.items:
                self._report(mavlink.MAV_SEVERITY_INFO, "New mission: restarting at item 0")
            else:
                self._switch(NavState.AUTO_LOITER)
                self._report(mavlink.MAV_SEVERITY_WARNING, "Mission cleared: holding")

    def _publish_mission_state(self) -> None:
        if self.mission is None:
            return
        in_mode = self.nav is NavState.AUTO_MISSION
        if self.mission.mission_finished:
            st = mavlink.MISSION_STATE_COMPLETE
        elif in_mode and self.armed:
            st = mavlink.MISSION_STATE_ACTIVE
        elif self.mission.started:
            st = mavlink.MISSION_STATE_PAUSED
        else:
            st = mavlink.MISSION_STATE_NOT_STARTED
        self.missions.set_state(st, in_mode)

    def _start_mission(self) -> Result:
        self._check_mission_store()      # an upload in the same batch of messages comes first
        # (an ArduPilot mission of item 0 alone, home, has nothing to fly either)
        if self.mission is None or len(self.missions.items) <= self.missions.first:
            return denied("Mission denied: no mission uploaded")
        refusal = self._no_position(NavState.AUTO_MISSION.name)
        if refusal is not None:
            return refusal
        if self.mission.mission_finished and self.landed:   # flown and landed: again from 0
            self.mission.restart()
        elif self.mission.mission_finished:
            return denied("Mission denied: already finished (upload or set an item first)")
        # ArduCopter takes the mission whatever the fence (AC_Fence checks where it flies)
        outside = None if self.personality.ardupilot_modes else self._mission_outside_fence()
        if outside is not None:
            return denied(f"Mission denied: item {outside} outside geofence")
        self.failsafe = Failsafe.NONE
        self._switch(NavState.AUTO_MISSION)
        return accepted()

    def _mission_outside_fence(self) -> int | None:
        """The first item whose point is outside the geofence while the fence acts (GF_ACTION
        not 0), as PX4's mission feasibility check ("Geofence violation for waypoint"), or None.
        Items without a position (lat/lon 0: here; RTL, NAV_DELAY, DO items) are not checked."""
        if self.params["GF_ACTION"] == 0:
            return None
        home = self.home.position
        for it in self.missions.items[self.missions.first:]:
            if not it.has_target or (it.x == 0 and it.y == 0):
                continue
            point = it.local(self.ltp, home[2])
            why = self._fence_refusal(point)
            if why is not None:
                log.warning("mission item %d at (%.1f, %.1f, %.1f) refused: %s", it.seq,
                            *point, why)
                return it.seq
        return None

    # -- the one switch ------------------------------------------------------------------------
    def _switch(self, nav: NavState, at: Reference | None = None) -> None:
        """Every mode change: the new mode is entered (from `at` when given, else from where
        the vehicle is, as that mode starts) and its entry reference takes effect."""
        ref = self.modes[nav].enter(self._state, at)
        if ref is not None:
            self.reference = ref
        if nav is not self.nav:
            log.info("mode %s -> %s", self.nav.name, nav.name)
        self.nav = nav
        self._landed_mode = None
        if self._asked_mode is not None and not self.personality.shows(self._asked_mode, nav):
            self._asked_mode = None      # left the asked mode: show what is flown

    def request_mode(self, nav: NavState) -> Result:
        """A mode change asked by a client: accepted, or refused with the reason."""
        if nav is self.nav:
            return accepted()
        refusal = self._no_position(nav.name)
        if refusal is not None:
            return refusal
        if nav is NavState.OFFBOARD and not self.offboard.streaming(self.params["COM_OF_LOSS_T"]):
            return rejected("Offboard denied: no setpoints streaming")
        if nav is NavState.AUTO_TAKEOFF:
            return self.takeoff(self.params["MIS_TAKEOFF_ALT"], math.nan)
        if nav is NavState.AUTO_MISSION:
            return self._start_mission()
        if nav in (NavState.AUTO_LAND, NavState.AUTO_RTL) and (not self.armed or self.landed):
            return denied(f"{nav.name} denied: not flying")
        self.failsafe = Failsafe.NONE
        self._switch(nav)
        return accepted()

    def _no_position(self, what: str) -> Result | None:
        """PX4, armed without a position (no GPS: the position-loss landing): every mode but
        AUTO.LAND is refused, TEMPORARILY_REJECTED with the reason: as PX4's modeCanRun, Hold,
        Return, Position, Takeoff, Mission, Orbit, Offboard and a reposition need one. Refused
        here rather than accepted and undone by the failsafe a tick later. (The ArduPilot
        personality refuses in ArduCopter's words, _position_refusal.)"""
        if self.personality is PX4 and self.armed and not self._gps_ok():
            return rejected(f"{what} not possible: no position (no GPS)")
        return None

    def takeoff(self, altitude: float, yaw: float) -> Result:
        """Climb to `altitude` m above the current ground point, then hold. Like PX4, a
        request below MIS_TAKEOFF_ALT climbs to MIS_TAKEOFF_ALT (and says so), and one below
        the current altitude holds that altitude (navigator/takeoff.cpp: not going down)."""
        if not self.armed:
            return rejected("Takeoff denied: disarmed")
        refusal = self._no_position(NavState.AUTO_TAKEOFF.name)
        if refusal is not None:
            return refusal
        if not altitude <= MAX_ALTITUDE:
            return denied(f"Takeoff altitude {altitude:g} m above the {MAX_ALTITUDE:g} m limit")
        minimum = self.params["MIS_TAKEOFF_ALT"]
        if altitude < minimum:
            altitude = minimum
            self._report(mavlink.MAV_SEVERITY_INFO,
                         f"Using minimum takeoff altitude: {minimum:.2f} m")
        state = self._state
        if altitude < state.altitude:
            altitude = state.altitude
            self._report(mavlink.MAV_SEVERITY_INFO, "Already higher than takeoff altitude")
        self.failsafe = Failsafe.NONE
        takeoff = self.modes[NavState.AUTO_TAKEOFF]
        self._switch(NavState.AUTO_TAKEOFF, at=takeoff.start(
            state, altitude, yaw if math.isfinite(yaw) else state.yaw))
        return accepted()

    def _arducopter_prearm(self) -> str | None:
        """ArduCopter's failing pre-arm check of those this vehicle has, in its words
        (AP_Arming_Copter::mandatory_gps_checks, AP_BattMonitor_Backend::arming_checks: the
        voltage below BATT_LOW_VOLT or BATT_CRT_VOLT, no timer), or None. ARMING_CHECK says
        which run, ArduPilot's bits (ARMING_CHECK_ALL 1, ARMING_CHECK_BATTERY 256): the
        position check is mandatory (Copter runs it with every check off), the battery's is
        not."""
        if not self._gps_ok():
            return "PreArm: Need Position Estimate"
        checks = int(self.params["ARMING_CHECK"])
        if self.battery is not None and checks & (ARMING_CHECK_ALL | ARMING_CHECK_BATTERY):
            why = self._arducopter_battery_prearm()
            if why is not None:
                return f"PreArm: Battery 1 {why}"
        return None

    def _arducopter_battery_prearm(self) -> str | None:
        """AP_BattMonitor_Backend::arming_checks, in its order: low voltage, low capacity,
        critical voltage, critical capacity, BATT_LOW_MAH below BATT_CRT_MAH."""
        p, state = self.params, self.battery.charge_state
        capacity = self._arducopter_capacity_level()
        volts_low = state >= ChargeState.LOW and (state == ChargeState.LOW
                                                  or p["BAT_LOW_THR"] > 0)
        if volts_low:
            return "low voltage failsafe"
        if capacity >= ChargeState.LOW and (capacity == ChargeState.LOW or p["BATT_LOW_MAH"] > 0):
            return "low capacity failsafe"
        if state >= ChargeState.LOW:
            return "critical voltage failsafe"
        if capacity >= ChargeState.CRITICAL:
            return "critical capacity failsafe"
        if 0 < p["BATT_LOW_MAH"] < p["BATT_CRT_MAH"]:
            return "capacity failsafe critical >= low"
        return None

    def _arducopter_capacity_level(self) -> ChargeState:
        """AP_BattMonitor_Backend::check_failsafe_types' capacity levels: fewer mAh left of
        BATT_CAPACITY than BATT_CRT_MAH (critical) or BATT_LOW_MAH (low), each 0: off."""
        p = self.params
        left = p["BATT_CAPACITY"] - self.battery.consumed_mah
        if p["BATT_CRT_MAH"] > 0 and left < p["BATT_CRT_MAH"]:
            return ChargeState.CRITICAL
        if p["BATT_LOW_MAH"] > 0 and left < p["BATT_LOW_MAH"]:
            return ChargeState.LOW
        return ChargeState.OK

    def _arm_refusal(self) -> str | None:
        """Why arming is refused now, or None: PX4's checks in its words, or ArduCopter's
        ("PreArm: ..." for the pre-arm checks, "Arm: ..." for the arm-time mode check)."""
        if self.personality.ardupilot_modes:
            prearm = self._arducopter_prearm()
            if prearm is not None:
                return prearm
            shown = self.custom_mode
            if shown in _NOT_ARMABLE or self.nav in (NavState.AUTO_LAND, NavState.AUTO_RTL):
                # AP_Arming_Copter::arm_checks: Mode::allows_arming (AUTO_OPTIONS 0)
                return f"Arm: {ARDUCOPTER_NAMES.get(shown, self.nav.name)} mode not armable"
        if not self._gps_ok():
            if self.params["COM_ARM_WO_GPS"] == 0:       # PX4: 0 requires the GPS lock
                return "Arming denied: no GPS fix"
            # 1 (PX4's default) allows arming without GPS, but PX4's mode check still needs
            # the mode to run: every mode here flies on a position
            return f"Arming denied: {self.nav.name} needs a position"
        if (self.battery is not None and self.battery.charge_state >= ChargeState.CRITICAL
                and not self.personality.ardupilot_modes):    # ArduCopter's: ARMING_CHECK's
            # PX4's batteryCheck: a critical or emergency warning fails arming in every mode
            return (f"Arming denied: battery level {self.battery.charge_state.name.lower()} "
                    f"({100 * self.battery.remaining:.0f} %)")
        if self.nav in (NavState.AUTO_LAND, NavState.AUTO_RTL):
            return f"Arming denied in {self.nav.name}: switch to a hold mode"
        if self.nav is NavState.OFFBOARD and not self.offboard.streaming(
                self.params["COM_OF_LOSS_T"]):
            return "Arming denied: offboard without setpoints"
        return None

    def arm(self, force: bool = False) -> Result:
        if self.armed:
            return accepted()
        if self.terminated:        # not even forced: PX4 latches termination until reboot
            return _arming_denied("Arming denied: flight terminated (restart)")
        reason = None if force else self._arm_refusal()
        if reason:
            return _arming_denied(reason)
        self.armed = True
        self._battery_warned = 1
        self.detector.reset()
        self._armed_at = self.clock.t
        if self._smart is not None:
            self._smart.start(self.clock.t, self._state.position)
        self._set_armed(True)
        if self.nav is not NavState.OFFBOARD:
            self.reference = hold(self._state)
        self._report(mavlink.MAV_SEVERITY_INFO, "Armed" + (" (forced)" if force else ""))
        if self.personality.ardupilot_modes and not force and self.params["ARMING_CHECK"] == 0:
            # AP_Arming::arm, armed with every optional check skipped (a forced arm skips them
            # all, and says nothing)
            self._report(mavlink.MAV_SEVERITY_WARNING, "Warning: Arming Checks Disabled")
        return accepted()

    def disarm(self, force: bool = False) -> Result:
        if not self.armed:
            return accepted()
        if not self.landed and not force:
            return denied("Disarming denied: not landed")
        self._disarm("Disarmed" + (" (forced)" if force else ""))
        return accepted()

    def _terminate(self) -> None:
        """Motors off for good, as PX4's termination: arming is refused and HEARTBEAT says
        MAV_STATE_FLIGHT_TERMINATION until the vehicle restarts."""
        self.terminated = True
        self._disarm("Disarmed: flight terminated")

    def _disarm(self, text: str) -> None:
        self.armed = False
        self.detector.landed = True
        self.failsafe = Failsafe.NONE
        self._set_armed(False)
        shown = self.custom_mode
        if self.nav in (NavState.AUTO_LAND, NavState.AUTO_RTL, NavState.AUTO_TAKEOFF,
                        NavState.AUTO_MISSION, NavState.ORBIT):
            if self.nav is NavState.AUTO_MISSION and self.mission.mission_finished:
                self.mission.restart()       # as PX4: a flown mission starts over next time
            self._switch(NavState.AUTO_LOITER, at=self.reference)
            if self.personality.ardupilot_modes:
                self._landed_mode = shown    # ArduCopter: the mode stays (PX4: AUTO.LOITER)
        self._report(mavlink.MAV_SEVERITY_INFO, text)

    def plant_failed(self, message: str) -> None:
        """The plant diverged and is being reset on the ground: report and disarm."""
        self._report(mavlink.MAV_SEVERITY_EMERGENCY, f"Vehicle lost: {message}")
        if self.armed:
            self._disarm("Disarmed: vehicle lost")
        self._switch(NavState.AUTO_LOITER, at=self.reference)

    # -- command handlers ----------------------------------------------------------------------
    def _cmd_arm(self, cmd: Command) -> Result:
        force = cmd.p2 == FORCE_ARM_MAGIC
        if cmd.p1 == 1:
            return self.arm(force)
        if cmd.p1 == 0:
            return self.disarm(force)
        return denied(f"Arm/disarm param1 {cmd.p1:g}: use 1 (arm) or 0 (disarm)")

    def _cmd_terminate(self, cmd: Command) -> Result:
        """MAV_CMD_DO_FLIGHTTERMINATION (MAVSDK's action.terminate): param1 > 0.5 turns the
        motors off for good, as GF_ACTION 4 does; the vehicle falls. As PX4's commander: DENIED
        when disarmed, and a termination is not undone by param1 0."""
        if not cmd.p1 > 0.5:
            return denied(f"Flight termination param1 {cmd.p1:g}: use 1; it cannot be undone")
        if not self.armed:
            return denied("Flight termination denied: disarmed")

        def terminate() -> None:
            self._report(mavlink.MAV_SEVERITY_EMERGENCY, "Flight termination")
            self._terminate()
        return accepted(after=terminate)

    def _cmd_takeoff(self, cmd: Command) -> Result:
        # PX4: param7 is AMSL altitude; NaN means MIS_TAKEOFF_ALT above the ground here.
        # Altitudes here are above the ground plane (z = 0), which is at the origin's AMSL.
        if math.isfinite(cmd.p7):
            if self.personality.takeoff_relative:     # ArduPilot: param7 above home
                altitude = cmd.p7 - self.home.position[2]
            elif cmd.frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                               mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
                altitude = cmd.p7 - self.home.position[2]
            else:
                altitude = cmd.p7 - self.ltp.alt
        else:
            altitude = self.params["MIS_TAKEOFF_ALT"]
        yaw = cmd.p4 if math.isfinite(cmd.p4) else math.nan     # rad, as PX4 reads it
        return self.takeoff(altitude, yaw)

    def _cmd_land(self, cmd: Command) -> Result:
        if not self.armed:
            return denied("Land denied: disarmed")
        # NaN, or 0/0 as COMMAND_LONG senders fill unused params (the mission items' rule
        # too, missions.Item.local): land here
        point = math.isfinite(cmd.p5) and math.isfinite(cmd.p6) and (cmd.p5, cmd.p6) != (0, 0)
        if point and not is_lat_lon(cmd.p5, cmd.p6):
            return denied(f"Land point ({cmd.p5:g}, {cmd.p6:g}) is not a lat, lon")
        here = hold(self._state)            # AUTO.LAND descends from here, or over the point
        x, y, z = here.position
        if point:
            x, y, _ = self.ltp.to_local(cmd.p5, cmd.p6, self.ltp.alt)
            if out_of_range(x, y, z):        # one STATUSTEXT: under 50 characters
                return denied(f"Land point {math.hypot(x, y) / 1000:.0f} km off: out of range")
        yaw = cmd.p4 if math.isfinite(cmd.p4) else here.yaw   # rad (PX4)
        self.failsafe = Failsafe.NONE
        self._switch(NavState.AUTO_LAND, at=Reference((x, y, z), wrap_pi(yaw)))
        return accepted()

    def _cmd_mission_start(self, cmd: Command) -> Result:
        """MAV_CMD_MISSION_START: param1 the first item (NaN or 0: the current one)."""
        store = self.missions
        if store is None or not store.items:
            return denied("Mission denied: no mission uploaded")
        first = cmd.p1
        if math.isfinite(first) and first != 0:
            if not (first == int(first) and 0 <= first < len(store.items)):
                return denied(f"Mission start: no item {first:g} ({len(store.items)} items)")
            store.set_current(int(first))
        if self.personality.ardupilot_modes and self.nav is not NavState.AUTO_MISSION:
            refused = self._position_refusal(ARDUCOPTER_MODES["AUTO"])    # set_mode(AUTO)
            if refused:
                return denied(refused)
        return self.request_mode(NavState.AUTO_MISSION)

    def _cmd_set_mission_current(self, cmd: Command) -> Result:
        """MAV_CMD_DO_SET_MISSION_CURRENT: param1 the item to continue from (in flight too)."""
        n = len(self.missions.items) if self.missions is not None else 0
        seq = cmd.p1
        if not (math.isfinite(seq) and seq == int(seq) and 0 <= seq < n):
            return denied(f"Set mission current: no item {seq:g} ({n} items)")
        # A mission stored since the last tick restarts at item 0 first: right after an
        # upload, that rewind must not undo the item asked for here.
        self._check_mission_store()
        self.missions.set_current(int(seq))
        return accepted()

    def _position_refusal(self, mode: int) -> str | None:
        """ArduCopter's Copter::set_mode: a mode whose requires_GPS() is true is refused
        without a position estimate (here: no GPS fix), in its words."""
        if mode in NEEDS_POSITION and not self._gps_ok():
            return f"Mode change to {ARDUCOPTER_NAMES[mode]} failed: requires position"
        return None

    def _cmd_rtl(self, cmd: Command) -> Result:
        if self.personality.ardupilot_modes and self.nav is not NavState.AUTO_RTL:
            refused = self._position_refusal(ARDUCOPTER_MODES["RTL"])
            if refused:
                return denied(refused)
        return self.request_mode(NavState.AUTO_RTL)

    def _cmd_set_mode(self, cmd: Command) -> Result:
        if not (math.isfinite(cmd.p1) and math.isfinite(cmd.p2) and math.isfinite(cmd.p3)):
            return denied("Set mode: NaN parameter")
        if not int(cmd.p1) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return denied(f"Set mode: only {self._custom_modes} custom modes (param1 bit 1) "
                          "are supported")
        if self.personality.ardupilot_modes:
            return self._ardupilot_mode(int(cmd.p2))
        return self._mode_by_number(int(cmd.p2), int(cmd.p3))

    @property
    def _custom_modes(self) -> str:
        return "ArduCopter" if self.personality.ardupilot_modes else "PX4"

    def _ardupilot_mode(self, mode: int) -> Result:
        """An ArduCopter custom_mode asked for: entered as its navigator mode, and shown."""
        nav = self.personality.ardupilot_nav(mode)
        if isinstance(nav, str):
            return denied(nav)
        if mode != self.custom_mode:         # Copter::set_mode: the mode in force is kept
            refused = self._position_refusal(mode)
            if refused:
                return denied(refused)
        if nav in (NavState.AUTO_LAND, NavState.AUTO_RTL) and (not self.armed or self.landed):
            # ArduCopter enters LAND (its init never fails) and RTL on the ground too; here the
            # navigator keeps holding and the mode is shown, refusing to arm as ArduCopter does
            self._landed_mode = mode
            return accepted()
        if mode == self._asked_mode and self.personality.shows(mode, self.nav):
            self._landed_mode = None
            return accepted()
        if mode == _SMART_RTL and self.armed and not self.landed:
            return self._smart_rtl()
        if mode == ARDUCOPTER_MODES["GUIDED"] and self.offboard.streaming(self.params["COM_OF_LOSS_T"]):
            nav = NavState.OFFBOARD      # GUIDED with setpoints already arriving follows them
        if nav is NavState.AUTO_LOITER and self.nav in (NavState.AUTO_LOITER, NavState.POSCTL):
            result = accepted()          # already holding: only the name shown changes
        else:
            result = self.request_mode(nav)
        if result.code == mavlink.MAV_RESULT_ACCEPTED:
            self._asked_mode = mode
            self._landed_mode = None
        return result

    def _smart_rtl(self) -> Result:
        """ArduCopter's SMART_RTL: back along the path recorded since arming (nav/smart_rtl.py),
        then land over home; refused as ModeSmartRTL::init fails without a path (SRTL_POINTS
        0, or the buffer full)."""
        way_back = self._smart.way_back()
        if way_back is None:
            return denied("Mode change to SMARTRTL failed: init failed")
        self.failsafe = Failsafe.NONE
        self._switch(NavState.AUTO_RTL)
        self.modes[NavState.AUTO_RTL].follow(way_back)
        self._asked_mode, self._landed_mode = _SMART_RTL, None
        return accepted()

    def _mode_by_number(self, main: int, sub: int) -> Result:
        if main in (3, 6):
            sub = 0
        nav = _BY_MODE.get((main, sub))
        if nav is None:
            if main in _MODE_NAMES:
                return denied(f"{_MODE_NAMES[main]} not available: it needs RC input")
            return denied(f"Mode {main}/{sub} unknown or not supported")
        return self.request_mode(nav)

    def _on_set_mode(self, msg, link) -> None:
        """The SET_MODE message, answered as PX4 answers it (the message becomes a
        DO_SET_MODE): COMMAND_ACK for command 176 to the sender, with the reason of a refusal
        in a STATUSTEXT on the same link."""
        conn = self._commands_conn
        if not conn.is_for_us(msg):
            return
        if not msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            result = denied(f"SET_MODE: only {self._custom_modes} custom modes")
        else:
            result = (self._ardupilot_mode(msg.custom_mode) if self.personality.ardupilot_modes
                      else self._mode_by_number(*nav_state_of(msg.custom_mode)))
        if result.reason:
            conn.statustext(mavlink.MAV_SEVERITY_WARNING if result.code else
                            mavlink.MAV_SEVERITY_INFO, result.reason, link)
        conn.send(conn.packer.command_ack_encode(
            mavlink.MAV_CMD_DO_SET_MODE, result.code, 0, 0, msg.get_srcSystem(),
            msg.get_srcComponent()), link)
        if result.after is not None:
            result.after()

    def _cmd_reposition(self, cmd: Command) -> Result:
        if cmd.frame is not None and cmd.frame not in LATLON_FRAMES:
            return denied(f"Reposition frame {cmd.frame} unsupported: use a global frame")
        if not self.armed or self.landed:
            return denied("Reposition denied: not flying")
        refusal = self._no_position("Reposition")
        if refusal is not None:
            return refusal
        change_mode = math.isfinite(cmd.p2) and int(cmd.p2) & 1
        if not change_mode and self.nav not in (NavState.AUTO_LOITER, NavState.POSCTL):
            return denied("Reposition denied: not in hold (set param2 bit 1 to switch)")
        here = self.reference if self.nav in (NavState.AUTO_LOITER, NavState.POSCTL) \
            else hold(self._state)
        x, y, z = here.position
        if math.isfinite(cmd.p5) and math.isfinite(cmd.p6):
            if not is_lat_lon(cmd.p5, cmd.p6):
                return denied(f"Reposition ({cmd.p5:g}, {cmd.p6:g}) is not a lat, lon")
            x, y, _ = self.ltp.to_local(cmd.p5, cmd.p6, self.ltp.alt)
        if math.isfinite(cmd.p7):
            if cmd.frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                             mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
                z = self.home.position[2] - cmd.p7
            else:
                z = self.ltp.alt - cmd.p7
        bad = out_of_range(x, y, z)
        if bad:
            return denied(f"Reposition {bad}")
        # PX4's navigator: a point outside the fence is not flown while the fence acts
        # (GF_ACTION not 0, "none"); the reason goes to the log, the STATUSTEXT is PX4's words
        fence = self.params["GF_ACTION"] != 0 and self._fence_refusal((x, y, z))
        if fence:
            log.warning("reposition to (%.1f, %.1f, %.1f) refused: %s", x, y, z, fence)
            return denied("Reposition is outside geofence")
        # param4 in radians: PX4's navigator reads it so and MAVSDK's goto_location sends so
        yaw = wrap_pi(cmd.p4 if math.isfinite(cmd.p4) else here.yaw)
        self.failsafe = Failsafe.NONE
        speed = self.cruise_speed
        if speed is None:
            speed = self.params[self.personality.mission_speed]
        if speed < self.params["MPC_XY_VEL_MAX"]:
            # flown there at the cruise speed (DO_CHANGE_SPEED or MPC_XY_CRUISE)
            self._switch(NavState.AUTO_LOITER, at=Reference(here.position, yaw))
            self.modes[NavState.AUTO_LOITER].fly_to(Reference((x, y, z), yaw), speed)
        else:
            self._switch(NavState.AUTO_LOITER, at=Reference((x, y, z), yaw))
        return accepted()

    def _cmd_orbit(self, cmd: Command) -> Result:
        """MAV_CMD_DO_ORBIT (PX4 multicopter; MAVSDK's do_orbit): param1 radius (m; its sign
        the direction, + clockwise seen from above), param2 tangential speed (m/s), param3
        ORBIT_YAW_BEHAVIOUR, param5/6 the centre's lat/lon, param7 its altitude AMSL (as PX4,
        whatever the frame). NaN (COMMAND_INT: INT32_MAX for x/y) keeps what is flown when
        already orbiting, else: radius RADIUS_MIN clockwise, DEFAULT_SPEED, the front to the
        centre, the centre here, the altitude held. As PX4's commander, TEMPORARILY_REJECTED
        when not flying ("Orbit command rejected"); and as FlightTaskOrbit, the radius within
        RADIUS_MIN..MC_ORBIT_RAD_MAX ("Orbit radius limit exceeded") and the speed cut to
        sqrt(2 m/s^2 r), said in the ACK's STATUSTEXT. Refused here where PX4 clamps or reads
        something this vehicle cannot fly: a speed below 0 (the radius gives the direction)
        or above SPEED_MAX or MPC_XY_VEL_MAX, headings 2 and 4, an unknown heading, a centre
        out of range. A refusal changes nothing."""
        if cmd.frame is not None and cmd.frame not in LATLON_FRAMES:
            return denied(f"Orbit frame {cmd.frame} unsupported: use a global frame")
        if not self.armed or self.landed:
            return rejected("Orbit command rejected: not flying")
        refusal = self._no_position(NavState.ORBIT.name)
        if refusal is not None:
            return refusal
        mode: Orbit = self.modes[NavState.ORBIT]
        orbiting = self.nav is NavState.ORBIT
        radius = cmd.p1 if math.isfinite(cmd.p1) else (
            math.copysign(mode.radius, mode.speed) if orbiting else orbit_nav.RADIUS_MIN)
        if not orbit_nav.RADIUS_MIN <= abs(radius) <= orbit_nav.RADIUS_MAX:
            return denied(f"Orbit radius limit exceeded: {abs(radius):g} m, use "
                          f"{orbit_nav.RADIUS_MIN:g}..{orbit_nav.RADIUS_MAX:g}")
        speed = cmd.p2 if math.isfinite(cmd.p2) else (
            abs(mode.speed) if orbiting else orbit_nav.DEFAULT_SPEED)
        limit = min(orbit_nav.SPEED_MAX, self.params["MPC_XY_VEL_MAX"])
        if not 0.0 <= speed <= limit:
            return denied(f"Orbit speed {speed:g} m/s: use 0..{limit:g} (" + (
                "MPC_XY_VEL_MAX)" if limit < orbit_nav.SPEED_MAX else "PX4's limit)"))
        yaw = cmd.p3 if math.isfinite(cmd.p3) else (
            mode.yaw_behaviour if orbiting else orbit_nav.YAW_TO_CENTRE)
        if yaw == orbit_nav.YAW_UNCHANGED:
            yaw = mode.yaw_behaviour if orbiting else orbit_nav.YAW_TO_CENTRE
        if yaw in _ORBIT_YAW_REFUSED:
            return denied(f"Orbit yaw {yaw:g} {_ORBIT_YAW_REFUSED[yaw]}"[:50])
        if yaw not in (orbit_nav.YAW_TO_CENTRE, orbit_nav.YAW_INITIAL, orbit_nav.YAW_TANGENT):
            return denied(f"Orbit yaw behaviour {yaw:g} unknown: use 0, 1, 3 or 5")
        here = self.reference if orbiting else hold(self._state)
        if math.isfinite(cmd.p5) and math.isfinite(cmd.p6):
            if not is_lat_lon(cmd.p5, cmd.p6):
                return denied(f"Orbit centre ({cmd.p5:g}, {cmd.p6:g}) is not a lat, lon")
            cx, cy, _ = self.ltp.to_local(cmd.p5, cmd.p6, self.ltp.alt)
        elif orbiting:
            cx, cy = mode.centre
        else:
            cx, cy = here.position[0], here.position[1]
        if math.isfinite(cmd.p7):
            z = self.ltp.alt - cmd.p7
        else:
            z = mode.z if orbiting else here.position[2]
        bad = out_of_range(cx, cy, z)
        if not bad and math.hypot(cx, cy) + abs(radius) > MAX_HORIZONTAL:
            bad = f"circle beyond {MAX_HORIZONTAL / 1000:g} km of the origin"
        if bad:
            return denied(f"Orbit {bad}"[:50])
        flown = min(speed, math.sqrt(orbit_nav.CENTRIPETAL_MAX * abs(radius)))
        note = "" if flown == speed else f"Orbit speed {speed:g} m/s: {flown:.2f} flown"
        self.failsafe = Failsafe.NONE
        if not orbiting:        # from the reference in force, with its velocity: no step
            ref = self.reference
            finite = all(math.isfinite(v) for v in ref.position + (ref.yaw,) + (
                ref.velocity or ()))
            self._switch(NavState.ORBIT, at=ref if finite else hold(self._state))
        heading = float(self._state.yaw)     # what YAW_INITIAL holds (PX4: the yaw now)
        mode.command((float(cx), float(cy)), float(z), abs(radius),
                     math.copysign(flown, radius), int(yaw), float(heading))
        return Result(mavlink.MAV_RESULT_ACCEPTED, note)

    @property
    def orbit(self) -> tuple[float, float, float, float] | None:
        """While orbiting, (radius m signed + clockwise, centre north, east, down m) for
        ORBIT_EXECUTION_STATUS; None otherwise."""
        if self.nav is not NavState.ORBIT:
            return None
        m = self.modes[NavState.ORBIT]
        return math.copysign(m.radius, m.speed), m.centre[0], m.centre[1], m.z

    @property
    def cruise_speed(self) -> float | None:
        """The horizontal speed (m/s) missions and repositions fly at, None: MPC_XY_CRUISE
        (both capped at MPC_XY_VEL_MAX). Set by DO_CHANGE_SPEED, the command or a mission
        item (the runner holds it, and a mission restart clears it)."""
        return None if self.mission is None else self.mission.runner.speed

    def _guided_item(self, item) -> tuple[int, str]:
        """ArduPilot's guided waypoint, a MISSION_ITEM(_INT) with current 2 (Mission Planner's
        "fly to here", DroneKit's simple_goto): in GUIDED a NAV_WAYPOINT is flown as
        DO_REPOSITION to its lat, lon, alt (and CONDITION_YAW turns), answered
        MAV_MISSION_ACCEPTED; anything refused is MAV_MISSION_ERROR, as ArduCopter's
        do_guided (which only takes them in GUIDED)."""
        error = mavlink.MAV_MISSION_ERROR
        if self._asked_mode != ARDUCOPTER_MODES["GUIDED"]:
            return error, "Guided waypoint denied: not in GUIDED"
        if item.command == mavlink.MAV_CMD_CONDITION_YAW:
            result = self._cmd_condition_yaw(Command(
                item.command, item.param1, item.param2, item.param3, item.param4, math.nan,
                math.nan, math.nan, None, (0, 0), None))
        elif item.command == mavlink.MAV_CMD_NAV_WAYPOINT:
            result = self._cmd_reposition(Command(
                mavlink.MAV_CMD_DO_REPOSITION, -1.0, 1.0, 0.0, math.nan, item.x / 1e7,
                item.y / 1e7, item.z, item.frame, (0, 0), None))
        else:
            return error, f"Guided item: command {item.command} unsupported (16, 115)"
        if result.code != mavlink.MAV_RESULT_ACCEPTED:
            return error, result.reason.replace("Reposition", "Guided waypoint")[:50]
        return mavlink.MAV_MISSION_ACCEPTED, ""

    def _cmd_condition_yaw(self, cmd: Command) -> Result:
        """MAV_CMD_CONDITION_YAW in GUIDED (ArduCopter; DroneKit's condition_yaw, MAVProxy's
        setyaw): param1 angle (deg, 0..360), param2 rate (deg/s, 0: CONDITION_YAW_RATE), param3
        direction (-1 ccw, 1 cw, 0 the shorter way for an absolute angle), param4 1 relative to
        the heading held, 0 absolute (from north). The vehicle holds where it is and turns.
        As ArduCopter: a bad angle or param4 is FAILED; here outside GUIDED it is DENIED (AUTO
        flies the mission's own headings)."""
        angle, rate, direction, relative = cmd.p1, cmd.p2, cmd.p3, cmd.p4
        if not (math.isfinite(angle) and 0.0 <= angle <= 360.0 and relative in (0.0, 1.0)):
            return Result(mavlink.MAV_RESULT_FAILED,
                          f"Condition yaw: angle {angle:g} (0..360), relative {relative:g} (0/1)")
        if self._asked_mode != ARDUCOPTER_MODES["GUIDED"] or self.nav not in (
                NavState.AUTO_LOITER, NavState.POSCTL, NavState.OFFBOARD):
            return denied("Condition yaw denied: only in GUIDED")
        if not self.armed or self.landed:
            return denied("Condition yaw denied: not flying")
        rate = math.radians(rate if math.isfinite(rate) and rate > 0 else CONDITION_YAW_RATE)
        here = self.reference if self.nav is not NavState.OFFBOARD else hold(self._state)
        sign = -1.0 if direction < 0 else 1.0
        if relative:
            by = sign * math.radians(angle)
        else:
            by = wrap_pi(math.radians(angle) - here.yaw)     # the shorter way
            if direction < 0 < by:
                by -= 2.0 * math.pi
            elif direction > 0 > by:
                by += 2.0 * math.pi
        self._switch(NavState.AUTO_LOITER, at=Reference(here.position, here.yaw))
        self.modes[NavState.AUTO_LOITER].turn(by, rate)
        return accepted()

    def _cmd_change_speed(self, cmd: Command) -> Result:
        """MAV_CMD_DO_CHANGE_SPEED: param1 speed type, param2 speed (m/s), param3 throttle.
        As PX4's navigator: a multicopter takes the speed as its horizontal cruise speed
        whether air (0) or ground (1) speed; -1 and -2 (MAVLink: no change / the default)
        give MPC_XY_CRUISE back. PX4 acks every value; here what cannot be flown is refused:
        climb/descent speed types (2, 3), a speed <= 0 other than -1/-2, NaN. The throttle
        (param3) is a fixed-wing setting: ignored, as PX4's multicopter does."""
        kind = 1.0 if math.isnan(cmd.p1) else cmd.p1
        if kind not in (0.0, 1.0):
            if kind in (2.0, 3.0):
                return Result(mavlink.MAV_RESULT_UNSUPPORTED,      # STATUSTEXTs: < 50 chars
                              f"Change speed: type {kind:g} (climb/descent) unsupported")
            return denied(f"Change speed: type {cmd.p1:g} unknown (0 air, 1 ground)")
        if self.mission is None:
            return Result(mavlink.MAV_RESULT_UNSUPPORTED, "Change speed: no navigator")
        speed = cmd.p2
        if speed in (-1.0, -2.0):
            self.mission.runner.speed = None
            return accepted()
        if not (math.isfinite(speed) and speed > 0.0):
            return denied(f"Change speed: {speed:g} m/s: use > 0, -1 or -2")
        if self.personality.speed_lift and speed < WPNAV_WP_SPEED_MIN:
            # AC_WPNav::set_speed_xy ignores it (WPNAV_WP_SPEED_MIN); here it is said
            return denied(f"Change speed: {speed:g} m/s below the "
                          f"{WPNAV_WP_SPEED_MIN:g} m/s minimum")
        self.mission.runner.speed = float(speed)
        return accepted()

    def _cmd_set_home(self, cmd: Command) -> Result:
        if cmd.p1 == 1:
            s = self._state
            self.home = Home((float(s.position[0]), float(s.position[1]), float(s.position[2])))
            return accepted()
        if not all(math.isfinite(v) for v in (cmd.p5, cmd.p6, cmd.p7)):
            return denied("Set home: lat, lon and alt must be finite")
        if not is_lat_lon(cmd.p5, cmd.p6):
            return denied(f"Set home ({cmd.p5:g}, {cmd.p6:g}) is not a lat, lon")
        x, y, z = self.ltp.to_local(cmd.p5, cmd.p6, cmd.p7)
        if math.hypot(x, y) > MAX_HORIZONTAL:
            return denied(f"Set home: more than {MAX_HORIZONTAL / 1000:g} km from the origin")
        self.home = Home((x, y, z))
        return accepted()

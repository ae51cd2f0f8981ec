"""The commander: arming, flight modes and failsafes as one explicit state machine (PX4 style).

States are PX4's navigation states with PX4's custom_mode numbers (main << 16 | sub << 24):

    POSCTL        3/0   hold the position where the mode was entered (there are no sticks)
    OFFBOARD      6/0   follow SET_POSITION_TARGET_LOCAL_NED (offboard.py)
    AUTO.TAKEOFF  4/2   climb to the takeoff altitude above the current point, then AUTO.LOITER
    AUTO.LOITER   4/3   hold a point (set on entry, moved by DO_REPOSITION)
    AUTO.MISSION  4/4   fly the stored mission item by item (missions.MissionRunner); leaving
                        it pauses (PX4: LOITER holds), entering again resumes at the current
                        item; the end lands if the last item is LAND/RTL, else holds there.
                        Items without a yaw face where they fly to (MPC_YAW_MODE 0) or keep
                        the heading (5); the runner takes DO_JUMPs between items.
                        Entered by DO_SET_MODE / SET_MODE 4/4 or MISSION_START (param1: the
                        first item); refused without a mission; DO_SET_MISSION_CURRENT moves
                        the current item, in flight too. Disarming after a finished mission
                        resets it to item 0 (PX4).
    AUTO.RTL      4/5   climb to RTL_RETURN_ALT, fly home, land there
    AUTO.LAND     4/6   descend at MPC_LAND_SPEED; landed -> disarm after COM_DISARM_LAND

Landed detection: in the air once above 0.2 m; landed again when below 0.1 m, slower than
0.25 m/s and commanded to the ground, for 0.5 s. Failsafes: in OFFBOARD, no valid setpoint for
COM_OF_LOSS_T -> hold (AUTO.LOITER); setpoints returning within COM_OBL_HOLD_T resume OFFBOARD,
otherwise AUTO.LAND. No GCS heartbeat for COM_DL_LOSS_T -> "Data link lost" and the NAV_DLL_ACT
action (none by default, as PX4). All times are simulated seconds, but for one guard: a link is
only lost after 1.5 s of wall-clock silence too, since ground stations heartbeat at 1 Hz of wall
time at any speedup.

The commander never touches the link or the plant directly: it reads a VehicleState, returns a
Reference, and acts through two callables given at construction (report, set_armed).
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from enum import Enum
from typing import Callable

from .clock import SimClock
from .commands import Command, CommandService, Result, accepted, denied, rejected
from .frames import LocalTangentPlane, wrap_pi
from .link import mavlink
from .missions import Done, Goto, Land, MissionRunner, ReturnToLaunch, Takeoff
from .offboard import Offboard
from .params import ParamTable
from .state import Reference, VehicleState

__all__ = ["Commander", "NavState", "custom_mode_of", "nav_state_of"]

GCS_BEAT_GRACE = 1.5  # wall s: one missed 1 Hz ground-station heartbeat

log = logging.getLogger("vehicle.commander")

FORCE_MAGIC = 21196        # MAV_CMD_COMPONENT_ARM_DISARM param2 that skips checks

IN_AIR_ABOVE = 0.2         # m: armed vehicle higher than this is flying
LANDED_BELOW = 0.1         # m
LANDED_SPEED = 0.25        # m/s
LANDED_FOR = 0.5           # s
TAKEOFF_DONE_WITHIN = 0.15  # fraction of the climb (and at most 0.3 m) left when takeoff ends
RTL_ARRIVED_WITHIN = 0.5   # m


class NavState(Enum):
    """PX4 navigation states this vehicle flies, valued (main mode, sub mode)."""

    POSCTL = (3, 0)
    OFFBOARD = (6, 0)
    AUTO_TAKEOFF = (4, 2)
    AUTO_LOITER = (4, 3)
    AUTO_MISSION = (4, 4)
    AUTO_RTL = (4, 5)
    AUTO_LAND = (4, 6)


_BY_MODE = {s.value: s for s in NavState}
_MODE_NAMES = {1: "MANUAL", 2: "ALTCTL", 5: "ACRO", 7: "STABILIZED", 8: "RATTITUDE"}


def custom_mode_of(state: NavState) -> int:
    main, sub = state.value
    return (main << 16) | (sub << 24)


def nav_state_of(custom_mode: int) -> tuple[int, int]:
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


class Failsafe(Enum):
    NONE = "none"
    OFFBOARD_HOLD = "offboard lost: holding"
    OFFBOARD_LAND = "offboard lost: landing"
    DATALINK = "ground station lost"


class RtlPhase(Enum):
    CLIMB = 1
    RETURN = 2
    DESCEND = 3


@dataclass
class Home:
    """Home in LOCAL_NED (m); the local origin itself stays where the vehicle booted."""

    position: tuple[float, float, float]


class Commander:
    """Arming, modes, failsafes; turns the vehicle's situation into a Reference each tick."""

    def __init__(self, commands: CommandService, clock: SimClock, params: ParamTable,
                 offboard: Offboard, ltp: LocalTangentPlane, state: VehicleState,
                 report: Callable[[int, str], None], set_armed: Callable[[bool], None],
                 mission: MissionRunner | None = None):
        self.clock = clock
        self.params = params
        self.offboard = offboard
        self.ltp = ltp
        self._report = report
        self._set_armed = set_armed
        self.armed = False
        self.nav = NavState.AUTO_LOITER
        self.landed = True
        self.failsafe = Failsafe.NONE
        self.home = Home((float(state.position[0]), float(state.position[1]),
                          float(state.position[2])))
        self.reference = _hold(state)
        self._state = state
        self._took_off = False
        self._armed_at = 0.0
        self._landed_at = 0.0
        self._low_since: float | None = None
        self._failsafe_at = 0.0
        self._takeoff_alt = 0.0
        self._rtl_phase = RtlPhase.CLIMB
        self._rtl_alt = 0.0
        self.mission = mission
        self._mis_seq = -1            # the item the mission state below belongs to
        self._mis_origin = (0.0, 0.0, 0.0)
        self._mis_landing = False
        self._mis_taking_off = False
        self._mis_started = False
        if mission is not None:
            mission.service.on_change = self._mission_changed
        for cmd_id, handler in (
                (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, self._cmd_arm),
                (mavlink.MAV_CMD_NAV_TAKEOFF, self._cmd_takeoff),
                (mavlink.MAV_CMD_NAV_LAND, self._cmd_land),
                (mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, self._cmd_rtl),
                (mavlink.MAV_CMD_DO_SET_MODE, self._cmd_set_mode),
                (mavlink.MAV_CMD_DO_REPOSITION, self._cmd_reposition),
                (mavlink.MAV_CMD_DO_SET_HOME, self._cmd_set_home),
                (mavlink.MAV_CMD_MISSION_START, self._cmd_mission_start),
                (mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, self._cmd_set_mission_current)):
            commands.register(cmd_id, handler)
        self._sysid = commands.conn.sysid
        self._commands_conn = commands.conn
        self._gcs_seen_at: float | None = None
        self._gcs_seen_wall = 0.0
        self.link_lost = False
        commands.conn.subscribe("SET_MODE", self._on_set_mode)
        commands.conn.subscribe("HEARTBEAT", self._on_heartbeat)

    # -- what the link reports ---------------------------------------------------------------
    @property
    def custom_mode(self) -> int:
        return custom_mode_of(self.nav)

    @property
    def base_mode(self) -> int:
        return mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
            mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)

    @property
    def system_status(self) -> int:
        if self.failsafe is not Failsafe.NONE:
            return mavlink.MAV_STATE_CRITICAL
        return mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY

    @property
    def landed_state(self) -> int:
        if self.landed:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.nav is NavState.AUTO_TAKEOFF or (self.nav is NavState.AUTO_MISSION
                                                 and self._mis_taking_off):
            return mavlink.MAV_LANDED_STATE_TAKEOFF    # PX4: a takeoff setpoint, also in MISSION
        if self.nav is NavState.AUTO_LAND or (self.nav is NavState.AUTO_RTL
                                              and self._rtl_phase is RtlPhase.DESCEND) or (
                self.nav is NavState.AUTO_MISSION and self._mis_landing):
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR

    @property
    def armable(self) -> bool:
        return self._arm_refusal() is None

    # -- the tick ------------------------------------------------------------------------------
    def update(self, state: VehicleState, dt: float) -> Reference:
        """Advance the state machine to now; the Reference for the next `dt` simulated seconds."""
        self._state = state
        now = self.clock.t
        self._check_datalink(state, now)
        if self.armed:
            self._detect_landing(state, now)
            self._check_offboard_loss(state, now)
            self._auto_disarm(now)
        ref = self._reference(state, dt)
        self.reference = ref
        self._publish_mission_state()
        return ref

    def _detect_landing(self, state: VehicleState, now: float) -> None:
        height = state.altitude    # the ground is the plane z = 0 of the local frame
        if self.landed:
            if height > IN_AIR_ABOVE:
                self.landed = False
                self._took_off = True
                self._low_since = None
            return
        commanded_down = -self.reference.position[2] < LANDED_BELOW
        speed = state.speed
        if height < LANDED_BELOW and speed < LANDED_SPEED and commanded_down:
            if self._low_since is None:
                self._low_since = now
            elif now - self._low_since >= LANDED_FOR:
                self.landed = True
                self._landed_at = now
                self._report(mavlink.MAV_SEVERITY_INFO, "Landing detected")
        else:
            self._low_since = None

    def _check_offboard_loss(self, state: VehicleState, now: float) -> None:
        loss_t = self.params["COM_OF_LOSS_T"]
        if self.nav is NavState.OFFBOARD and not self.offboard.streaming(loss_t):
            self.failsafe = Failsafe.OFFBOARD_HOLD
            self._failsafe_at = now
            self._enter(NavState.AUTO_LOITER, state)
            self._report(mavlink.MAV_SEVERITY_CRITICAL,
                         f"Failsafe: no offboard setpoint for {loss_t:g} s, holding")
        elif self.failsafe is Failsafe.OFFBOARD_HOLD:
            if self.offboard.last_valid_time > self._failsafe_at:
                self.failsafe = Failsafe.NONE
                self._enter(NavState.OFFBOARD, state)
                self._report(mavlink.MAV_SEVERITY_INFO, "Offboard setpoints back: offboard")
            elif now - self._failsafe_at >= self.params["COM_OBL_HOLD_T"]:
                self.failsafe = Failsafe.OFFBOARD_LAND
                self._enter(NavState.AUTO_LAND, state)
                self._report(mavlink.MAV_SEVERITY_CRITICAL, "Failsafe: offboard still lost, landing")

    def _on_heartbeat(self, msg, link) -> None:
        if msg.type == mavlink.MAV_TYPE_GCS and msg.get_srcSystem() != self._sysid:
            self._gcs_seen_at = self.clock.t
            self._gcs_seen_wall = time.monotonic()

    def _check_datalink(self, state: VehicleState, now: float) -> None:
        """No GCS heartbeat for COM_DL_LOSS_T (simulated) seconds: report, act per NAV_DLL_ACT
        (0 none, as PX4's default; 1 hold; 2 return; 3 land) when flying.

        Ground stations heartbeat at 1 Hz of wall time whatever the speedup, so at 10x their
        beats are 10 simulated seconds apart: a link also needs GCS_BEAT_GRACE wall seconds of
        silence (a missed beat) before it counts as lost, and one that keeps beating is never
        lost at any speedup."""
        if self._gcs_seen_at is None:
            return
        lost = (now - self._gcs_seen_at > self.params["COM_DL_LOSS_T"]
                and time.monotonic() - self._gcs_seen_wall > GCS_BEAT_GRACE)
        if lost == self.link_lost:
            return
        self.link_lost = lost
        if not lost:
            self._report(mavlink.MAV_SEVERITY_INFO, "Data link regained")
            return
        action = int(self.params["NAV_DLL_ACT"])
        self._report(mavlink.MAV_SEVERITY_CRITICAL, "Data link lost")
        if action == 0 or not self.armed or self.landed:
            return
        nav = {1: NavState.AUTO_LOITER, 2: NavState.AUTO_RTL, 3: NavState.AUTO_LAND}[action]
        self._enter(nav, state)
        self.failsafe = Failsafe.DATALINK
        self._report(mavlink.MAV_SEVERITY_CRITICAL, f"Failsafe: data link lost, {nav.name}")

    def _auto_disarm(self, now: float) -> None:
        if not self.landed:
            return
        if self._took_off:
            limit = self.params["COM_DISARM_LAND"]
            if limit > 0 and now - self._landed_at >= limit:
                self._disarm("Disarmed after landing")
        else:
            limit = self.params["COM_DISARM_PRFLT"]
            if limit > 0 and now - self._armed_at >= limit:
                self._disarm("Disarmed: no takeoff after arming")

    def _reference(self, state: VehicleState, dt: float) -> Reference:
        nav = self.nav
        if nav is NavState.OFFBOARD:
            return self.offboard.reference(state, dt)
        if nav is NavState.AUTO_TAKEOFF:
            x, y, _ = self.reference.position
            if self.armed and state.altitude >= self._takeoff_alt - min(
                    0.3, TAKEOFF_DONE_WITHIN * self._takeoff_alt):
                self.nav = NavState.AUTO_LOITER
                self._report(mavlink.MAV_SEVERITY_INFO, "Takeoff complete")
            return Reference((x, y, -self._takeoff_alt), self.reference.yaw)
        if nav is NavState.AUTO_LAND:
            return self._descend(self.reference, dt)
        if nav is NavState.AUTO_RTL:
            return self._rtl(state, dt)
        if nav is NavState.AUTO_MISSION and self.armed:
            return self._mission_reference(state, dt)
        return self.reference      # POSCTL, LOITER: the hold point set on entry

    # -- AUTO.MISSION ----------------------------------------------------------------------------
    def _mission_reference(self, state: VehicleState, dt: float) -> Reference:
        """The current item's action as a reference; the runner advances through the items."""
        run = self.mission
        run.acceptance = self.params["NAV_ACC_RAD"]
        run.yaw_mode = int(self.params["MPC_YAW_MODE"])
        action = run.update(state.position, self.clock.t, self.landed, self.home.position[2])
        ref = self.reference
        if run.seq != self._mis_seq:           # a new item starts here
            self._mis_seq = run.seq
            self._mis_origin = tuple(float(v) for v in state.position)
            self._mis_landing = False
            if isinstance(action, ReturnToLaunch):
                self._rtl_phase = RtlPhase.CLIMB
                self._rtl_alt = max(state.altitude, self.params["RTL_RETURN_ALT"])
            if isinstance(action, Done):
                self._report(mavlink.MAV_SEVERITY_INFO, "Mission finished"
                             + (", landed" if self.landed else ", holding"))
        ox, oy, _ = self._mis_origin
        self._mis_taking_off = isinstance(action, Takeoff)
        bad = _out_of_range(action)
        if bad:
            log.warning("mission item %d: %s", run.seq, bad)
            self._report(mavlink.MAV_SEVERITY_CRITICAL,    # one STATUSTEXT: under 50 chars
                         f"Mission item {run.seq} out of range: holding")
            self._enter(NavState.AUTO_LOITER, state)
            return self.reference
        if isinstance(action, Takeoff):
            return Reference((ox, oy, self.home.position[2] - action.altitude), ref.yaw)
        if isinstance(action, Goto):
            x, y, z = action.position
            yaw = wrap_pi(action.yaw) if math.isfinite(action.yaw) else ref.yaw
            if self.landed:                    # no takeoff item: climb here first (as PX4)
                return Reference((ox, oy, z), yaw)
            return self._toward((x, y, z), yaw, action.speed, dt)
        if isinstance(action, Land):
            x = ox if math.isnan(action.north) else action.north
            y = oy if math.isnan(action.east) else action.east
            yaw = wrap_pi(action.yaw) if math.isfinite(action.yaw) else ref.yaw
            if not self._mis_landing:          # fly to the land point at this altitude first
                if math.hypot(state.position[0] - x, state.position[1] - y) \
                        > self.params["NAV_ACC_RAD"]:
                    return self._toward((x, y, ref.position[2]), yaw, run.speed, dt)
                self._mis_landing = True
                ref = Reference((x, y, ref.position[2]), yaw)
            return self._descend(Reference(ref.position, yaw), dt)
        if isinstance(action, ReturnToLaunch):
            self._mis_landing = self._rtl_phase is RtlPhase.DESCEND
            return self._rtl(state, dt)
        return Reference(ref.position, ref.yaw)   # Done: hold (on the ground after LAND/RTL)

    def _toward(self, target, yaw: float, speed: float | None, dt: float) -> Reference:
        """The target, approached horizontally at `speed` (DO_CHANGE_SPEED) when that is below
        MPC_XY_VEL_MAX: the reference moves along the line, with its velocity as feed-forward;
        otherwise the science's shaping approaches it at MPC_XY_VEL_MAX."""
        if speed is None or speed >= self.params["MPC_XY_VEL_MAX"]:
            return Reference(tuple(target), yaw)
        cx, cy, _ = self.reference.position
        dx, dy = target[0] - cx, target[1] - cy
        dist, step = math.hypot(dx, dy), speed * dt
        if dist <= step:
            return Reference(tuple(target), yaw)
        ux, uy = dx / dist, dy / dist
        return Reference((cx + ux * step, cy + uy * step, target[2]), yaw,
                         (ux * speed, uy * speed, 0.0))

    def _mission_changed(self, items) -> None:
        """A new mission (or a clear) was stored: it starts from its first item."""
        if self.mission is None:
            return
        self.mission.restart()
        self._mis_seq = -1
        self._mis_started = False
        if self.nav is NavState.AUTO_MISSION:
            if items:
                self._report(mavlink.MAV_SEVERITY_INFO, "New mission: restarting at item 0")
            else:
                self._enter(NavState.AUTO_LOITER, self._state)
                self._report(mavlink.MAV_SEVERITY_WARNING, "Mission cleared: holding")

    def _publish_mission_state(self) -> None:
        run = self.mission
        if run is None:
            return
        in_mode = self.nav is NavState.AUTO_MISSION
        if run.finished:
            st = mavlink.MISSION_STATE_COMPLETE
        elif in_mode and self.armed:
            st = mavlink.MISSION_STATE_ACTIVE
        elif self._mis_started:
            st = mavlink.MISSION_STATE_PAUSED
        else:
            st = mavlink.MISSION_STATE_NOT_STARTED
        run.service.set_state(st, in_mode)

    def _start_mission(self) -> Result:
        run = self.mission
        if run is None or not run.service.items:
            return denied("Mission denied: no mission uploaded")
        if run.finished and self.landed:      # flown and landed: fly it again from the start
            run.restart()
        elif run.finished:
            return denied("Mission denied: already finished (upload or set an item first)")
        run.start()
        self._mis_seq = -1
        self._mis_started = True
        self.failsafe = Failsafe.NONE
        if self.nav is not NavState.AUTO_MISSION:
            log.info("mode %s -> AUTO_MISSION at item %d", self.nav.name, run.seq)
        self.nav = NavState.AUTO_MISSION
        return accepted()

    def _descend(self, ref: Reference, dt: float) -> Reference:
        x, y, z = ref.position
        speed = self.params["MPC_LAND_SPEED"]
        z = min(0.0, z + speed * dt)
        return Reference((x, y, z), ref.yaw, (0.0, 0.0, speed if z < 0.0 else 0.0))

    def _rtl(self, state: VehicleState, dt: float) -> Reference:
        ref = self.reference
        hx, hy, hz = self.home.position
        if self._rtl_phase is RtlPhase.CLIMB:
            target = (ref.position[0], ref.position[1], hz - self._rtl_alt)
            if state.altitude >= self._rtl_alt - RTL_ARRIVED_WITHIN:
                self._rtl_phase = RtlPhase.RETURN
            return Reference(target, ref.yaw)
        if self._rtl_phase is RtlPhase.RETURN:
            target = (hx, hy, hz - self._rtl_alt)
            if math.hypot(state.position[0] - hx, state.position[1] - hy) < RTL_ARRIVED_WITHIN:
                self._rtl_phase = RtlPhase.DESCEND
            return Reference(target, ref.yaw)
        return self._descend(ref, dt)

    # -- transitions ---------------------------------------------------------------------------
    def _enter(self, nav: NavState, state: VehicleState) -> None:
        """Switch navigation state; sets the new state's initial reference."""
        if nav is NavState.OFFBOARD:
            self.offboard.begin(state)
        elif nav in (NavState.POSCTL, NavState.AUTO_LOITER, NavState.AUTO_LAND):
            self.reference = _hold(state)     # LAND descends from here
        elif nav is NavState.AUTO_RTL:
            self._rtl_phase = RtlPhase.CLIMB
            self._rtl_alt = max(state.altitude, self.params["RTL_RETURN_ALT"])
            self.reference = _hold(state)
        if nav is not self.nav:
            log.info("mode %s -> %s", self.nav.name, nav.name)
        self.nav = nav

    def request_mode(self, nav: NavState) -> Result:
        """A mode change asked by a client: accepted, or refused with the reason."""
        if nav is self.nav:
            return accepted()
        if nav is NavState.OFFBOARD and not self.offboard.streaming(self.params["COM_OF_LOSS_T"]):
            return rejected("Offboard denied: no setpoints streaming")
        if nav is NavState.AUTO_TAKEOFF:
            return self.takeoff(self.params["MIS_TAKEOFF_ALT"], math.nan)
        if nav is NavState.AUTO_MISSION:
            return self._start_mission()
        if nav in (NavState.AUTO_LAND, NavState.AUTO_RTL) and (not self.armed or self.landed):
            return denied(f"{nav.name} denied: not flying")
        self.failsafe = Failsafe.NONE
        self._enter(nav, self._state)
        return accepted()

    def takeoff(self, altitude: float, yaw: float) -> Result:
        """Climb to `altitude` m above the current ground point, then hold. Like PX4, a
        request below MIS_TAKEOFF_ALT climbs to MIS_TAKEOFF_ALT (and says so)."""
        if not self.armed:
            return rejected("Takeoff denied: disarmed")
        if not altitude <= 1000.0:
            return denied(f"Takeoff altitude {altitude:g} m above the 1000 m limit")
        minimum = self.params["MIS_TAKEOFF_ALT"]
        if altitude < minimum:
            altitude = minimum
            self._report(mavlink.MAV_SEVERITY_INFO,
                         f"Using minimum takeoff altitude: {minimum:.2f} m")
        state = self._state
        self.failsafe = Failsafe.NONE
        self._takeoff_alt = altitude
        x, y, _ = state.position
        self.reference = Reference((float(x), float(y), -altitude),
                                   yaw if math.isfinite(yaw) else state.yaw)
        self.nav = NavState.AUTO_TAKEOFF
        return accepted()

    def _arm_refusal(self) -> str | None:
        if self.nav in (NavState.AUTO_LAND, NavState.AUTO_RTL):
            return f"Arming denied in {self.nav.name}: switch to a hold mode"
        if self.nav is NavState.OFFBOARD and not self.offboard.streaming(
                self.params["COM_OF_LOSS_T"]):
            return "Arming denied: offboard without setpoints"
        return None

    def arm(self, force: bool = False) -> Result:
        if self.armed:
            return accepted()
        reason = None if force else self._arm_refusal()
        if reason:
            return denied(reason)
        self.armed = True
        self.landed = True
        self._took_off = False
        self._armed_at = self.clock.t
        self._low_since = None
        self._set_armed(True)
        if self.nav is not NavState.OFFBOARD:
            self.reference = _hold(self._state)
        self._report(mavlink.MAV_SEVERITY_INFO, "Armed" + (" (forced)" if force else ""))
        return accepted()

    def disarm(self, force: bool = False) -> Result:
        if not self.armed:
            return accepted()
        if not self.landed and not force:
            return denied("Disarming denied: not landed")
        self._disarm("Disarmed" + (" (forced)" if force else ""))
        return accepted()

    def _disarm(self, text: str) -> None:
        self.armed = False
        self.landed = True
        self.failsafe = Failsafe.NONE
        self._set_armed(False)
        if self.nav in (NavState.AUTO_LAND, NavState.AUTO_RTL, NavState.AUTO_TAKEOFF):
            self.nav = NavState.AUTO_LOITER
        if self.nav is NavState.AUTO_MISSION:
            self.nav = NavState.AUTO_LOITER
            if self.mission.finished:        # as PX4: a flown mission starts over next time
                self.mission.restart()
                self._mis_started = False
        self._report(mavlink.MAV_SEVERITY_INFO, text)

    def plant_failed(self, message: str) -> None:
        """The plant diverged and is being reset on the ground: report and disarm."""
        self._report(mavlink.MAV_SEVERITY_EMERGENCY, f"Vehicle lost: {message}")
        if self.armed:
            self._disarm("Disarmed: vehicle lost")
        self.nav = NavState.AUTO_LOITER

    # -- command handlers ----------------------------------------------------------------------
    def _cmd_arm(self, cmd: Command) -> Result:
        force = cmd.p2 == FORCE_MAGIC
        if cmd.p1 == 1:
            return self.arm(force)
        if cmd.p1 == 0:
            return self.disarm(force)
        return denied(f"Arm/disarm param1 {cmd.p1:g}: use 1 (arm) or 0 (disarm)")

    def _cmd_takeoff(self, cmd: Command) -> Result:
        # PX4: param7 is AMSL altitude; NaN means MIS_TAKEOFF_ALT above the ground here.
        # Altitudes here are above the ground plane (z = 0), which is at the origin's AMSL.
        if math.isfinite(cmd.p7):
            if cmd.frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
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
        self.failsafe = Failsafe.NONE
        self._enter(NavState.AUTO_LAND, self._state)
        x, y, z = self.reference.position
        if math.isfinite(cmd.p5) and math.isfinite(cmd.p6):
            if not (-90 <= cmd.p5 <= 90 and -180 <= cmd.p6 <= 180):
                return denied(f"Land point ({cmd.p5:g}, {cmd.p6:g}) is not a lat, lon")
            x, y, _ = self.ltp.to_local(cmd.p5, cmd.p6, self.ltp.alt)
        yaw = cmd.p4 if math.isfinite(cmd.p4) else self.reference.yaw   # rad (PX4)
        self.reference = Reference((x, y, z), wrap_pi(yaw))
        return accepted()

    def _cmd_mission_start(self, cmd: Command) -> Result:
        """MAV_CMD_MISSION_START: param1 the first item (NaN or 0: the current one)."""
        run = self.mission
        if run is None or not run.service.items:
            return denied("Mission denied: no mission uploaded")
        first = cmd.p1
        if math.isfinite(first) and first != 0:
            if not (first == int(first) and 0 <= first < len(run.service.items)):
                return denied(f"Mission start: no item {first:g} "
                              f"({len(run.service.items)} items)")
            run.service.set_current(int(first))
        return self.request_mode(NavState.AUTO_MISSION)

    def _cmd_set_mission_current(self, cmd: Command) -> Result:
        """MAV_CMD_DO_SET_MISSION_CURRENT: param1 the item to continue from (in flight too)."""
        run = self.mission
        n = len(run.service.items) if run is not None else 0
        seq = cmd.p1
        if not (math.isfinite(seq) and seq == int(seq) and 0 <= seq < n):
            return denied(f"Set mission current: no item {seq:g} ({n} items)")
        run.service.set_current(int(seq))
        return accepted()

    def _cmd_rtl(self, cmd: Command) -> Result:
        return self.request_mode(NavState.AUTO_RTL)

    def _cmd_set_mode(self, cmd: Command) -> Result:
        if not (math.isfinite(cmd.p1) and math.isfinite(cmd.p2) and math.isfinite(cmd.p3)):
            return denied("Set mode: NaN parameter")
        if not int(cmd.p1) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return denied("Set mode: only PX4 custom modes (param1 bit 1) are supported")
        return self._mode_by_number(int(cmd.p2), int(cmd.p3))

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
        if not self._commands_conn.is_for_us(msg):
            return
        if not msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self._report(mavlink.MAV_SEVERITY_WARNING, "SET_MODE: only PX4 custom modes")
            return
        result = self._mode_by_number(*nav_state_of(msg.custom_mode))
        if result.reason:
            self._report(mavlink.MAV_SEVERITY_WARNING, result.reason)

    def _cmd_reposition(self, cmd: Command) -> Result:
        if not self.armed or self.landed:
            return denied("Reposition denied: not flying")
        change_mode = math.isfinite(cmd.p2) and int(cmd.p2) & 1
        if not change_mode and self.nav not in (NavState.AUTO_LOITER, NavState.POSCTL):
            return denied("Reposition denied: not in hold (set param2 bit 1 to switch)")
        here = self.reference if self.nav in (NavState.AUTO_LOITER, NavState.POSCTL) \
            else _hold(self._state)
        x, y, z = here.position
        if math.isfinite(cmd.p5) and math.isfinite(cmd.p6):
            if not (-90 <= cmd.p5 <= 90 and -180 <= cmd.p6 <= 180):
                return denied(f"Reposition ({cmd.p5:g}, {cmd.p6:g}) is not a lat, lon")
            x, y, _ = self.ltp.to_local(cmd.p5, cmd.p6, self.ltp.alt)
        if math.isfinite(cmd.p7):
            if cmd.frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                             mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
                z = self.home.position[2] - cmd.p7
            else:
                z = self.ltp.alt - cmd.p7
        if not (math.hypot(x, y) <= 10_000.0 and -1000.0 <= z <= 0.0):
            return denied(f"Reposition target ({x:.0f}, {y:.0f}, {z:.0f}) m NED out of range")
        # param4 in radians: PX4's navigator reads it so and MAVSDK's goto_location sends so
        yaw = cmd.p4 if math.isfinite(cmd.p4) else here.yaw
        self.failsafe = Failsafe.NONE
        self.nav = NavState.AUTO_LOITER
        self.reference = Reference((x, y, z), wrap_pi(yaw))
        return accepted()

    def _cmd_set_home(self, cmd: Command) -> Result:
        if cmd.p1 == 1:
            s = self._state
            self.home = Home((float(s.position[0]), float(s.position[1]), float(s.position[2])))
            return accepted()
        if not all(math.isfinite(v) for v in (cmd.p5, cmd.p6, cmd.p7)):
            return denied("Set home: lat, lon and alt must be finite")
        if not (-90 <= cmd.p5 <= 90 and -180 <= cmd.p6 <= 180):
            return denied(f"Set home ({cmd.p5:g}, {cmd.p6:g}) is not a lat, lon")
        x, y, z = self.ltp.to_local(cmd.p5, cmd.p6, cmd.p7)
        if math.hypot(x, y) > 10_000.0:
            return denied("Set home: more than 10 km from the origin")
        self.home = Home((x, y, z))
        return accepted()


def _out_of_range(action) -> str | None:
    """Why a mission action cannot be flown (a reason), or None: the same bounds as
    DO_REPOSITION, 10 km from the origin and 1000 m of altitude."""
    if isinstance(action, Goto):
        x, y, z = action.position
    elif isinstance(action, Takeoff):
        x, y, z = 0.0, 0.0, -action.altitude
    elif isinstance(action, Land):
        x = 0.0 if math.isnan(action.north) else action.north
        y = 0.0 if math.isnan(action.east) else action.east
        z = 0.0
    else:
        return None
    if not (math.hypot(x, y) <= 10_000.0 and -1000.0 <= z <= 0.0):
        return f"target ({x:.0f}, {y:.0f}, {z:.0f}) m NED out of range"
    return None


def _hold(state: VehicleState) -> Reference:
    """Hold where the vehicle is, never below the ground."""
    x, y, z = (float(v) for v in state.position)
    return Reference((x, y, min(z, 0.0)), state.yaw)

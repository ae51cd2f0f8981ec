"""The failsafes, as one pure function: evaluate(inputs, params) -> Action | None.

As PX4's commander/failsafe (tested by failsafe_test.cpp with a table of cases): the commander
gathers what the failsafes look at into `Inputs` each tick, calls evaluate(), and applies the
Action it returns (a mode change, the failsafe now in force, STATUSTEXTs). Nothing here reads
a clock, the link or the plant; all times are simulated seconds but one (`gcs_silent_wall`).

- Offboard loss: in OFFBOARD, no valid setpoint for COM_OF_LOSS_T -> COM_OBL_RC_ACT, PX4's
  numbers (>= 1.14): 6 terminate (motors off at once, as GF_ACTION 4) and 7 disarm act at once;
  the others hold (AUTO.LOITER) first, setpoints returning resume OFFBOARD, and after
  COM_OBL_HOLD_T (not PX4's: it acts at once) 3 returns, 4 lands (the default here: today's
  hold-then-land; PX4's default 0 is Position mode). There is no RC, so 0 Position, 1 Altitude
  and 2 Manual fall back to Hold as PX4's failsafe does without manual control; 5 holds on.
- Data link loss: no GCS heartbeat for COM_DL_LOSS_T -> "Data link lost" and, when flying,
  NAV_DLL_ACT (0 none, as PX4's default; 1 hold; 2 return; 3 land; 5 terminate, motors off at
  once; 6 disarm at once; 4, PX4's removed Outback Challenge recovery, is refused). Ground stations heartbeat at
  1 Hz of wall time at any speedup, so a link also needs GCS_BEAT_GRACE wall seconds of silence
  (a missed beat) before it counts as lost; one that keeps beating is never lost.
- Low battery (PX4's battery warning, BAT_LOW_THR / BAT_CRIT_THR / BAT_EMERGEN_THR): each new
  level is announced as PX4 does; COM_LOW_BAT_ACT acts when flying: 0 warn only; 1 return at
  critical; 2 land at critical; 3 return at critical, land at emergency (PX4's numbers). A
  return is not started in AUTO.RTL or AUTO.LAND, a landing not in AUTO.LAND; the level is
  still said then, in the words of PX4's notifyUser ("Critical battery level, land now",
  "Emergency battery level, land immediately").
  With the ArduPilot personality (BATT_FS_LOW_ACT in the table) ArduCopter's two stages
  instead: the commander hands in the level whose voltage stayed below BATT_LOW_VOLT or
  BATT_CRT_VOLT for BATT_LOW_TIMER, or whose mAh left of BATT_CAPACITY are below BATT_LOW_MAH
  or BATT_CRT_MAH; each new level says "Battery 1 is low|critical <V>V used
  <mAh> mAh" and "Battery Failsafe", and BATT_FS_LOW_ACT or BATT_FS_CRT_ACT acts, ArduCopter's
  numbers (0 none, 1 land, 2 RTL, 3/4 SmartRTL: RTL, 5 terminate: motors off, 6 RTL, 7 brake:
  hold), unless a more urgent one acted at the low level (Copter's failsafe priorities). On
  the ground the vehicle disarms ("Battery Failsafe - Disarming"); while landing with
  FS_OPTIONS bit 8 it lands on ("Battery Failsafe - Continuing Landing"). The ArduPilot
  personality ranks with ArduCopter's rules, not PX4's (_arducopter_ranked): a failsafe
  asking for the mode in force (ArduCopter's mode number, Inputs.mode) changes nothing, a GCS
  failsafe while landing lands on only as ArduCopter's does (FS_OPTIONS 8, or after a battery
  failsafe that landed), and one in a pilot-controlled mode flies on with FS_OPTIONS 16.
- Geofence breach (geofence.py: the fence list, GF_MAX_HOR_DIST, GF_MAX_VER_DIST): said once
  per breach; GF_ACTION as PX4 numbers it: 0 none, 1 warning, 2 hold, 3 return, 4 terminate
  (motors off at once), 5 land. Back inside, a new breach is said and acted on again; so is a
  new kind of breach while outside (vertical after horizontal, a fence zone), and a GF_ACTION
  changed while outside is acted on (PX4's checkFailsafe: "Allow action to be updated").
- Position loss (no GPS fix): when flying, PX4's Descend (NAVIGATION_STATE_DESCEND): the
  HEARTBEAT says AUTO.LAND (4/6, as px4_custom_mode.h maps DESCEND), the text is PX4's
  "Failsafe activated: Autopilot disengaged, switching to Descend", and it ranks above a
  landing; it is flown as AUTO.LAND, straight down at MPC_LAND_SPEED (Action.descend). Nothing
  else acts until the fix is back.
- Manual control loss: flying POSCTL on MANUAL_CONTROL sticks (manual.py) that fell silent for
  COM_RC_LOSS_T -> "Manual control lost" and NAV_RCL_ACT, PX4's numbers: 0 none (POSCTL holds
  the point), 1 hold, 2 return (PX4's default), 3 land, 5 terminate, 6 disarm. Only POSCTL
  needs the sticks; the automatic modes and OFFBOARD fly on without them, as PX4's
  COM_RCL_EXCEPT leaves them by default, and a vehicle never given sticks has none to lose.

With the PX4 personality, ranked as PX4's FailsafeBase::getSelectedAction ranks its actions
(framework.h, rising severity: none, warn, hold, return, land, descend, disarm, terminate): a
new failsafe whose action is not more severe than the one in force is only said (its flags
kept, the mode left alone), so a landing is never turned into a return or a hold and a battery return never into a
data-link hold. PX4's own exceptions too: already landing (AUTO.LAND asked for), a return
becomes a warning and a data-link loss is not acted on; and as modeCanRun, a hold, return or
landing that cannot run without a position (no GPS) descends instead.

Hold first (COM_FAIL_ACT_T, PX4's default 5 s): a return or landing of the data-link, manual
control, battery or geofence failsafe starts with "Failsafe activated: entering Hold for N
seconds" and AUTO.LOITER, and is flown when the hold is over; a mode change meanwhile takes
over (PX4's user takeover), and its cause cleared meanwhile (the link regained, back inside
the fence, the sticks fresh) nothing is flown: the vehicle holds on. As PX4: holds, terminate
and disarm act at once, as do the offboard loss (its own COM_OBL_HOLD_T) and the position loss
(Hold cannot run), and a vehicle already doing something more severe than holding gets no
delay. 0 (below 0.1) acts at once. A new such cause during the hold (the data link lost during
a geofence hold, with a more severe action) is announced again, "entering Hold for N seconds"
with the seconds left (PX4 1.15 notifies every new action), and is flown when that hold ends.

evaluate() returns at most one Action per call; the commander calls it once per tick.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import Enum
from typing import Mapping

from .nav.base import NavState

__all__ = ["Failsafe", "Inputs", "Params", "Action", "evaluate", "GCS_BEAT_GRACE"]

GCS_BEAT_GRACE = 1.5  # wall s: one missed 1 Hz ground-station heartbeat

# MAV_SEVERITY numbers (kept here so the module needs no pymavlink)
EMERGENCY, CRITICAL, WARNING, INFO = 0, 2, 4, 6


class Failsafe(Enum):
    """The failsafe in force (what SYS_STATUS calls CRITICAL)."""

    NONE = "none"
    OFFBOARD_HOLD = "offboard lost: holding"
    OFFBOARD_LAND = "offboard lost: landing"
    OFFBOARD_RETURN = "offboard lost: returning"
    OFFBOARD_OFF = "offboard lost: motors off"
    DATALINK = "ground station lost"
    BATTERY = "battery low"
    POSITION = "position lost"
    GEOFENCE = "geofence breached"
    MANUAL = "manual control lost"


@dataclass(slots=True)      # not frozen: the commander refreshes one in place every tick
class Inputs:
    """What the failsafes look at, at simulated time `t` (s); evaluate() only reads it
    (and keeps nothing of it).

    active, active_since: the failsafe in force and when it engaged; offboard_last: when the
    last valid offboard setpoint arrived (-inf: never); gcs_seen: when the last GCS heartbeat
    arrived (None: never), gcs_silent_wall: wall s since then; link_lost: the data link is
    already declared lost."""

    t: float
    nav: NavState
    armed: bool
    landed: bool
    active: Failsafe = Failsafe.NONE
    active_since: float = 0.0
    delayed: "Action | None" = None   # held first (COM_FAIL_ACT_T): the Action flown after
    fence_acted: tuple = ()           # (GF_ACTION, kind of breach) the breach was acted on with
    offboard_last: float = -math.inf
    gcs_seen: float | None = None
    gcs_silent_wall: float = 0.0
    link_lost: bool = False
    battery: int = 1              # MAV_BATTERY_CHARGE_STATE now: 1 OK, 2 LOW, 3 CRITICAL, 4 EMERGENCY
    battery_warned: int = 1       # the highest level already announced since arming
    battery_volts: float = 0.0    # V and mAh used: ArduCopter's battery text
    battery_mah: float = 0.0
    gps_ok: bool = True           # a position fix (false: injected GPS failure)
    descending: bool = False      # the AUTO.LAND flown is a failsafe's Descend (Action.descend)
    manual_lost: bool = False     # MANUAL_CONTROL sticks were taken and are stale now
    fence: str | None = None      # why the vehicle is outside the geofence (None: inside)
    fence_warned: bool = False    # this breach was already acted on
    landing: bool = False         # the mode flown is landing (LAND, RTL's descent, a mission's)
    mode: int | None = None       # ArduCopter's custom_mode shown (None: the one `nav` shows)


@dataclass(frozen=True)
class Params:
    """The failsafe parameters, PX4's names (s, or PX4's action numbers). No defaults here: the
    vehicle's parameter table (param_defs.py) is their one source, read through `of`."""

    COM_OF_LOSS_T: float
    COM_OBL_HOLD_T: float
    COM_OBL_RC_ACT: int
    COM_DL_LOSS_T: float
    NAV_DLL_ACT: int
    COM_LOW_BAT_ACT: int
    GF_ACTION: int
    NAV_RCL_ACT: int
    # ArduCopter's battery actions (the ArduPilot personality); None: COM_LOW_BAT_ACT's rules
    BATT_FS_LOW_ACT: int | None = None
    BATT_FS_CRT_ACT: int | None = None
    COM_FAIL_ACT_T: float = 0.0    # the hold first; 0 here, the table's default is PX4's 5 s
    FS_OPTIONS: int = 0            # ArduCopter's failsafe options bitmask (_arducopter_ranked)

    @classmethod
    def of(cls, table: Mapping[str, float]) -> "Params":
        ardupilot = "BATT_FS_LOW_ACT" in table
        return cls(table["COM_OF_LOSS_T"], table["COM_OBL_HOLD_T"],
                   int(table["COM_OBL_RC_ACT"]), table["COM_DL_LOSS_T"],
                   int(table["NAV_DLL_ACT"]), int(table["COM_LOW_BAT_ACT"]),
                   int(table["GF_ACTION"]), int(table["NAV_RCL_ACT"]),
                   int(table["BATT_FS_LOW_ACT"]) if ardupilot else None,
                   int(table["BATT_FS_CRT_ACT"]) if ardupilot else None,
                   table["COM_FAIL_ACT_T"],
                   int(table["FS_OPTIONS"]) if ardupilot else 0)


KEEP = "keep"                     # Action.delayed: leave the hold-first Action as it is


@dataclass(frozen=True)
class Action:
    """What the commander does: switch to `nav` (None: stay), put `failsafe` in force, send
    `texts` ((MAV_SEVERITY, text) pairs) and, when not None, set the link state."""

    failsafe: Failsafe
    nav: NavState | None = None
    texts: tuple[tuple[int, str], ...] = ()
    link_lost: bool | None = None
    battery_warned: int | None = None
    fence_warned: bool | None = None
    terminate: bool = False       # flight termination: motors off (GF_ACTION 4)
    disarm: bool = False          # motors off now, not latched (COM_OBL_RC_ACT 7, NAV_DLL_ACT 6)
    delayed: object = KEEP        # KEEP: the hold-first Action in force stays; else the new one
    fence_acted: tuple | None = None
    # PX4's Descend (no position): flown as AUTO.LAND (the HEARTBEAT PX4 sends for it too),
    # ranked DESCEND
    descend: bool = False
    mode: int | None = None       # the ArduCopter mode entered, shown (None: the one nav shows)


# NAV_DLL_ACT and NAV_RCL_ACT number a loss's actions alike (PX4's): 1 hold, 2 return, 3 land,
# 5 terminate (motors off at once), 6 disarm at once; any other value flies on
_LOSS_NAV = {1: NavState.AUTO_LOITER, 2: NavState.AUTO_RTL, 3: NavState.AUTO_LAND}
LOSS_TERMINATE, LOSS_DISARM = 5, 6
# The data-link failsafe's texts (PX4's words; a personality may say them its own way)
LINK_LOST, LINK_REGAINED = "Data link lost", "Data link regained"
LINK_ACTION = "Failsafe: data link lost, "     # + what it does
MANUAL_LOST = "Manual control lost"
MANUAL_ACTION = "Failsafe: manual control lost, "


def evaluate(i: Inputs, p: Params) -> Action | None:
    """The first failsafe that acts now, or None, ranked against the one in force (_ranked).
    The commander applies the Action and calls again (the Action changes the inputs) until
    None."""
    held = _hold_over(i, p)
    if held is not None:
        return held
    action = (_datalink(i, p) or _position(i, p) or _geofence(i, p) or _battery(i, p)
              or _manual(i, p) or _offboard(i, p))
    if action is None:
        return None
    if p.BATT_FS_LOW_ACT is not None:      # the ArduPilot personality: ArduCopter's rules
        return _arducopter_ranked(i, p, action)
    return _ranked(i, p, action)


# PX4's FailsafeBase::Action order (framework.h): a later one takes precedence
WARN, HOLD, RTL, LAND, DESCEND, DISARM, TERMINATE = 1, 5, 6, 7, 8, 9, 10
_NAV_RANK = {NavState.AUTO_LOITER: HOLD, NavState.AUTO_RTL: RTL, NavState.AUTO_LAND: LAND}
# the failsafes whose return or landing holds first (PX4's UserTakeoverAllowed::Auto)
_HOLD_FIRST = (Failsafe.DATALINK, Failsafe.MANUAL, Failsafe.BATTERY, Failsafe.GEOFENCE)
HOLD_TEXT = "Failsafe activated: entering Hold for {} seconds"     # PX4's notifyUser
# PX4's notifyUser for the actions that leave position control (Descend): the event's words
DESCEND_TEXT = "Failsafe activated: Autopilot disengaged, switching to Descend"


def _rank(a: Action) -> int:
    """How severe the action is, PX4's order: 0 none, WARN said only, .. TERMINATE."""
    if a.terminate:
        return TERMINATE
    if a.disarm:
        return DISARM
    if a.descend:
        return DESCEND
    return WARN if a.nav is None else _NAV_RANK.get(a.nav, WARN)


def _in_force(i: Inputs) -> int:
    """The rank of the failsafe flown now (a hold-first counts as what follows it)."""
    if i.active is Failsafe.NONE:
        return 0
    rank = DESCEND if i.descending else _NAV_RANK.get(i.nav, WARN)
    if i.delayed is not None:
        rank = max(rank, _rank(i.delayed))
    return rank


def _said_only(i: Inputs, p: Params, a: Action) -> Action:
    """`a` subsumed by the failsafe in force: its first text and its flags, no mode change."""
    failsafe = Failsafe.POSITION if a.failsafe is Failsafe.POSITION else i.active
    texts = a.texts[:1]
    if a.failsafe is Failsafe.BATTERY and a.battery_warned in _BUSY and p.BATT_FS_LOW_ACT is None:
        texts = (_BUSY[a.battery_warned],)        # the level, not a return it does not fly
    return replace(a, failsafe=failsafe, nav=None, texts=texts, terminate=False,
                   disarm=False, delayed=KEEP, descend=False)


def _ranked(i: Inputs, p: Params, a: Action) -> Action:
    """`a` as PX4's getSelectedAction would fly it: only a more severe action than the one in
    force is taken; a hold, return or landing that cannot run without a position descends
    (modeCanRun); PX4's "already landing" rules; and a return or landing held first
    (COM_FAIL_ACT_T)."""
    new = _rank(a)
    if a.failsafe is Failsafe.NONE or new <= WARN:
        return a                       # said only, a clear, setpoints back: not an action
    if not i.gps_ok and a.nav in _NAV_RANK and not a.descend:
        # Hold, RTL and Land need a position: PX4 falls back to Descend (getSelectedAction)
        a = replace(a, nav=NavState.AUTO_LAND, descend=True,
                    texts=(*a.texts[:1], (CRITICAL, DESCEND_TEXT)))
        new = DESCEND
    user_landing = i.active is Failsafe.NONE and i.nav is NavState.AUTO_LAND
    if user_landing and (a.failsafe is Failsafe.DATALINK or a.nav is NavState.AUTO_RTL):
        return _said_only(i, p, a)        # PX4: no data-link failsafe, no return while landing
    if new <= _in_force(i):
        return _said_only(i, p, a)
    held = _NAV_RANK.get(i.nav, WARN) if i.active is not Failsafe.NONE else 0
    if (p.COM_FAIL_ACT_T >= 0.1 and a.failsafe in _HOLD_FIRST and new in (RTL, LAND)
            and i.gps_ok and held <= HOLD):
        # A new cause while a hold first is in force (PX4 1.15's _notification_required) is
        # announced as the first was, with the hold's seconds left: the hold goes on, it does
        # not start again (the commander keeps its start).
        left = p.COM_FAIL_ACT_T - (i.t - i.active_since if i.delayed is not None else 0.0)
        hold = ((CRITICAL, HOLD_TEXT.format(int(max(left, 0.0) + 0.5))),)  # PX4 rounds so
        return replace(a, nav=NavState.AUTO_LOITER, texts=(*a.texts[:1], *hold),
                       delayed=replace(a, texts=a.texts[1:] or (
                           (CRITICAL, f"Failsafe: hold over, {a.nav.name}"),),
                           link_lost=None, battery_warned=None, fence_warned=None,
                           fence_acted=None, delayed=None))
    return replace(a, delayed=None)


# FS_OPTIONS bits ArduCopter's GCS and battery failsafes read here (ArduCopter's
# FailsafeOption); bits 1 and 4 (RC failsafe: no RC here) and 32 (gripper) are stored only
FS_CONTINUE_AUTO_GCS, FS_CONTINUE_LANDING, FS_CONTINUE_PILOT_GCS = 2, 8, 16
# ArduCopter's mode numbers the ranking compares (personality.ARDUCOPTER_MODES; kept here, as
# the severities are, so that this module needs nothing of the link)
AC_RTL, AC_LAND, AC_SMART_RTL = 6, 9, 21
_AC_MODE = {NavState.AUTO_RTL: AC_RTL, NavState.AUTO_LAND: AC_LAND}
# Mode::is_autopilot() (ArduCopter's mode.h): AUTO, GUIDED, RTL, CIRCLE, LAND, AVOID_ADSB,
# GUIDED_NOGPS, SMART_RTL, FOLLOW, ZIGZAG, AUTOROTATE, AUTO_RTL; the others (LOITER, POSHOLD,
# BRAKE, ALT_HOLD, ...) are pilot-controlled, whether or not a pilot is there
AC_AUTOPILOT = frozenset({3, 4, 6, 7, 9, 19, 20, 21, 23, 24, 26, 27})
# BATT_FS_*_ACT 3 SmartRTL or RTL, 4 SmartRTL or land: flown as RTL here (_AP_BAT_NAV)
_AP_BAT_SMART = (3, 4)


def _land_on(i: Inputs) -> NavState | None:
    """ArduCopter's do_failsafe_action(LAND) while landing: LAND (from RTL's descent or a
    mission's landing), nothing in LAND already (set_mode keeps the mode in force)."""
    return None if i.nav is NavState.AUTO_LAND else NavState.AUTO_LAND


def _arducopter_ranked(i: Inputs, p: Params, a: Action) -> Action:
    """`a` as ArduCopter flies it, the ArduPilot personality's counterpart of _ranked
    (Copter::failsafe_gcs_on_event, handle_battery_failsafe, do_failsafe_action). A GCS
    failsafe while landing lands on after a battery failsafe as urgent as landing ("GCS +
    Battery Failsafe - Continuing Landing") or with FS_OPTIONS 8 ("GCS Failsafe - Continuing
    Landing"), and in AUTO flies the mission on with FS_OPTIONS 2 ("GCS Failsafe - Continuing
    Auto Mode"), and in a pilot-controlled mode (not Mode::is_autopilot: LOITER, POSHOLD,
    BRAKE) flies on with FS_OPTIONS 16, ArduCopter's default ("GCS Failsafe - Continuing
    Pilot Control"); otherwise it acts, an RTL replacing a LAND too, as ArduCopter's. A mode
    change to the mode in force changes nothing (Copter::set_mode), compared as ArduCopter's
    mode numbers: an RTL in RTL's descent goes on descending, it does not start over with a
    climb, but an RTL in SMART_RTL is RTL (a climb to RTL_ALT, straight home). A SmartRTL
    action (BATT_FS_*_ACT 3, 4) changes nothing in SMART_RTL, nor in RTL, as it flies RTL
    here (ArduCopter's would switch to SMART_RTL)."""
    mode = i.mode if i.mode is not None else _AC_MODE.get(i.nav)
    if a.failsafe is Failsafe.DATALINK and a.link_lost and (
            a.nav is not None or a.terminate or a.disarm):
        said = None
        if i.landing and _battery_landed(i, p):
            said, nav = "GCS + Battery Failsafe - Continuing Landing", _land_on(i)
        elif i.landing and p.FS_OPTIONS & FS_CONTINUE_LANDING:
            said, nav = "GCS Failsafe - Continuing Landing", _land_on(i)
        elif i.nav is NavState.AUTO_MISSION and p.FS_OPTIONS & FS_CONTINUE_AUTO_GCS:
            said, nav = "GCS Failsafe - Continuing Auto Mode", None
        elif p.FS_OPTIONS & FS_CONTINUE_PILOT_GCS and mode is not None \
                and mode not in AC_AUTOPILOT:
            said, nav = "GCS Failsafe - Continuing Pilot Control", None
        if said is not None:
            return replace(a, nav=nav, texts=((WARNING, said),), terminate=False,
                           disarm=False)
    asked = _AC_MODE.get(a.nav)
    if asked is None:
        return a
    smart = (a.failsafe is Failsafe.BATTERY and a.battery_warned is not None
             and _ap_battery_act(a.battery_warned, p) in _AP_BAT_SMART)
    if asked == mode or (smart and mode in (AC_RTL, AC_SMART_RTL)):
        return replace(a, nav=None)
    return replace(a, mode=asked)


def _hold_over(i: Inputs, p: Params) -> Action | None:
    """The hold-first over (COM_FAIL_ACT_T since it began): the action it held back. Its
    cause cleared meanwhile, nothing is (PX4 selects from the conditions in force each
    cycle): the link regained and back inside the fence say so (_datalink, _geofence), the
    sticks fresh again cancel it here; the vehicle holds on."""
    if i.delayed is None or i.active is Failsafe.NONE or i.nav is not NavState.AUTO_LOITER:
        return None
    if i.delayed.failsafe is Failsafe.MANUAL and not i.manual_lost:
        return Action(i.active, delayed=None)
    if i.t - i.active_since < p.COM_FAIL_ACT_T:
        return None
    return i.delayed


def _cancelled(i: Inputs, cause: Failsafe) -> object:
    """Action.delayed for `cause` cleared: None (nothing held back any more) when the hold
    first in force is its own, else KEEP. The vehicle holds on, as PX4 leaves it."""
    return None if i.delayed is not None and i.delayed.failsafe is cause else KEEP


def _loss_action(act: int, failsafe: Failsafe, lost: tuple[int, str], what: str,
                 **fields) -> Action | None:
    """What a loss's action number `act` does in flight: `lost` said first, then `what` + the
    action; `fields` are the Action's own (the data link's link_lost). None: it flies on."""
    if act == LOSS_TERMINATE:
        return Action(failsafe, None, (lost, (CRITICAL, what + "terminating"),
                                       (EMERGENCY, "Flight termination")),
                      terminate=True, **fields)
    if act == LOSS_DISARM:
        return Action(failsafe, None, (lost, (CRITICAL, what + "disarming")), disarm=True,
                      **fields)
    nav = _LOSS_NAV.get(act)
    if nav is None:
        return None
    return Action(failsafe, nav, (lost, (CRITICAL, what + nav.name)), **fields)


def _manual(i: Inputs, p: Params) -> Action | None:
    if not (i.manual_lost and i.nav is NavState.POSCTL and i.armed and not i.landed):
        return None
    # None (0, 4): POSCTL holds its point and says the loss itself
    return _loss_action(p.NAV_RCL_ACT, Failsafe.MANUAL, (CRITICAL, MANUAL_LOST), MANUAL_ACTION)


def _datalink(i: Inputs, p: Params) -> Action | None:
    if i.gcs_seen is None:
        return None
    lost = i.t - i.gcs_seen > p.COM_DL_LOSS_T and i.gcs_silent_wall > GCS_BEAT_GRACE
    if lost == i.link_lost:
        return None
    if not lost:       # regained: a return or landing held back for the loss is not flown
        return Action(i.active, texts=((INFO, LINK_REGAINED),), link_lost=False,
                      delayed=_cancelled(i, Failsafe.DATALINK))
    lost_text = (CRITICAL, LINK_LOST)
    if i.armed and not i.landed:
        action = _loss_action(p.NAV_DLL_ACT, Failsafe.DATALINK, lost_text, LINK_ACTION,
                              link_lost=True)
        if action is not None:
            return action
    return Action(i.active, texts=(lost_text,), link_lost=True)


# COM_OBL_RC_ACT -> what follows the hold (any other value: hold on)
_OBL_AFTER_HOLD = {3: (Failsafe.OFFBOARD_RETURN, NavState.AUTO_RTL, "returning"),
                   4: (Failsafe.OFFBOARD_LAND, NavState.AUTO_LAND, "landing")}
OBL_TERMINATE, OBL_DISARM = 6, 7


def _offboard(i: Inputs, p: Params) -> Action | None:
    if not i.armed:
        return None
    act = p.COM_OBL_RC_ACT
    if i.nav is NavState.OFFBOARD and not i.t - i.offboard_last <= p.COM_OF_LOSS_T:
        lost = f"Failsafe: no offboard setpoint for {p.COM_OF_LOSS_T:g} s"
        if act == OBL_TERMINATE:
            return Action(Failsafe.OFFBOARD_OFF, None, (
                (CRITICAL, f"{lost}, terminating"), (EMERGENCY, "Flight termination")),
                terminate=True)
        if act == OBL_DISARM:
            return Action(Failsafe.OFFBOARD_OFF, None, ((CRITICAL, f"{lost}, disarming"),),
                          disarm=True)
        return Action(Failsafe.OFFBOARD_HOLD, NavState.AUTO_LOITER,
                      ((CRITICAL, f"{lost}, holding"),))
    if i.active is Failsafe.OFFBOARD_HOLD:
        if i.offboard_last > i.active_since:
            return Action(Failsafe.NONE, NavState.OFFBOARD,
                          ((INFO, "Offboard setpoints back: offboard"),))
        after = _OBL_AFTER_HOLD.get(act)
        if after is not None and i.t - i.active_since >= p.COM_OBL_HOLD_T:
            failsafe, nav, what = after
            return Action(failsafe, nav, ((CRITICAL, f"Failsafe: offboard still lost, {what}"),))
    return None


LOW, CRITICAL_LEVEL, EMERGENCY_LEVEL = 2, 3, 4       # MAV_BATTERY_CHARGE_STATE
# COM_LOW_BAT_ACT -> the mode at (critical, emergency); None: warn only
_BAT_NAV = {0: (None, None), 1: (NavState.AUTO_RTL, NavState.AUTO_RTL),
            2: (NavState.AUTO_LAND, NavState.AUTO_LAND),
            3: (NavState.AUTO_RTL, NavState.AUTO_LAND)}
_ADVICE = {CRITICAL_LEVEL: "Critical battery level!, landing advised",
           EMERGENCY_LEVEL: "Dangerous battery level!, please land!"}
_NAME = {CRITICAL_LEVEL: "Critical battery level!", EMERGENCY_LEVEL: "Dangerous battery level!"}
# a new level while already returning or landing: PX4's notifyUser warnings (framework.cpp)
_BUSY = {CRITICAL_LEVEL: (CRITICAL, "Critical battery level, land now"),
         EMERGENCY_LEVEL: (EMERGENCY, "Emergency battery level, land immediately")}


def _battery(i: Inputs, p: Params) -> Action | None:
    """PX4's texts (commander's battery_failsafe): one per new level, while armed."""
    if not i.armed or i.battery <= i.battery_warned:
        return None
    if p.BATT_FS_LOW_ACT is not None:
        return _arducopter_battery(i, p)
    level = i.battery
    if level == LOW:
        return Action(i.active, texts=((CRITICAL, "Low battery level! Return advised"),),
                      battery_warned=level)
    nav = _BAT_NAV.get(p.COM_LOW_BAT_ACT, (None, None))[level == EMERGENCY_LEVEL]
    busy = ((NavState.AUTO_RTL, NavState.AUTO_LAND) if nav is NavState.AUTO_RTL
            else (NavState.AUTO_LAND,))
    if nav is None or i.landed:
        return Action(i.active, texts=((EMERGENCY if level == EMERGENCY_LEVEL else CRITICAL,
                                        _ADVICE[level]),), battery_warned=level)
    if i.nav in busy:
        return Action(i.active, texts=(_BUSY[level],), battery_warned=level)
    what = "executing RTL" if nav is NavState.AUTO_RTL else "landing"
    # CRITICAL as PX4's failsafe action notification ("Failsafe activated", critical)
    return Action(Failsafe.BATTERY, nav, ((CRITICAL, f"{_NAME[level]}, {what}"),),
                  battery_warned=level)


# ArduCopter's BATT_FS_*_ACT -> the navigator mode (0 none and 5 terminate have none)
_AP_BAT_NAV = {1: NavState.AUTO_LAND, 2: NavState.AUTO_RTL, 3: NavState.AUTO_RTL,
               4: NavState.AUTO_RTL, 6: NavState.AUTO_RTL, 7: NavState.AUTO_LOITER}
AP_BAT_TERMINATE = 5
# Copter's battery_failsafe_priorities, most urgent first: a critical action less urgent than
# the low one already taken is not taken
_AP_BAT_PRIORITY = (5, 1, 7, 4, 2, 3, 6, 0)
# Copter's FAILSAFE_LAND_PRIORITY: a battery action this urgent or more (terminate, land) taken
# makes a GCS failsafe while landing land on
_AP_BAT_LAND_PRIORITY = _AP_BAT_PRIORITY.index(1)


def _arducopter_battery(i: Inputs, p: Params) -> Action | None:
    """AP_BattMonitor::check_failsafes and Copter::handle_battery_failsafe: i.battery is LOW or
    CRITICAL_LEVEL, already held for BATT_LOW_TIMER (the commander's)."""
    level = i.battery
    critical = level >= CRITICAL_LEVEL
    said = (WARNING, f"Battery 1 is {'critical' if critical else 'low'} "
                     f"{i.battery_volts:.2f}V used {i.battery_mah:.0f} mAh")
    act = _ap_battery_act(level, p)
    if critical and i.battery_warned >= LOW and (
            _AP_BAT_PRIORITY.index(act) > _AP_BAT_PRIORITY.index(p.BATT_FS_LOW_ACT)):
        return Action(i.active, texts=(said,), battery_warned=level)
    if i.landed:
        return Action(Failsafe.BATTERY, texts=(said, (WARNING, "Battery Failsafe - Disarming")),
                      battery_warned=level, disarm=True)
    if act != 0 and i.landing and p.FS_OPTIONS & FS_CONTINUE_LANDING:
        return Action(Failsafe.BATTERY, _land_on(i),
                      (said, (WARNING, "Battery Failsafe - Continuing Landing")),
                      battery_warned=level)
    texts = (said, (WARNING, "Battery Failsafe"))
    if act == AP_BAT_TERMINATE:
        return Action(Failsafe.BATTERY, None, texts, battery_warned=level, disarm=True)
    # 2 RTL while already landing in LAND returns and climbs, as ArduCopter's without
    # FS_OPTIONS 8; RTL in RTL goes on (_arducopter_ranked)
    return Action(Failsafe.BATTERY, _AP_BAT_NAV.get(act), texts, battery_warned=level)


def _ap_battery_act(level: int, p: Params) -> int:
    """BATT_FS_CRT_ACT at the critical level, BATT_FS_LOW_ACT below it."""
    return p.BATT_FS_CRT_ACT if level >= CRITICAL_LEVEL else p.BATT_FS_LOW_ACT


def _battery_landed(i: Inputs, p: Params) -> bool:
    """A battery failsafe as urgent as landing was taken (AP_BattMonitor::has_failsafed and
    get_highest_failsafe_priority <= FAILSAFE_LAND_PRIORITY)."""
    if i.battery_warned < LOW:
        return False
    taken = [p.BATT_FS_LOW_ACT] + ([p.BATT_FS_CRT_ACT] if i.battery_warned >= CRITICAL_LEVEL
                                   else [])
    return min(_AP_BAT_PRIORITY.index(a) for a in taken) <= _AP_BAT_LAND_PRIORITY


def _position(i: Inputs, p: Params) -> Action | None:
    if i.gps_ok or not i.armed or i.landed or i.active is Failsafe.POSITION:
        return None
    if p.BATT_FS_LOW_ACT is not None:        # the ArduPilot personality: a landing, as before
        return Action(Failsafe.POSITION, NavState.AUTO_LAND,
                      ((CRITICAL, "Failsafe: position lost (no GPS), landing"),))
    return Action(Failsafe.POSITION, NavState.AUTO_LAND, ((CRITICAL, DESCEND_TEXT),),
                  descend=True)


_GF_NAV = {2: NavState.AUTO_LOITER, 3: NavState.AUTO_RTL, 5: NavState.AUTO_LAND}


def _fence_kind(why: str) -> str:
    """The kind of breach a geofence reason names (geofence.breach's words)."""
    if "above home" in why:
        return "vertical"
    return "horizontal" if "from home" in why else why


def _geofence(i: Inputs, p: Params) -> Action | None:
    if i.fence is None:       # back inside: a return or landing held back is not flown
        return (Action(i.active, fence_warned=False, fence_acted=(),
                       delayed=_cancelled(i, Failsafe.GEOFENCE)) if i.fence_warned else None)
    if not i.armed or i.landed:
        return None
    act = p.GF_ACTION
    acted = (act, _fence_kind(i.fence))
    if i.fence_warned and (not i.fence_acted or i.fence_acted == acted):
        return None           # acted on (a breach warned before fence_acted is kept as is)
    if act == 0:
        return Action(i.active, fence_warned=True, fence_acted=acted)
    text = (CRITICAL, f"Geofence breached: {i.fence}")
    if act == 4:
        return Action(Failsafe.GEOFENCE, None, (text, (EMERGENCY, "Flight termination")),
                      fence_warned=True, terminate=True, fence_acted=acted)
    nav = _GF_NAV.get(act)
    if nav is None:                                   # 1 warning (and unknown values)
        return Action(i.active, texts=(text,), fence_warned=True, fence_acted=acted)
    return Action(Failsafe.GEOFENCE, nav, (text,), fence_warned=True, fence_acted=acted)

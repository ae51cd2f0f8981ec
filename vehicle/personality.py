"""What the vehicle says it is: PX4 (the default) or ArduCopter (`--personality ardupilot`).

One Personality is chosen at start and handed to the modules whose wire behaviour differs:

    telemetry   HEARTBEAT autopilot, AUTOPILOT_VERSION capability bits
    commander   custom_mode numbers and names (the navigator's modes are shared)
    params      integer encoding (PX4 bytewise, ArduPilot C-cast) and ArduPilot's names
    streams     ArduPilot's stream groups: SRn_* and REQUEST_DATA_STREAM (stream_rates.py)
    links       ArduPilot SITL's TCP SERIAL0..2 besides the UDP links (ports.py, tcp_link.py)

ArduCopter's modes (pymavlink's mode_mapping_acm) map onto the navigator's modes:

    STABILIZE 0, ALT_HOLD 2   refused (MAV_RESULT_DENIED + STATUSTEXT): both fly a pilot's
                              stick, and there is no stick here
    AUTO 3                    AUTO.MISSION
    GUIDED 4                  hold (AUTO.LOITER) until setpoints arrive, OFFBOARD while they do;
                              takeoff in GUIDED stays GUIDED
    LOITER 5, POSHOLD 16,     hold (AUTO.LOITER); with no sticks all three mean "stay here"
    BRAKE 17
    RTL 6, SMART_RTL 21       AUTO.RTL; SMART_RTL flies back along the path recorded since
                              arming (nav/smart_rtl.py, Rtl.follow) and lands, refused without
                              one ("Mode change to SMARTRTL failed: init failed")
    LAND 9                    AUTO.LAND

Every other ArduCopter 4.5 mode number (ACRO 1, CIRCLE 7, DRIFT 11 ... TURTLE 28:
ARDUCOPTER_UNFLOWN) is refused as "Mode NAME unsupported here"; a number ArduCopter does not
have, as unknown.

HEARTBEAT base_mode is built as ArduCopter 4.5's GCS_MAVLINK_Copter::base_mode() builds it
(Personality.base_mode): STABILIZE_ENABLED | MANUAL_INPUT_ENABLED | CUSTOM_MODE_ENABLED always,
GUIDED_ENABLED in AUTO, GUIDED, LOITER, RTL, CIRCLE, POSHOLD, BRAKE, SMART_RTL, AVOID_ADSB and
FOLLOW, SAFETY_ARMED while armed: 81 or 89 disarmed, 209 or 217 armed.

The ArduCopter release followed is 4.5.7 (ARDUCOPTER_VERSION): AUTOPILOT_VERSION's
flight_sw_version says it, and on every PARAM_REQUEST_LIST (and MAV_CMD_DO_SEND_BANNER) the
vehicle sends ArduPilot's banner as STATUSTEXTs: "ArduCopter V4.5.7 (<this project's version,
where ArduPilot has its git hash>)" and "Frame: QUAD/X" (GCS_MAVLINK::send_banner and
GCS_MAVLINK_Copter's frame line; the board's system id and the RC output line a flight
controller adds are not sent: there is neither).

The mode shown in HEARTBEAT is the one asked for while the navigator flies a mode it maps onto
(LOITER, POSHOLD and BRAKE all hold, each shows itself); when the commander changes mode on its
own (takeoff done, failsafe, landed) the shown mode is that navigator mode's ArduCopter name.

ArduPilot's parameter names are aliases of the PX4 parameters that do the same thing, with
ArduPilot's units (RTL_ALT in cm, WPNAV_SPEED in cm/s ...): setting either name sets both.
Those with no PX4 counterpart (ardupilot_params) drive ArduCopter's own behaviour where it
differs: the two-stage battery failsafe by voltage and by capacity, and the failsafes' ranking
with FS_OPTIONS (failsafe.py), RTL's and LAND's descent and RTL_ALT_FINAL (nav/base.py
ArduCopterDescent), SMART_RTL's path (nav/smart_rtl.py), the fence types (geofence.py); the
commander refuses position modes without a fix, runs the pre-arm checks ARMING_CHECK asks for
and words arming refusals as ArduCopter ("PreArm: ...", "Arm: ...").
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from .battery import BatteryConfig
from .failsafe import LINK_ACTION, LINK_LOST, LINK_REGAINED
from .link import mavlink
from .params import INT32, REAL32, Param
from .nav import NavState, custom_mode_of
from .nav.base import ArduCopterDescent, Descent

__all__ = ["Personality", "Alias", "StreamGroup", "ardupilot_params", "PX4", "ARDUPILOT", "PERSONALITIES", "personality",
           "ARDUCOPTER_MODES", "ARDUCOPTER_NAMES", "ARDUCOPTER_UNFLOWN", "ARDUCOPTER_VERSION",
           "NEEDS_POSITION", "GUIDED_TIMEOUT"]


@dataclass(frozen=True)
class Alias:
    """An ArduPilot parameter name for a PX4 parameter: `to_target(v)` is the PX4 value of the
    ArduPilot value v, `from_target(v)` the inverse; `values`, when given, the values accepted
    (an enumeration), else the range follows the target's."""

    name: str
    target: str
    to_target: Callable[[float], float]
    from_target: Callable[[float], float]
    doc: str
    unit: str = ""
    integer: bool = False
    values: tuple[int, ...] | None = None
    # ArduPilot's own range: the value set is kept, and to_target's value written into the
    # target beyond PX4's range (ParamTable.add_alias)
    range: tuple[float, float] | None = None
    context: bool = False           # to_target(value, table)
    default: float | None = None    # while from_target gives None for the target's value

    def add_to(self, table) -> None:
        """Register this alias in `table` (a ParamTable holding the target)."""
        table.add_alias(self.name, self.target, self.to_target, self.from_target, self.doc,
                        self.unit, self.integer, self.values, self.range, self.context,
                        self.default)


def _scale(k: float) -> tuple[Callable[[float], float], Callable[[float], float]]:
    return (lambda v: v / k), (lambda v: v * k)


def _enum(ap_to_px4: dict[int, int], px4_to_ap: dict[int, int]):
    return (lambda v: ap_to_px4[int(v)]), (lambda v: px4_to_ap.get(int(v), 0))


_PACK = BatteryConfig()
_PACK_EMPTY = _PACK.cells * _PACK.v_empty                     # 14.4 V
_PACK_SPAN = _PACK.cells * (_PACK.v_charged - _PACK.v_empty)  # 1.8 V: to 16.2 V full


def _volts():
    """BATT_LOW_VOLT <-> BAT_LOW_THR through the simulated pack's linear voltage curve (14.4 V
    empty, 16.2 V full). ArduPilot takes any voltage, 0 meaning "this level off": a voltage at
    or below the empty pack's is never reached, so 0 and, say, 14.0 V (3.5 V a cell) write
    state of charge 0 into the PX4 threshold, below PX4's own range: the level never comes
    (the charge is never below 0). The voltage set reads back as set."""
    def to_soc(v):
        return min(max((v - _PACK_EMPTY) / _PACK_SPAN, 0.0), 1.0)

    def to_volts(soc):
        return None if soc <= 0.0 else round(_PACK_EMPTY + soc * _PACK_SPAN, 3)
    return to_soc, to_volts


def _rtl_alt(cm: float) -> float:
    """RTL_ALT (cm) as RTL_RETURN_ALT (m): 0 returns at the altitude the vehicle has (the
    return climbs to max(now, RTL_RETURN_ALT)); ArduCopter's lowest other value is 30 cm."""
    if 0 < cm < 30:
        raise ValueError(f"RTL_ALT {cm:g} cm: use 0 (return at the current altitude) or "
                         "30..50000 cm")
    return cm / 100.0


_FENCE_AP_TO_PX4 = {0: 1, 1: 3, 2: 5, 3: 3, 4: 2, 5: 3}
_FENCE_PX4_TO_AP = {1: 0, 2: 4, 3: 1, 4: 2, 5: 2}


def _fence_action_to(v, table):
    """FENCE_ACTION writes GF_ACTION only while the fence is on: in ArduPilot the action never
    enables the fence (FENCE_ENABLE does), so while GF_ACTION is 0 the action is only kept."""
    return None if table["GF_ACTION"] == 0 else _FENCE_AP_TO_PX4[int(v)]


def _fence_enable_to(v, table):
    """FENCE_ENABLE 1 turns GF_ACTION on as the kept FENCE_ACTION says, 0 turns it off."""
    return 0 if v == 0 else _FENCE_AP_TO_PX4[int(table["FENCE_ACTION"])]


def _ardupilot_aliases() -> tuple[Alias, ...]:
    cm = _scale(100.0)
    return (
        # ArduCopter's mission speed, which also limits GUIDED and RTL: here the horizontal
        # limit, and what AUTO legs and repositions fly at without DO_CHANGE_SPEED
        Alias("WPNAV_SPEED", "MPC_XY_VEL_MAX", *cm,
              "horizontal speed of AUTO missions, guided waypoints and RTL's return, and "
              "GUIDED's limit (ArduCopter's default 1000; 500 here: the model stops on its "
              "waypoint from 5 m/s, from 10 m/s it overshoots it by about 3 m, having no "
              "WPNAV_ACCEL braking curve)", "cm/s"),
        # The controller has one vertical limit: climbs and descents other than LAND's and
        # RTL's (WPNAV_SPEED_DN, ardupilot_params) are held to it
        Alias("WPNAV_SPEED_UP", "MPC_Z_VEL_MAX", *cm,
              "vertical speed limit, climbs and descents (one limit here; LAND and RTL "
              "descend at WPNAV_SPEED_DN)", "cm/s"),
        Alias("RTL_ALT", "RTL_RETURN_ALT", _rtl_alt, lambda m: m * 100.0,
              "return altitude above home (0: the current altitude)", "cm", integer=True,
              range=(0, 50000)),
        Alias("LAND_SPEED", "MPC_LAND_SPEED", *cm, "landing descent speed", "cm/s",
              integer=True),
        # ArduPilot: 0 off, 1 RTL, 3 SmartRTL or RTL, 4 SmartRTL or land, 5 land (2, "continue
        # in AUTO", is deprecated there). NAV_DLL_ACT 1 (hold) has no ArduPilot value: reads 0.
        Alias("FS_GCS_ENABLE", "NAV_DLL_ACT", *_enum({0: 0, 1: 2, 3: 2, 4: 3, 5: 3},
                                                     {0: 0, 2: 1, 3: 5}),
              "ground station loss: 0 off, 1 RTL, 3 SmartRTL (RTL here), 4 SmartRTL or land "
              "(land here), 5 land", integer=True, values=(0, 1, 3, 4, 5)),
        # ArduPilot's BATT_*_VOLT have no range: here 0 (off) to the full pack's 16.2 V
        Alias("BATT_LOW_VOLT", "BAT_LOW_THR", *_volts(),
              "low battery voltage (pack; 0 or at most 14.4 V, the empty pack: off); the "
              "simulated pack's voltage is linear in charge", "V",
              range=(0.0, _PACK_EMPTY + _PACK_SPAN), default=0.0),
        Alias("BATT_CRT_VOLT", "BAT_CRIT_THR", *_volts(),
              "critical battery voltage (pack; 0 or at most 14.4 V: off); the simulated "
              "pack's voltage is linear in charge", "V",
              range=(0.0, _PACK_EMPTY + _PACK_SPAN), default=0.0),
        # FENCE_ACTION onto GF_ACTION: 0 report only, 1 RTL, 2 land, 3 SmartRTL (RTL), 4 brake
        # (hold), 5 SmartRTL or land (RTL). PX4 has one switch, GF_ACTION (0: none), for both
        # ArduPilot names: while it is 0 FENCE_ACTION is kept (it reads as set, ArduCopter's
        # default 1 RTL) and FENCE_ENABLE 1 writes it into GF_ACTION.
        Alias("FENCE_ACTION", "GF_ACTION", _fence_action_to,
              lambda v: None if v == 0 else _FENCE_PX4_TO_AP.get(int(v), 0),
              "fence breach: 0 report, 1 RTL, 2 land, 3 SmartRTL (RTL here), 4 brake (hold "
              "here), 5 SmartRTL or land (RTL here)", integer=True, values=(0, 1, 2, 3, 4, 5),
              context=True, default=1),
        Alias("FENCE_ENABLE", "GF_ACTION", _fence_enable_to, lambda v: 0 if v == 0 else 1,
              "fence: 0 off, 1 on (acting as FENCE_ACTION says)", integer=True,
              values=(0, 1), context=True),
        Alias("FS_GCS_TIMEOUT", "COM_DL_LOSS_T", *_scale(1.0),
              "ground station heartbeat loss timeout before FS_GCS_ENABLE acts", "s"),
        # ArduCopter's DISARM_DELAY: s armed on the ground before disarming, 0 never
        Alias("DISARM_DELAY", "COM_DISARM_PRFLT", lambda v: v, lambda v: max(v, 0.0),
              "auto-disarm when armed this long without taking off (0: never)", "s",
              integer=True, range=(0, 127)),
        # ArduCopter's waypoint radius: the mission's acceptance radius when an item gives none
        Alias("WPNAV_RADIUS", "NAV_ACC_RAD", *cm,
              "waypoint radius: a mission waypoint is reached within it", "cm",
              integer=True, range=(5, 1000)),
        # 0 never change yaw (yaw fixed), 1 face the next waypoint, 2 the same but not in RTL
        # (here the return faces home as any leg), 3 along the GPS course: not simulated
        Alias("WP_YAW_BEHAVIOR", "MPC_YAW_MODE", *_enum({0: 5, 1: 0, 2: 0}, {5: 0, 0: 2}),
              "mission heading: 0 never change yaw, 1 face the next waypoint, 2 face the "
              "next waypoint (also in RTL here)", integer=True, values=(0, 1, 2)),
        Alias("FENCE_RADIUS", "GF_MAX_HOR_DIST", *_scale(1.0),
              "circular fence radius around home (0: none)", "m"),
        Alias("FENCE_ALT_MAX", "GF_MAX_VER_DIST", *_scale(1.0),
              "fence ceiling above home (0: none)", "m"),
    )


# BATT_FS_LOW_ACT / BATT_FS_CRT_ACT, ArduCopter's numbers (AP_BattMonitor_Params.cpp)
BATT_FS_ACTIONS = ("0 warn only, 1 land, 2 RTL, 3 SmartRTL or RTL, 4 SmartRTL or land (both RTL "
                   "here: a failsafe's SmartRTL is not flown), 5 terminate (motors off), 6 DO_LAND_START "
                   "or RTL (RTL here), 7 brake or land (brake: hold here)")


def _fence_type(v: float) -> None:
    if int(v) & 8:
        raise ValueError("FENCE_TYPE bit 8 (minimum altitude) is not simulated: use bits 1 "
                         "(FENCE_ALT_MAX), 2 (FENCE_RADIUS), 4 (polygons)")


def _stored(name: str, default: float, lo: float, hi: float, doc: str, unit: str = "",
            integer: bool = True) -> Param:
    """An ArduCopter parameter this vehicle keeps without acting on it (its description says
    why): SITL scripts set them, and a set that fails stops a script."""
    return Param(name, default, lo, hi, doc, unit, type=INT32 if integer else REAL32)


def _arducopter_stored() -> list[Param]:
    """ArduCopter's parameters (4.5 defaults and ranges) that exist here only to be set and
    read: the common SITL script lines (FS_THR_ENABLE 0 ...). Those with an effect here
    (FENCE_TYPE, RTL_LOIT_TIME, RTL_ALT_FINAL, LAND_ALT_LOW, BATT_FS_*, FS_OPTIONS) are in
    ardupilot_params."""
    return [
        _stored("FS_THR_ENABLE", 1, 0, 7,
                "throttle (RC) failsafe, ArduCopter's 0..7: stored, no effect (no RC "
                "receiver here, so its signal is never lost)"),
        _stored("FENCE_MARGIN", 2.0, 1.0, 10.0,
                "distance inside the fence kept from it: stored, no effect (the fence acts "
                "at its boundary)", "m", integer=False),
        _stored("FRAME_CLASS", 1, 1, 1, "frame class: 1 Quad, the simulated airframe "
                "(read only)"),
        _stored("FRAME_TYPE", 1, 1, 1, "frame type: 1 X, the simulated airframe (read "
                "only)"),
        _stored("BATT_MONITOR", 4, 4, 4,
                "battery monitor: 4 analog voltage and current, the simulated pack's "
                "(read only, as ArduPilot SITL's)"),
    ]


def ardupilot_params(sysid: int) -> list[Param]:
    """ArduPilot parameters with no PX4 counterpart (the personality's `extra_params`)."""
    return _arducopter_stored() + [
        # ArduCopter's two-stage battery failsafe (failsafe.py): each level acts after its
        # voltage (BATT_LOW_VOLT, BATT_CRT_VOLT) was below for BATT_LOW_TIMER
        Param("BATT_FS_LOW_ACT", 0, 0, 7, "low battery failsafe (BATT_LOW_VOLT, BATT_LOW_MAH): "
              + BATT_FS_ACTIONS, type=INT32),
        Param("BATT_FS_CRT_ACT", 0, 0, 7, "critical battery failsafe (BATT_CRT_VOLT, "
              "BATT_CRT_MAH): "
              + BATT_FS_ACTIONS, type=INT32),
        # ... and its capacity levels: BATT_CAPACITY less the mAh used (the current proxy's,
        # battery.py) below BATT_LOW_MAH or BATT_CRT_MAH, at once (no timer)
        Param("BATT_CAPACITY", 3300, 0, 1_000_000,
              "pack capacity, from which the mAh used are counted down for BATT_LOW_MAH and "
              "BATT_CRT_MAH (the state of charge and the voltage still drain as "
              "SIM_BAT_DRAIN says)", "mAh", type=INT32),
        Param("BATT_LOW_MAH", 0.0, 0.0, 1_000_000.0,
              "low battery failsafe (BATT_FS_LOW_ACT) when fewer mAh than this are left of "
              "BATT_CAPACITY (0: off)", "mAh"),
        Param("BATT_CRT_MAH", 0.0, 0.0, 1_000_000.0,
              "critical battery failsafe (BATT_FS_CRT_ACT) when fewer mAh than this are left "
              "of BATT_CAPACITY (0: off)", "mAh"),
        Param("BATT_LOW_TIMER", 10, 0, 120,
              "s a battery voltage must stay below BATT_LOW_VOLT or BATT_CRT_VOLT before its "
              "failsafe triggers (0: the voltage failsafes are off)", "s", type=INT32),
        # RTL's and LAND's descent (nav/base.py ArduCopterDescent)
        Param("WPNAV_SPEED_DN", 150, 10, 500,
              "descent speed of LAND and RTL above LAND_ALT_LOW when LAND_SPEED_HIGH is 0 "
              "(other descents are held to WPNAV_SPEED_UP, the one vertical limit here)",
              "cm/s", type=INT32),
        Param("LAND_SPEED_HIGH", 0, 0, 500,
              "descent speed of LAND and RTL above LAND_ALT_LOW (0: WPNAV_SPEED_DN), never "
              "below LAND_SPEED", "cm/s", type=INT32),
        Param("LAND_ALT_LOW", 1000, 100, 10000,
              "altitude above the ground below which LAND and RTL descend at LAND_SPEED", "cm",
              type=INT32),
        Param("RTL_ALT_FINAL", 0, 0, 1000,
              "altitude above home RTL descends to after RTL_LOIT_TIME and holds at (0: "
              "it lands)", "cm", type=INT32),
        Param("RTL_LOIT_TIME", 5000, 0, 60000,
              "time RTL holds over home at its return altitude before it lands", "ms",
              type=INT32),
        # SMART_RTL's path (nav/smart_rtl.py)
        Param("SRTL_POINTS", 300, 0, 500,
              "SMART_RTL: points of the path flown kept (0: SmartRTL off; taken at the next "
              "arming)", type=INT32),
        Param("SRTL_ACCURACY", 2.0, 0.0, 10.0,
              "SMART_RTL: m between the path's points, and twice the distance the simplified "
              "path keeps from the path flown", "m"),
        Param("FENCE_TYPE", 7, 0, 15,
              "fences that apply when FENCE_ENABLE is 1, bits: 1 FENCE_ALT_MAX, 2 FENCE_RADIUS "
              "(circle around home), 4 the uploaded polygons and circles", type=INT32,
              apply=_fence_type),
        # ArduCopter's FailsafeOption bits (failsafe.py _arducopter_ranked)
        Param("FS_OPTIONS", 16, 0, 63,
              "failsafe options, ArduCopter's bitmask: 2 continue AUTO on GCS failsafe, 8 "
              "continue landing on any failsafe (GCS, battery), 16 continue on GCS failsafe "
              "in pilot-controlled modes (LOITER, POSHOLD, BRAKE); 1 and 4 (RC failsafe) and "
              "32 (gripper) are stored, no effect", type=INT32),
        # SITL scripts' most common line, ARMING_CHECK 0 (commander._arducopter_prearm)
        Param("ARMING_CHECK", 1, 0, 2**31 - 1,
              "pre-arm checks, ArduPilot's bitmask: 1 all, 256 battery (BATT_LOW_VOLT, "
              "BATT_CRT_VOLT), 0 none (\"Warning: Arming Checks Disabled\" on arming); the "
              "position check and the mode's always apply, as ArduCopter's; the other bits "
              "name checks of hardware not simulated (force-arm skips them all)",
              type=INT32),
        Param("SYSID_THISMAV", sysid, sysid, sysid,
              "MAVLink system id of this vehicle (read-only: 1 + --instance N)", type=INT32,
              set_with="--instance N (sysid 1+N)"),
    ]


@dataclass(frozen=True)
class StreamGroup:
    """One of ArduPilot's stream groups: parameter SRn_<name> in Hz, its MAV_DATA_STREAM id
    (None: set by the parameter only), the messages of it streamed here, the default rate."""

    name: str
    stream_id: int | None
    messages: tuple[str, ...]
    default_hz: int


# ArduCopter custom_mode numbers (pymavlink mode_mapping_acm) this vehicle knows.
ARDUCOPTER_MODES = {"STABILIZE": 0, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5,
                    "RTL": 6, "LAND": 9, "POSHOLD": 16, "BRAKE": 17, "SMART_RTL": 21}
# ArduCopter 4.5's other modes (mode.h Mode::Number): real modes, not flown here.
ARDUCOPTER_UNFLOWN = {"ACRO": 1, "CIRCLE": 7, "DRIFT": 11, "SPORT": 13, "FLIP": 14,
                      "AUTOTUNE": 15, "THROW": 18, "AVOID_ADSB": 19, "GUIDED_NOGPS": 20,
                      "FLOWHOLD": 22, "FOLLOW": 23, "ZIGZAG": 24, "SYSTEMID": 25,
                      "AUTOROTATE": 26, "AUTO_RTL": 27, "TURTLE": 28}
_UNFLOWN_NAME = {v: n for n, v in ARDUCOPTER_UNFLOWN.items()}
# The ArduCopter release whose behaviour the personality follows (module docstring).
ARDUCOPTER_VERSION = (4, 5, 7)
_AC = ARDUCOPTER_MODES
# What ArduCopter's Mode::name() says (STATUSTEXTs: "Mode change to SMARTRTL failed: ...")
ARDUCOPTER_NAMES = {v: ("SMARTRTL" if n == "SMART_RTL" else n) for n, v in _AC.items()}
# Modes whose requires_GPS() is true: Copter::set_mode refuses them without a position
NEEDS_POSITION = frozenset(_AC[n] for n in ("AUTO", "GUIDED", "LOITER", "RTL", "POSHOLD",
                                             "BRAKE", "SMART_RTL"))
# GCS_MAVLINK_Copter::base_mode(): the modes with MAV_MODE_FLAG_GUIDED_ENABLED
_AC_GUIDED_FLAG = frozenset({_AC["AUTO"], _AC["RTL"], _AC["LOITER"], _AC["GUIDED"],
                             _AC["POSHOLD"], _AC["BRAKE"], _AC["SMART_RTL"],
                             ARDUCOPTER_UNFLOWN["CIRCLE"], ARDUCOPTER_UNFLOWN["AVOID_ADSB"],
                             ARDUCOPTER_UNFLOWN["FOLLOW"]})
_AC_BASE = (mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
            | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
_HOLD = frozenset({NavState.AUTO_LOITER, NavState.POSCTL})
# ArduCopter mode -> (the navigator mode it enters, the navigator modes it stays shown in)
_AC_NAV = {
    _AC["AUTO"]: (NavState.AUTO_MISSION, frozenset({NavState.AUTO_MISSION})),
    _AC["GUIDED"]: (NavState.AUTO_LOITER, _HOLD | {NavState.OFFBOARD, NavState.AUTO_TAKEOFF}),
    _AC["LOITER"]: (NavState.AUTO_LOITER, _HOLD),
    _AC["POSHOLD"]: (NavState.AUTO_LOITER, _HOLD),
    _AC["BRAKE"]: (NavState.AUTO_LOITER, _HOLD),
    _AC["RTL"]: (NavState.AUTO_RTL, frozenset({NavState.AUTO_RTL})),
    _AC["SMART_RTL"]: (NavState.AUTO_RTL, frozenset({NavState.AUTO_RTL})),
    _AC["LAND"]: (NavState.AUTO_LAND, frozenset({NavState.AUTO_LAND})),
}
# STATUSTEXT carries 50 characters
_AC_REFUSED = {_AC["STABILIZE"]: "STABILIZE needs a pilot's stick: use GUIDED",
               _AC["ALT_HOLD"]: "ALT_HOLD needs a pilot's stick: use GUIDED"}
# What a navigator mode the commander entered on its own shows.
_AC_SHOWN = {NavState.POSCTL: _AC["POSHOLD"], NavState.AUTO_LOITER: _AC["LOITER"],
             NavState.OFFBOARD: _AC["GUIDED"], NavState.AUTO_TAKEOFF: _AC["GUIDED"],
             NavState.AUTO_MISSION: _AC["AUTO"], NavState.AUTO_RTL: _AC["RTL"],
             NavState.AUTO_LAND: _AC["LAND"]}

_COMMON_CAPS = (mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                # fence items in MAV_MISSION_TYPE_FENCE: QGC offers a geofence plan only then
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE)


@dataclass(frozen=True)
class Personality:
    """What differs between the identities (see the module docstring)."""

    name: str
    autopilot: int                       # HEARTBEAT autopilot
    capabilities: int                    # AUTOPILOT_VERSION capabilities
    c_cast: bool                         # integer parameters: C-cast (True) or bytewise
    aliases: tuple[Alias, ...] = ()
    ardupilot_modes: bool = False        # custom_mode is ArduCopter's number, not PX4's
    # MAV_CMD_NAV_TAKEOFF param7: above home (ArduPilot) rather than AMSL (PX4)
    takeoff_relative: bool = False
    # ArduCopter GUIDED rather than PX4 OFFBOARD: setpoints are followed from a hold in
    # GUIDED, and when they stop for GUIDED_TIMEOUT the vehicle stops and holds (no
    # COM_OF_LOSS_T failsafe, no landing); SET_POSITION_TARGET_GLOBAL_INT is taken too.
    guided: bool = False
    mission_home_item: bool = False      # ArduPilot: mission item 0 is home, never flown
    # ArduPilot's MissionItemProtocol where it differs from PX4's (missions.MissionService):
    # MISSION_WRITE_PARTIAL_LIST, no clear while AUTO flies the mission
    ardupilot_missions: bool = False
    # ArduPilot SITL's TCP SERIAL0..2 besides the UDP links (vehicle/ports.py, tcp_link.py)
    serial_ports: bool = False
    # SRn_<group> and REQUEST_DATA_STREAM (vehicle/stream_rates.py); () for PX4
    stream_groups: tuple["StreamGroup", ...] = ()
    # parameters of this personality only (sysid -> list of Param), added after the aliases
    extra_params: Callable[[int], list] | None = None
    # (name, value) set at start, in order, before --param: ArduCopter's defaults where they
    # differ from PX4's
    defaults: tuple[tuple[str, float], ...] = ()
    # the failsafes' STATUSTEXTs in this autopilot's words: (texts, NAV_DLL_ACT) -> texts;
    # None keeps PX4's
    failsafe_texts: Callable[[tuple, int], tuple] | None = None
    # the parameter AUTO legs and repositions fly at without DO_CHANGE_SPEED: PX4's cruise
    # speed, or ArduCopter's WPNAV_SPEED (the horizontal limit, MPC_XY_VEL_MAX)
    mission_speed: str = "MPC_XY_CRUISE"
    # DO_CHANGE_SPEED above MPC_XY_VEL_MAX is flown (ArduCopter does not cap it by WPNAV_SPEED):
    # the loop's horizontal limit is lifted to it while it applies (Commander._lift_speed)
    speed_lift: bool = False
    # how LAND and RTL come down (nav/base.py)
    descent: type = Descent
    # AUTOPILOT_VERSION's flight_sw_version (major, minor, patch); None: telemetry.PX4_COMPAT
    firmware: tuple[int, int, int] | None = None
    # STATUSTEXTs sent on PARAM_REQUEST_LIST and MAV_CMD_DO_SEND_BANNER, "{own}" this
    # project's version (telemetry.Telemetry.banner); () sends none
    banner: tuple[str, ...] = ()
    # (message name, why) of messages this autopilot sends that are not served here: the
    # reason a REQUEST_MESSAGE or SET_MESSAGE_INTERVAL for one is refused with
    unserved: tuple[tuple[str, str], ...] = ()

    def default_hz(self, name: str, px4_hz: float) -> float:
        """The rate message `name` streams at from the start: PX4's `px4_hz`; with stream
        groups, its group's default, and 0 (only on request: SET_MESSAGE_INTERVAL,
        REQUEST_MESSAGE) for a message in no group, HEARTBEAT excepted. So a
        REQUEST_DATA_STREAM ALL 0 leaves HEARTBEAT alone, as ArduPilot."""
        if not self.stream_groups or name == "HEARTBEAT":
            return px4_hz
        for g in self.stream_groups:
            if name in g.messages:
                return float(g.default_hz)
        return 0.0

    def custom_mode(self, nav: NavState, asked: int | None) -> int:
        """HEARTBEAT custom_mode of `nav`; `asked`: the ArduCopter mode the client last asked
        for (shown while the navigator flies a mode it maps onto)."""
        if not self.ardupilot_modes:
            return custom_mode_of(nav)
        if asked is not None and self.shows(asked, nav):
            return asked
        return _AC_SHOWN[nav]

    def base_mode(self, custom_mode: int, armed: bool) -> int:
        """HEARTBEAT base_mode: PX4's CUSTOM_MODE_ENABLED (| SAFETY_ARMED); ArduCopter's as
        its GCS_MAVLINK_Copter::base_mode() (module docstring) from its custom_mode."""
        armed_flag = mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
        if not self.ardupilot_modes:
            return mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | armed_flag
        guided = mavlink.MAV_MODE_FLAG_GUIDED_ENABLED if custom_mode in _AC_GUIDED_FLAG else 0
        return _AC_BASE | guided | armed_flag

    @staticmethod
    def shows(asked: int, nav: NavState) -> bool:
        entry = _AC_NAV.get(asked)
        return entry is not None and nav in entry[1]

    @staticmethod
    def ardupilot_nav(mode: int) -> NavState | str:
        """The navigator mode of ArduCopter custom_mode `mode`, or why it is refused."""
        if mode in _AC_REFUSED:
            return _AC_REFUSED[mode]
        entry = _AC_NAV.get(mode)
        if entry is None and mode in _UNFLOWN_NAME:
            return f"Mode {_UNFLOWN_NAME[mode]} unsupported here"
        if entry is None:
            known = ", ".join(f"{n} {v}" for n, v in ARDUCOPTER_MODES.items())
            return f"Mode {mode} unknown; ArduCopter modes: {known}"
        return entry[0]


PX4 = Personality("px4", mavlink.MAV_AUTOPILOT_PX4,
                  _COMMON_CAPS | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
                  c_cast=False)


# failsafe.py's data-link texts as ArduCopter says them (events.cpp), both WARNING
_ARDUCOPTER_LINK_TEXTS = {LINK_LOST: "GCS Failsafe", LINK_REGAINED: "GCS Failsafe Cleared"}


def arducopter_failsafe_texts(texts: tuple, nav_dll_act: int) -> tuple:
    """ArduCopter's words for the data-link failsafe: "GCS Failsafe" when it triggers, armed
    or not, and "GCS Failsafe Cleared" when the link is back; nothing at all with
    FS_GCS_ENABLE 0 (NAV_DLL_ACT 0: ArduCopter skips the check). The action shows as the
    mode, with no text of its own. Other texts pass unchanged."""
    out = []
    for severity, text in texts:
        said = _ARDUCOPTER_LINK_TEXTS.get(text)
        if said is not None:
            if nav_dll_act != 0:
                out.append((mavlink.MAV_SEVERITY_WARNING, said))
        elif not text.startswith(LINK_ACTION):
            out.append((severity, text))
    return tuple(out)


ARDUPILOT = Personality(
    "ardupilot", mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
    # ArduPilot's own set (GCS_MAVLINK::capabilities) minus what is not here (FTP, terrain,
    # attitude targets, rally points), with its C-cast parameter encoding.
    _COMMON_CAPS | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION,
    c_cast=True, aliases=_ardupilot_aliases(), ardupilot_modes=True, takeoff_relative=True,
    guided=True, mission_home_item=True, ardupilot_missions=True, serial_ports=True,
    extra_params=ardupilot_params,
    # ArduCopter's RTL_ALT_DEF 1500 cm; FENCE_ENABLE 0 with FENCE_ACTION 1 (RTL) kept for
    # when it is turned on (PX4 flies with GF_ACTION 2, hold); AC_Fence's 300 m radius and
    # 100 m ceiling; AC_WPNav's WPNAV_SPEED_UP 250 cm/s, and WPNAV_SPEED 500 (its
    # description says why not ArduCopter's 1000); LAND_SPEED 50 cm/s; WPNAV_RADIUS 200 cm
    # (PX4 flies with NAV_ACC_RAD 0.5 m); WP_YAW_BEHAVIOR 2 is PX4's MPC_YAW_MODE 0 already
    defaults=(("RTL_ALT", 1500), ("FENCE_ACTION", 1), ("FENCE_ENABLE", 0),
              ("FENCE_RADIUS", 300), ("FENCE_ALT_MAX", 100), ("WPNAV_SPEED", 500),
              ("WPNAV_SPEED_UP", 250), ("LAND_SPEED", 50), ("WPNAV_RADIUS", 200)),
    mission_speed="MPC_XY_VEL_MAX", speed_lift=True, descent=ArduCopterDescent,
    failsafe_texts=arducopter_failsafe_texts,
    stream_groups=(
        # ArduPilot's groups (GCS_MAVLink_Copter.cpp, the STREAM_*_msgs lists), of what is
        # streamed here (the rest: `unserved`). ArduPilot's position target (GLOBAL_INT) is in
        # EXT_STAT: ours is the local one. What is in no ArduCopter group (ATTITUDE_QUATERNION, TIMESYNC,
        # EXTENDED_SYS_STATE, HOME_POSITION, and ACTUATOR_OUTPUT_STATUS, not an ArduPilot
        # message) is not streamed: only sent on request (Personality.default_hz).
        # ArduCopter's group defaults are all 0 (nothing until a ground station asks; MAVProxy
        # asks 4 Hz at connect); these keep the rates this vehicle streams as PX4 (ATTITUDE
        # 100 Hz capped at ArduPilot's 50), so that a script that only listens sees telemetry.
        StreamGroup("RAW_SENS", mavlink.MAV_DATA_STREAM_RAW_SENSORS,
                    ("RAW_IMU", "SCALED_PRESSURE"), 0),
        StreamGroup("EXT_STAT", mavlink.MAV_DATA_STREAM_EXTENDED_STATUS,
                    ("SYS_STATUS", "GPS_RAW_INT", "MISSION_CURRENT", "NAV_CONTROLLER_OUTPUT",
                     "POSITION_TARGET_LOCAL_NED"), 5),
        StreamGroup("RC_CHAN", mavlink.MAV_DATA_STREAM_RC_CHANNELS,
                    ("SERVO_OUTPUT_RAW", "RC_CHANNELS"), 10),
        StreamGroup("RAW_CTRL", mavlink.MAV_DATA_STREAM_RAW_CONTROLLER, (), 0),
        StreamGroup("POSITION", mavlink.MAV_DATA_STREAM_POSITION,
                    ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"), 50),
        StreamGroup("EXTRA1", mavlink.MAV_DATA_STREAM_EXTRA1, ("ATTITUDE", "AHRS2"), 50),
        StreamGroup("EXTRA2", mavlink.MAV_DATA_STREAM_EXTRA2, ("VFR_HUD",), 10),
        StreamGroup("EXTRA3", mavlink.MAV_DATA_STREAM_EXTRA3,
                    ("SYSTEM_TIME", "BATTERY_STATUS", "EKF_STATUS_REPORT", "VIBRATION"), 1),
        # PARAM_VALUE is paced by the link's budget here, ADS-B is not simulated: both only
        # exist as parameters (ArduPilot has no MAV_DATA_STREAM id for them either).
        StreamGroup("PARAMS", None, (), 0),
        StreamGroup("ADSB", None, (), 0)),
    firmware=ARDUCOPTER_VERSION,
    banner=("ArduCopter V{}.{}.{} ({{own}})".format(*ARDUCOPTER_VERSION), "Frame: QUAD/X"),
    # STATUSTEXT carries 50 characters: each reason fits one
    unserved=(
        ("POWER_STATUS", "POWER_STATUS: no board supply simulated"),
        ("MEMINFO", "MEMINFO: no flight computer memory simulated"),
        ("RC_CHANNELS_RAW", "RC_CHANNELS_RAW: MAVLink 1 only; use RC_CHANNELS"),
        ("SCALED_IMU2", "SCALED_IMU2: one IMU simulated; use RAW_IMU"),
        ("SCALED_IMU3", "SCALED_IMU3: one IMU simulated; use RAW_IMU"),
        ("SCALED_PRESSURE2", "SCALED_PRESSURE2: one barometer simulated"),
        ("SCALED_PRESSURE3", "SCALED_PRESSURE3: one barometer simulated"),
        ("SIMSTATE", "SIMSTATE: not sent; AHRS2 is the simulated truth"),
        ("AHRS", "AHRS: no gyro drift or error estimate simulated"),
        ("WIND", "WIND: no wind estimate (still air)"),
        ("FENCE_STATUS", "FENCE_STATUS: not served; see SYS_STATUS"),
        ("POSITION_TARGET_GLOBAL_INT", "POSITION_TARGET_GLOBAL_INT: use the LOCAL_NED one"),
        ("GPS_RTK", "GPS_RTK: no RTK GPS simulated"),
        ("GPS2_RAW", "GPS2_RAW: one GPS simulated"),
        ("DISTANCE_SENSOR", "DISTANCE_SENSOR: no rangefinder simulated"),
        ("PID_TUNING", "PID_TUNING: the controller is not ArduPilot's PIDs")))

# s of simulated time without a setpoint after which GUIDED stops (ArduCopter's mode_guided.cpp
# times velocity and acceleration targets out after 3 s; a position target is kept: it is a
# hold there already).
GUIDED_TIMEOUT = 3.0

PERSONALITIES = {p.name: p for p in (PX4, ARDUPILOT)}


def personality(name: str) -> Personality:
    """The personality called `name`, or ValueError naming those that exist."""
    try:
        return PERSONALITIES[name]
    except KeyError:
        raise ValueError(f"personality {name!r} unknown; use one of: "
                         f"{', '.join(PERSONALITIES)}") from None

"""What the vehicle says it is: PX4 (the default) or ArduCopter (`--personality ardupilot`).

One Personality is chosen at start and handed to the modules whose wire behaviour differs:

    telemetry   HEARTBEAT autopilot, AUTOPILOT_VERSION capability bits
    commander   custom_mode numbers and names (the navigator's modes are shared)
    params      integer encoding (PX4 bytewise, ArduPilot C-cast) and ArduPilot's names
    streams     ArduPilot's stream groups: SRn_* and REQUEST_DATA_STREAM (stream_rates.py)
    links       ArduPilot SITL's TCP SERIAL0..2 besides the UDP links (ports.py, tcp_link.py)

ArduCopter's modes (pymavlink's mode_mapping_acm) map onto the navigator's modes; nothing is
flown differently:

    STABILIZE 0, ALT_HOLD 2   refused (MAV_RESULT_DENIED + STATUSTEXT): both fly a pilot's
                              stick, and there is no stick here
    AUTO 3                    AUTO.MISSION
    GUIDED 4                  hold (AUTO.LOITER) until setpoints arrive, OFFBOARD while they do;
                              takeoff in GUIDED stays GUIDED
    LOITER 5, POSHOLD 16,     hold (AUTO.LOITER); with no sticks all three mean "stay here"
    BRAKE 17
    RTL 6, SMART_RTL 21       AUTO.RTL (SMART_RTL retraces the path flown; here it returns
                              straight, as RTL does)
    LAND 9                    AUTO.LAND

The mode shown in HEARTBEAT is the one asked for while the navigator flies a mode it maps onto
(LOITER, POSHOLD and BRAKE all hold, each shows itself); when the commander changes mode on its
own (takeoff done, failsafe, landed) the shown mode is that navigator mode's ArduCopter name.

ArduPilot's parameter names are aliases of the PX4 parameters that do the same thing, with
ArduPilot's units (RTL_ALT in cm, WPNAV_SPEED in cm/s ...): setting either name sets both.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from .battery import BatteryConfig
from .link import mavlink
from .nav import NavState, custom_mode_of

__all__ = ["Personality", "Alias", "StreamGroup", "PX4", "ARDUPILOT", "PERSONALITIES", "personality",
           "ARDUCOPTER_MODES", "GUIDED_TIMEOUT"]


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


def _scale(k: float) -> tuple[Callable[[float], float], Callable[[float], float]]:
    return (lambda v: v / k), (lambda v: v * k)


def _enum(ap_to_px4: dict[int, int], px4_to_ap: dict[int, int]):
    return (lambda v: ap_to_px4[int(v)]), (lambda v: px4_to_ap.get(int(v), 0))


def _volts():
    """BATT_LOW_VOLT <-> BAT_LOW_THR through the simulated pack's linear voltage curve."""
    c = BatteryConfig()
    lo, span = c.cells * c.v_empty, c.cells * (c.v_charged - c.v_empty)
    return (lambda v: (v - lo) / span), (lambda soc: round(lo + soc * span, 3))


def _ardupilot_aliases() -> tuple[Alias, ...]:
    cm = _scale(100.0)
    return (
        Alias("WPNAV_SPEED", "MPC_XY_VEL_MAX", *cm, "horizontal speed limit", "cm/s"),
        # The controller has one vertical limit: climb and descent speeds are that one value.
        Alias("WPNAV_SPEED_UP", "MPC_Z_VEL_MAX", *cm,
              "vertical speed limit (one limit: also sets WPNAV_SPEED_DN)", "cm/s"),
        Alias("WPNAV_SPEED_DN", "MPC_Z_VEL_MAX", *cm,
              "vertical speed limit (one limit: also sets WPNAV_SPEED_UP)", "cm/s"),
        Alias("RTL_ALT", "RTL_RETURN_ALT", *cm, "return altitude above home", "cm",
              integer=True),
        Alias("LAND_SPEED", "MPC_LAND_SPEED", *cm, "landing descent speed", "cm/s",
              integer=True),
        # ArduPilot: 0 off, 1 RTL, 3 SmartRTL or RTL, 4 SmartRTL or land, 5 land (2, "continue
        # in AUTO", is deprecated there). NAV_DLL_ACT 1 (hold) has no ArduPilot value: reads 0.
        Alias("FS_GCS_ENABLE", "NAV_DLL_ACT", *_enum({0: 0, 1: 2, 3: 2, 4: 3, 5: 3},
                                                     {0: 0, 2: 1, 3: 5}),
              "ground station loss: 0 off, 1 RTL, 3 SmartRTL (RTL here), 4 SmartRTL or land "
              "(land here), 5 land", integer=True, values=(0, 1, 3, 4, 5)),
        Alias("BATT_LOW_VOLT", "BAT_LOW_THR", *_volts(),
              "low battery voltage (pack); the simulated pack's voltage is linear in charge",
              "V"),
        Alias("BATT_CRT_VOLT", "BAT_CRIT_THR", *_volts(),
              "critical battery voltage (pack); the simulated pack's voltage is linear in "
              "charge", "V"),
        # ArduPilot: 0 warn, 1 land, 2 RTL, 3 SmartRTL or RTL, 4 SmartRTL or land, 5 terminate.
        Alias("BATT_FS_LOW_ACT", "COM_LOW_BAT_ACT", *_enum({0: 0, 1: 2, 2: 1, 3: 1, 4: 3},
                                                           {0: 0, 1: 2, 2: 1, 3: 4}),
              "battery failsafe: 0 warn, 1 land, 2 RTL, 3 SmartRTL (RTL here), 4 SmartRTL or "
              "land (RTL, land at emergency here)", integer=True, values=(0, 1, 2, 3, 4)),
        # FENCE_ACTION onto GF_ACTION: 0 report only, 1 RTL, 2 land, 3 SmartRTL (RTL), 4 brake
        # (hold), 5 SmartRTL or land (RTL). GF_ACTION 0 (none) reads as 0 too; FENCE_ENABLE
        # is its own switch below.
        Alias("FENCE_ACTION", "GF_ACTION", *_enum({0: 1, 1: 3, 2: 5, 3: 3, 4: 2, 5: 3},
                                                  {0: 0, 1: 0, 2: 4, 3: 1, 4: 2, 5: 2}),
              "fence breach: 0 report, 1 RTL, 2 land, 3 SmartRTL (RTL here), 4 brake (hold "
              "here), 5 SmartRTL or land (RTL here)", integer=True, values=(0, 1, 2, 3, 4, 5)),
        # FENCE_ENABLE 1 turns the breach action on as hold (BRAKE) unless FENCE_ACTION says
        # otherwise; FENCE_ACTION set while disabled enables the fence (one PX4 switch, GF_ACTION).
        Alias("FENCE_ENABLE", "GF_ACTION", lambda v: 0 if v == 0 else 2,
              lambda v: 0 if v == 0 else 1, "fence: 0 off, 1 on", integer=True, values=(0, 1)),
        Alias("FENCE_RADIUS", "GF_MAX_HOR_DIST", *_scale(1.0),
              "circular fence radius around home (0: none)", "m"),
        Alias("FENCE_ALT_MAX", "GF_MAX_VER_DIST", *_scale(1.0),
              "fence ceiling above home (0: none)", "m"),
    )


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
_AC = ARDUCOPTER_MODES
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
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT)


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
    # ArduPilot SITL's TCP SERIAL0..2 besides the UDP links (vehicle/ports.py, tcp_link.py)
    serial_ports: bool = False
    # SRn_<group> and REQUEST_DATA_STREAM (vehicle/stream_rates.py); () for PX4
    stream_groups: tuple["StreamGroup", ...] = ()

    def custom_mode(self, nav: NavState, asked: int | None) -> int:
        """HEARTBEAT custom_mode of `nav`; `asked`: the ArduCopter mode the client last asked
        for (shown while the navigator flies a mode it maps onto)."""
        if not self.ardupilot_modes:
            return custom_mode_of(nav)
        if asked is not None and self.shows(asked, nav):
            return asked
        return _AC_SHOWN[nav]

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
        if entry is None:
            known = ", ".join(f"{n} {v}" for n, v in ARDUCOPTER_MODES.items())
            return f"Mode {mode} unknown; ArduCopter modes: {known}"[:50]
        return entry[0]


PX4 = Personality("px4", mavlink.MAV_AUTOPILOT_PX4,
                  _COMMON_CAPS | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
                  c_cast=False)
ARDUPILOT = Personality(
    "ardupilot", mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
    # ArduPilot's own set (GCS_MAVLINK::capabilities) minus what is not here (FTP, terrain,
    # attitude/global targets, flight termination), with its C-cast parameter encoding.
    _COMMON_CAPS | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT,
    c_cast=True, aliases=_ardupilot_aliases(), ardupilot_modes=True, takeoff_relative=True,
    guided=True, mission_home_item=True, serial_ports=True, stream_groups=(
        # ArduPilot's groups (GCS_MAVLink_Parameters.cpp, the STREAM_*_msgs lists), of what is
        # streamed here. ArduPilot's position target (GLOBAL_INT) is in EXT_STAT: ours is the
        # local one. EXTENDED_SYS_STATE and HOME_POSITION are in no ArduPilot group (sent on
        # request there) and keep their own rates here. ArduCopter's defaults are all 0 (nothing
        # until a ground station asks; MAVProxy asks 4 Hz at connect); these keep the rates
        # this vehicle streams as PX4 (ATTITUDE 100 Hz capped at ArduPilot's 50), so that a
        # script that only listens sees telemetry.
        StreamGroup("RAW_SENS", mavlink.MAV_DATA_STREAM_RAW_SENSORS, (), 0),
        StreamGroup("EXT_STAT", mavlink.MAV_DATA_STREAM_EXTENDED_STATUS,
                    ("SYS_STATUS", "GPS_RAW_INT", "MISSION_CURRENT",
                     "POSITION_TARGET_LOCAL_NED"), 5),
        StreamGroup("RC_CHAN", mavlink.MAV_DATA_STREAM_RC_CHANNELS, ("SERVO_OUTPUT_RAW",), 10),
        StreamGroup("RAW_CTRL", mavlink.MAV_DATA_STREAM_RAW_CONTROLLER, (), 0),
        StreamGroup("POSITION", mavlink.MAV_DATA_STREAM_POSITION,
                    ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"), 50),
        StreamGroup("EXTRA1", mavlink.MAV_DATA_STREAM_EXTRA1, ("ATTITUDE",), 50),
        StreamGroup("EXTRA2", mavlink.MAV_DATA_STREAM_EXTRA2, ("VFR_HUD",), 10),
        StreamGroup("EXTRA3", mavlink.MAV_DATA_STREAM_EXTRA3, ("SYSTEM_TIME", "BATTERY_STATUS"),
                    1),
        # PARAM_VALUE is paced by the link's budget here, ADS-B is not simulated: both only
        # exist as parameters (ArduPilot has no MAV_DATA_STREAM id for them either).
        StreamGroup("PARAMS", None, (), 0),
        StreamGroup("ADSB", None, (), 0)))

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

"""`fosmc-sitl --personality ardupilot` as pymavlink's ArduPilot paths meet it: ArduCopter's
identity and mode numbers, DO_SET_MODE p1=1 p2=mode and SET_MODE, AUTOPILOT_VERSION's bits,
C-cast parameters and ArduPilot's parameter names (aliases of PX4's), GUIDED arm + takeoff."""
from __future__ import annotations

import math
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as apm

from conftest import ROOT
from vehicle.nav import NavState
from vehicle.params import INT32, REAL32, Param, ParamTable
from vehicle.personality import ARDUCOPTER_MODES, ARDUCOPTER_UNFLOWN, ARDUPILOT, PX4

mavlink = mavutil.mavlink
SQUARE = ROOT / "tests" / "data" / "square.plan"


# -- without a vehicle -----------------------------------------------------------------------

def _table() -> ParamTable:
    t = ParamTable()
    t.add(Param("RTL_RETURN_ALT", 30.0, 1.0, 500.0, "return altitude", "m"))
    t.add(Param("NAV_DLL_ACT", 0, 0, 3, "link loss action", type=INT32))
    for a in ARDUPILOT.aliases:
        if a.target in t:
            a.add_to(t)
    return t


def test_an_alias_sets_its_target_in_the_targets_units_and_back():
    t = _table()
    assert t["RTL_ALT"] == 3000 and t.param("RTL_ALT").type == INT32
    t.set("RTL_ALT", 1500)
    assert t["RTL_RETURN_ALT"] == pytest.approx(15.0)
    t.set("RTL_RETURN_ALT", 42.5)
    assert t["RTL_ALT"] == 4250
    # above the target's 500 m: refused by range, both unchanged
    with pytest.raises(ValueError):
        t.set("RTL_ALT", 60000)
    assert (t["RTL_ALT"], t["RTL_RETURN_ALT"]) == (4250, 42.5)


def test_an_enumerated_alias_maps_values_and_refuses_those_with_no_meaning():
    t = _table()
    t.set("FS_GCS_ENABLE", 1)                     # RTL
    assert t["NAV_DLL_ACT"] == 2
    t.set("FS_GCS_ENABLE", 5)                     # land
    assert t["NAV_DLL_ACT"] == 3 and t["FS_GCS_ENABLE"] == 5
    with pytest.raises(ValueError, match="FS_GCS_ENABLE 2 not accepted: use one of 0, 1, 3"):
        t.set("FS_GCS_ENABLE", 2)
    assert t["NAV_DLL_ACT"] == 3


def _full_table() -> ParamTable:
    """Every alias's target with the vehicle's ranges (vehicle/param_defs.py)."""
    t = ParamTable()
    for p in (Param("MPC_XY_VEL_MAX", 12.0, 0.1, 20.0, "xy speed", "m/s"),
              Param("MPC_Z_VEL_MAX", 3.0, 0.1, 10.0, "z speed", "m/s"),
              Param("RTL_RETURN_ALT", 30.0, 1.0, 500.0, "return altitude", "m"),
              Param("MPC_LAND_SPEED", 0.7, 0.1, 5.0, "land speed", "m/s"),
              Param("NAV_DLL_ACT", 0, 0, 3, "link loss action", type=INT32),
              Param("BAT_LOW_THR", 0.15, 0.12, 0.5, "low battery", "norm"),
              Param("BAT_CRIT_THR", 0.07, 0.05, 0.25, "critical battery", "norm"),
              Param("COM_LOW_BAT_ACT", 0, 0, 3, "battery action", type=INT32),
              Param("GF_ACTION", 0, 0, 5, "fence action", type=INT32),     # fence off
              Param("GF_MAX_HOR_DIST", 0.0, 0.0, 10000.0, "fence radius", "m"),
              Param("GF_MAX_VER_DIST", 0.0, 0.0, 1000.0, "fence ceiling", "m"),
              Param("COM_DL_LOSS_T", 10.0, 1.0, 300.0, "link loss timeout", "s"),
              Param("COM_DISARM_PRFLT", 10.0, -1.0, 600.0, "preflight disarm", "s"),
              Param("NAV_ACC_RAD", 0.5, 0.05, 200.0, "acceptance radius", "m"),
              Param("MPC_YAW_MODE", 0, 0, 5, "mission heading", type=INT32)):
        t.add(p)
    for a in ARDUPILOT.aliases:
        a.add_to(t)
    return t


# (ArduPilot name, value set, PX4 target, its value then): ArduPilot's units and numbering
_ALIASES = [
    ("WPNAV_SPEED", 500, "MPC_XY_VEL_MAX", 5.0),               # cm/s -> m/s
    ("WPNAV_SPEED_UP", 200, "MPC_Z_VEL_MAX", 2.0),
    ("RTL_ALT", 1500, "RTL_RETURN_ALT", 15.0),                 # cm -> m
    ("LAND_SPEED", 50, "MPC_LAND_SPEED", 0.5),
    ("FS_GCS_ENABLE", 1, "NAV_DLL_ACT", 2),                    # RTL -> return
    ("BATT_LOW_VOLT", 4 * 3.6 + 0.2 * 4 * 0.45, "BAT_LOW_THR", 0.2),   # pack volts -> charge
    ("BATT_CRT_VOLT", 4 * 3.6 + 0.1 * 4 * 0.45, "BAT_CRIT_THR", 0.1),
    ("FENCE_ACTION", 3, "GF_ACTION", 3),                       # SmartRTL -> return
    ("FENCE_ACTION", 2, "GF_ACTION", 5),                       # land -> land
    ("FENCE_ACTION", 4, "GF_ACTION", 2),                       # brake -> hold
    ("FENCE_ENABLE", 1, "GF_ACTION", 3),             # on: as FENCE_ACTION, ArduCopter's 1 RTL
    ("FS_GCS_TIMEOUT", 5, "COM_DL_LOSS_T", 5.0),
    ("DISARM_DELAY", 15, "COM_DISARM_PRFLT", 15.0),
    ("FENCE_RADIUS", 150, "GF_MAX_HOR_DIST", 150.0),
    ("FENCE_ALT_MAX", 40, "GF_MAX_VER_DIST", 40.0),
    ("WPNAV_RADIUS", 300, "NAV_ACC_RAD", 3.0),                 # cm -> m
    ("WP_YAW_BEHAVIOR", 0, "MPC_YAW_MODE", 5),                 # never change yaw -> fixed
]


@pytest.mark.parametrize("name, value, target, expected", _ALIASES)
def test_every_arducopter_name_sets_its_px4_parameter(name, value, target, expected):
    t = _full_table()
    if name == "FENCE_ACTION":
        t.set("FENCE_ENABLE", 1)                     # the action acts while the fence is on
    assert t[name] != pytest.approx(value)           # a change, not the default again
    t.set(name, value)
    assert t[target] == pytest.approx(expected)
    assert t[name] == pytest.approx(value)           # and reads back as set


def test_arducopter_zero_disables_battery_levels_and_rtl_alt_returns_at_current_altitude():
    """QA: BATT_LOW_VOLT 0, BATT_CRT_VOLT 0, BATT_LOW_VOLT 14.0 and RTL_ALT 0 were refused
    ('outside [14.616, 15.3]', 'outside [100, 50000]'). ArduPilot's 0 turns a battery level
    off: the PX4 threshold becomes charge 0, which the charge never falls below; a voltage at
    or below the empty pack's 14.4 V is the same. The value set reads back as set."""
    t = _full_table()
    for name, target in (("BATT_LOW_VOLT", "BAT_LOW_THR"), ("BATT_CRT_VOLT", "BAT_CRIT_THR")):
        t.set(name, 0)
        assert (t[name], t[target]) == (0.0, 0.0)
    t.set("BATT_LOW_VOLT", 14.0)                    # 3.5 V a cell: below the empty pack
    assert t["BATT_LOW_VOLT"] == pytest.approx(14.0) and t["BAT_LOW_THR"] == 0.0
    t.set("BATT_LOW_VOLT", 14.4 + 0.05 * 1.8)      # 5 % charge: below PX4's 0.12, taken
    assert t["BAT_LOW_THR"] == pytest.approx(0.05)
    t.set("BAT_LOW_THR", 0.2)                       # the PX4 name still moves the alias
    assert t["BATT_LOW_VOLT"] == pytest.approx(14.4 + 0.2 * 1.8)
    with pytest.raises(ValueError):
        t.set("BATT_LOW_VOLT", 16.3)                # above the full 4S pack's 16.2 V
    t.set("RTL_ALT", 0)
    assert (t["RTL_ALT"], t["RTL_RETURN_ALT"]) == (0, 0.0)
    t.set("RTL_ALT", 30)                            # ArduCopter's lowest
    assert t["RTL_RETURN_ALT"] == pytest.approx(0.3)
    with pytest.raises(ValueError, match="use 0 .* or 30..50000 cm"):
        t.set("RTL_ALT", 20)
    assert t["RTL_ALT"] == 30


def test_fence_action_never_enables_the_fence():
    """QA: after FENCE_ENABLE 0, FENCE_ACTION 1 set GF_ACTION 3 and FENCE_ENABLE read 1. In
    ArduPilot only FENCE_ENABLE turns the fence on; the action is kept for then."""
    t = _full_table()                                # GF_ACTION 0: off
    assert (t["FENCE_ENABLE"], t["FENCE_ACTION"]) == (0, 1)
    t.set("FENCE_ACTION", 2)                        # land
    assert (t["FENCE_ENABLE"], t["GF_ACTION"], t["FENCE_ACTION"]) == (0, 0, 2)
    t.set("FENCE_ENABLE", 1)
    assert (t["GF_ACTION"], t["FENCE_ACTION"]) == (5, 2)
    t.set("FENCE_ACTION", 4)                        # on: takes effect at once (brake: hold)
    assert t["GF_ACTION"] == 2
    t.set("FENCE_ENABLE", 0)
    assert (t["GF_ACTION"], t["FENCE_ACTION"]) == (0, 4)


def test_arming_check_and_sysid_thismav():
    from vehicle.personality import ardupilot_params
    t = ParamTable()
    for p in ardupilot_params(7):
        t.add(p)
    assert (t["ARMING_CHECK"], t["SYSID_THISMAV"]) == (1, 7)
    t.set("ARMING_CHECK", 0)
    assert t["ARMING_CHECK"] == 0
    with pytest.raises(ValueError, match=r"SYSID_THISMAV is fixed at 7 .*--instance N"):
        t.set("SYSID_THISMAV", 3)


def test_arducopter_names_refuse_values_with_no_meaning_here():
    t = _full_table()
    for name, bad in (("FENCE_ACTION", 6), ("WPNAV_SPEED", 5),
                      ("FENCE_ENABLE", 2)):
        before = dict((n, t[n]) for n in t.linked(name))
        with pytest.raises(ValueError):
            t.set(name, bad)
        assert dict((n, t[n]) for n in t.linked(name)) == before, name


def test_arducopter_modes_map_onto_the_navigators_and_show_what_was_asked():
    p = ARDUPILOT
    assert p.ardupilot_nav(ARDUCOPTER_MODES["AUTO"]) is NavState.AUTO_MISSION
    assert p.ardupilot_nav(ARDUCOPTER_MODES["SMART_RTL"]) is NavState.AUTO_RTL
    assert p.ardupilot_nav(ARDUCOPTER_MODES["LAND"]) is NavState.AUTO_LAND
    assert "needs a pilot's stick" in p.ardupilot_nav(ARDUCOPTER_MODES["STABILIZE"])
    assert "unknown" in p.ardupilot_nav(12)                   # no ArduCopter mode 12
    # BRAKE holds and shows 17 while holding; on its own the hold shows LOITER
    assert p.custom_mode(NavState.AUTO_LOITER, 17) == 17
    assert p.custom_mode(NavState.AUTO_LOITER, None) == 5
    assert p.custom_mode(NavState.AUTO_TAKEOFF, 4) == 4       # takeoff in GUIDED stays GUIDED
    assert p.custom_mode(NavState.AUTO_RTL, 4) == 6           # GUIDED left: RTL shown
    assert PX4.custom_mode(NavState.AUTO_LOITER, 17) == (4 << 16) | (3 << 24)


def test_real_arducopter_modes_not_flown_here_are_unsupported_not_unknown():
    """QA: `mode CIRCLE` was "Mode 7 unknown; ArduCopter modes: ...", ACRO too: both are
    ArduCopter modes (4.5's mode.h), only not flown here."""
    assert ARDUPILOT.ardupilot_nav(7) == "Mode CIRCLE unsupported here"
    assert ARDUPILOT.ardupilot_nav(1) == "Mode ACRO unsupported here"
    assert ARDUPILOT.ardupilot_nav(13) == "Mode SPORT unsupported here"
    for name, number in ARDUCOPTER_UNFLOWN.items():
        assert ARDUPILOT.ardupilot_nav(number) == f"Mode {name} unsupported here"
        assert name not in ARDUCOPTER_MODES and number not in ARDUCOPTER_MODES.values()
    assert ARDUPILOT.ardupilot_nav(99).startswith("Mode 99 unknown; ArduCopter modes: ")


def test_what_arducopter_sends_and_is_not_served_here_is_refused_in_one_statustext():
    """Each message ArduCopter streams that this vehicle does not serve has its reason, in
    one 50-character STATUSTEXT, and none of them is a stream here."""
    from vehicle.telemetry import ARDUPILOT_MESSAGES, DEFAULT_RATES
    assert {"POWER_STATUS", "MEMINFO", "RC_CHANNELS_RAW"} <= dict(ARDUPILOT.unserved).keys()
    for name, why in ARDUPILOT.unserved:
        assert why.startswith(f"{name}: ") and len(why) <= 50, why
        assert name not in DEFAULT_RATES and name not in ARDUPILOT_MESSAGES
    assert PX4.unserved == () and PX4.banner == ()


def test_heartbeat_base_mode_is_arducopters():
    """QA: base_mode was always 1/129. ArduCopter 4.5's GCS_MAVLINK_Copter::base_mode():
    STABILIZE_ENABLED | MANUAL_INPUT_ENABLED | CUSTOM_MODE_ENABLED, GUIDED_ENABLED in the
    position modes, SAFETY_ARMED while armed. PX4's is unchanged."""
    m = ARDUCOPTER_MODES
    for mode in ("AUTO", "GUIDED", "LOITER", "RTL", "POSHOLD", "BRAKE", "SMART_RTL"):
        assert (ARDUPILOT.base_mode(m[mode], False), ARDUPILOT.base_mode(m[mode], True)) \
            == (89, 217), mode
    for mode in ("STABILIZE", "ALT_HOLD", "LAND"):
        assert (ARDUPILOT.base_mode(m[mode], False), ARDUPILOT.base_mode(m[mode], True)) \
            == (81, 209), mode
    assert ARDUPILOT.base_mode(ARDUCOPTER_UNFLOWN["CIRCLE"], False) == 89
    assert (PX4.base_mode(0, False), PX4.base_mode(0, True)) == (1, 129)


# ArduCopter 4.5's name, default, type: SITL scripts' everyday parameters
_SCRIPT_PARAMS = [("FS_THR_ENABLE", 1, INT32), ("FENCE_TYPE", 7, INT32),
                  ("FENCE_MARGIN", 2.0, REAL32), ("RTL_LOIT_TIME", 5000, INT32),
                  ("RTL_ALT_FINAL", 0, INT32), ("LAND_ALT_LOW", 1000, INT32),
                  ("WPNAV_RADIUS", 200, INT32), ("WP_YAW_BEHAVIOR", 2, INT32),
                  ("FRAME_CLASS", 1, INT32), ("BATT_MONITOR", 4, INT32),
                  ("BATT_CAPACITY", 3300, INT32)]


def test_sitl_scripts_parameters_exist_with_arducopters_defaults():
    """QA: FS_THR_ENABLE, FENCE_TYPE ... answered "Unknown param". Each exists with
    ArduCopter's default and type; WPNAV_RADIUS and WP_YAW_BEHAVIOR act (NAV_ACC_RAD,
    MPC_YAW_MODE), FENCE_TYPE, RTL_LOIT_TIME, RTL_ALT_FINAL, LAND_ALT_LOW and BATT_CAPACITY
    too (their own tests), the
    others say in their description that they are stored only."""
    from inproc import InProcVehicle
    iv = InProcVehicle(speedup=None, run=False, personality="ardupilot")
    try:
        t = iv.v.table
        for name, default, ptype in _SCRIPT_PARAMS:
            assert (t[name], t.param(name).type) == (default, ptype), name
        for name in ("FS_THR_ENABLE", "FENCE_MARGIN"):
            assert "stored, no effect" in t.param(name).doc, name
        t.set("FS_THR_ENABLE", 0)                # the everyday line: taken
        assert t["FS_THR_ENABLE"] == 0
        assert t["NAV_ACC_RAD"] == pytest.approx(2.0)       # WPNAV_RADIUS 200 cm
        t.set("WPNAV_RADIUS", 350)
        assert t["NAV_ACC_RAD"] == pytest.approx(3.5)
        t.set("WP_YAW_BEHAVIOR", 0)              # never change yaw: PX4's yaw fixed
        assert t["MPC_YAW_MODE"] == 5
        t.set("WP_YAW_BEHAVIOR", 1)
        assert (t["MPC_YAW_MODE"], t["WP_YAW_BEHAVIOR"]) == (0, 1)
        with pytest.raises(ValueError):
            t.set("WP_YAW_BEHAVIOR", 3)          # along the GPS course: not simulated
        with pytest.raises(ValueError):
            t.set("FRAME_CLASS", 2)              # read only: the simulated quad
    finally:
        iv.stop()
    px4 = InProcVehicle(speedup=None, run=False)
    try:
        assert "FS_THR_ENABLE" not in px4.v.table and px4.v.table["NAV_ACC_RAD"] == 0.5
    finally:
        px4.stop()


# -- a vehicle -------------------------------------------------------------------------------

def _client(v) -> mavutil.mavfile:
    m = mavutil.mavlink_connection(v.pymavlink_url, source_system=246)
    m.wait_heartbeat(timeout=10)
    m.target_system, m.target_component = v.sysid, 1
    return m


def _ack(m, command: int, wall: float = 5.0, texts: list | None = None):
    """The result of `command`; STATUSTEXTs on the way (the reason comes with the ACK) are
    appended to `texts`."""
    deadline = time.monotonic() + wall
    while time.monotonic() < deadline:
        a = m.recv_match(type=["COMMAND_ACK", "STATUSTEXT"], blocking=True, timeout=0.5)
        if a is not None and a.get_type() == "STATUSTEXT" and texts is not None:
            texts.append(a.text)
        elif a is not None and a.get_type() == "COMMAND_ACK" and a.command == command:
            return a.result
    raise AssertionError(f"no COMMAND_ACK for {command}")


def _heartbeat_mode(m, mode: int, wall: float = 5.0) -> int:
    deadline = time.monotonic() + wall
    hb = None
    while time.monotonic() < deadline:
        hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        if hb is not None and hb.custom_mode == mode:
            break
    return None if hb is None else hb.custom_mode


def _param(m, name: str, wall: float = 5.0):
    m.param_fetch_one(name)
    deadline = time.monotonic() + wall
    while time.monotonic() < deadline:
        p = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
        if p is not None and p.param_id == name:
            return p
    raise AssertionError(f"no PARAM_VALUE {name}")


def test_pymavlink_sees_arducopter_and_sets_its_modes(sitl):
    v = sitl(personality="ardupilot")
    m = _client(v)
    try:
        hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
        assert (hb.autopilot, hb.type) == (mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                           mavlink.MAV_TYPE_QUADROTOR)
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        mapping = m.mode_mapping()
        assert {n: mapping[n] for n in ARDUCOPTER_MODES} == ARDUCOPTER_MODES
        assert m.flightmode == "LOITER"

        m.set_mode("GUIDED")                     # DO_SET_MODE p1=1 p2=4 (set_mode_apm)
        assert _ack(m, mavlink.MAV_CMD_DO_SET_MODE) == mavlink.MAV_RESULT_ACCEPTED
        assert _heartbeat_mode(m, 4) == 4 and m.flightmode == "GUIDED"

        m.set_mode("STABILIZE")
        texts = []
        assert _ack(m, mavlink.MAV_CMD_DO_SET_MODE, texts=texts) == mavlink.MAV_RESULT_DENIED
        assert "STABILIZE needs a pilot's stick: use GUIDED" in texts
        # the SET_MODE message too (MAVLink's legacy way, MAVProxy's fallback)
        m.mav.set_mode_send(v.sysid, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 17)
        assert _heartbeat_mode(m, 17) == 17 and m.flightmode == "BRAKE"
        m.set_mode("LAND")                       # on the ground: taken, as ArduCopter does
        assert _ack(m, mavlink.MAV_CMD_DO_SET_MODE) == mavlink.MAV_RESULT_ACCEPTED
        assert _heartbeat_mode(m, 9) == 9
        m.arducopter_arm()                       # ... and it does not arm in LAND
        texts = []
        assert _ack(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                    texts=texts) == mavlink.MAV_RESULT_DENIED
        assert "Arm: LAND mode not armable" in texts      # ArduCopter's arm_checks

        m.mav.command_long_send(v.sysid, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
        av = m.recv_match(type="AUTOPILOT_VERSION", blocking=True, timeout=5)
        assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
        assert not av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
        assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION
    finally:
        m.close()


def test_arducopter_does_not_arm_in_auto_entered_on_the_ground(sitl):
    """QA: AUTO set on the ground, then arm: it armed and flew the mission. ArduCopter's
    ModeAuto::allows_arming is false (AUTO_OPTIONS 0): arm in GUIDED, then switch to AUTO."""
    from gcs_tools.fly import home_of
    from gcs_tools.mission import load_mission, upload
    v = sitl(personality="ardupilot")
    upload(v.link, load_mission(SQUARE, home_of(v.link)))
    m = _client(v)
    try:
        m.set_mode("AUTO")
        assert _ack(m, mavlink.MAV_CMD_DO_SET_MODE) == mavlink.MAV_RESULT_ACCEPTED
        assert _heartbeat_mode(m, 3) == 3
        m.arducopter_arm()
        texts = []
        assert _ack(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                    texts=texts) == mavlink.MAV_RESULT_DENIED
        assert "Arm: AUTO mode not armable" in texts
        hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
        assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and hb.custom_mode == 3
        m.set_mode("GUIDED")                     # the ArduCopter way: arm in GUIDED ...
        assert _ack(m, mavlink.MAV_CMD_DO_SET_MODE) == mavlink.MAV_RESULT_ACCEPTED
        m.arducopter_arm()
        assert _ack(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM) == mavlink.MAV_RESULT_ACCEPTED
    finally:
        m.close()


def _fence_bits(m, wall: float = 5.0, after: float = 0.0) -> tuple[bool, bool, bool]:
    """SYS_STATUS's geofence (present, enabled, healthy), from one sent after `after` s."""
    t_from = time.monotonic() + after
    deadline = t_from + wall
    while time.monotonic() < deadline:
        s = m.recv_match(type="SYS_STATUS", blocking=True, timeout=0.5)
        if s is not None and time.monotonic() >= t_from:
            bit = mavlink.MAV_SYS_STATUS_GEOFENCE
            return (bool(s.onboard_control_sensors_present & bit),
                    bool(s.onboard_control_sensors_enabled & bit),
                    bool(s.onboard_control_sensors_health & bit))
    raise AssertionError("no SYS_STATUS")


def test_an_unknown_mode_is_refused_with_every_arducopter_mode_named(sitl):
    """QA: the reason was cut to one 50-character STATUSTEXT ("..., ArduCopter modes:
    STABILIZE 0, AL"); long texts go out in chunks with one id, as PX4 and ArduPilot send."""
    v = sitl(personality="ardupilot")
    m = _client(v)
    try:
        m.mav.command_long_send(v.sysid, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 99, 0, 0, 0, 0, 0)
        chunks = []
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and not (chunks and len(chunks[-1].text) < 50):
            t = m.recv_match(type="STATUSTEXT", blocking=True, timeout=0.5)
            if t is not None and (chunks or t.text.startswith("Mode 99 unknown")):
                chunks.append(t)
        text = "".join(c.text for c in chunks)
        assert text.startswith("Mode 99 unknown; ArduCopter modes: STABILIZE 0, "), text
        assert all(f"{n} {k}" in text for n, k in ARDUCOPTER_MODES.items()), text
        assert len({c.id for c in chunks}) == 1 and chunks[0].id != 0
        assert [c.chunk_seq for c in chunks] == list(range(len(chunks)))
    finally:
        m.close()


def test_sys_status_shows_the_fence_enabled_only_with_fence_enable(sitl):
    """QA: MAVProxy said "fence enabled" with FENCE_ENABLE 0 (AC_Fence::sys_status_enabled is
    FENCE_ENABLE)."""
    v = sitl(personality="ardupilot")
    m = _client(v)
    try:
        assert _param(m, "FENCE_ENABLE").param_value == 0
        assert _fence_bits(m) == (True, False, True)
        m.param_set_send("FENCE_ENABLE", 1)
        assert _param(m, "FENCE_ENABLE").param_value == 1
        assert _fence_bits(m, after=0.3) == (True, True, True)
    finally:
        m.close()


def test_parameters_travel_c_cast_under_arducopter_names(sitl):
    v = sitl(personality="ardupilot")
    m = _client(v)
    try:
        rate = _param(m, "MAV_0_RATE")           # an INT32: its value, not its bytes
        assert (rate.param_type, rate.param_value) == (mavlink.MAV_PARAM_TYPE_INT32, 100000.0)
        # ArduCopter's defaults: RTL_ALT 1500 cm (PX4's flights keep 30 m), fence off
        assert _param(m, "RTL_ALT").param_value == 1500.0
        assert _param(m, "RTL_RETURN_ALT").param_value == pytest.approx(15.0)
        assert _param(m, "FENCE_ENABLE").param_value == 0
        assert _param(m, "FENCE_ACTION").param_value == 1
        assert _param(m, "SYSID_THISMAV").param_value == v.sysid
        m.param_set_send("RTL_ALT", 2500, mavlink.MAV_PARAM_TYPE_INT32)
        assert _param(m, "RTL_RETURN_ALT").param_value == pytest.approx(25.0)
        assert _param(m, "RTL_ALT").param_value == 2500.0
        m.param_set_send("ARMING_CHECK", 0, mavlink.MAV_PARAM_TYPE_INT32)
        assert _param(m, "ARMING_CHECK").param_value == 0
        m.param_set_send("LAND_SPEED", 50, mavlink.MAV_PARAM_TYPE_INT32)
        assert _param(m, "MPC_LAND_SPEED").param_value == pytest.approx(0.5)
        assert _param(m, "FOS_ALPHA").param_value == pytest.approx(0.6)     # FOS_* stay
    finally:
        m.close()


@pytest.mark.slow
def test_guided_arm_throttle_and_takeoff_to_param7_above_home(sitl):
    v = sitl(personality="ardupilot")
    m = _client(v)
    try:
        m.set_mode("GUIDED")
        assert _ack(m, mavlink.MAV_CMD_DO_SET_MODE) == mavlink.MAV_RESULT_ACCEPTED
        m.arducopter_arm()                       # MAVProxy's `arm throttle`
        assert _ack(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM) == mavlink.MAV_RESULT_ACCEPTED
        m.mav.command_long_send(v.sysid, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0,
                                0, 0, 0, 0, 0, 0, 5.0)
        assert _ack(m, mavlink.MAV_CMD_NAV_TAKEOFF) == mavlink.MAV_RESULT_ACCEPTED
        deadline, alt, modes = time.monotonic() + 60, 0.0, set()
        while time.monotonic() < deadline:
            g = m.recv_match(type=["GLOBAL_POSITION_INT", "HEARTBEAT"], blocking=True,
                             timeout=1)
            if g is None:
                continue
            if g.get_type() == "HEARTBEAT":
                modes.add(g.custom_mode)
            else:
                alt = g.relative_alt / 1000
                vz = g.vz / 100
                if abs(alt - 5.0) < 0.1 and abs(vz) < 0.1:
                    break
        assert alt == pytest.approx(5.0, abs=0.1)
        assert modes == {4}                      # GUIDED all along, as ArduCopter shows it
    finally:
        m.close()


def _fly(m, until, send=None, wall: float = 60.0):
    """Receive (sending `send()` every 50 ms of wall time) until `until(latest)` holds;
    `latest` maps message type to the newest one. Returns latest."""
    latest, deadline, sent = {}, time.monotonic() + wall, 0.0
    while time.monotonic() < deadline:
        if send is not None and time.monotonic() - sent >= 0.05:
            send()
            sent = time.monotonic()
        msg = m.recv_match(blocking=True, timeout=0.05)
        if msg is None:
            continue
        latest[msg.get_type()] = msg
        latest.setdefault("modes", set())
        if msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == m.target_system:
            latest["modes"].add(msg.custom_mode)
        if msg.get_type() == "STATUSTEXT":
            latest.setdefault("texts", []).append(msg.text)
        if "LOCAL_POSITION_NED" in latest and until(latest):
            return latest
    raise AssertionError(f"not reached in {wall} s wall: {latest.get('LOCAL_POSITION_NED')}")


@pytest.mark.slow
def test_guided_follows_arducopter_setpoints_and_stops_when_they_stop(sitl):
    v = sitl(personality="ardupilot", params={"MIS_TAKEOFF_ALT": 5.0}, state="hovering")
    m = _client(v)
    tgt = (v.sysid, 1)
    try:
        m.set_mode("GUIDED")
        assert _ack(m, mavlink.MAV_CMD_DO_SET_MODE) == mavlink.MAV_RESULT_ACCEPTED
        # position, LOCAL_NED (mask 3576)
        got = _fly(m, lambda d: abs(d["LOCAL_POSITION_NED"].x - 4.0) < 0.1
                   and abs(d["LOCAL_POSITION_NED"].vx) < 0.1,
                   lambda: m.mav.set_position_target_local_ned_send(
                       0, *tgt, mavlink.MAV_FRAME_LOCAL_NED, 3576, 4.0, 0, -5.0,
                       0, 0, 0, 0, 0, 0, 0, 0))
        assert got["modes"] == {4}
        # velocity in the body frame (mask 3527, frame 8): 1 m/s forward (north: yaw 0)
        got = _fly(m, lambda d: d["LOCAL_POSITION_NED"].vx > 0.8,
                   lambda: m.mav.set_position_target_local_ned_send(
                       0, *tgt, mavlink.MAV_FRAME_BODY_NED, 3527, 0, 0, 0,
                       1.0, 0, 0, 0, 0, 0, 0, 0))
        # ... then nothing: stopped and holding 3 s later, in GUIDED, still flying
        got = _fly(m, lambda d: any(t.startswith("GUIDED: no setpoint for 3 s")
                                    for t in d.get("texts", ())))
        got = _fly(m, lambda d: abs(d["LOCAL_POSITION_NED"].vx) < 0.05
                   and abs(d["LOCAL_POSITION_NED"].vz) < 0.05 and "HEARTBEAT" in d)
        assert -got["LOCAL_POSITION_NED"].z == pytest.approx(5.0, abs=0.2)
        assert got["HEARTBEAT"].custom_mode == 4
        assert got["modes"] == {4}
        # SET_POSITION_TARGET_GLOBAL_INT, relative altitude: back over home at 3 m
        home = m.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=5)
        lat0, lon0 = v.link.msg("HOME_POSITION").latitude, v.link.msg("HOME_POSITION").longitude
        assert home is not None
        got = _fly(m, lambda d: abs(d["LOCAL_POSITION_NED"].x) < 0.1
                   and abs(d["LOCAL_POSITION_NED"].z + 3.0) < 0.1
                   and abs(d["LOCAL_POSITION_NED"].vz) < 0.1,
                   lambda: m.mav.set_position_target_global_int_send(
                       0, *tgt, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 3576, lat0, lon0,
                       3.0, 0, 0, 0, 0, 0, 0, 0, 0))
        assert got["modes"] == {4}
    finally:
        m.close()


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["LAND", "RTL"])
def test_landing_in_land_or_rtl_stays_in_that_mode_when_disarmed(sitl, mode):
    """QA: after LAND or RTL landed and disarmed, HEARTBEAT showed LOITER (5). ArduCopter
    stays in the mode (scripts wait for mode == 'LAND', then disarmed); PX4's AUTO.LOITER
    after landing is kept for the PX4 personality."""
    v = sitl(personality="ardupilot", params={"MIS_TAKEOFF_ALT": 3.0, "RTL_ALT": 0},
             state="hovering")
    m = _client(v)
    try:
        m.set_mode(mode)
        assert _ack(m, mavlink.MAV_CMD_DO_SET_MODE) == mavlink.MAV_RESULT_ACCEPTED
        number = ARDUCOPTER_MODES[mode]
        deadline, seen = time.monotonic() + 90, []
        while time.monotonic() < deadline:
            hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=1)
            if hb is None or hb.get_srcSystem() != v.sysid:
                continue
            armed = bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            seen.append((armed, hb.custom_mode))
            if not armed and len([s for s in seen if not s[0]]) >= 5:
                break                            # five heartbeats after the disarm
        assert (False, number) in seen           # disarmed ...
        assert {c for armed, c in seen} == {number}   # ... and never anything else shown
        m.set_mode("GUIDED")                     # a hold mode again: arms
        assert _ack(m, mavlink.MAV_CMD_DO_SET_MODE) == mavlink.MAV_RESULT_ACCEPTED
        assert _heartbeat_mode(m, 4) == 4
    finally:
        m.close()


def _yaw_run(m, sysid: int, until, wall: float = 60.0):
    """(time_boot_ms, yaw deg, north, east) of every ATTITUDE until `until(rows)` holds."""
    rows, pos, deadline = [], (0.0, 0.0), time.monotonic() + wall
    while time.monotonic() < deadline:
        msg = m.recv_match(type=["ATTITUDE", "LOCAL_POSITION_NED"], blocking=True, timeout=0.5)
        if msg is None or msg.get_srcSystem() != sysid:
            continue
        if msg.get_type() == "LOCAL_POSITION_NED":
            pos = (msg.x, msg.y)
            continue
        rows.append((msg.time_boot_ms, math.degrees(msg.yaw), *pos))
        if until(rows):
            return rows
    raise AssertionError(f"not reached: last {rows[-1:]}")


@pytest.mark.slow
def test_condition_yaw_in_guided_turns_at_its_rate_and_holds_the_point(sitl):
    """QA: MAV_CMD_CONDITION_YAW was UNSUPPORTED. DroneKit's condition_yaw idiom (angle 90,
    20 deg/s, cw, absolute): ArduCopter turns there at 20 deg/s in GUIDED, holding position."""
    v = sitl(personality="ardupilot", params={"MIS_TAKEOFF_ALT": 3.0}, state="hovering")
    m = _client(v)
    try:
        m.set_mode("GUIDED")
        assert _ack(m, mavlink.MAV_CMD_DO_SET_MODE) == mavlink.MAV_RESULT_ACCEPTED
        start = _yaw_run(m, v.sysid, lambda r: len(r) >= 5)[-1]
        assert abs(start[1]) < 2.0                       # facing north
        m.mav.command_long_send(v.sysid, 1, mavlink.MAV_CMD_CONDITION_YAW, 0,
                                90, 20, 1, 0, 0, 0, 0)
        assert _ack(m, mavlink.MAV_CMD_CONDITION_YAW) == mavlink.MAV_RESULT_ACCEPTED
        rows = _yaw_run(m, v.sysid, lambda r: len(r) > 100 and abs(r[-1][1] - 90) < 0.5
                        and abs(r[-100][1] - 90) < 0.5)
        t30 = next(t for t, yaw, *_ in rows if yaw >= 30)
        t60 = next(t for t, yaw, *_ in rows if yaw >= 60)
        assert (t60 - t30) / 1000 == pytest.approx(30 / 20, rel=0.15)    # 20 deg/s
        assert max(math.hypot(n - start[2], e - start[3]) for _, _, n, e in rows) < 0.2
        # relative, counter-clockwise, at the default rate (param2 0): back to north
        m.mav.command_long_send(v.sysid, 1, mavlink.MAV_CMD_CONDITION_YAW, 0,
                                90, 0, -1, 1, 0, 0, 0)
        assert _ack(m, mavlink.MAV_CMD_CONDITION_YAW) == mavlink.MAV_RESULT_ACCEPTED
        _yaw_run(m, v.sysid, lambda r: len(r) > 100 and abs(r[-1][1]) < 0.5
                 and abs(r[-100][1]) < 0.5)
        m.mav.command_long_send(v.sysid, 1, mavlink.MAV_CMD_CONDITION_YAW, 0,
                                400, 0, 1, 0, 0, 0, 0)
        assert _ack(m, mavlink.MAV_CMD_CONDITION_YAW) == mavlink.MAV_RESULT_FAILED
        m.set_mode("LOITER")
        assert _ack(m, mavlink.MAV_CMD_DO_SET_MODE) == mavlink.MAV_RESULT_ACCEPTED
        m.mav.command_long_send(v.sysid, 1, mavlink.MAV_CMD_CONDITION_YAW, 0,
                                90, 0, 1, 0, 0, 0, 0)
        texts = []
        assert _ack(m, mavlink.MAV_CMD_CONDITION_YAW, texts=texts) == mavlink.MAV_RESULT_DENIED
        assert "Condition yaw denied: only in GUIDED" in texts
    finally:
        m.close()


def _mission_ack(m, wall: float = 5.0, texts: list | None = None):
    deadline = time.monotonic() + wall
    while time.monotonic() < deadline:
        a = m.recv_match(type=["MISSION_ACK", "STATUSTEXT"], blocking=True, timeout=0.5)
        if a is not None and a.get_type() == "STATUSTEXT" and texts is not None:
            texts.append(a.text)
        elif a is not None and a.get_type() == "MISSION_ACK":
            return a
    raise AssertionError("no MISSION_ACK")


@pytest.mark.slow
def test_mission_item_current_2_is_a_guided_waypoint(sitl):
    """QA: MISSION_ITEM_INT with current=2 (Mission Planner's fly-to-here, DroneKit's
    simple_goto) got no MISSION_ACK and no motion. ArduCopter flies there in GUIDED and answers
    MISSION_ACK ACCEPTED (MAV_MISSION_ERROR outside GUIDED); the stored mission is untouched."""
    v = sitl(personality="ardupilot", params={"MIS_TAKEOFF_ALT": 3.0}, state="hovering")
    m = _client(v)
    try:
        m.set_mode("GUIDED")
        assert _ack(m, mavlink.MAV_CMD_DO_SET_MODE) == mavlink.MAV_RESULT_ACCEPTED
        home = v.link.msg("HOME_POSITION")
        north_deg = 8.0 / 111_195.0                       # 8 m north of home, in degrees
        lat, lon = home.latitude + round(north_deg * 1e7), home.longitude
        m.mav.mission_item_int_send(v.sysid, 1, 0, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                    mavlink.MAV_CMD_NAV_WAYPOINT, 2, 0, 0, 0, 0, 0, lat, lon, 5)
        a = _mission_ack(m)
        assert (a.type, a.mission_type) == (mavlink.MAV_MISSION_ACCEPTED, 0)
        got = _fly(m, lambda d: abs(d["LOCAL_POSITION_NED"].x - 8.0) < 0.1
                   and abs(d["LOCAL_POSITION_NED"].z + 5.0) < 0.1
                   and abs(d["LOCAL_POSITION_NED"].vx) < 0.05)
        assert abs(got["LOCAL_POSITION_NED"].y) < 0.1
        assert got["modes"] == {4}                         # GUIDED all along
        # the legacy MISSION_ITEM (degrees as floats): back over home at 3 m
        m.mav.mission_item_send(v.sysid, 1, 0, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                mavlink.MAV_CMD_NAV_WAYPOINT, 2, 0, 0, 0, 0, 0,
                                home.latitude / 1e7, home.longitude / 1e7, 3)
        assert _mission_ack(m).type == mavlink.MAV_MISSION_ACCEPTED
        # (a float32 latitude near 47 deg resolves about 0.4 m: hence MISSION_ITEM_INT)
        _fly(m, lambda d: abs(d["LOCAL_POSITION_NED"].x) < 0.5
             and abs(d["LOCAL_POSITION_NED"].z + 3.0) < 0.1)
        m.mav.mission_item_send(v.sysid, 1, 0, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                mavlink.MAV_CMD_NAV_WAYPOINT, 2, 0, 0, 0, 0, 0,
                                float("nan"), 8.5, 3)           # refused, never raised
        texts = []
        assert _mission_ack(m, texts=texts).type == mavlink.MAV_MISSION_ERROR
        assert "Guided waypoint: lat, lon not finite" in texts
        m.set_mode("LOITER")
        assert _ack(m, mavlink.MAV_CMD_DO_SET_MODE) == mavlink.MAV_RESULT_ACCEPTED
        m.mav.mission_item_int_send(v.sysid, 1, 0, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                    mavlink.MAV_CMD_NAV_WAYPOINT, 2, 0, 0, 0, 0, 0, lat, lon, 5)
        texts = []
        assert _mission_ack(m, texts=texts).type == mavlink.MAV_MISSION_ERROR
        assert "Guided waypoint denied: not in GUIDED" in texts
        m.mav.mission_request_list_send(v.sysid, 1)        # no mission was stored by them
        assert m.recv_match(type="MISSION_COUNT", blocking=True, timeout=5).count <= 1
    finally:
        m.close()


def test_px4_answers_condition_yaw_unsupported(sitl):
    v = sitl()
    m = _client(v)
    try:
        m.mav.command_long_send(v.sysid, 1, mavlink.MAV_CMD_CONDITION_YAW, 0,
                                90, 20, 1, 0, 0, 0, 0)
        assert _ack(m, mavlink.MAV_CMD_CONDITION_YAW) == mavlink.MAV_RESULT_UNSUPPORTED
    finally:
        m.close()


def _interval(m, name: str) -> int:
    msg_id = getattr(mavlink, f"MAVLINK_MSG_ID_{name}")
    m.mav.command_long_send(m.target_system, 1, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, 0,
                            msg_id, 0, 0, 0, 0, 0, 0)
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        r = m.recv_match(type="MESSAGE_INTERVAL", blocking=True, timeout=0.5)
        if r is not None and r.message_id == msg_id:
            return r.interval_us
    raise AssertionError(f"no MESSAGE_INTERVAL for {name}")


def test_request_data_stream_sets_arducopter_groups_at_sr0_rates(sitl):
    v = sitl(personality="ardupilot")
    m = _client(v)
    try:
        assert _interval(m, "GLOBAL_POSITION_INT") == 20_000           # 50 Hz default
        m.mav.request_data_stream_send(v.sysid, 1, mavlink.MAV_DATA_STREAM_POSITION, 2, 1)
        assert _interval(m, "GLOBAL_POSITION_INT") == 500_000
        assert _interval(m, "LOCAL_POSITION_NED") == 500_000
        assert _interval(m, "ATTITUDE") == 20_000       # another group: SR0_EXTRA1 50 Hz
        m.mav.request_data_stream_send(v.sysid, 1, mavlink.MAV_DATA_STREAM_EXTRA1, 4, 0)
        assert _interval(m, "ATTITUDE") == -1                           # stopped
        m.mav.request_data_stream_send(v.sysid, 1, mavlink.MAV_DATA_STREAM_ALL, 5, 1)
        assert _interval(m, "VFR_HUD") == 200_000 and _interval(m, "ATTITUDE") == 200_000
    finally:
        m.close()


@pytest.mark.parametrize("enable, expected", [
    (1, ["GCS Failsafe", "GCS Failsafe Cleared"]),
    (0, [])])
def test_a_silent_ground_station_is_arducopters_gcs_failsafe_in_its_words(enable, expected):
    """ArduCopter says "GCS Failsafe" when its ground station falls silent and "GCS Failsafe
    Cleared" when it is back (what ArduPilot's own autotest waits for), not PX4's "Data link
    lost / regained"; with FS_GCS_ENABLE 0 the failsafe is off and says nothing."""
    from inproc import InProcVehicle, Peer, of_type
    v = InProcVehicle(personality="ardupilot",
                      params={"FS_GCS_ENABLE": enable, "FS_GCS_TIMEOUT": 2})
    try:
        gcs = Peer(v, sysid=255, compid=190)
        gcs.heartbeat()
        gcs.wait(lambda m: m.get_type() == "HEARTBEAT")
        got = []
        for _ in range(3):
            gcs.heartbeat()
            got += gcs.pump(0.3)
        got += gcs.pump(2.5)        # silent: past FS_GCS_TIMEOUT and the 1.5 wall-s guard
        for _ in range(3):
            gcs.heartbeat()
            got += gcs.pump(0.3)
        texts = [m.text for m in of_type(got, "STATUSTEXT")]
        said = [t for t in texts if "GCS" in t or "ata link" in t]
        assert said == expected, texts
        severities = {m.severity for m in of_type(got, "STATUSTEXT") if "GCS" in m.text}
        assert severities <= {mavlink.MAV_SEVERITY_WARNING}
    finally:
        v.stop()


# -- ArduCopter's failsafes, speeds, mode and arming checks, fence and landing, on the bench
# (tests/bench.py: the real vehicle ticked by hand in simulated time)

def _ap_bench(**params):
    from bench import Bench
    return Bench("ardupilot", **params)


def _ap_mode(b, name: str):
    """DO_SET_MODE to ArduCopter mode `name`: (the ACK's result, the STATUSTEXTs with it)."""
    n = len(b.texts)
    ack = b.command(mavlink.MAV_CMD_DO_SET_MODE, 1, ARDUCOPTER_MODES[name])
    return ack.result, [t for _, t in b.texts[n:]]


def _ap_north(b, north: float, alt: float | None = None):
    """DO_REPOSITION (switching to a hold) to `north` m of home at `alt` m above home (None:
    the altitude held)."""
    from vehicle.frames import LocalTangentPlane
    lat, lon, _ = LocalTangentPlane(*b.v.opts.home).to_global(north, 0.0, 0.0)
    return b.command(mavlink.MAV_CMD_DO_REPOSITION, -1, 1, 0, math.nan, lat, lon,
                     math.nan if alt is None else alt, use_int=True,
                     frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT)


def _ap_hover(b, altitude: float = 2.5):
    """Armed in GUIDED (where ArduCopter arms), taken off to `altitude` m and holding."""
    assert _ap_mode(b, "GUIDED")[0] == mavlink.MAV_RESULT_ACCEPTED
    assert b.arm().result == mavlink.MAV_RESULT_ACCEPTED
    assert b.takeoff(altitude).result == mavlink.MAV_RESULT_ACCEPTED
    b.run_until(lambda: abs(b.v.state.altitude - altitude) < 0.02
                and abs(b.v.state.velocity[2]) < 0.02, 40, "takeoff")


def test_arducopters_two_battery_stages_act_after_batt_low_timer():
    """QA: BATT_FS_LOW_ACT 2 did nothing at BATT_LOW_VOLT (PX4's warning only), and
    BATT_FS_CRT_ACT did not exist. ArduCopter (AP_BattMonitor): the voltage below BATT_LOW_VOLT
    for more than BATT_LOW_TIMER s -> "Battery 1 is low <V>V used <mAh> mAh", "Battery Failsafe"
    and BATT_FS_LOW_ACT (2: RTL); below BATT_CRT_VOLT -> the critical stage, BATT_FS_CRT_ACT
    (1: land). A 40 s pack: low (15 %) at 34 s of arming, critical (7 %) at 37.2 s, each 2 s
    later here."""
    import re
    b = _ap_bench(SIM_BAT_DRAIN=40.0, SIM_BAT_MIN_PCT=0.0, BATT_FS_LOW_ACT=2,
                  BATT_FS_CRT_ACT=1, BATT_LOW_TIMER=2, RTL_LOIT_TIME=0)
    try:
        t_arm = b.t
        _ap_hover(b)
        assert _ap_north(b, 8.0).result == mavlink.MAV_RESULT_ACCEPTED
        t_rtl = b.run_until(lambda: b.commander.nav is NavState.AUTO_RTL, 40, "RTL")
        t_land = b.run_until(lambda: b.commander.nav is NavState.AUTO_LAND, 10, "land")
        period = 0.1 + b.tick_steps * 1e-3 + 1e-9           # the battery updates at 10 Hz
        assert t_rtl - t_arm == pytest.approx(34.0 + 2.0, abs=period + 0.01)
        assert t_land - t_arm == pytest.approx(37.2 + 2.0, abs=period + 0.01)
        assert b.commander.custom_mode == ARDUCOPTER_MODES["LAND"]
        said = {text: t for t, text in b.texts}
        for stage, t in (("low", t_rtl), ("critical", t_land)):
            text = next(x for x in said if x.startswith(f"Battery 1 is {stage} "))
            volts, mah = re.fullmatch(rf"Battery 1 is {stage} (\d+\.\d\d)V used (\d+) mAh",
                                      text).groups()
            assert float(volts) == pytest.approx(14.4 + 1.8 * (1 - (t - t_arm) / 40), abs=0.02)
            assert int(mah) > 0 and said[text] == pytest.approx(t, abs=0.011)
        assert [x for _, x in b.texts].count("Battery Failsafe") == 2
        assert "Low battery level! Return advised" not in said       # PX4's words: gone
        assert b.commander.system_status == mavlink.MAV_STATE_CRITICAL
    finally:
        b.close()


def test_arducopters_capacity_failsafe_acts_on_the_mah_left_of_batt_capacity():
    """QA: BATT_CAPACITY was stored only, BATT_LOW_MAH and BATT_CRT_MAH did not exist.
    AP_BattMonitor: fewer mAh left of BATT_CAPACITY (100) than BATT_LOW_MAH (60) -> the low
    stage at once (no BATT_LOW_TIMER), BATT_FS_LOW_ACT 2 RTL; fewer than BATT_CRT_MAH (30) ->
    critical, BATT_FS_CRT_ACT 1 land; the voltage (a 1000 s pack) never low. Disarmed,
    arming_checks refuse a pack already below BATT_LOW_MAH, and BATT_LOW_MAH below
    BATT_CRT_MAH."""
    import re
    b = _ap_bench(SIM_BAT_DRAIN=1000.0, BATT_CAPACITY=100, BATT_LOW_MAH=60, BATT_CRT_MAH=30,
                  BATT_FS_LOW_ACT=2, BATT_FS_CRT_ACT=1, RTL_LOIT_TIME=0)
    try:
        battery = b.commander.battery
        _ap_hover(b)
        assert _ap_north(b, 8.0).result == mavlink.MAV_RESULT_ACCEPTED
        b.run_until(lambda: b.commander.nav is NavState.AUTO_RTL, 60, "RTL")
        used_low = battery.consumed_mah
        b.run_until(lambda: b.commander.nav is NavState.AUTO_LAND, 60, "land")
        used_critical = battery.consumed_mah
        step = battery.current * 0.1 / 3.6 + 0.01         # mAh of one 10 Hz battery update
        assert 40.0 < used_low < 40.0 + step
        assert 70.0 < used_critical < 70.0 + step
        said = [t for _, t in b.texts]
        for stage, used in (("low", used_low), ("critical", used_critical)):
            text = next(x for x in said if x.startswith(f"Battery 1 is {stage} "))
            mah = re.fullmatch(rf"Battery 1 is {stage} \d+\.\d\dV used (\d+) mAh", text).group(1)
            assert int(mah) == round(used)
        assert said.count("Battery Failsafe") == 2
        assert battery.remaining > 0.9                   # the voltage levels: far away
    finally:
        b.close()
    b = _ap_bench(BATT_CAPACITY=50, BATT_LOW_MAH=60)
    try:
        assert _ap_mode(b, "GUIDED")[0] == mavlink.MAV_RESULT_ACCEPTED
        assert b.arm().result == mavlink.MAV_RESULT_DENIED
        assert b.texts[-1][1] == "PreArm: Battery 1 low capacity failsafe"
        _ap_param(b, "BATT_LOW_MAH", 10)
        _ap_param(b, "BATT_CRT_MAH", 20)
        assert b.arm().result == mavlink.MAV_RESULT_DENIED
        # 51 characters: two STATUSTEXT chunks, as ArduPilot's MAVLink 2 sends them
        assert b.texts[-2][1] + b.texts[-1][1] == \
            "PreArm: Battery 1 capacity failsafe critical >= low"
        _ap_param(b, "BATT_CRT_MAH", 5)
        assert b.arm().result == mavlink.MAV_RESULT_ACCEPTED
    finally:
        b.close()


def test_arducopters_battery_actions_priorities_and_ground_disarm():
    """Copter::handle_battery_failsafe on what evaluate() sees: the actions' numbers, a
    critical action less urgent than the low one taken not taken (Copter's priorities), a
    landed vehicle disarmed whatever the action, 5 terminate: motors off."""
    from vehicle import failsafe as fs

    def bat(level, low=0, crt=0, warned=1, nav=NavState.AUTO_LOITER, landed=False):
        i = fs.Inputs(100.0, nav, True, landed, battery=level, battery_warned=warned,
                      battery_volts=14.5049, battery_mah=321.4)
        return fs.evaluate(i, fs.Params(1.0, 5.0, 4, 10.0, 0, 0, 0, 2, low, crt))

    a = bat(fs.LOW)                                  # 0: warn only, the failsafe in force
    assert (a.nav, a.failsafe, a.disarm) == (None, fs.Failsafe.BATTERY, False)
    assert a.texts == ((fs.WARNING, "Battery 1 is low 14.50V used 321 mAh"),
                       (fs.WARNING, "Battery Failsafe"))
    assert bat(fs.LOW, low=1).nav is NavState.AUTO_LAND
    assert bat(fs.LOW, low=3).nav is NavState.AUTO_RTL            # SmartRTL: RTL here
    assert bat(fs.LOW, low=7).nav is NavState.AUTO_LOITER         # brake: hold here
    assert bat(fs.LOW, low=2, nav=NavState.AUTO_RTL).nav is None   # RTL in RTL goes on
    a = bat(fs.CRITICAL_LEVEL, low=2, crt=3, warned=fs.LOW)       # SmartRTL after RTL: less urgent
    assert (a.nav, [t for _, t in a.texts]) == (
        None, ["Battery 1 is critical 14.50V used 321 mAh"])
    a = bat(fs.CRITICAL_LEVEL, low=2, crt=5, warned=fs.LOW, nav=NavState.AUTO_RTL)
    assert (a.disarm, a.failsafe) == (True, fs.Failsafe.BATTERY)
    a = bat(fs.LOW, low=2, landed=True)
    assert (a.disarm, a.nav, a.texts[1][1]) == (True, None, "Battery Failsafe - Disarming")
    assert bat(fs.LOW, warned=fs.LOW) is None                     # once per level


def test_arducopters_failsafes_while_landing_land_on_only_as_its_rules_say():
    """Copter::failsafe_gcs_on_event and handle_battery_failsafe on what evaluate() sees: a
    GCS failsafe (FS_GCS_ENABLE 1, RTL) in LAND lands on with FS_OPTIONS 8 or after a battery
    failsafe that landed, else returns (ArduCopter's default FS_OPTIONS 16 does not continue a
    landing); in AUTO it flies on with FS_OPTIONS 2; an RTL in RTL changes nothing."""
    from vehicle import failsafe as fs

    def gcs(nav, landing, options=16, warned=1, low=0):
        i = fs.Inputs(100.0, nav, True, False, gcs_seen=80.0, gcs_silent_wall=20.0,
                      battery_warned=warned, landing=landing)
        return fs.evaluate(i, fs.Params(1.0, 5.0, 4, 5.0, 2, 0, 0, 2, low, 0,
                                        FS_OPTIONS=options))

    land = NavState.AUTO_LAND
    a = gcs(land, True, options=8)
    assert (a.nav, a.texts) == (None, ((fs.WARNING, "GCS Failsafe - Continuing Landing"),))
    assert (a.failsafe, a.link_lost) == (fs.Failsafe.DATALINK, True)
    a = gcs(NavState.AUTO_RTL, True, options=8)             # RTL's descent: LAND from there
    assert a.nav is land
    a = gcs(land, True, warned=fs.LOW, low=1)                # the battery already landed
    assert (a.nav, a.texts[0][1]) == (None, "GCS + Battery Failsafe - Continuing Landing")
    assert gcs(land, True, warned=fs.LOW, low=2).nav is NavState.AUTO_RTL  # its RTL: no
    assert gcs(land, True).nav is NavState.AUTO_RTL          # FS_OPTIONS 16: RTL, as AC's
    a = gcs(NavState.AUTO_RTL, True)                         # RTL in RTL: goes on descending
    assert (a.nav, a.failsafe) == (None, fs.Failsafe.DATALINK)
    a = gcs(NavState.AUTO_MISSION, False, options=2)
    assert (a.nav, a.texts[0][1]) == (None, "GCS Failsafe - Continuing Auto Mode")
    assert gcs(NavState.AUTO_MISSION, False).nav is NavState.AUTO_RTL

    def bat(nav, landing, options, low=2):
        i = fs.Inputs(100.0, nav, True, False, battery=fs.LOW, landing=landing,
                      battery_volts=14.6, battery_mah=300.0)
        return fs.evaluate(i, fs.Params(1.0, 5.0, 4, 10.0, 0, 0, 0, 2, low, 0,
                                        FS_OPTIONS=options))

    a = bat(land, True, 8)
    assert (a.nav, a.texts[1][1]) == (None, "Battery Failsafe - Continuing Landing")
    assert bat(NavState.AUTO_RTL, True, 8).nav is land
    assert bat(land, True, 8, low=0).texts[1][1] == "Battery Failsafe"   # 0: nothing to do
    assert bat(land, True, 16).nav is NavState.AUTO_RTL      # ArduCopter's RTL replaces LAND
    assert bat(NavState.AUTO_RTL, True, 16).nav is None      # RTL in RTL: goes on


def test_arducopters_ranking_compares_its_mode_numbers():
    """The mode in force is ArduCopter's number, not the navigator's: a battery RTL
    (BATT_FS_LOW_ACT 2) in SMART_RTL is RTL, shown RTL (set_mode(RTL) from 21); a SmartRTL
    action (3) in SMART_RTL changes nothing (set_mode to the mode in force), nor in RTL (it is
    flown as RTL here). The numbers are mode.h's: the autopilot modes are those whose
    is_autopilot() is true."""
    from vehicle import failsafe as fs

    def bat(mode, low):
        i = fs.Inputs(100.0, NavState.AUTO_RTL, True, False, battery=fs.LOW,
                      battery_volts=14.5, battery_mah=321.0, mode=ARDUCOPTER_MODES[mode])
        return fs.evaluate(i, fs.Params(1.0, 5.0, 4, 10.0, 0, 0, 0, 2, low, 0))

    a = bat("SMART_RTL", 2)
    assert (a.nav, a.mode) == (NavState.AUTO_RTL, ARDUCOPTER_MODES["RTL"])
    assert (bat("SMART_RTL", 3).nav, bat("RTL", 3).nav, bat("RTL", 2).nav) == (None, None, None)
    assert (fs.AC_RTL, fs.AC_LAND, fs.AC_SMART_RTL) == tuple(
        ARDUCOPTER_MODES[n] for n in ("RTL", "LAND", "SMART_RTL"))
    names = {**ARDUCOPTER_MODES, **ARDUCOPTER_UNFLOWN}
    assert fs.AC_AUTOPILOT == {names[n] for n in (
        "AUTO", "GUIDED", "RTL", "CIRCLE", "LAND", "AVOID_ADSB", "GUIDED_NOGPS", "SMART_RTL",
        "FOLLOW", "ZIGZAG", "AUTOROTATE", "AUTO_RTL")}


def _gcs_beats(b, seconds: float) -> None:
    """Tick for `seconds` with a ground station heartbeating at 2 Hz of simulated time."""
    end = b.t + seconds
    while b.t < end:
        b.mav.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        b.run(0.5)


def test_a_gcs_failsafe_in_rtls_descent_goes_on_descending():
    """QA: FS_GCS_ENABLE 1 (RTL) and the ground station silent while RTL descends over home:
    the RTL started over and climbed back to RTL_ALT (15 m). ArduCopter's set_mode(RTL) in RTL
    changes nothing: it says "GCS Failsafe" and goes on down, and lands."""
    b = _ap_bench(FS_GCS_ENABLE=1, FS_GCS_TIMEOUT=2, RTL_LOIT_TIME=0)
    try:
        _gcs_beats(b, 0.5)
        _ap_hover(b, 15.0)
        _gcs_beats(b, 0.5)
        assert _ap_mode(b, "RTL")[0] == mavlink.MAV_RESULT_ACCEPTED
        while b.v.state.altitude > 12.0:
            _gcs_beats(b, 0.5)
        top = b.v.state.altitude
        time.sleep(1.6)                            # the 1.5 wall-s guard of a missed beat
        n = len(b.texts)
        rows = _descent(b, 40.0)
        assert "GCS Failsafe" in [t for _, t in b.texts[n:]]
        assert max(alt for _, alt, _, _ in rows) < top + 0.05, "climbed back"
        assert not b.commander.armed                       # landed and disarmed, in RTL
        assert b.commander.custom_mode == ARDUCOPTER_MODES["RTL"]
    finally:
        b.close()


def _gcs_silent(b, seconds: float) -> list[str]:
    """The ground station falls silent (past the 1.5 wall-s guard of a missed beat) and
    `seconds` are flown; the STATUSTEXTs meanwhile."""
    time.sleep(1.6)
    n = len(b.texts)
    b.run(seconds)
    return [t for _, t in b.texts[n:]]


def test_a_gcs_failsafe_in_a_pilot_controlled_mode_flies_on_under_fs_options_16():
    """Review: FS_GCS_ENABLE 1 and the ground station silent in LOITER returned. ArduCopter's
    failsafe_gcs_on_event with its default FS_OPTIONS 16 continues in the modes that are not
    Mode::is_autopilot (LOITER, POSHOLD, BRAKE): "GCS Failsafe - Continuing Pilot Control",
    the mode kept, the point held. FS_OPTIONS 0: RTL, and GUIDED (an autopilot mode) RTLs
    whatever FS_OPTIONS."""
    for mode, options, after in (("LOITER", 16, "LOITER"), ("POSHOLD", 16, "POSHOLD"),
                                 ("LOITER", 0, "RTL"), ("GUIDED", 16, "RTL")):
        b = _ap_bench(FS_GCS_ENABLE=1, FS_GCS_TIMEOUT=2, FS_OPTIONS=options)
        try:
            _gcs_beats(b, 0.5)
            _ap_hover(b, 5.0)
            _gcs_beats(b, 0.5)
            assert _ap_mode(b, mode)[0] == mavlink.MAV_RESULT_ACCEPTED
            _gcs_beats(b, 0.5)
            texts = _gcs_silent(b, 5.0)
            assert b.commander.link_lost, mode
            assert b.commander.custom_mode == ARDUCOPTER_MODES[after], (mode, options)
            if after == mode:
                assert "GCS Failsafe - Continuing Pilot Control" in texts
                assert math.hypot(*b.v.state.position[:2]) < 0.05
                assert b.v.state.altitude == pytest.approx(5.0, abs=0.05)
            else:
                assert "GCS Failsafe - Continuing Pilot Control" not in texts
        finally:
            b.close()


def test_a_gcs_failsafe_in_smart_rtl_is_rtl():
    """Review: FS_GCS_ENABLE 1 (RTL) and the ground station silent in SMART_RTL was taken as
    "the mode in force" (both are flown as the navigator's AUTO_RTL): nothing changed.
    ArduCopter's set_mode(RTL) from SMART_RTL (21 -> 6) is a mode change: shown RTL, a climb
    to RTL_ALT (15 m), then straight home."""
    b = _ap_bench(FS_GCS_ENABLE=1, FS_GCS_TIMEOUT=2)
    try:
        _gcs_beats(b, 0.5)
        _ap_hover(b, 5.0)
        assert _ap_to(b, 20.0, 0.0).result == mavlink.MAV_RESULT_ACCEPTED
        while math.dist(b.v.state.position[:2], (20.0, 0.0)) > 0.05 and b.t < 60.0:
            _gcs_beats(b, 0.5)
        assert _ap_mode(b, "SMART_RTL")[0] == mavlink.MAV_RESULT_ACCEPTED
        _gcs_beats(b, 0.5)
        texts = _gcs_silent(b, 8.0)
        assert "GCS Failsafe" in texts
        assert b.commander.custom_mode == ARDUCOPTER_MODES["RTL"]
        assert b.v.state.altitude > 10.0                       # climbing to RTL_ALT 15 m
    finally:
        b.close()


def _ap_mission(b, *legs):
    """Upload an ArduPilot mission (item 0 home) of (command, north m, alt m) legs."""
    from vehicle.frames import LocalTangentPlane
    ltp = LocalTangentPlane(*b.v.opts.home)
    rel = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    items = [(rel, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0, 0, 0, 0.0)]
    for cmd, north, alt in legs:
        lat, lon, _ = ltp.to_global(north, 0.0, 0.0)
        items.append((rel, cmd, 0, 1, 0.0, 0.0, 0.0, math.nan, round(lat * 1e7),
                      round(lon * 1e7), alt))
    assert b.upload(items) == mavlink.MAV_MISSION_ACCEPTED


def _leg_speed(b, north: float, seconds: float) -> float:
    """The median horizontal speed (m/s) flown over the middle third of the way from here to
    `north` m (the shaping overshoots its limit as it accelerates)."""
    start = b.v.state.position[0]
    third = (north - start) / 3.0
    speeds = []
    end = b.t + seconds
    while b.t < end and b.v.state.position[0] < north - 1.0:
        b.tick()
        if start + third < b.v.state.position[0] < north - third:
            speeds.append(math.hypot(*b.v.state.velocity[:2]))
    assert b.v.state.position[0] >= north - 1.0, "not reached"
    return sorted(speeds)[len(speeds) // 2]


def test_auto_legs_fly_at_wpnav_speed_and_do_change_speed_is_not_capped_by_it():
    """QA: with WPNAV_SPEED 1000 an AUTO leg flew MPC_XY_CRUISE's 5 m/s, and DO_CHANGE_SPEED
    5 m/s under WPNAV_SPEED 200 flew 2 m/s, acked with no text. ArduCopter: WPNAV_SPEED is the
    mission's speed; DO_CHANGE_SPEED sets it for the mission, not capped by WPNAV_SPEED
    (AC_WPNav::set_speed_xy: only below 20 cm/s is it not taken); here capped at the vehicle's
    20 m/s, said."""
    b = _ap_bench(WPNAV_SPEED=800)
    try:
        assert (b.v.table["WPNAV_SPEED_UP"], b.v.table["LAND_SPEED"]) == (250, 50)
        _ap_mission(b, (mavlink.MAV_CMD_NAV_TAKEOFF, 0.0, 5.0),
                    (mavlink.MAV_CMD_NAV_WAYPOINT, 120.0, 5.0),
                    (mavlink.MAV_CMD_NAV_WAYPOINT, 400.0, 5.0))
        _ap_hover(b, 5.0)
        assert _ap_mode(b, "AUTO")[0] == mavlink.MAV_RESULT_ACCEPTED
        assert _leg_speed(b, 120.0, 60) == pytest.approx(8.0, abs=0.1)    # WPNAV_SPEED
        ack = b.command(mavlink.MAV_CMD_DO_CHANGE_SPEED, 1, 12.0, -1)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        assert _leg_speed(b, 250.0, 60) == pytest.approx(12.0, rel=0.04)  # above it: flown
        assert b.v.table["WPNAV_SPEED"] == 800                 # the parameter is untouched
        n = len(b.texts)
        assert b.command(mavlink.MAV_CMD_DO_CHANGE_SPEED, 1, 25.0, -1).result == \
            mavlink.MAV_RESULT_ACCEPTED
        b.run(1.0)
        assert "Speed 25 m/s capped at 20 (vehicle limit)" in [t for _, t in b.texts[n:]]
        ack = b.command(mavlink.MAV_CMD_DO_CHANGE_SPEED, 1, 0.1, -1)
        assert ack.result == mavlink.MAV_RESULT_DENIED
        assert b.texts[-1][1] == "Change speed: 0.1 m/s below the 0.2 m/s minimum"
    finally:
        b.close()


def test_wpnav_speed_default_and_a_mission_at_it():
    """ArduCopter's WPNAV_SPEED_UP 250 cm/s is the default; WPNAV_SPEED is 500 (its
    description: the model overshoots a stop from ArduCopter's 1000); an AUTO leg flies it."""
    b = _ap_bench()
    try:
        assert (b.v.table["WPNAV_SPEED"], b.v.table["MPC_XY_VEL_MAX"]) == (500, 5.0)
        assert "overshoots" in b.v.table.param("WPNAV_SPEED").doc
        _ap_mission(b, (mavlink.MAV_CMD_NAV_TAKEOFF, 0.0, 5.0),
                    (mavlink.MAV_CMD_NAV_WAYPOINT, 60.0, 5.0))
        _ap_hover(b, 5.0)
        assert _ap_mode(b, "AUTO")[0] == mavlink.MAV_RESULT_ACCEPTED
        assert _leg_speed(b, 60.0, 60) == pytest.approx(5.0, abs=0.05)
    finally:
        b.close()


def test_position_modes_are_refused_without_a_position_estimate():
    """QA: LOITER was taken with the GPS failed. Copter::set_mode refuses a mode whose
    requires_GPS() is true without a position: "Mode change to GUIDED failed: requires
    position" (LAND needs none; the mode in force is kept)."""
    b = _ap_bench(SYS_FAILURE_EN=1)
    try:
        assert b.command(mavlink.MAV_CMD_INJECT_FAILURE, mavlink.FAILURE_UNIT_SENSOR_GPS,
                         mavlink.FAILURE_TYPE_OFF, 0).result == mavlink.MAV_RESULT_ACCEPTED
        b.run(0.5)
        for name, said in (("GUIDED", "GUIDED"), ("BRAKE", "BRAKE"), ("POSHOLD", "POSHOLD"),
                           ("AUTO", "AUTO"), ("RTL", "RTL"), ("SMART_RTL", "SMARTRTL")):
            result, texts = _ap_mode(b, name)
            assert result == mavlink.MAV_RESULT_DENIED, name
            assert texts == [f"Mode change to {said} failed: requires position"]
        assert b.commander.custom_mode == ARDUCOPTER_MODES["LOITER"]
        _ap_mission(b, (mavlink.MAV_CMD_NAV_TAKEOFF, 0.0, 3.0))
        for command, said in ((mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, "RTL"),
                              (mavlink.MAV_CMD_MISSION_START, "AUTO")):
            assert b.command(command).result == mavlink.MAV_RESULT_DENIED, command
            assert b.texts[-1][1] == f"Mode change to {said} failed: requires position"
        assert _ap_mode(b, "LOITER")[0] == mavlink.MAV_RESULT_ACCEPTED    # in force: kept
        assert _ap_mode(b, "LAND")[0] == mavlink.MAV_RESULT_ACCEPTED      # needs none
        assert b.command(mavlink.MAV_CMD_INJECT_FAILURE, mavlink.FAILURE_UNIT_SENSOR_GPS,
                         mavlink.FAILURE_TYPE_OK, 0).result == mavlink.MAV_RESULT_ACCEPTED
        b.run(0.5)
        assert _ap_mode(b, "GUIDED") == (mavlink.MAV_RESULT_ACCEPTED, [])
    finally:
        b.close()


def test_arming_refusals_in_arducopters_words_and_prearm_said_every_30_s():
    """QA: "Arming denied: no GPS fix". ArduCopter: "PreArm: Need Position Estimate" (its
    mandatory GPS check), "PreArm: Battery 1 low voltage failsafe", "Arm: LAND mode not
    armable" (arm_checks); a failing pre-arm check is said again every PREARM_DISPLAY_PERIOD
    (30 s) while disarmed."""
    b = _ap_bench(SYS_FAILURE_EN=1)
    try:
        t0 = b.t
        b.run(3.0)
        assert not [t for t in b.texts if t[1].startswith("PreArm")]       # all passing
        assert b.command(mavlink.MAV_CMD_INJECT_FAILURE, mavlink.FAILURE_UNIT_SENSOR_GPS,
                         mavlink.FAILURE_TYPE_OFF, 0).result == mavlink.MAV_RESULT_ACCEPTED
        n = len(b.texts)
        assert b.arm().result == mavlink.MAV_RESULT_DENIED
        assert b.texts[n:][-1][1] == "PreArm: Need Position Estimate"
        b.run(65.0)
        said = [t for t, text in b.texts if text == "PreArm: Need Position Estimate"]
        shown = said[1:]                 # after the ACK's: at the next 1 Hz check, then 30 s on
        assert len(shown) == 3 and shown[0] - said[0] <= 1.0
        assert [y - x for x, y in zip(shown, shown[1:])] == pytest.approx([30.0, 30.0],
                                                                         abs=1.0)
        assert b.command(mavlink.MAV_CMD_INJECT_FAILURE, mavlink.FAILURE_UNIT_SENSOR_GPS,
                         mavlink.FAILURE_TYPE_OK, 0).result == mavlink.MAV_RESULT_ACCEPTED
        assert b.command(mavlink.MAV_CMD_INJECT_FAILURE, mavlink.FAILURE_UNIT_SYSTEM_BATTERY,
                         mavlink.FAILURE_TYPE_WRONG, 0, 2).result == mavlink.MAV_RESULT_ACCEPTED
        b.run(0.5)
        assert b.arm().result == mavlink.MAV_RESULT_DENIED
        assert b.texts[-1][1] == "PreArm: Battery 1 low voltage failsafe"
        assert b.command(mavlink.MAV_CMD_INJECT_FAILURE, mavlink.FAILURE_UNIT_SYSTEM_BATTERY,
                         mavlink.FAILURE_TYPE_OK, 0).result == mavlink.MAV_RESULT_ACCEPTED
        b.run(0.5)
        assert _ap_mode(b, "LAND")[0] == mavlink.MAV_RESULT_ACCEPTED
        assert b.arm().result == mavlink.MAV_RESULT_DENIED
        assert b.texts[-1][1] == "Arm: LAND mode not armable"
        assert _ap_mode(b, "BRAKE")[0] == mavlink.MAV_RESULT_ACCEPTED
        assert b.arm().result == mavlink.MAV_RESULT_DENIED
        assert b.texts[-1][1] == "Arm: BRAKE mode not armable"
        n = len(b.texts)
        b.run(35.0)                                  # nothing fails: nothing said again
        assert not [t for _, t in b.texts[n:] if t.startswith("PreArm")]
    finally:
        b.close()


def _fence_bits_of(b) -> tuple[bool, bool, bool]:
    b.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_SYS_STATUS)
    b.exchange()
    s, bit = b.last("SYS_STATUS"), mavlink.MAV_SYS_STATUS_GEOFENCE
    return (bool(s.onboard_control_sensors_present & bit),
            bool(s.onboard_control_sensors_enabled & bit),
            bool(s.onboard_control_sensors_health & bit))


def test_fence_defaults_types_and_fence_enable_0_breaches_nothing():
    """QA: FENCE_RADIUS and FENCE_ALT_MAX defaulted to 0, and with FENCE_ENABLE 0 flying past
    FENCE_RADIUS cleared SYS_STATUS's geofence health ("fence breach"). AC_Fence: 300 m and
    100 m, FENCE_TYPE 7; nothing is checked while FENCE_ENABLE is 0; FENCE_TYPE's bits choose
    which fences apply."""
    b = _ap_bench()
    try:
        t = b.v.table
        assert (t["FENCE_RADIUS"], t["FENCE_ALT_MAX"], t["FENCE_TYPE"]) == (300, 100, 7)
        assert (t["GF_MAX_HOR_DIST"], t["GF_MAX_VER_DIST"]) == (300, 100)
        with pytest.raises(ValueError, match="FENCE_TYPE bit 8 .* not simulated"):
            t.set("FENCE_TYPE", 15)
        t.set("FENCE_RADIUS", 10)
        _ap_hover(b)
        assert _ap_north(b, 20.0).result == mavlink.MAV_RESULT_ACCEPTED
        b.run_until(lambda: b.v.state.position[0] > 19.5, 30, "20 m north")
        assert not [x for _, x in b.texts if "eofence" in x]
        assert not b.commander.fence_breached
        assert _fence_bits_of(b) == (True, False, True)      # present, off, healthy
        t.set("FENCE_TYPE", 5)                   # ceiling and polygons: no circle
        t.set("FENCE_ENABLE", 1)
        b.run(2.0)
        assert not b.commander.fence_breached and b.commander.nav is NavState.AUTO_LOITER
        assert _fence_bits_of(b) == (True, True, True)
        t.set("FENCE_TYPE", 7)                   # the circle again: breached, RTL
        b.run(0.5)
        assert b.commander.nav is NavState.AUTO_RTL
        assert _fence_bits_of(b) == (True, True, False)
    finally:
        b.close()


def test_auto_is_taken_for_a_mission_outside_the_fence_which_then_breaches():
    """QA: `mode AUTO` was refused ("Mission denied: item 2 outside geofence"). ArduCopter
    takes the mission and the fence acts where it is crossed (FENCE_ACTION 1: RTL)."""
    b = _ap_bench(FENCE_ENABLE=1, FENCE_RADIUS=10)
    try:
        _ap_mission(b, (mavlink.MAV_CMD_NAV_TAKEOFF, 0.0, 3.0),
                    (mavlink.MAV_CMD_NAV_WAYPOINT, 20.0, 3.0))
        _ap_hover(b, 3.0)
        result, texts = _ap_mode(b, "AUTO")
        assert (result, texts) == (mavlink.MAV_RESULT_ACCEPTED, [])
        b.run_until(lambda: b.commander.nav is NavState.AUTO_RTL, 30, "breach")
        assert 10.0 < b.v.state.position[0] < 10.2
        assert "Geofence breached: 10 m from home (max 10)" in [x for _, x in b.texts]
    finally:
        b.close()


def _ap_param(b, name: str, value: float) -> None:
    """PARAM_SET over UDP, and the vehicle's PARAM_VALUE back."""
    b.mav.mav.param_set_send(b.sysid, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_INT32)
    for _ in range(20):
        b.exchange()
        if b.v.table[name] == value:
            return
    raise AssertionError(f"{name} not set to {value:g}")


def test_arming_check_0_skips_the_battery_check_and_says_so_but_not_position_or_mode():
    """QA: ARMING_CHECK was stored only. ArduPilot's bits: the battery check runs with 1
    (all) or 256 (battery) set, not with 0 or 2 (barometer only); armed with 0, ArduPilot
    says "Warning: Arming Checks Disabled". The position check and the mode check run
    whatever ARMING_CHECK (AP_Arming_Copter's mandatory checks, arm_checks)."""
    b = _ap_bench(SYS_FAILURE_EN=1)
    try:
        assert b.command(mavlink.MAV_CMD_INJECT_FAILURE, mavlink.FAILURE_UNIT_SYSTEM_BATTERY,
                         mavlink.FAILURE_TYPE_WRONG, 0, 2).result == mavlink.MAV_RESULT_ACCEPTED
        b.run(0.5)
        assert _ap_mode(b, "GUIDED")[0] == mavlink.MAV_RESULT_ACCEPTED
        for checks, armed in ((1, False), (256, False), (257, False), (2, True), (0, True)):
            _ap_param(b, "ARMING_CHECK", checks)
            n = len(b.texts)
            result = b.arm().result
            said = [t for _, t in b.texts[n:]]
            assert (result == mavlink.MAV_RESULT_ACCEPTED) == armed, (checks, said)
            if not armed:
                assert said[-1] == "PreArm: Battery 1 low voltage failsafe", checks
                continue
            b.exchange()
            said = [t for _, t in b.texts[n:]]
            assert ("Warning: Arming Checks Disabled" in said) == (checks == 0), (checks, said)
            assert b.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0).result \
                == mavlink.MAV_RESULT_ACCEPTED
        assert b.command(mavlink.MAV_CMD_INJECT_FAILURE, mavlink.FAILURE_UNIT_SENSOR_GPS,
                         mavlink.FAILURE_TYPE_OFF, 0).result == mavlink.MAV_RESULT_ACCEPTED
        assert b.arm().result == mavlink.MAV_RESULT_DENIED            # ARMING_CHECK 0
        assert b.texts[-1][1] == "PreArm: Need Position Estimate"
        assert b.command(mavlink.MAV_CMD_INJECT_FAILURE, mavlink.FAILURE_UNIT_SENSOR_GPS,
                         mavlink.FAILURE_TYPE_OK, 0).result == mavlink.MAV_RESULT_ACCEPTED
        b.run(0.5)
        assert _ap_mode(b, "LAND")[0] == mavlink.MAV_RESULT_ACCEPTED
        assert b.arm().result == mavlink.MAV_RESULT_DENIED
        assert b.texts[-1][1] == "Arm: LAND mode not armable"
    finally:
        b.close()


def _descent(b, seconds: float):
    """(t, altitude, vz down, distance from home) every tick for `seconds` or until landed."""
    rows = []
    end = b.t + seconds
    while b.t < end and b.commander.armed:
        b.tick()
        s = b.v.state
        rows.append((b.t, s.altitude, s.velocity[2], math.hypot(*s.position[:2])))
    return rows


def _rate_between(rows, top: float, bottom: float) -> float:
    vz = sorted(v for _, alt, v, _ in rows if bottom < alt < top)
    return vz[len(vz) // 2]


@pytest.mark.parametrize("mode", ["RTL", "LAND"])
def test_rtl_loiters_rtl_loit_time_then_both_descend_fast_to_land_alt_low_then_land_speed(mode):
    """QA: RTL from 15 m came down at a constant 0.70 m/s, with no pause over home.
    ArduCopter: RTL holds over home RTL_LOIT_TIME (5 s), then RTL and LAND descend at
    LAND_SPEED_HIGH (0: WPNAV_SPEED_DN, 150 cm/s) down to LAND_ALT_LOW (10 m), then at
    LAND_SPEED (50 cm/s)."""
    b = _ap_bench()
    try:
        _ap_hover(b, 15.0)
        if mode == "RTL":
            assert _ap_north(b, 4.0).result == mavlink.MAV_RESULT_ACCEPTED
            b.run_until(lambda: abs(b.v.state.position[0] - 4.0) < 0.02, 20, "4 m north")
        assert _ap_mode(b, mode)[0] == mavlink.MAV_RESULT_ACCEPTED
        rows = _descent(b, 90.0)
        assert not b.commander.armed                      # landed and disarmed
        assert _rate_between(rows, 14.0, 11.0) == pytest.approx(1.5, abs=0.06)
        assert _rate_between(rows, 8.0, 1.0) == pytest.approx(0.5, abs=0.03)
        down = next(t for t, alt, _, _ in rows if alt < 14.9)
        if mode == "RTL":
            home = next(t for t, _, _, d in rows if d < 0.5)
            assert down - home == pytest.approx(5.0, abs=0.3)         # RTL_LOIT_TIME
        else:
            assert down - rows[0][0] < 0.5                            # LAND: at once
    finally:
        b.close()


def test_rtl_alt_final_descends_to_it_over_home_and_holds_there():
    """QA: RTL_ALT_FINAL was stored only (an RTL always landed). ArduCopter's FINAL_DESCENT:
    after the return and RTL_LOIT_TIME, RTL_ALT_FINAL 300 cm comes down to 3 m over home and
    holds there in RTL, armed; 0 lands (the test above). Its range is ArduCopter's 0..1000."""
    b = _ap_bench(RTL_ALT_FINAL=300, RTL_LOIT_TIME=1000)
    try:
        assert b.v.table.param("RTL_ALT_FINAL").max == 1000
        _ap_hover(b, 15.0)
        assert _ap_north(b, 4.0).result == mavlink.MAV_RESULT_ACCEPTED
        b.run_until(lambda: abs(b.v.state.position[0] - 4.0) < 0.02, 20, "4 m north")
        assert _ap_mode(b, "RTL")[0] == mavlink.MAV_RESULT_ACCEPTED
        rows = _descent(b, 40.0)
        assert b.commander.armed and not b.commander.landed
        assert b.commander.custom_mode == ARDUCOPTER_MODES["RTL"]
        last = [(alt, d) for t, alt, _, d in rows if t > rows[-1][0] - 10.0]
        assert min(a for a, _ in last) == pytest.approx(3.0, abs=0.05)
        assert max(a for a, _ in last) == pytest.approx(3.0, abs=0.05)
        assert max(d for _, d in last) < 0.1                        # over home
        assert _rate_between(rows, 14.0, 11.0) == pytest.approx(1.5, abs=0.06)
        assert "Landing detected" not in [t for _, t in b.texts]
    finally:
        b.close()


def test_smart_rtl_path_is_recorded_at_srtl_accuracy_simplified_and_capped():
    """AP_SmartRTL: a point once SRTL_ACCURACY (2 m) from the last, at 3 Hz; a straight run
    simplifies to its ends, a corner is kept; the way back is reversed with home raised 2 m;
    a buffer still full after simplifying deactivates SmartRTL ("SmartRTL deactivated:
    buffer full"); SRTL_POINTS 0: none."""
    from vehicle.nav.smart_rtl import SmartPath, simplify
    said = []
    params = {"SRTL_POINTS": 300, "SRTL_ACCURACY": 2.0}
    path = SmartPath(params, lambda sev, text: said.append(text))
    path.start(0.0, (0.0, 0.0, 0.0))
    t = 0.0
    for k in range(1, 61):                       # 1 m/s north for 30 s, then east, at 5 m up
        t += 0.5
        path.record(t, (min(k, 30) * 0.5 * 2, max(k - 30, 0) * 1.0, -5.0))
    gaps = [math.dist(a, b) for a, b in zip(path.points[1:], path.points[2:])]
    assert min(gaps) >= 2.0 and len(path.points) > 20
    back = path.way_back()
    assert back[0] == path.points[-1] and back[-1] == (0.0, 0.0, -2.0)
    assert min(math.dist(p, (30.0, 0.0, -5.0)) for p in back) <= 1.0        # the corner kept
    assert len(back) <= 4                        # last point, the corner, the climb, home
    assert simplify([(0, 0, 0), (1, 0.4, 0), (2, 0, 0)], 0.5) == [(0, 0, 0), (2, 0, 0)]
    assert simplify([(0, 0, 0), (1, 0.6, 0), (2, 0, 0)], 0.5) == [(0, 0, 0), (1, 0.6, 0),
                                                                   (2, 0, 0)]
    params["SRTL_POINTS"] = 5
    path.start(0.0, (0.0, 0.0, 0.0))
    for k in range(1, 20):                       # a zigzag: nothing to simplify away
        path.record(k, (3.0 * k, 3.0 * (k % 2), 0.0))
    assert said == ["SmartRTL deactivated: buffer full"] and path.way_back() is None
    params["SRTL_POINTS"] = 0
    path.start(0.0, (0.0, 0.0, 0.0))
    assert path.way_back() is None


def _ap_to(b, north: float, east: float):
    """DO_REPOSITION to `north`, `east` m of home at the altitude held."""
    from vehicle.frames import LocalTangentPlane
    lat, lon, _ = LocalTangentPlane(*b.v.opts.home).to_global(north, east, 0.0)
    return b.command(mavlink.MAV_CMD_DO_REPOSITION, -1, 1, 0, math.nan, lat, lon, math.nan,
                     use_int=True, frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT)


def test_smart_rtl_flies_back_along_the_path_flown_and_lands_at_home():
    """QA: SMART_RTL flew as RTL: a climb to RTL_ALT (15 m) and straight home. ArduCopter's
    SMART_RTL flies the recorded path back (through the corner at 20 m north, at the 5 m it
    was flown at, no climb), then lands at home, shown as SMART_RTL; with no path
    (SRTL_POINTS 0) it is refused as ModeSmartRTL::init fails."""
    b = _ap_bench(SRTL_POINTS=0)
    try:
        _ap_hover(b, 5.0)
        result, texts = _ap_mode(b, "SMART_RTL")
        assert (result, texts[-1]) == (mavlink.MAV_RESULT_DENIED,
                                       "Mode change to SMARTRTL failed: init failed")
        assert b.commander.custom_mode == ARDUCOPTER_MODES["GUIDED"]
    finally:
        b.close()
    b = _ap_bench()
    try:
        _ap_hover(b, 5.0)
        for north, east in ((20.0, 0.0), (20.0, 20.0)):
            assert _ap_to(b, north, east).result == mavlink.MAV_RESULT_ACCEPTED
            b.run_until(lambda: math.dist(b.v.state.position[:2], (north, east)) < 0.05, 30,
                        f"{north}, {east}")
        assert _ap_mode(b, "SMART_RTL")[0] == mavlink.MAV_RESULT_ACCEPTED
        assert b.commander.custom_mode == ARDUCOPTER_MODES["SMART_RTL"]
        track = []
        while b.commander.armed and b.t < 200.0:
            b.tick()
            track.append(tuple(float(v) for v in b.v.state.position))
        assert not b.commander.armed and b.commander.custom_mode == ARDUCOPTER_MODES["SMART_RTL"]
        assert min(math.dist(p[:2], (20.0, 0.0)) for p in track) < 2.5      # the corner
        assert min(math.dist(p[:2], (10.0, 10.0)) for p in track) > 5.0     # not straight
        assert max(-p[2] for p in track) < 5.3                               # no climb
        assert math.hypot(*track[-1][:2]) < 0.5
    finally:
        b.close()


def test_srtl_points_changed_in_flight_waits_for_the_next_arming():
    """Review: record() read SRTL_POINTS on every point, so SRTL_POINTS 0 set while flying
    (PARAM_SET) deactivated SmartRTL at the next point ("SmartRTL deactivated: buffer full")
    and SMART_RTL was refused for the rest of the flight. AP_SmartRTL sizes its buffer once,
    at arming, as the parameter says: the path flown 20 m north is still recorded and flown
    back."""
    b = _ap_bench()
    try:
        _ap_hover(b, 5.0)
        _ap_param(b, "SRTL_POINTS", 0)
        assert _ap_to(b, 20.0, 0.0).result == mavlink.MAV_RESULT_ACCEPTED
        b.run_until(lambda: math.dist(b.v.state.position[:2], (20.0, 0.0)) < 0.05, 30, "20 m")
        assert len(b.commander._smart.points) >= 9          # one each SRTL_ACCURACY 2 m
        result, texts = _ap_mode(b, "SMART_RTL")
        assert (result, b.commander.custom_mode) == (mavlink.MAV_RESULT_ACCEPTED,
                                                      ARDUCOPTER_MODES["SMART_RTL"])
        assert "SmartRTL deactivated: buffer full" not in [t for _, t in b.texts]
    finally:
        b.close()


def _apm_client(v) -> mavutil.mavfile:
    """A client parsing ArduPilot's dialect (ardupilotmega), as DroneKit and MAVProxy do:
    EKF_STATUS_REPORT and AHRS2 are not in common (which the test session's links use)."""
    m = mavutil.mavlink_connection(v.pymavlink_url, source_system=246, dialect="ardupilotmega")
    m.wait_heartbeat(timeout=10)
    m.target_system, m.target_component = v.sysid, 1
    return m


def _wait(m, until, wall: float = 20.0):
    """The first message for which until(msg) is true (any type), within `wall` s."""
    deadline = time.monotonic() + wall
    while time.monotonic() < deadline:
        msg = m.recv_match(blocking=True, timeout=0.5)
        if msg is not None and until(msg):
            return msg
    raise AssertionError("not received")


def test_dronekits_is_armable_comes_true_and_arducopters_messages_are_served(sitl):
    """QA: no EKF_STATUS_REPORT, so DroneKit's is_armable (mode not INITIALISING, GPS
    fix_type > 1, EKF_STATUS_REPORT's EKF_PRED_POS_HORIZ_ABS) never came true; REQUEST_MESSAGE
    of ArduCopter's usual messages was UNSUPPORTED. A client that only listens sees the
    EXTRA3 and EXT_STAT streams; without a fix the EKF flags say so."""
    v = sitl(personality="ardupilot")
    m = _apm_client(v)
    try:
        hb = _wait(m, lambda x: x.get_type() == "HEARTBEAT")
        assert hb.base_mode == 89 and hb.custom_mode == 5       # LOITER, disarmed
        fix = _wait(m, lambda x: x.get_type() == "GPS_RAW_INT")
        ekf = _wait(m, lambda x: x.get_type() == "EKF_STATUS_REPORT")
        assert fix.fix_type > 1 and ekf.flags & apm.EKF_PRED_POS_HORIZ_ABS   # is_armable
        assert ekf.flags == 831 and ekf.pos_horiz_variance == 0.0
        vib = _wait(m, lambda x: x.get_type() == "VIBRATION")
        assert (vib.vibration_z, vib.clipping_0) == (0.0, 0)
        nav = _wait(m, lambda x: x.get_type() == "NAV_CONTROLLER_OUTPUT")
        assert (nav.wp_dist, nav.alt_error) == (0, pytest.approx(0.0, abs=0.05))
        got = {}
        for msg_id in (62, 65, 29, 27, 178, 241, 193):
            m.mav.command_long_send(v.sysid, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, msg_id,
                                    0, 0, 0, 0, 0, 0)
            assert _ack(m, mavlink.MAV_CMD_REQUEST_MESSAGE) == mavlink.MAV_RESULT_ACCEPTED
            msg = _wait(m, lambda x: x.get_msgId() == msg_id)
            got[msg.get_type()] = msg
        assert got["RC_CHANNELS"].chancount == 0 and got["RC_CHANNELS"].rssi == 255
        assert got["SCALED_PRESSURE"].press_abs == pytest.approx(955.98, abs=0.5)   # 488 m
        assert got["RAW_IMU"].zacc == -1000                      # at rest: -1 g, FRD
        pos = _wait(m, lambda x: x.get_type() == "GLOBAL_POSITION_INT")
        assert (got["AHRS2"].lat, got["AHRS2"].lng) == (pos.lat, pos.lon)
        for msg_id, why in ((152, "MEMINFO: no flight computer memory simulated"),
                            (125, "POWER_STATUS: no board supply simulated")):
            texts = []
            m.mav.command_long_send(v.sysid, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, msg_id,
                                    0, 0, 0, 0, 0, 0)
            assert _ack(m, mavlink.MAV_CMD_REQUEST_MESSAGE,
                        texts=texts) == mavlink.MAV_RESULT_UNSUPPORTED
            assert why in texts
        m.param_set_send("SYS_FAILURE_EN", 1)
        assert _param(m, "SYS_FAILURE_EN").param_value == 1
        m.mav.command_long_send(v.sysid, 1, mavlink.MAV_CMD_INJECT_FAILURE, 0,
                                mavlink.FAILURE_UNIT_SENSOR_GPS, mavlink.FAILURE_TYPE_OFF,
                                0, 0, 0, 0, 0)
        assert _ack(m, mavlink.MAV_CMD_INJECT_FAILURE) == mavlink.MAV_RESULT_ACCEPTED
        ekf = _wait(m, lambda x: x.get_type() == "EKF_STATUS_REPORT"
                    and not x.flags & apm.EKF_PRED_POS_HORIZ_ABS)
        assert ekf.flags == (apm.EKF_ATTITUDE | apm.EKF_VELOCITY_VERT
                             | apm.EKF_POS_VERT_ABS | apm.EKF_CONST_POS_MODE)
    finally:
        m.close()


def test_request_data_stream_extra3_and_ext_stat_carry_ekf_and_nav_output(sitl):
    """QA: after REQUEST_DATA_STREAM EXTRA3, EXT_STAT, RAW_SENS, RC_CHAN at 1 Hz none of
    EKF_STATUS_REPORT, VIBRATION, NAV_CONTROLLER_OUTPUT, RC_CHANNELS, RAW_IMU,
    SCALED_PRESSURE arrived."""
    v = sitl(personality="ardupilot")
    m = _apm_client(v)
    try:
        for sid in (mavlink.MAV_DATA_STREAM_EXTRA3, mavlink.MAV_DATA_STREAM_EXTENDED_STATUS,
                    mavlink.MAV_DATA_STREAM_RAW_SENSORS, mavlink.MAV_DATA_STREAM_RC_CHANNELS):
            m.mav.request_data_stream_send(v.sysid, 1, sid, 2, 1)
        assert _interval(m, "EKF_STATUS_REPORT") == 500_000
        assert _interval(m, "VIBRATION") == 500_000
        assert _interval(m, "NAV_CONTROLLER_OUTPUT") == 500_000
        assert _interval(m, "RC_CHANNELS") == 500_000
        seen = set()
        deadline = time.monotonic() + 10
        want = {"EKF_STATUS_REPORT", "VIBRATION", "NAV_CONTROLLER_OUTPUT", "RC_CHANNELS",
                "RAW_IMU", "SCALED_PRESSURE"}
        while time.monotonic() < deadline and not want <= seen:
            msg = m.recv_match(blocking=True, timeout=0.5)
            if msg is not None:
                seen.add(msg.get_type())
        assert want <= seen, want - seen
    finally:
        m.close()


def test_parameter_list_sends_arducopters_banner_and_version(sitl):
    """QA: no banner, and AUTOPILOT_VERSION said 1.15.0 (PX4's) under ARDUPILOTMEGA. Each
    PARAM_REQUEST_LIST starts with ArduPilot's banner (GCS_Param.cpp send_banner): the
    firmware, ArduCopter 4.5.7 followed here, and the frame."""
    v = sitl(personality="ardupilot")
    m = _apm_client(v)
    try:
        for _ in range(2):                        # on every request
            m.mav.param_request_list_send(v.sysid, 1)
            texts = []
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline and "Frame: QUAD/X" not in texts:
                t = m.recv_match(type="STATUSTEXT", blocking=True, timeout=0.5)
                if t is not None:
                    texts.append(t.text)
            assert texts[-2:] == ["ArduCopter V4.5.7 (fosmc010)", "Frame: QUAD/X"], texts
        m.mav.command_long_send(v.sysid, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
        av = m.recv_match(type="AUTOPILOT_VERSION", blocking=True, timeout=5)
        assert av.flight_sw_version == (4 << 24) | (5 << 16) | (7 << 8) | 255
        assert bytes(av.flight_custom_version).rstrip(b"\0") == b"fosmc010"
    finally:
        m.close()


@pytest.mark.slow
def test_nav_controller_output_points_at_the_guided_target(sitl):
    """MAVProxy's console takes WP distance and bearing from NAV_CONTROLLER_OUTPUT: flying in
    GUIDED to a point 20 m east and 3 m higher, the bearing is 90 deg, the distance what is
    left of the 20 m, the altitude error the reference's height above the vehicle."""
    v = sitl(personality="ardupilot", params={"MIS_TAKEOFF_ALT": 5.0}, state="hovering")
    m = _apm_client(v)
    tgt = (v.sysid, 1)
    try:
        m.set_mode("GUIDED")
        assert _ack(m, mavlink.MAV_CMD_DO_SET_MODE) == mavlink.MAV_RESULT_ACCEPTED
        hb = _wait(m, lambda x: x.get_type() == "HEARTBEAT" and x.custom_mode == 4)
        assert hb.base_mode == 217                               # GUIDED, armed
        seen = []

        def until(d):
            nav, pos = d.get("NAV_CONTROLLER_OUTPUT"), d["LOCAL_POSITION_NED"]
            if nav is not None and 5.0 < pos.y < 15.0:
                seen.append((nav, pos))
            return pos.y > 15.0
        _fly(m, until, lambda: m.mav.set_position_target_local_ned_send(
            0, *tgt, mavlink.MAV_FRAME_LOCAL_NED, 3576, 0.0, 20.0, -8.0,
            0, 0, 0, 0, 0, 0, 0, 0))
        assert len(seen) > 3
        for nav, pos in seen:
            assert nav.target_bearing == 90
            assert nav.wp_dist == pytest.approx(20.0 - pos.y, abs=1.5)
            assert abs(nav.alt_error) < 3.5
    finally:
        m.close()


@pytest.mark.slow
def test_nav_controller_output_points_at_the_mission_item_in_auto(sitl):
    """In AUTO, NAV_CONTROLLER_OUTPUT's distance and bearing are to the mission item's point
    (ArduCopter's wp_distance, wp_bearing), not to the reference that leads the vehicle along
    the leg: square.plan's legs are 5 m north, then 5 m east, then a landing there. At 2 m/s:
    each message pairs with the latest LOCAL_POSITION_NED, up to a stream period older, and
    at WPNAV_SPEED's 5 m/s that is more than the 1 m checked."""
    from gcs_tools.fly import home_of
    from gcs_tools.mission import load_mission, upload
    v = sitl(personality="ardupilot", params={"WPNAV_SPEED": 200})
    upload(v.link, load_mission(SQUARE, home_of(v.link)))
    m = _apm_client(v)
    try:
        m.set_mode("GUIDED")
        assert _ack(m, mavlink.MAV_CMD_DO_SET_MODE) == mavlink.MAV_RESULT_ACCEPTED
        m.arducopter_arm()
        assert _ack(m, mavlink.MAV_CMD_COMPONENT_ARM_DISARM) == mavlink.MAV_RESULT_ACCEPTED
        m.set_mode("AUTO")
        assert _ack(m, mavlink.MAV_CMD_DO_SET_MODE) == mavlink.MAV_RESULT_ACCEPTED
        corners = [(5.0, 0.0), (5.0, 5.0)]       # items 2 and 3 (and the landing), LOCAL_NED
        samples = []

        def until(d):
            nav, pos, hb = d.get("NAV_CONTROLLER_OUTPUT"), d["LOCAL_POSITION_NED"], \
                d.get("HEARTBEAT")
            if nav is not None and hb is not None and hb.custom_mode == 3 and -pos.z > 4.5:
                samples.append((nav, pos))
            return len(samples) > 0 and pos.y > 4.0
        _fly(m, until)
        far = [(nav, pos) for nav, pos in samples if nav.wp_dist >= 3]
        assert far, [n.wp_dist for n, _ in samples]
        def points_at(nav, pos, corner) -> bool:
            n, e = corner
            bearing = math.degrees(math.atan2(e - pos.y, n - pos.x)) % 360
            return (abs(math.hypot(n - pos.x, e - pos.y) - nav.wp_dist) < 1.0
                    and abs((nav.target_bearing - bearing + 180) % 360 - 180) < 10)
        for nav, pos in far:
            assert any(points_at(nav, pos, c) for c in corners), \
                (nav.wp_dist, nav.target_bearing, pos.x, pos.y)
        assert len(far) >= 3
    finally:
        m.close()

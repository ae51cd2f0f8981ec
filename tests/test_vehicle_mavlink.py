"""The vehicle process seen by a pymavlink ground station over loopback UDP.

Identity, streams, message intervals, commands and their ACKs, the parameter protocol and the
data-link failsafe (wall-clock grace), each against the MAVLink/PX4 behaviour docs/notes.md §4
lists. The state machine's flights (modes, arming, takeoff, land, RTL, the other failsafes) run
in process on the bench: test_commander.py.
"""
import math
import struct
from collections import Counter

import pytest

from conftest import LAND, LOITER, OFFBOARD, Client, mavlink
from vehicle.limits import FORCE_ARM_MAGIC

NAN = float("nan")

DEFAULT_RATES = {   # Hz of simulated time (PX4 onboard link)
    "HEARTBEAT": 1, "SYS_STATUS": 5, "ATTITUDE": 100, "ATTITUDE_QUATERNION": 50,
    "LOCAL_POSITION_NED": 30, "GLOBAL_POSITION_INT": 50, "GPS_RAW_INT": 5, "HOME_POSITION": 0.5,
    "EXTENDED_SYS_STATE": 5, "POSITION_TARGET_LOCAL_NED": 10, "SERVO_OUTPUT_RAW": 10,
    "ACTUATOR_OUTPUT_STATUS": 10, "VFR_HUD": 10, "SYSTEM_TIME": 1, "BATTERY_STATUS": 0.5,
    "TIMESYNC": 10,
}


def count_over(client, sim_seconds):
    """Messages of each type received over a window of `sim_seconds` of simulated time."""
    client.wait_type("LOCAL_POSITION_NED")
    start = client.t
    counts = Counter()
    while True:
        m = client.recv(1.0)
        if m is None or m.get_srcSystem() != client.sysid:
            continue
        if client.t >= start + sim_seconds:
            return counts, client.t - start
        counts[m.get_type()] += 1


def test_heartbeat_identifies_a_px4_quadrotor(client):
    hb = client.wait_type("HEARTBEAT")
    assert hb.get_srcSystem() == client.v.sysid == 1 + client.v.instance
    assert hb.get_srcComponent() == 1
    assert hb.type == mavlink.MAV_TYPE_QUADROTOR
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == LOITER
    assert hb.system_status == mavlink.MAV_STATE_STANDBY
    assert client.mav.mavlink20()


def test_every_stream_at_its_px4_rate_in_simulated_time(client):
    counts, window = count_over(client, 30.0)
    print("measured Hz (sim):", ", ".join(f"{n} {counts[n] / window:.2f}" for n in DEFAULT_RATES))
    for name, hz in DEFAULT_RATES.items():
        assert counts[name] / window == pytest.approx(hz, rel=0.2), name


def test_message_interval_can_be_set_read_disabled_and_restored(client):
    att = mavlink.MAVLINK_MSG_ID_ATTITUDE
    ack = client.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, att, 50_000)   # 20 Hz
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    client.command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, att)
    mi = client.wait_type("MESSAGE_INTERVAL", lambda m: m.message_id == att)
    assert mi.interval_us == 50_000
    counts, window = count_over(client, 5.0)
    assert counts["ATTITUDE"] / window == pytest.approx(20, rel=0.2)

    client.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, att, -1)
    client.sim_sleep(0.2)
    counts, window = count_over(client, 3.0)
    assert counts["ATTITUDE"] == 0
    client.command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, att)
    assert client.wait_type("MESSAGE_INTERVAL", lambda m: m.message_id == att).interval_us == -1

    client.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, att, 0)    # PX4: 0 = default
    counts, window = count_over(client, 3.0)
    assert counts["ATTITUDE"] / window == pytest.approx(100, rel=0.2)


def test_set_message_interval_of_an_unknown_message_is_unsupported(client):
    ack = client.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 100_000)
    assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED


@pytest.mark.parametrize("request_cmd", [
    (mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION),
    (mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)])
def test_autopilot_version_claims_exactly_what_is_implemented(client, request_cmd):
    ack = client.command(*request_cmd)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    av = client.wait_type("AUTOPILOT_VERSION")
    expected = (mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT    # AUTO.MISSION flies uploads
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE)  # the geofence reads them
    assert av.capabilities == expected
    assert av.uid != 0


def test_request_message_sends_home_position_once(client):
    ack = client.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    home = client.wait_type("HOME_POSITION")
    assert (home.latitude, home.longitude, home.altitude) == (473977420, 85455940, 488000)


def test_every_command_gets_exactly_one_ack_from_the_vehicle(client):
    cmds = [
        (mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION),
        (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 1e6),
        (mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 3),
        (mavlink.MAV_CMD_NAV_TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, NAN),   # disarmed: refused
        (mavlink.MAV_CMD_NAV_LAND,), (mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH,),
        (mavlink.MAV_CMD_DO_REPOSITION, -1, 1, 0, NAN, NAN, NAN, NAN),
        (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0), (31010,), (mavlink.MAV_CMD_DO_SET_HOME, 1),
        (mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE),
    ]
    for cmd in cmds:
        p = list(cmd[1:]) + [0.0] * (7 - len(cmd) + 1)
        client.mav.mav.command_long_send(client.sysid, 1, cmd[0], 0, *p)
    # COMMAND_INT too, with a lat/lon in degE7
    client.mav.mav.command_int_send(client.sysid, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                    mavlink.MAV_CMD_DO_REPOSITION, 0, 0, -1, 1, 0, NAN,
                                    473977420, 85455940, 5.0)
    client.acks.clear()
    client.sim_sleep(3.0)
    got = Counter(a.command for a in client.acks)
    for cmd in cmds:
        assert got[cmd[0]] == (2 if cmd[0] == mavlink.MAV_CMD_DO_REPOSITION else 1), cmd[0]
    assert len(client.acks) == len(cmds) + 1
    by_cmd = {a.command: a.result for a in client.acks}
    assert by_cmd[31010] == mavlink.MAV_RESULT_UNSUPPORTED
    assert by_cmd[mavlink.MAV_CMD_NAV_TAKEOFF] == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert by_cmd[mavlink.MAV_CMD_NAV_LAND] == mavlink.MAV_RESULT_DENIED
    for a in client.acks:
        assert (a.get_srcSystem(), a.get_srcComponent()) == (client.sysid, 1)
        assert (a.target_system, a.target_component) == (245, 190)
    assert any("Takeoff denied" in t for t in client.texts)


def test_commands_for_another_system_are_not_answered(client):
    client.acks.clear()
    client.mav.mav.command_long_send(client.sysid + 1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                                     0, 1, FORCE_ARM_MAGIC, 0, 0, 0, 0, 0)
    client.mav.mav.command_long_send(client.sysid, 7, mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                                     0, 1, FORCE_ARM_MAGIC, 0, 0, 0, 0, 0)
    client.sim_sleep(2.0)
    assert client.acks == []
    assert not client.wait_type("HEARTBEAT").base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def _param_list(client):
    client.mav.mav.param_request_list_send(client.sysid, 1)
    params = {}
    count = None
    while count is None or len(params) < count:
        m = client.wait_type("PARAM_VALUE", wall=10.0)
        count = m.param_count
        params[m.param_index] = m
    return count, params


def test_param_list_is_complete_with_consistent_count_and_index(client):
    count, params = _param_list(client)
    assert sorted(params) == list(range(count))
    names = {m.param_id for m in params.values()}
    assert len(names) == count
    for name in ["MIS_TAKEOFF_ALT", "COM_OF_LOSS_T", "MPC_XY_VEL_MAX", "MPC_Z_VEL_MAX",
                 "MPC_TILTMAX_AIR", "FOS_ALPHA", "FOS_CTRL", "UNC_MASS", "DIST_Z_AMP"]:
        assert name in names
    for g in ("K1", "K2", "K3", "K4", "BETA", "GAMMA", "DELTA1", "DELTA2", "EPS"):
        for ch in ("X", "Y", "Z", "PHI", "THE", "PSI"):
            assert f"FOS_{g}_{ch}" in names
    alpha = next(m for m in params.values() if m.param_id == "FOS_ALPHA")
    assert alpha.param_value == pytest.approx(0.6)


def _set(client, name, value, ptype=mavlink.MAV_PARAM_TYPE_REAL32):
    client.mav.mav.param_set_send(client.sysid, 1, name.encode(), value, ptype)
    return client.wait_type("PARAM_VALUE", lambda m: m.param_id == name)


def _read(client, name):
    client.mav.mav.param_request_read_send(client.sysid, 1, name.encode(), -1)
    return client.wait_type("PARAM_VALUE", lambda m: m.param_id == name)


def test_param_set_float_takes_effect_and_reads_back(client):
    assert _set(client, "FOS_K3_Z", 7.5).param_value == 7.5
    assert _read(client, "FOS_K3_Z").param_value == 7.5


def test_integer_params_use_px4_bytewise_encoding(client):
    m = _read(client, "FOS_CTRL")
    assert m.param_type == mavlink.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", m.param_value))[0] == 0
    one = struct.unpack("<f", struct.pack("<i", 1))[0]
    m = _set(client, "FOS_CTRL", one, mavlink.MAV_PARAM_TYPE_INT32)
    assert struct.unpack("<i", struct.pack("<f", m.param_value))[0] == 1


@pytest.mark.parametrize("name, sent, ptype, kind", [
    ("NAV_DLL_ACT", 5.0, mavlink.MAV_PARAM_TYPE_REAL32, "INT32"),   # 5: terminate
    ("NAV_DLL_ACT", 5.0, mavlink.MAV_PARAM_TYPE_UINT8, "INT32"),
    ("MIS_TAKEOFF_ALT", struct.unpack("<f", struct.pack("<i", 30))[0],
     mavlink.MAV_PARAM_TYPE_INT32, "REAL32")])
def test_a_param_set_of_the_wrong_type_changes_nothing_as_px4(client, name, sent, ptype, kind):
    """PX4 sets an INT32 parameter only from an INT32 PARAM_SET and a float one only from a
    REAL32 one (mavlink_parameters.cpp: "param types mismatch"); MAVSDK's set_param_float of
    NAV_DLL_ACT was applied here while MAVSDK reported WRONG_TYPE. The unchanged value comes
    back at once, with its own type, and a text says why."""
    before = _read(client, name)
    client.texts.clear()
    after = _set(client, name, sent, ptype)
    assert (after.param_value, after.param_type) == (before.param_value, before.param_type)
    assert _read(client, name).param_value == before.param_value
    assert f"Param refused: {name} is {kind}" in client.texts, client.texts


@pytest.mark.parametrize("name,value", [("MIS_TAKEOFF_ALT", -3.0), ("FOS_BETA_Z", 1.5),
                                        ("COM_OF_LOSS_T", NAN), ("FOS_ALPHA", 0.9)])
def test_out_of_range_param_set_is_refused_with_the_unchanged_value(client, name, value):
    before = _read(client, name).param_value
    client.texts.clear()
    after = _set(client, name, value).param_value
    assert after == before
    client.sim_sleep(0.1)
    assert any(t.startswith("Param refused") for t in client.texts)


def test_param_read_by_index_matches_by_name(client):
    m = _read(client, "COM_OF_LOSS_T")
    client.mav.mav.param_request_read_send(client.sysid, 1, b"", m.param_index)
    again = client.wait_type("PARAM_VALUE", lambda x: x.param_index == m.param_index)
    assert again.param_id == "COM_OF_LOSS_T" and again.param_value == 1.0


def test_non_finite_setpoint_is_refused_and_last_valid_reference_kept(client):
    client.takeoff()
    for _ in range(10):
        client.setpoint(2.0, 0.0, -2.5)
        client.pump(0.02)
    assert client.set_mode(6).result == mavlink.MAV_RESULT_ACCEPTED
    client.texts.clear()
    for _ in range(100):
        client.setpoint(NAN, 0.0, -2.5)               # x used but NaN
        client.setpoint(2.0, 0.0, 5.0)                # 5 m below the ground
        # nothing used (an acceleration-only setpoint is flown since, as PX4 flies it)
        client.setpoint(2.0, 0.0, -2.5, mask=1 | 2 | 4 | 8 | 16 | 32 | 64 | 128 | 256 | 1024 | 2048)
        client.pump(0.02)
        client.setpoint(2.0, 0.0, -2.5)               # keep the stream alive
    assert any("refused" in t for t in client.texts)
    pt = client.wait_type("POSITION_TARGET_LOCAL_NED")
    assert (pt.x, pt.y, pt.z) == pytest.approx((2.0, 0.0, -2.5))
    assert client.mode() == OFFBOARD


def test_timesync_is_answered_in_simulated_nanoseconds(client):
    client.wait_type("ATTITUDE")
    client.mav.mav.timesync_send(0, 123456789)
    reply = client.wait_type("TIMESYNC", lambda m: m.ts1 == 123456789)
    assert reply.tc1 / 1e9 == pytest.approx(client.t, abs=0.1)


def test_ping_request_is_echoed_to_its_sender(client):
    client.mav.mav.ping_send(42_000_000, 7, 0, 0)
    pong = client.wait_type("PING", lambda m: m.seq == 7)
    assert (pong.time_usec, pong.target_system, pong.target_component) == (42_000_000, 245, 190)


def test_data_link_loss_is_timed_in_simulated_seconds_and_acts(client):
    client.takeoff()                               # within the default 10 s of our heartbeat
    client.heartbeat()
    # 20 simulated s are 2 wall s at 10x: past the 1.5 wall-second guard, so the simulated
    # timeout decides.
    _set(client, "COM_DL_LOSS_T", 20.0)
    _set(client, "COM_FAIL_ACT_T", 0.0)                # no hold first: the timing is the loss's
    _set_int(client, "NAV_DLL_ACT", 3)                 # land
    client.drain()                                 # t_beat is the vehicle's time, not a backlog's
    client.heartbeat()
    t_beat = client.t
    client.wait_type("HEARTBEAT", lambda m: m.custom_mode == LAND, wall=20)
    assert client.t - t_beat == pytest.approx(20.0, abs=1.1)     # heartbeats are 1 Hz
    assert "Data link lost" in client.texts
    client.heartbeat()
    client.wait_type("STATUSTEXT", lambda m: m.text == "Data link regained")


@pytest.mark.parametrize("act, text, state", [
    (5, "Failsafe: data link lost, terminating", mavlink.MAV_STATE_FLIGHT_TERMINATION),
    (6, "Failsafe: data link lost, disarming", mavlink.MAV_STATE_STANDBY)])
def test_data_link_loss_terminates_or_disarms_with_px4s_nav_dll_act_5_and_6(client, act, text,
                                                                              state):
    # QA: "NAV_DLL_ACT: 5 outside [0, 3]": a CI script setting PX4's 6 kept no failsafe
    client.takeoff()
    client.heartbeat()
    _set(client, "COM_DL_LOSS_T", 5.0)
    _set_int(client, "NAV_DLL_ACT", act)
    client.drain()
    client.heartbeat()
    hb = client.wait_type("HEARTBEAT", lambda m: not m.base_mode
                          & mavlink.MAV_MODE_FLAG_SAFETY_ARMED, wall=20)
    assert hb.system_status == state
    assert "Data link lost" in client.texts and text in client.texts, client.texts


def test_a_data_link_return_never_replaces_a_landing_in_progress(client):
    """QA 45 H1: landing (NAV_LAND) from 2.5 m, the ground station went silent with
    NAV_DLL_ACT 2: the return took over and the vehicle climbed to RTL_RETURN_ALT. PX4 ranks
    Land above RTL ("If already landing, do not go into RTL") and ignores the data link while
    landing: said, and the landing goes on down."""
    client.takeoff()
    client.heartbeat()
    _set(client, "COM_DL_LOSS_T", 5.0)
    _set(client, "MPC_LAND_SPEED", 0.1)                # 25 s down: the loss comes on the way
    _set_int(client, "NAV_DLL_ACT", 2)                 # return
    client.heartbeat()
    assert client.command(mavlink.MAV_CMD_NAV_LAND).result == mavlink.MAV_RESULT_ACCEPTED
    client.wait_type("STATUSTEXT", lambda m: m.text == "Data link lost", wall=20)
    z_lost = client.position()[2]
    assert z_lost < -0.3, z_lost                       # still in the air, landing
    client.sim_sleep(3.0)
    modes = {m.custom_mode for t, m in client.heartbeats if t >= client.t - 3.0}
    assert modes == {LAND}, modes
    assert client.position()[2] > z_lost + 0.2         # lower (NED z up towards 0)
    assert not any("AUTO_RTL" in t for t in client.texts), client.texts


def _set_int(client, name, value):
    """PARAM_SET of an INT32 parameter, bytewise as PX4 takes it; the value read back."""
    raw = struct.unpack("<f", struct.pack("<i", value))[0]
    m = _set(client, name, raw, mavlink.MAV_PARAM_TYPE_INT32)
    return struct.unpack("<i", struct.pack("<f", m.param_value))[0]


def test_nav_dll_act_4_removed_from_px4_is_refused_with_the_values_it_has(client):
    assert _set_int(client, "NAV_DLL_ACT", 4) == 0
    client.pump(0.5)
    said = "".join(client.texts)
    assert "Param refused: NAV_DLL_ACT 4 (data link auto recovery) was removed from PX4: use " \
        "0 none, 1 hold, 2 return, 3 land, 5 terminate or 6 disarm" in said, client.texts


@pytest.mark.serial     # wall time: dev.py test runs it alone
def test_a_ground_station_beating_at_1_hz_of_wall_time_is_never_lost_at_10x(client):
    client.takeoff()
    _set(client, "COM_DL_LOSS_T", 2.0)             # 2 simulated s: 0.2 wall s at 10x
    _set_int(client, "NAV_DLL_ACT", 3)
    t0 = client.t
    for _ in range(4):                             # 4 wall s, 40 simulated s, like QGC does
        client.heartbeat()
        client.pump(1.0)
    assert client.t - t0 > 30.0
    assert "Data link lost" not in client.texts
    assert client.last["HEARTBEAT"].custom_mode != LAND


def _max_speed_flying_to(client, north, sim_seconds):
    client.mav.mav.command_int_send(client.sysid, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                    mavlink.MAV_CMD_DO_REPOSITION, 0, 0, -1, 1, 0, NAN,
                                    473977420 + round(north / 0.0111195), 85455940, 2.5)
    end = client.t + sim_seconds
    top = 0.0
    while client.t < end:
        m = client.wait_type("LOCAL_POSITION_NED")
        top = max(top, math.hypot(m.vx, m.vy))
    return top, m.x


def test_speed_limit_parameter_takes_effect_in_flight(client):
    client.takeoff()
    _set(client, "MPC_XY_VEL_MAX", 0.5)
    top, x = _max_speed_flying_to(client, 4.0, 14.0)
    assert 0.4 < top < 0.55 and x == pytest.approx(4.0, abs=0.1)
    _set(client, "MPC_XY_VEL_MAX", 2.0)
    top, x = _max_speed_flying_to(client, 0.0, 8.0)
    assert 1.6 < top < 2.2 and x == pytest.approx(0.0, abs=0.1)


@pytest.mark.serial     # wall time: dev.py test runs it alone
def test_heartbeat_stays_at_1_hz_of_wall_time_below_real_time(start_vehicle):
    import time
    v = start_vehicle(speedup="0.25")
    c = Client(v)
    c.wait_type("HEARTBEAT")
    start = time.monotonic()
    c.pump(3.2)
    beats = [hb for _, hb in c.heartbeats]
    assert len(beats) >= 3, f"{len(beats)} heartbeats in {time.monotonic() - start:.1f} wall s"


@pytest.mark.parametrize("args", [("--alpha", "1.0"), ("--alpha", "0.8"),
                                  ("--controller", "twisting")])
def test_other_orders_and_the_twisting_baseline_take_off_and_hover(start_vehicle, args):
    v = start_vehicle(*args)
    c = Client(v)
    c.heartbeat()
    c.takeoff()
    c.sim_sleep(8.0)
    x, y, z = c.position()
    assert math.dist((x, y, z), (0.0, 0.0, -2.5)) < 0.1


@pytest.mark.parametrize("mission_type", [mavlink.MAV_MISSION_TYPE_MISSION,
                                          mavlink.MAV_MISSION_TYPE_FENCE,
                                          mavlink.MAV_MISSION_TYPE_RALLY])
def test_connect_time_mission_downloads_are_answered_empty(client, mission_type):
    # QGC downloads mission, fence and rally on connect; silence would make it retry and warn.
    client.mav.mav.mission_request_list_send(client.sysid, 1, mission_type)
    count = client.wait_type("MISSION_COUNT", lambda m: m.mission_type == mission_type)
    assert count.count == 0


def test_autopilot_version_reads_as_a_supported_px4_release_to_qgc(client):
    client.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    av = client.wait_type("AUTOPILOT_VERSION")
    v = av.flight_sw_version
    assert (v >> 24, (v >> 16) & 0xFF, (v >> 8) & 0xFF) >= (1, 4, 1)   # QGC's minimum
    assert bytes(av.flight_custom_version).startswith(b"fosmc")
    assert _read(client, "SYS_AUTOSTART").param_type == mavlink.MAV_PARAM_TYPE_INT32


def test_servo_outputs_are_the_mixers_pwm(client):
    idle = client.wait_type("SERVO_OUTPUT_RAW")
    assert [idle.servo1_raw, idle.servo2_raw, idle.servo3_raw, idle.servo4_raw] == [1000] * 4
    client.takeoff()
    client.sim_sleep(8.0)
    m = client.wait_type("SERVO_OUTPUT_RAW")
    pwm = [m.servo1_raw, m.servo2_raw, m.servo3_raw, m.servo4_raw]
    # REFERENCE §3: 1 kg on four 7 N motors hovers at 2.45 N per motor, 1560 us.
    assert all(abs(p - 1560) <= 10 for p in pwm), pwm
    a = client.wait_type("ACTUATOR_OUTPUT_STATUS")
    assert a.active == 4 and all(abs(v - 1560) <= 10 for v in a.actuator[:4])
    hud = client.wait_type("VFR_HUD")
    assert hud.throttle == pytest.approx(100 * 9.81 / 28.0, abs=2)

@pytest.mark.parametrize("base, custom, result, why", [
    (0, 4 << 16, mavlink.MAV_RESULT_DENIED, "custom modes"),            # no custom-mode flag
    (1, 12345, mavlink.MAV_RESULT_DENIED, "unknown"),                    # no such PX4 mode
    (1, 4 << 16 | 3 << 24, mavlink.MAV_RESULT_ACCEPTED, None),           # AUTO.LOITER
])
def test_the_set_mode_message_is_acknowledged_as_do_set_mode(client, base, custom, result, why):
    """PX4 turns SET_MODE into DO_SET_MODE and answers COMMAND_ACK 176; a refusal says why."""
    client.mav.mav.set_mode_send(client.sysid, base, custom)
    ack = client.wait_type("COMMAND_ACK", lambda m: m.command == mavlink.MAV_CMD_DO_SET_MODE)
    assert ack.result == result
    if why:                                    # the text comes just before its ACK
        assert any(why in t for t in client.texts[-2:]), client.texts


def test_mission_set_current_beyond_the_mission_says_so(client):
    client.mav.mav.mission_set_current_send(client.sysid, 1, 50)
    client.wait(lambda m: m.get_type() == "STATUSTEXT" and "no item 50" in m.text,
                what="the refusal")

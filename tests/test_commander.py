"""The commander, navigator and land detector in flight, in process (tests/bench.py): real UDP,
the real plant, simulated time stepped by hand, so every timing is exact.
"""
import math
import time

import pytest

from bench import Bench, mavlink
from vehicle.failsafe import Failsafe
from vehicle.frames import LocalTangentPlane
from vehicle.nav import NavState

HOME = (47.397742, 8.545594, 488.0)
LTP = LocalTangentPlane(*HOME)


@pytest.fixture
def bench():
    b = Bench()
    yield b
    b.close()


def test_do_set_home_with_coordinates_moves_home_and_rtl_lands_there(bench):
    bench.fly_to_hover()
    lat, lon, _ = LTP.to_global(6.0, -4.0, 0.0)
    # COMMAND_INT: degE7 (COMMAND_LONG's float32 latitude resolves only ~0.4 m)
    ack = bench.command(mavlink.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, lat, lon, HOME[2], use_int=True,
                        frame=mavlink.MAV_FRAME_GLOBAL)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert bench.commander.home.position == pytest.approx((6.0, -4.0, 0.0), abs=0.01)
    bench.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
    bench.exchange()
    hp = bench.last("HOME_POSITION")
    assert (hp.x, hp.y) == pytest.approx((6.0, -4.0), abs=0.01)
    assert bench.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH).result == \
        mavlink.MAV_RESULT_ACCEPTED
    bench.run_until(lambda: not bench.commander.armed, 120, "disarmed at the new home")
    n, e, d = bench.v.state.position
    assert math.hypot(n - 6.0, e + 4.0) < 0.1 and abs(d) < 0.05


@pytest.mark.parametrize("lat, lon, why", [(91.0, 8.5, "is not a lat, lon"),
                                           (47.5, 8.5, "more than 10 km")])
def test_do_set_home_refuses_a_point_off_the_earth_or_too_far(bench, lat, lon, why):
    ack = bench.command(mavlink.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, lat, lon, HOME[2])
    assert ack.result == mavlink.MAV_RESULT_DENIED
    assert why in bench.texts[-1][1]
    assert bench.commander.home.position == (0.0, 0.0, 0.0)


def test_armed_without_takeoff_disarms_after_com_disarm_prflt():
    b = Bench(COM_DISARM_PRFLT=4.0)
    try:
        b.run(1.0)
        t_arm = b.t
        assert b.arm().result == mavlink.MAV_RESULT_ACCEPTED
        t_off = b.run_until(lambda: not b.commander.armed, 10, "auto-disarm")
        assert t_off - t_arm == pytest.approx(4.0, abs=b.tick_steps * 1e-3 + 1e-9)
        assert b.texts[-1][1] == "Disarmed: no takeoff after arming"
    finally:
        b.close()


def test_com_disarm_prflt_zero_never_disarms():
    b = Bench(COM_DISARM_PRFLT=0.0)
    try:
        b.arm()
        b.run(15.0)
        assert b.commander.armed
    finally:
        b.close()


def test_land_with_zero_lat_lon_lands_where_the_vehicle_is(bench):
    """COMMAND_LONG senders (MAVProxy, pymavlink) fill unused params with 0: not Null Island."""
    bench.fly_to_hover()
    n, e, _ = bench.v.state.position
    assert bench.command(mavlink.MAV_CMD_NAV_LAND).result == mavlink.MAV_RESULT_ACCEPTED
    bench.run_until(lambda: not bench.commander.armed, 30, "landed")
    assert math.dist(bench.v.state.position[:2], (n, e)) < 0.05


def test_every_mode_change_goes_through_the_one_switch(bench, monkeypatch):
    seen = []
    switch = bench.commander._switch
    monkeypatch.setattr(bench.commander, "_switch",
                        lambda nav, at=None: (seen.append(nav), switch(nav, at)))
    bench.fly_to_hover()
    lat, lon, _ = LTP.to_global(2.0, 0.0, 0.0)
    bench.command(mavlink.MAV_CMD_DO_REPOSITION, -1, 1, 0, math.nan, lat, lon, HOME[2] + 2.5,
                  use_int=True, frame=mavlink.MAV_FRAME_GLOBAL)
    bench.run(1.0)
    bench.command(mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
    bench.run_until(lambda: not bench.commander.armed, 60, "landed")
    assert seen == [NavState.AUTO_TAKEOFF, NavState.AUTO_LOITER, NavState.AUTO_LOITER,
                    NavState.AUTO_LAND, NavState.AUTO_LOITER]


@pytest.mark.parametrize("lat, lon, why", [(95.0, 8.5, "is not a lat, lon"),
                                           (47.5, 8.5, "out of range")])
def test_land_at_a_bad_point_is_denied_and_changes_nothing(bench, lat, lon, why):
    bench.fly_to_hover()
    ack = bench.command(mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, lat, lon, 0)
    assert ack.result == mavlink.MAV_RESULT_DENIED
    assert why in bench.texts[-1][1]
    assert bench.commander.nav is NavState.AUTO_LOITER


def test_offboard_loss_holds_then_lands_timed_in_simulated_seconds():
    b = Bench(COM_OF_LOSS_T=1.0, COM_OBL_HOLD_T=3.0)
    try:
        t_last = _offboard_then_silence(b)            # 4 Hz of simulated time, then silence
        t_hold = b.run_until(lambda: b.commander.nav is NavState.AUTO_LOITER, 5, "hold")
        t_land = b.run_until(lambda: b.commander.nav is NavState.AUTO_LAND, 10, "land")
        tick = b.tick_steps * 1e-3
        # declared at the first tick past COM_OF_LOSS_T (1.01 s), in force after that tick
        assert t_hold - t_last == pytest.approx(1.0 + 2 * tick, abs=1e-9)
        assert t_land - t_hold == pytest.approx(3.0, abs=1e-9)       # COM_OBL_HOLD_T
        assert b.commander.system_status == mavlink.MAV_STATE_CRITICAL
    finally:
        b.close()


def _joined(texts):
    """(t, text) with a long STATUSTEXT's 50-character chunks joined again."""
    out, part = [], None
    for t, text in texts:
        part = (part[0], part[1] + text) if part else (t, text)
        if len(text) < 50:
            out.append(part)
            part = None
    return out


def _unflown_setpoint(b, kind: str, target: int) -> None:
    if kind == "SET_ATTITUDE_TARGET":       # MAVSDK set_attitude: no body rates, 5 deg roll
        b.mav.mav.set_attitude_target_send(0, target, 1, 7, [0.999, 0.0436, 0.0, 0.0],
                                           0.0, 0.0, 0.0, 0.6)
    else:                                   # MAVSDK set_actuator_control, group 0
        b.mav.mav.set_actuator_control_target_send(0, 0, target, 1, [0.0] * 8)


@pytest.mark.parametrize("kind", ["SET_ATTITUDE_TARGET", "SET_ACTUATOR_CONTROL_TARGET"])
def test_unflown_offboard_setpoints_are_refused_once_a_second_and_are_no_setpoints(kind):
    """QA: attitude and actuator setpoints were dropped without a word; the loss failsafe
    acted on a stream of them. Now one text a simulated second, and still no setpoint."""
    b = Bench(COM_OF_LOSS_T=1.0)
    try:
        _offboard_then_silence(b)
        why = (f"Offboard setpoint refused: {kind} unsupported (position, velocity, "
               "acceleration and yaw setpoints only)")
        for _ in range(5):                  # for another vehicle: ignored
            _unflown_setpoint(b, kind, b.sysid + 1)
            b.exchange()
            b.run(0.1)
        assert why not in [t for _, t in _joined(b.texts)]
        t0 = b.t
        for _ in range(25):                 # 10 Hz for 2.5 simulated s, to target 0 as PX4 takes
            _unflown_setpoint(b, kind, 0)
            b.exchange()
            b.run(0.1)
        said = [t for t, text in _joined(b.texts) if text == why]
        assert len(said) == 3 and said[0] <= t0 + 0.1 and said[1] - said[0] >= 1.0
        assert "Failsafe: no offboard setpoint for 1 s, holding" in [t for _, t in b.texts]
        assert b.commander.nav is NavState.AUTO_LOITER
    finally:
        b.close()


def _offboard_then_silence(b) -> float:
    """Hover, follow a 4 Hz setpoint stream in OFFBOARD for 2 s, stop it: the last setpoint's
    simulated time."""
    b.fly_to_hover()
    for k in range(8):
        b.mav.mav.set_position_target_local_ned_send(
            0, b.sysid, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b0000101111111000,
            0.0, 0.0, -2.5, 0, 0, 0, 0, 0, 0, 0.0, 0)
        b.exchange()
        if k == 0:
            assert b.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0).result == \
                mavlink.MAV_RESULT_ACCEPTED
        b.run(0.25)
    return b.commander.offboard.last_valid_time


@pytest.mark.parametrize("act, nav, failsafe", [
    (3, NavState.AUTO_RTL, Failsafe.OFFBOARD_RETURN), (4, NavState.AUTO_LAND, Failsafe.OFFBOARD_LAND)])
def test_com_obl_rc_act_returns_or_lands_after_the_hold(act, nav, failsafe):
    b = Bench(COM_OF_LOSS_T=1.0, COM_OBL_HOLD_T=3.0, COM_OBL_RC_ACT=act)
    try:
        t_last = _offboard_then_silence(b)
        t_hold = b.run_until(lambda: b.commander.nav is NavState.AUTO_LOITER, 5, "hold")
        t_act = b.run_until(lambda: b.commander.nav is nav, 10, nav.name)
        assert t_hold - t_last == pytest.approx(1.0 + 2 * b.tick_steps * 1e-3, abs=1e-9)
        assert t_act - t_hold == pytest.approx(3.0, abs=1e-9)       # COM_OBL_HOLD_T
        assert b.commander.failsafe is failsafe and b.commander.armed
    finally:
        b.close()


def test_com_obl_rc_act_5_holds_on():
    b = Bench(COM_OF_LOSS_T=1.0, COM_OBL_HOLD_T=3.0, COM_OBL_RC_ACT=5)
    try:
        _offboard_then_silence(b)
        t_hold = b.run_until(lambda: b.commander.nav is NavState.AUTO_LOITER, 5, "hold")
        held = b.commander.reference.position
        b.run(20.0)                                   # well past COM_OBL_HOLD_T
        assert b.t - t_hold >= 20.0
        assert b.commander.nav is NavState.AUTO_LOITER and b.commander.armed
        assert b.commander.failsafe is Failsafe.OFFBOARD_HOLD
        assert b.commander.reference.position == held
    finally:
        b.close()


@pytest.mark.parametrize("act, text, latched", [(6, "Disarmed: flight terminated", True),
                                                (7, "Disarmed: offboard lost", False)])
def test_com_obl_rc_act_6_terminates_and_7_disarms_at_once(act, text, latched):
    b = Bench(COM_OF_LOSS_T=1.0, COM_OBL_HOLD_T=3.0, COM_OBL_RC_ACT=act)
    try:
        t_last = _offboard_then_silence(b)
        t_off = b.run_until(lambda: not b.commander.armed, 5, "motors off")
        assert t_off - t_last == pytest.approx(1.0 + 2 * b.tick_steps * 1e-3, abs=1e-9)
        assert text in [t for _, t in b.texts]
        assert b.commander.terminated is latched
        assert ("Flight termination" in [t for _, t in b.texts]) is latched
        assert b.commander.nav is not NavState.AUTO_LAND     # no landing first: off at once
    finally:
        b.close()


LOW, EMERGENCY = mavlink.MAV_BATTERY_CHARGE_STATE_LOW, mavlink.MAV_BATTERY_CHARGE_STATE_EMERGENCY


def _charge_states(b):
    return [m.charge_state for m in b.received if m.get_type() == "BATTERY_STATUS"]


def test_battery_levels_warn_return_at_critical_and_land_at_emergency():
    """COM_LOW_BAT_ACT 3 with a 40 s pack drained to 0 %: low at 85 % of the drain (34 s after
    arming), critical at 93 % (37.2 s: return), emergency at 95 % (38 s: land)."""
    b = Bench(SIM_BAT_DRAIN=40.0, SIM_BAT_MIN_PCT=0.0, COM_LOW_BAT_ACT=3, RTL_RETURN_ALT=3.0,
              COM_FAIL_ACT_T=0.0)                           # no hold first: at once
    try:
        t_arm = b.t
        b.fly_to_hover()
        lat, lon, _ = LTP.to_global(8.0, 0.0, 0.0)   # away from home, so the return shows
        b.command(mavlink.MAV_CMD_DO_REPOSITION, -1, 1, 0, math.nan, lat, lon, HOME[2] + 2.5,
                  use_int=True, frame=mavlink.MAV_FRAME_GLOBAL)
        b.received.clear()
        t_rtl = b.run_until(lambda: b.commander.nav is NavState.AUTO_RTL, 40, "return")
        t_land = b.run_until(lambda: b.commander.nav is NavState.AUTO_LAND, 5, "land")
        texts = {text: t for t, text in b.texts}
        period = 0.1 + b.tick_steps * 1e-3 + 1e-9     # the battery updates at 10 Hz
        assert texts["Low battery level! Return advised"] - t_arm == pytest.approx(34.0, abs=period)
        assert t_rtl - t_arm == pytest.approx(37.2, abs=period + 0.01)
        assert texts["Critical battery level!, executing RTL"] == pytest.approx(t_rtl, abs=0.011)
        assert t_land - t_arm == pytest.approx(38.0, abs=period + 0.01)
        assert "Dangerous battery level!, landing" in texts
        assert LOW in _charge_states(b)       # streamed at 0.5 Hz: the 3.2 s at LOW show
        b.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_BATTERY_STATUS)
        b.exchange()
        assert b.last("BATTERY_STATUS").charge_state == EMERGENCY
        assert b.commander.system_status == mavlink.MAV_STATE_CRITICAL
    finally:
        b.close()


def test_battery_warning_only_by_default_keeps_holding():
    b = Bench(SIM_BAT_DRAIN=30.0, SIM_BAT_MIN_PCT=0.0)       # COM_LOW_BAT_ACT 0 (PX4's default)
    try:
        b.fly_to_hover()
        b.run(30.0)
        assert b.commander.nav is NavState.AUTO_LOITER and b.commander.armed
        said = [text for _, text in b.texts]
        assert "Low battery level! Return advised" in said
        assert "Critical battery level!, landing advised" in said
        assert "Dangerous battery level!, please land!" in said
    finally:
        b.close()


# --- MAV_CMD_INJECT_FAILURE -------------------------------------------------------------------

INJECT = mavlink.MAV_CMD_INJECT_FAILURE
MOTOR, BATTERY, GPS = (mavlink.FAILURE_UNIT_SYSTEM_MOTOR, mavlink.FAILURE_UNIT_SYSTEM_BATTERY,
                       mavlink.FAILURE_UNIT_SENSOR_GPS)
OFF, WRONG, SLOW = mavlink.FAILURE_TYPE_OFF, mavlink.FAILURE_TYPE_WRONG, mavlink.FAILURE_TYPE_SLOW


def test_failure_injection_is_denied_unless_sys_failure_en(bench):
    ack = bench.command(INJECT, MOTOR, OFF, 1)
    assert ack.result == mavlink.MAV_RESULT_DENIED
    assert "SYS_FAILURE_EN" in bench.texts[-1][1]
    assert bench.v.failures.motors == [1.0] * 4


@pytest.mark.parametrize("unit, kind, why", [(1, OFF, "not simulated"),
                                             (MOTOR, mavlink.FAILURE_TYPE_STUCK, "use 0 OK")])
def test_failures_not_simulated_are_unsupported_with_what_is(unit, kind, why):
    b = Bench(SYS_FAILURE_EN=1)
    try:
        ack = b.command(INJECT, unit, kind, 0)
        assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED
        assert why in b.texts[-1][1]
    finally:
        b.close()


@pytest.mark.parametrize("kind, efficiency", [(SLOW, 0.5), (OFF, 0.0)])
def test_a_weak_or_dead_motor_takes_its_thrust_away_through_the_mixer(kind, efficiency):
    b = Bench(SYS_FAILURE_EN=1)
    try:
        b.fly_to_hover()
        assert b.command(INJECT, MOTOR, kind, 1).result == mavlink.MAV_RESULT_ACCEPTED
        assert b.v.failures.motors == [efficiency, 1.0, 1.0, 1.0]
        b.run(0.5)
        o = b.v.plant.loop.outputs
        produced = b.v.plant.loop.run(1)[1][0]
        f = [produced[b.v.plant.columns.index(f"f_{i}")] for i in range(1, 5)]
        # the rotor produces `efficiency` of what the mixer commands it (after the 1st-order lag)
        assert f[0] == pytest.approx(efficiency * o.rotor_forces[0], abs=0.05)
        assert b.texts[-1][1] == f"Failure injected: motor 1 {'SLOW' if kind == SLOW else 'OFF'}"
        b.run(10.0)                    # docs/failures.md: the FO-SMC holds on 50 %, not on 0 %
        n, e, d = b.v.state.position
        error = math.dist((n, e, d), (0.0, 0.0, -2.5))
        assert (error < 0.15) == (kind == SLOW), (n, e, d)
        assert b.command(INJECT, MOTOR, mavlink.FAILURE_TYPE_OK, 0).result == \
            mavlink.MAV_RESULT_ACCEPTED
        assert b.v.failures.motors == [1.0] * 4
    finally:
        b.close()


def test_a_battery_failure_forces_its_level_and_the_failsafe_acts():
    b = Bench(SYS_FAILURE_EN=1, COM_LOW_BAT_ACT=2, COM_FAIL_ACT_T=0.0)   # no hold first
    try:
        b.fly_to_hover()
        t0 = b.t
        ack = b.command(INJECT, BATTERY, WRONG, 0, mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        t_land = b.run_until(lambda: b.commander.nav is NavState.AUTO_LAND, 2, "battery land")
        assert t_land - t0 <= 0.1 + 2 * b.tick_steps * 1e-3 + 1e-9    # the next battery update
        assert b.v.battery.remaining == pytest.approx(0.07 - 0.01)
        assert "Critical battery level!, landing" in [t for _, t in b.texts]
    finally:
        b.close()


@pytest.mark.parametrize("level, arms", [(mavlink.MAV_BATTERY_CHARGE_STATE_LOW, True),
                                         (mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL, False),
                                         (mavlink.MAV_BATTERY_CHARGE_STATE_EMERGENCY, False)])
def test_a_critical_or_emergency_battery_fails_arming_as_px4s_battery_check(level, arms):
    # QA: armed with an injected emergency level ("Armed", then "Dangerous battery level!").
    # PX4 fails arming in every mode from a critical warning on; a low one only warns.
    b = Bench(SYS_FAILURE_EN=1)
    try:
        b.run(1.0)
        assert b.command(INJECT, BATTERY, WRONG, 0, level).result == mavlink.MAV_RESULT_ACCEPTED
        b.run(0.5)                                           # the next battery update
        ack = b.arm()
        assert (ack.result == mavlink.MAV_RESULT_ACCEPTED) == arms
        assert b.commander.armed == arms
        if not arms:
            name = "critical" if level == mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL else "emergency"
            assert b.texts[-1][1].startswith(f"Arming denied: battery level {name} ("), b.texts
            assert b.command(INJECT, BATTERY, mavlink.FAILURE_TYPE_OK, 0).result == \
                mavlink.MAV_RESULT_ACCEPTED
            b.run(0.5)
            assert b.arm().result == mavlink.MAV_RESULT_ACCEPTED    # full again, disarmed
    finally:
        b.close()


def test_gps_off_stops_the_position_streams_clears_the_fix_and_lands():
    b = Bench(SYS_FAILURE_EN=1)
    try:
        b.fly_to_hover()
        t0 = b.t
        assert b.command(INJECT, GPS, OFF, 0).result == mavlink.MAV_RESULT_ACCEPTED
        t_land = b.run_until(lambda: b.commander.nav is NavState.AUTO_LAND, 1, "GPS-loss land")
        assert t_land - t0 <= 2 * b.tick_steps * 1e-3 + 1e-9
        b.received.clear()
        b.run(2.0)
        kinds = {m.get_type() for m in b.received}
        assert "LOCAL_POSITION_NED" not in kinds and "GLOBAL_POSITION_INT" not in kinds
        assert "ATTITUDE" in kinds
        assert b.last("GPS_RAW_INT").fix_type == mavlink.GPS_FIX_TYPE_NO_FIX
        sys_status = b.last("SYS_STATUS")
        assert sys_status.onboard_control_sensors_present & mavlink.MAV_SYS_STATUS_SENSOR_GPS
        assert not sys_status.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_SENSOR_GPS
        b.run_until(lambda: not b.commander.armed, 30, "landed and disarmed")
        assert b.arm().result == mavlink.MAV_RESULT_DENIED     # no fix, no arming
        assert b.command(INJECT, GPS, mavlink.FAILURE_TYPE_OK, 0).result == \
            mavlink.MAV_RESULT_ACCEPTED
        b.run(1.0)
        assert b.last("GPS_RAW_INT").fix_type == mavlink.GPS_FIX_TYPE_3D_FIX
        assert b.last("LOCAL_POSITION_NED") is not None
    finally:
        b.close()


def test_gps_off_in_flight_is_px4s_descend_as_a_ground_station_sees_it():
    """PX4 flies NAVIGATION_STATE_DESCEND without a position: HEARTBEAT AUTO.LAND (4/6, as
    px4_custom_mode.h maps it), "Failsafe activated: Autopilot disengaged, switching to
    Descend" at CRITICAL; the vehicle comes straight down at MPC_LAND_SPEED. It said
    "Failsafe: position lost (no GPS), landing"."""
    b = Bench(SYS_FAILURE_EN=1)
    try:
        b.fly_to_hover()
        assert b.command(INJECT, GPS, OFF, 0).result == mavlink.MAV_RESULT_ACCEPTED
        b.received.clear()
        b.run(1.0)
        texts = [m for m in b.received if m.get_type() == "STATUSTEXT"]
        said = [(m.severity, "".join(c.text for c in texts if c.id == m.id) if m.id else m.text)
                for m in texts]                 # MAVLink 2 chunks of one text share an id
        assert (mavlink.MAV_SEVERITY_CRITICAL,
                "Failsafe activated: Autopilot disengaged, switching to Descend") in said, said
        assert b.last("HEARTBEAT").custom_mode == (4 << 16) | (6 << 24)
        z0 = b.v.state.position[2]
        b.run(1.0)
        assert b.v.state.position[2] - z0 == pytest.approx(0.7, abs=0.05)   # MPC_LAND_SPEED
        b.run_until(lambda: not b.commander.armed, 30, "down and disarmed")
    finally:
        b.close()


# --- the geofence -----------------------------------------------------------------------------

def _fence_square(half: float):
    """An inclusion square of side 2*half about home, as MISSION_ITEM_INT fields."""
    cmd = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
    out = []
    for n, e in ((-half, -half), (half, -half), (half, half), (-half, half)):
        lat, lon, _ = LTP.to_global(n, e, 0.0)
        out.append((mavlink.MAV_FRAME_GLOBAL_INT, cmd, 0, 1, 4.0, 0, 0, 0, round(lat * 1e7),
                    round(lon * 1e7), 0.0))
    return out


def _go_north(b, north: float):
    lat, lon, _ = LTP.to_global(north, 0.0, 0.0)
    return b.command(mavlink.MAV_CMD_DO_REPOSITION, -1, 1, 0, math.nan, lat, lon, HOME[2] + 2.5,
                     use_int=True, frame=mavlink.MAV_FRAME_GLOBAL)


def test_flying_past_gf_max_hor_dist_returns_home_with_gf_action_3():
    b = Bench(GF_ACTION=3, RTL_RETURN_ALT=3.0, COM_FAIL_ACT_T=0.0)     # no hold first
    try:
        b.fly_to_hover()
        assert _go_north(b, 8.0).result == mavlink.MAV_RESULT_ACCEPTED
        # the limit set on the way (a reposition beyond it would be refused)
        b.mav.mav.param_set_send(b.sysid, 1, b"GF_MAX_HOR_DIST", 5.0,
                                 mavlink.MAV_PARAM_TYPE_REAL32)
        b.exchange()
        b.run_until(lambda: b.commander.nav is NavState.AUTO_RTL, 20, "return on breach")
        n = b.v.state.position[0]
        assert 5.0 < n < 5.2                       # caught within a tick of the limit
        assert ("Geofence breached: 5 m from home (max 5)"
                in [t for _, t in b.texts])
        b.run_until(lambda: not b.commander.armed, 60, "landed at home")
        assert math.hypot(*b.v.state.position[:2]) < 0.1
    finally:
        b.close()


def test_an_uploaded_inclusion_fence_holds_at_its_edge_with_gf_action_2():
    b = Bench()                                       # GF_ACTION 2 (hold) is PX4's default
    try:
        b.fly_to_hover()
        assert _go_north(b, 8.0).result == mavlink.MAV_RESULT_ACCEPTED
        # the fence uploaded on the way (a reposition outside it would be refused)
        assert b.upload(_fence_square(4.0), mavlink.MAV_MISSION_TYPE_FENCE) == \
            mavlink.MAV_MISSION_ACCEPTED
        b.run_until(lambda: b.commander.nav is NavState.AUTO_LOITER
                    and b.commander.failsafe.name == "GEOFENCE", 20, "hold on breach")
        assert "Geofence breached: outside the inclusion fence" in [t for _, t in b.texts]
        b.run(5.0)
        assert 4.0 < b.v.state.position[0] < 5.0   # held just outside, not at 8 m
        assert b.commander.armed
    finally:
        b.close()


@pytest.mark.parametrize("limit, fence", [(5.0, None), (0.0, 4.0)],
                         ids=["GF_MAX_HOR_DIST", "inclusion_fence"])
def test_a_reposition_outside_the_geofence_is_denied_and_the_vehicle_stays(limit, fence):
    """PX4's navigator: "Reposition is outside geofence", the point is not flown."""
    b = Bench(GF_MAX_HOR_DIST=limit)
    try:
        if fence:
            assert b.upload(_fence_square(fence), mavlink.MAV_MISSION_TYPE_FENCE) == \
                mavlink.MAV_MISSION_ACCEPTED
        b.fly_to_hover()
        start = tuple(b.v.state.position)
        ack = _go_north(b, 8.0)
        assert ack.result == mavlink.MAV_RESULT_DENIED
        assert b.texts[-1][1] == "Reposition is outside geofence"
        b.run(5.0)
        assert math.dist(b.v.state.position, start) < 0.05
        assert b.commander.failsafe.name == "NONE" and not b.commander.fence_breached
        assert _go_north(b, 3.0).result == mavlink.MAV_RESULT_ACCEPTED    # inside: flown
        b.run(8.0)
        assert b.v.state.position[0] == pytest.approx(3.0, abs=0.15)
    finally:
        b.close()


def _mission_to(*points):
    ltp = LocalTangentPlane(*HOME)
    rel = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    items = []
    for cmd, north in points:
        lat, lon, _ = ltp.to_global(north, 0.0, 0.0)
        items.append((rel, cmd, 0, 1, 0.0, 0.0, 0.0, math.nan, round(lat * 1e7),
                      round(lon * 1e7), 2.5))
    return items


@pytest.mark.parametrize("gf_action, started", [(2, False), (0, True)])
def test_a_mission_through_the_geofence_is_not_started_while_the_fence_acts(gf_action, started):
    """PX4's mission feasibility check: "Geofence violation for waypoint", the mission is not
    flown; with GF_ACTION 0 the fence checks nothing."""
    b = Bench(GF_ACTION=gf_action)
    try:
        assert b.upload(_fence_square(4.0), mavlink.MAV_MISSION_TYPE_FENCE) == \
            mavlink.MAV_MISSION_ACCEPTED
        assert b.upload(_mission_to((mavlink.MAV_CMD_NAV_TAKEOFF, 0.0),
                                    (mavlink.MAV_CMD_NAV_WAYPOINT, 2.0),
                                    (mavlink.MAV_CMD_NAV_WAYPOINT, 6.0),    # outside
                                    (mavlink.MAV_CMD_NAV_LAND, 2.0))) == \
            mavlink.MAV_MISSION_ACCEPTED
        b.arm()
        ack = b.command(mavlink.MAV_CMD_MISSION_START, 0, 0)
        if started:
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED
            assert b.commander.nav is NavState.AUTO_MISSION
        else:
            assert ack.result == mavlink.MAV_RESULT_DENIED
            assert b.texts[-1][1] == "Mission denied: item 2 outside geofence"
            assert b.commander.nav is not NavState.AUTO_MISSION
            b.run(2.0)
            assert b.v.state.position[2] > -0.05              # still on the ground
    finally:
        b.close()


def test_a_reposition_outside_the_geofence_is_flown_with_gf_action_0():
    """GF_ACTION 0 (none): PX4 checks no reposition against the fence."""
    b = Bench(GF_MAX_HOR_DIST=5.0, GF_ACTION=0)
    try:
        b.fly_to_hover()
        assert _go_north(b, 8.0).result == mavlink.MAV_RESULT_ACCEPTED
        b.run(10.0)
        assert b.v.state.position[0] == pytest.approx(8.0, abs=0.15)
    finally:
        b.close()


def _change_speed(b, kind, speed, throttle=-1.0):
    return b.command(mavlink.MAV_CMD_DO_CHANGE_SPEED, kind, speed, throttle)


def test_do_change_speed_as_a_command_flies_a_reposition_at_that_speed(bench):
    """PX4's navigator takes DO_CHANGE_SPEED's param2 as the cruise speed (ACCEPTED)."""
    bench.fly_to_hover()
    assert _change_speed(bench, 1, 1.0).result == mavlink.MAV_RESULT_ACCEPTED
    assert bench.commander.cruise_speed == 1.0
    assert _go_north(bench, 6.0).result == mavlink.MAV_RESULT_ACCEPTED
    speeds = []
    t0 = bench.t
    while bench.t - t0 < 3.0:
        bench.run(0.1)
        speeds.append(bench.v.state.ground_speed)
    assert bench.v.state.position[0] == pytest.approx(3.0, abs=0.4)   # 1 m/s for 3 s
    assert max(speeds) < 1.2
    bench.run(6.0)
    assert bench.v.state.position[0] == pytest.approx(6.0, abs=0.1)     # and arrives
    assert _change_speed(bench, 0, -1).result == mavlink.MAV_RESULT_ACCEPTED   # default again
    assert bench.commander.cruise_speed is None


def test_a_reposition_flies_at_mpc_xy_cruise_below_mpc_xy_vel_max():
    """PX4: autonomous legs fly at MPC_XY_CRUISE when no DO_CHANGE_SPEED gave a speed; at
    the default 5 m/s above this vehicle's 1 m/s MPC_XY_VEL_MAX, the limit flies as before."""
    b = Bench(MPC_XY_VEL_MAX=3.0, MPC_XY_CRUISE=1.5)
    try:
        b.fly_to_hover()
        assert _go_north(b, 6.0).result == mavlink.MAV_RESULT_ACCEPTED
        speeds = []
        t0 = b.t
        while b.t - t0 < 2.0:
            b.run(0.1)
            speeds.append(b.v.state.ground_speed)
        assert b.v.state.position[0] == pytest.approx(3.0, abs=0.4)     # 1.5 m/s for 2 s
        assert max(speeds) < 1.8                  # (3 m/s without: 4 m at 2 s)
        b.run(6.0)
        assert b.v.state.position[0] == pytest.approx(6.0, abs=0.1)     # and arrives
    finally:
        b.close()


@pytest.mark.parametrize("kind, speed, result, why", [
    (1, 0.0, mavlink.MAV_RESULT_DENIED, "use > 0"),
    (1, -3.0, mavlink.MAV_RESULT_DENIED, "use > 0"),
    (1, math.nan, mavlink.MAV_RESULT_DENIED, "use > 0"),
    (2, 1.0, mavlink.MAV_RESULT_UNSUPPORTED, "climb/descent"),
    (7, 1.0, mavlink.MAV_RESULT_DENIED, "type 7 unknown"),
])
def test_do_change_speed_refuses_what_cannot_be_flown(bench, kind, speed, result, why):
    assert _change_speed(bench, 1, 2.0).result == mavlink.MAV_RESULT_ACCEPTED
    ack = _change_speed(bench, kind, speed)
    assert ack.result == result
    assert why in bench.texts[-1][1]
    assert bench.commander.cruise_speed == 2.0                 # unchanged


def test_gf_action_4_terminates_the_flight():
    b = Bench(GF_MAX_VER_DIST=2.0, GF_ACTION=4)
    try:
        b.arm()
        b.takeoff()                                   # to 2.5 m: breaches at 2 m on the way
        b.run_until(lambda: not b.commander.armed, 10, "terminated")
        said = [t for _, t in b.texts]
        assert "Geofence breached: 2 m above home (max 2)" in said
        assert "Flight termination" in said and "Disarmed: flight terminated" in said
        b.run(3.0)
        assert b.v.state.position[2] > -0.1          # fell to the ground
        assert b.commander.system_status == mavlink.MAV_STATE_FLIGHT_TERMINATION
        assert b.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == \
            mavlink.MAV_RESULT_DENIED
    finally:
        b.close()


def test_flight_termination_by_command_turns_the_motors_off_and_the_vehicle_falls(bench):
    """MAVSDK's action.terminate(): MAV_CMD_DO_FLIGHTTERMINATION param1 1, as GF_ACTION 4."""
    assert bench.command(mavlink.MAV_CMD_DO_FLIGHTTERMINATION, 1).result == \
        mavlink.MAV_RESULT_DENIED                      # disarmed: nothing to terminate
    assert "disarmed" in bench.texts[-1][1]
    bench.fly_to_hover()
    height = -bench.v.state.position[2]
    assert bench.command(mavlink.MAV_CMD_DO_FLIGHTTERMINATION, 0).result == \
        mavlink.MAV_RESULT_DENIED                      # param1 0 terminates nothing
    assert bench.commander.armed
    assert bench.command(mavlink.MAV_CMD_DO_FLIGHTTERMINATION, 1).result == \
        mavlink.MAV_RESULT_ACCEPTED
    said = [t for _, t in bench.texts]
    assert "Flight termination" in said and "Disarmed: flight terminated" in said
    assert not bench.commander.armed
    bench.run(0.3)
    assert -bench.v.state.position[2] < height - 0.2  # falling, motors off
    bench.run(3.0)
    assert bench.v.state.position[2] > -0.1           # on the ground
    # latched as PX4's: no arming, not even forced, and HEARTBEAT says so, until a restart
    assert bench.commander.system_status == mavlink.MAV_STATE_FLIGHT_TERMINATION
    for force in (0, 21196):
        ack = bench.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, force)
        assert ack.result == mavlink.MAV_RESULT_DENIED and "terminated" in bench.texts[-1][1]
    assert not bench.commander.armed


# --- modes, arming, takeoff, land, RTL (moved here from spawned-process tests) --------------

def _mode(b) -> int:
    b.run(1.0)
    return b.last("HEARTBEAT").custom_mode


LOITER_MODE = 4 << 16 | 3 << 24
POSCTL_MODE = 3 << 16


def test_offboard_is_refused_without_a_setpoint_stream(bench):
    ack = bench.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0)
    assert ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert "no setpoints" in bench.texts[-1][1]
    assert _mode(bench) == LOITER_MODE


@pytest.mark.parametrize("main,sub", [(4, 4), (1, 0), (7, 0), (9, 9)])
def test_modes_that_are_not_implemented_are_denied(bench, main, sub):
    ack = bench.command(mavlink.MAV_CMD_DO_SET_MODE, 1, main, sub)
    assert ack.result == mavlink.MAV_RESULT_DENIED
    assert bench.texts
    assert _mode(bench) == LOITER_MODE


def test_set_mode_message_switches_to_posctl(bench):
    bench.mav.mav.set_mode_send(bench.sysid, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                POSCTL_MODE)
    bench.exchange()
    assert _mode(bench) == POSCTL_MODE


def _sticks(b, seconds: float, x=0, y=0, z=500, r=0, target=None) -> None:
    """MANUAL_CONTROL at 20 Hz of simulated time (MAVSDK's manual-control example's rate)."""
    for _ in range(round(seconds * 20)):
        b.mav.mav.manual_control_send(b.sysid if target is None else target, x, y, z, r, 0)
        b.exchange()
        b.run(0.05)


def _why(b) -> str:
    """What a failed stick takeoff saw (seen once in a CI run: the vehicle never moved)."""
    st = b.commander._sticks
    return (f"nav {b.commander.nav}, armed {b.commander.armed}, landed {b.commander.landed}, "
            f"sticks received {st.received}, input {st.input}, last at {st.last_time:.2f} s "
            f"(now {b.t:.2f} s), texts {b.texts[-8:]}")


def _armed_in_posctl(b) -> None:
    assert b.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 3, 0).result == mavlink.MAV_RESULT_ACCEPTED
    assert b.arm().result == mavlink.MAV_RESULT_ACCEPTED


def test_posctl_flies_manual_control_sticks_as_px4_and_holds_when_they_stop():
    """QA: MANUAL_CONTROL was ignored (the vehicle sat on the ground at full throttle). PX4's
    POSCTL: sticks are velocities, centred holds, a takeoff above 65 % throttle. NAV_RCL_ACT 0:
    the lost sticks hold (its default, return, is the test after this one)."""
    b = Bench(NAV_RCL_ACT=0)
    try:
        _armed_in_posctl(b)
        _sticks(b, 1.0)                                   # centred on the ground
        _sticks(b, 1.0, z=600)                            # above centre, below 65 %
        assert b.v.state.altitude < 0.05 and b.commander.landed
        _sticks(b, 3.0, z=1000)                           # full throttle: takes off
        assert b.v.state.altitude > 1.0 and not b.commander.landed, _why(b)
        _sticks(b, 3.0)                                   # centred: holds
        held = b.v.state.position
        _sticks(b, 3.0)
        assert max(abs(p - q) for p, q in zip(b.v.state.position, held)) < 0.2
        _sticks(b, 3.0, x=1000)                           # pitch forward, heading 0: north
        n, e = (p - q for p, q in zip(b.v.state.position[:2], held[:2]))
        assert n > 1.0 and abs(e) < 0.2
        _sticks(b, 3.0, y=1000)                           # roll right: east
        assert b.v.state.position[1] - held[1] > 1.0
        _sticks(b, 3.0)
        held = b.v.state.position
        assert "Manual control lost" not in [t for _, t in b.texts]
        b.run(5.0)                                        # the sticks stop: hold
        assert [t for _, t in b.texts].count("Manual control lost") == 1
        assert max(abs(p - q) for p, q in zip(b.v.state.position, held)) < 0.2
        assert b.commander.nav is NavState.POSCTL and b.commander.armed
    finally:
        b.close()


@pytest.mark.parametrize("to, rc_in_mode", [("another", 3), ("broadcast", 3), ("us", 4)])
def test_manual_control_for_another_vehicle_or_with_rc_in_mode_4_is_ignored(to, rc_in_mode):
    """As PX4's receiver: MANUAL_CONTROL names its target (no broadcast); COM_RC_IN_MODE 4
    (and 0, RC only) takes no MAVLink sticks."""
    b = Bench(COM_RC_IN_MODE=rc_in_mode)
    try:
        _armed_in_posctl(b)
        _sticks(b, 3.0, z=1000, target={"another": b.sysid + 1, "broadcast": 0,
                                        "us": b.sysid}[to])
        assert b.v.state.altitude < 0.05 and b.commander.landed
    finally:
        b.close()


def test_takeoff_with_nan_altitude_climbs_to_mis_takeoff_alt():
    b = Bench(MIS_TAKEOFF_ALT=4.0)
    try:
        b.arm()
        assert b.takeoff().result == mavlink.MAV_RESULT_ACCEPTED
        b.run(10.0)
        x, y, z = b.v.state.position
        assert -z == pytest.approx(4.0, abs=0.1) and math.hypot(x, y) < 0.05
        assert b.last("EXTENDED_SYS_STATE").landed_state == mavlink.MAV_LANDED_STATE_IN_AIR
        hb = b.last("HEARTBEAT")
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        assert hb.system_status == mavlink.MAV_STATE_ACTIVE
    finally:
        b.close()


def test_takeoff_below_mis_takeoff_alt_climbs_to_it_as_px4(bench):
    bench.arm()
    ack = bench.takeoff(HOME[2] + 1.0)                 # 1 m AMSL above home
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert "Using minimum takeoff altitude: 2.50 m" in [t for _, t in bench.texts]
    bench.run_until(lambda: bench.commander.nav is NavState.AUTO_LOITER, 10, "takeoff done")
    bench.run(6.0)
    assert -bench.v.state.position[2] == pytest.approx(2.5, abs=0.1)


def test_takeoff_while_higher_than_the_takeoff_altitude_stays_up_as_px4():
    """PX4's navigator/takeoff.cpp: a takeoff altitude below the current one takes the current
    one ("let's not go down") and says so; QA: the vehicle descended from 5 m to 2 m."""
    b = Bench(MIS_TAKEOFF_ALT=2.0)
    try:
        b.fly_to_hover()
        lat, lon, _ = LTP.to_global(0.0, 0.0, 0.0)
        assert b.command(mavlink.MAV_CMD_DO_REPOSITION, -1, 1, 0, math.nan, lat, lon,
                         HOME[2] + 5.0, use_int=True,
                         frame=mavlink.MAV_FRAME_GLOBAL).result == mavlink.MAV_RESULT_ACCEPTED
        b.run(8.0)
        assert -b.v.state.position[2] == pytest.approx(5.0, abs=0.1)
        assert b.takeoff().result == mavlink.MAV_RESULT_ACCEPTED
        b.run(6.0)
        assert -b.v.state.position[2] == pytest.approx(5.0, abs=0.15)
        assert "Already higher than takeoff altitude" in [t for _, t in b.texts]
        assert b.commander.nav is NavState.AUTO_LOITER
    finally:
        b.close()


def test_disarm_in_flight_is_denied_without_force_and_forced_drops(bench):
    bench.fly_to_hover()
    assert bench.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == \
        mavlink.MAV_RESULT_DENIED
    assert bench.commander.armed
    from vehicle.limits import FORCE_ARM_MAGIC
    ack = bench.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE_ARM_MAGIC)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    bench.run(3.0)
    assert abs(bench.v.state.position[2]) < 0.05
    assert bench.last("EXTENDED_SYS_STATE").landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND


def test_land_touches_down_reports_landed_and_disarms_after_com_disarm_land(bench):
    bench.fly_to_hover()
    assert bench.command(mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan,
                         math.nan).result == mavlink.MAV_RESULT_ACCEPTED
    bench.run(0.5)
    assert bench.last("EXTENDED_SYS_STATE").landed_state == mavlink.MAV_LANDED_STATE_LANDING
    bench.run_until(lambda: bench.commander.landed, 30, "landing detected")
    t_landed = bench.t
    t_off = bench.run_until(lambda: not bench.commander.armed, 5, "disarmed")
    assert t_off - t_landed == pytest.approx(2.0, abs=bench.tick_steps * 1e-3 + 1e-9)
    bench.run(0.5)
    assert bench.last("EXTENDED_SYS_STATE").landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    assert abs(bench.v.state.position[2]) < 0.05
    assert "Landing detected" in [t for _, t in bench.texts]


def test_rtl_climbs_flies_home_and_lands():
    b = Bench(RTL_RETURN_ALT=4.0)
    try:
        b.fly_to_hover()
        _go_north(b, 3.0)
        b.run(8.0)
        assert b.v.state.position == pytest.approx((3.0, 0.0, -2.5), abs=0.15)
        assert b.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH).result == \
            mavlink.MAV_RESULT_ACCEPTED
        # climbs over the point first: RETURN starts 0.5 m below RTL_RETURN_ALT
        b.run_until(lambda: b.v.state.position[2] < -3.4, 20, "climb to RTL_RETURN_ALT")
        assert b.v.state.position[0] > 2.8
        b.run_until(lambda: not b.commander.armed, 60, "landed at home")
        x, y, z = b.v.state.position
        assert math.hypot(x, y) < 0.3 and abs(z) < 0.05
    finally:
        b.close()


def _rtl_from_north(b):
    """Hovering 3 m north of home at 2.5 m, then MAV_CMD_NAV_RETURN_TO_LAUNCH."""
    b.fly_to_hover()
    _go_north(b, 3.0)
    b.run(8.0)
    assert b.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH).result == mavlink.MAV_RESULT_ACCEPTED


def test_rtl_land_delay_holds_at_rtl_descend_alt_over_home_then_lands():
    # PX4's rtl_direct: return at 6 m, down to RTL_DESCEND_ALT 3 m, 4 s there, then land
    b = Bench(RTL_RETURN_ALT=6.0, RTL_DESCEND_ALT=3.0, RTL_LAND_DELAY=4.0)
    try:
        _rtl_from_north(b)
        b.run_until(lambda: b.v.state.position[2] < -5.4, 30, "climb to RTL_RETURN_ALT")
        t_down = b.run_until(lambda: b.v.state.position[2] > -3.5, 60, "down to 3 m")
        assert math.hypot(*b.v.state.position[:2]) < 0.3          # over home
        b.run(3.0)
        x, y, z = b.v.state.position
        assert abs(z + 3.0) < 0.05 and math.hypot(x, y) < 0.3, (x, y, z)
        assert b.last("EXTENDED_SYS_STATE").landed_state == mavlink.MAV_LANDED_STATE_IN_AIR
        t_land = b.run_until(lambda: b.v.state.position[2] > -2.8, 10, "the landing")
        # 0.5 m at 0.7 m/s to arrive, 4 s held, 0.2 m more at MPC_LAND_SPEED
        assert 4.5 < t_land - t_down < 6.0, t_land - t_down
        assert b.last("EXTENDED_SYS_STATE").landed_state == mavlink.MAV_LANDED_STATE_LANDING
        b.run_until(lambda: not b.commander.armed, 30, "landed and disarmed")
        assert math.hypot(*b.v.state.position[:2]) < 0.3
    finally:
        b.close()


def test_rtl_land_delay_minus_1_loiters_at_rtl_descend_alt_for_ever():
    b = Bench(RTL_RETURN_ALT=6.0, RTL_DESCEND_ALT=3.0, RTL_LAND_DELAY=-1.0)
    try:
        _rtl_from_north(b)
        b.run_until(lambda: "RTL: completed, loitering" in [t for _, t in b.texts], 60,
                    "the loiter at RTL_DESCEND_ALT")
        b.run(30.0)
        x, y, z = b.v.state.position
        assert abs(z + 3.0) < 0.05 and math.hypot(x, y) < 0.3, (x, y, z)
        assert b.commander.armed and b.commander.nav is NavState.AUTO_RTL
        assert b.last("HEARTBEAT").custom_mode == (4 << 16) | (5 << 24)     # AUTO.RTL
    finally:
        b.close()


def test_rtl_below_rtl_descend_alt_holds_at_its_return_altitude():
    # RTL_DESCEND_ALT 30 (PX4's) above a 4 m return: PX4 holds at the lower of the two
    b = Bench(RTL_RETURN_ALT=4.0, RTL_LAND_DELAY=3.0)
    try:
        _rtl_from_north(b)
        t_home = b.run_until(lambda: math.hypot(*b.v.state.position[:2]) < 0.5, 40, "home")
        b.run(2.0)
        assert abs(b.v.state.position[2] + 4.0) < 0.05
        t_land = b.run_until(lambda: b.v.state.position[2] > -3.8, 10, "the landing")
        assert 3.0 < t_land - t_home < 4.5, t_land - t_home
    finally:
        b.close()


def test_position_target_local_ned_reports_the_orbits_yaw_rate_as_px4s_stream():
    # PX4's stream clears POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE (2048) for a finite
    # yawspeed setpoint; the orbit facing its centre turns at v/r = 1 m/s / 2 m
    b = Bench()
    try:
        b.fly_to_hover()
        b.run(0.5)
        held = b.last("POSITION_TARGET_LOCAL_NED")
        assert held.type_mask & 2048 and held.yaw_rate == 0.0          # a hold: no yaw rate
        assert b.command(mavlink.MAV_CMD_DO_ORBIT, 2.0, 1.0, 0, math.nan, math.nan, math.nan,
                         math.nan).result == mavlink.MAV_RESULT_ACCEPTED
        b.run(20.0)
        pt = b.last("POSITION_TARGET_LOCAL_NED")
        assert not pt.type_mask & 2048, pt.type_mask
        assert pt.yaw_rate == pytest.approx(0.5, abs=1e-6)
        assert pt.type_mask & 0b111 == 0 and pt.type_mask & 0b111000 == 0   # position, velocity
    finally:
        b.close()


def test_arming_checks_refuse_and_force_overrides(bench):
    for _ in range(4):
        bench.mav.mav.set_position_target_local_ned_send(
            0, bench.sysid, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b0000101111111000,
            0.0, 0.0, -2.0, 0, 0, 0, 0, 0, 0, 0.0, 0)
        bench.exchange()
        bench.run(0.1)
    assert bench.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0).result == \
        mavlink.MAV_RESULT_ACCEPTED                         # disarmed, streaming
    bench.run(1.5)                                          # the stream stopped
    assert bench.arm().result == mavlink.MAV_RESULT_DENIED
    assert "Arming denied" in bench.texts[-1][1]
    assert bench.arm(force=True).result == mavlink.MAV_RESULT_ACCEPTED
    assert bench.commander.armed


def test_set_mission_current_right_after_an_upload_is_not_undone_by_the_new_mission(bench):
    """The upload's MISSION_ACK and DO_SET_MISSION_CURRENT arrive before the next tick (as a
    script sends them): the new mission's restart at item 0 must not undo the item asked."""
    b = bench
    ltp = LocalTangentPlane(*HOME)
    rel = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    items = []
    for cmd, north in ((mavlink.MAV_CMD_NAV_TAKEOFF, 0.0), (mavlink.MAV_CMD_NAV_WAYPOINT, 2.0),
                       (mavlink.MAV_CMD_NAV_LAND, 2.0)):
        lat, lon, _ = ltp.to_global(north, 0.0, 0.0)
        items.append((rel, cmd, 0, 1, 0.0, 0.0, 0.0, math.nan, round(lat * 1e7),
                      round(lon * 1e7), 3.0))
    assert b.upload(items) == mavlink.MAV_MISSION_ACCEPTED
    ack = b.command(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, 2)    # no tick in between
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    b.run(1.0)
    assert b.v.missions.current == 2
    assert b.last("MISSION_CURRENT").seq == 2


def test_a_reposition_in_a_local_frame_is_refused_for_its_frame(bench):
    """DO_REPOSITION is a global command: a COMMAND_INT in LOCAL_NED was read as lat/lon."""
    bench.fly_to_hover()
    ack = bench.command(mavlink.MAV_CMD_DO_REPOSITION, -1, 1, 0, math.nan, 5.0, 0.0, -3.0,
                        use_int=True, frame=mavlink.MAV_FRAME_LOCAL_NED)
    assert ack.result == mavlink.MAV_RESULT_DENIED
    assert bench.texts[-1][1] == "Reposition frame 1 unsupported: use a global frame"


@pytest.mark.parametrize("act, nav, text", [
    (2, NavState.AUTO_RTL, "Failsafe: manual control lost, AUTO_RTL"),     # PX4's default
    (3, NavState.AUTO_LAND, "Failsafe: manual control lost, AUTO_LAND"),
    (6, None, "Failsafe: manual control lost, disarming")])
def test_lost_sticks_in_flight_act_on_nav_rcl_act_as_px4(act, nav, text):
    """Review: POSCTL on sticks that stopped held for ever; PX4 runs its RC loss failsafe,
    NAV_RCL_ACT (default return), once COM_RC_LOSS_T passed."""
    b = Bench(NAV_RCL_ACT=act, COM_FAIL_ACT_T=0.0)     # no hold first: at once
    try:
        _armed_in_posctl(b)
        _sticks(b, 3.0, z=1000)                                   # take off
        _sticks(b, 2.0)
        assert b.v.state.altitude > 1.0, _why(b)
        b.run(2.0)                                                # the sticks stop
        texts = [t for _, t in b.texts]
        assert texts.count("Manual control lost") == 1 and text in texts, texts
        if nav is None:
            assert not b.commander.armed
        else:
            assert b.commander.nav is nav and b.commander.armed
    finally:
        b.close()


def test_paced_sticks_sent_at_a_wall_rate_are_not_lost_between_two_messages():
    """Review: at --speedup 10 a joystick at 10 Hz of wall time sends every simulated second,
    past COM_RC_LOSS_T (0.5 s): the sticks were lost and found between every two messages,
    a CRITICAL "Manual control lost" each time. Paced, they are lost only when also silent
    for COM_RC_LOSS_T of wall time, and then said once."""
    import time

    from inproc import InProcVehicle, Peer, of_type
    v = InProcVehicle(speedup=10.0)
    p = Peer(v)
    texts = []
    try:
        p.heartbeat()
        p.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 3, 0)          # POSCTL
        end = time.monotonic() + 2.5                              # 25 simulated s
        while time.monotonic() < end:
            p.send(p.mav.manual_control_encode(v.sysid, 0, 0, 500, 0, 0))
            texts += [m.text for m in of_type(p.pump(0.1), "STATUSTEXT")]
        assert v.v.commander.nav is NavState.POSCTL
        assert "Manual control lost" not in texts, texts
        p.heartbeat()
        later = [m.text for m in of_type(p.pump(1.5), "STATUSTEXT")]
        assert later.count("Manual control lost") == 1, later
    finally:
        p.close()
        v.stop()


def test_posctl_sticks_stay_within_the_vehicles_range_and_rearm_takes_off_at_65_percent():
    """Review: the sticks' held point had no ceiling (full throttle passed limits.MAX_ALTITUDE,
    1000 m, which every other target refuses), and a throttle raised on the ground just before
    a disarm left the takeoff latched: re-armed, 20 % throttle climbed."""
    from vehicle.limits import FORCE_ARM_MAGIC, MAX_ALTITUDE
    b = Bench(MPC_Z_VEL_MAX=10.0, COM_RC_LOSS_T=35.0)     # sticks held 35 s: few to send
    try:
        _armed_in_posctl(b)
        b.mav.mav.manual_control_send(b.sysid, 0, 0, 1000, 0, 0)   # full throttle, one tick
        b.exchange()
        b.tick()
        assert b.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE_ARM_MAGIC).result \
            == mavlink.MAV_RESULT_ACCEPTED
        _sticks(b, 1.0)                                             # disarmed, centred
        assert b.v.state.altitude < 0.05
        assert b.arm().result == mavlink.MAV_RESULT_ACCEPTED
        _sticks(b, 2.0, z=600)                                      # 20 % up: below 65 %
        assert b.v.state.altitude < 0.05 and b.commander.landed
        for _ in range(4):                                          # full throttle, 10 m/s
            b.mav.mav.manual_control_send(b.sysid, 0, 0, 1000, 0, 0)
            b.exchange()
            b.run(30.0)
        assert MAX_ALTITUDE - 5.0 < b.v.state.altitude <= MAX_ALTITUDE + 0.5, b.v.state.altitude
    finally:
        b.close()


def test_posctl_yaw_stick_turns_the_heading_without_lag():
    """The yaw stick is a rate (PX4: yawspeed): fed forward with the turning yaw point, the
    heading keeps up with it instead of trailing by the command filter's ~0.6 s."""
    b = Bench(NAV_RCL_ACT=0)
    try:
        _armed_in_posctl(b)
        _sticks(b, 3.0, z=1000)                           # takes off
        _sticks(b, 2.0)
        errors = []
        for _ in range(40):                               # 2 s of a full right yaw stick
            _sticks(b, 0.05, r=1000)
            ref = b.v.plant._ref
            errors.append(abs(math.remainder(b.v.state.yaw - ref.yaw, 2 * math.pi)))
        late = max(errors[20:])
        print(f"POSCTL yaw stick: heading error {math.degrees(late):.2f} deg in the last 1 s")
        # full stick: MPC_YAWRAUTO_MAX 90 deg/s; 59 deg behind without the feed-forward,
        # 3.9 deg with it (about one 20 Hz stick interval and a tick)
        assert late < math.radians(6.0)
    finally:
        b.close()


# --- QA 45: PX4's failsafe precedence, hold first, refusals without a position ----------------

def _statustexts(b):
    return [(m.severity, m.text) for m in b.received if m.get_type() == "STATUSTEXT"]


@pytest.mark.parametrize("cmd, params", [
    (mavlink.MAV_CMD_DO_SET_MODE, (1, 4, 3)),                  # AUTO.LOITER
    (mavlink.MAV_CMD_DO_SET_MODE, (1, 3, 0)),                  # POSCTL
    (mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, ()),
    (mavlink.MAV_CMD_NAV_TAKEOFF, ()),
    (mavlink.MAV_CMD_DO_REPOSITION, (-1, 1, 0, math.nan, math.nan, math.nan, math.nan))])
def test_modes_that_need_a_position_are_refused_during_the_position_loss_landing(cmd, params):
    """QA 45 M1: ACCEPTED, then undone a tick later by the landing; PX4's modeCanRun refuses
    Hold, Return, Position, Takeoff, Reposition without a position."""
    b = Bench(SYS_FAILURE_EN=1)
    try:
        b.fly_to_hover()
        assert b.command(INJECT, GPS, OFF, 0).result == mavlink.MAV_RESULT_ACCEPTED
        b.run_until(lambda: b.commander.nav is NavState.AUTO_LAND, 1, "GPS-loss land")
        b.run(0.5)
        ack = b.command(cmd, *params)
        assert ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        assert any(t.endswith("not possible: no position (no GPS)") for _, t in
                   _statustexts(b)), _statustexts(b)
        b.run(0.2)
        assert b.commander.nav is NavState.AUTO_LAND
        assert b.commander.failsafe is Failsafe.POSITION
    finally:
        b.close()


def test_a_data_link_return_holds_com_fail_act_t_first_and_a_mode_change_takes_over():
    """QA 45 M2: PX4 holds COM_FAIL_ACT_T (default 5 s) before a failsafe's return or landing,
    saying "Failsafe activated: entering Hold for 5 seconds"; a mode change meanwhile is the
    user taking over."""
    b = Bench(NAV_DLL_ACT=2, COM_DL_LOSS_T=5.0)
    try:
        assert b.commander.params["COM_FAIL_ACT_T"] == 5.0          # PX4's default
        b.fly_to_hover()
        b.mav.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        b.exchange()
        time.sleep(1.6)                                  # past the wall-clock beat grace
        t_hold = b.run_until(lambda: b.commander.failsafe is Failsafe.DATALINK, 10, "link lost")
        assert b.commander.nav is NavState.AUTO_LOITER
        said = [t for _, t in b.texts]
        assert said[-2:] == ["Data link lost", "Failsafe activated: entering Hold for 5 seconds"]
        t_rtl = b.run_until(lambda: b.commander.nav is NavState.AUTO_RTL, 10, "return")
        assert t_rtl - t_hold == pytest.approx(5.0, abs=2 * b.tick_steps * 1e-3 + 1e-9)
        assert b.texts[-1][1] == "Failsafe: data link lost, AUTO_RTL"
    finally:
        b.close()
    b = Bench(NAV_DLL_ACT=2, COM_DL_LOSS_T=5.0)
    try:
        b.fly_to_hover()
        b.mav.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        b.exchange()
        time.sleep(1.6)
        b.run_until(lambda: b.commander.failsafe is Failsafe.DATALINK, 10, "link lost")
        b.run(2.0)
        assert b.command(mavlink.MAV_CMD_NAV_LAND).result == mavlink.MAV_RESULT_ACCEPTED
        b.run(6.0)                                       # the hold's end passed: no return
        assert b.commander.nav is NavState.AUTO_LAND and b.commander.failsafe is Failsafe.NONE
    finally:
        b.close()


def test_the_data_link_regained_during_the_hold_first_cancels_the_return():
    """Review: the link back 2 s into the 5 s hold ("Data link regained"), the vehicle holds on
    (PX4 selects its action from the conditions in force); it returned at the hold's end."""
    b = Bench(NAV_DLL_ACT=2, COM_DL_LOSS_T=5.0)
    try:
        b.fly_to_hover()
        b.mav.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        b.exchange()
        time.sleep(1.6)                                  # past the wall-clock beat grace
        b.run_until(lambda: b.commander.failsafe is Failsafe.DATALINK, 10, "link lost")
        b.run(2.0)
        b.mav.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        b.exchange()
        b.run_until(lambda: not b.commander.link_lost, 1, "link regained")
        assert b.texts[-1][1] == "Data link regained"
        for _ in range(8):                               # past the hold's end, the link kept
            b.mav.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                                     0, 0, 0)
            b.exchange()
            b.run(1.0)
        assert b.commander.nav is NavState.AUTO_LOITER and b.commander.armed
        assert "Failsafe: data link lost, AUTO_RTL" not in [t for _, t in b.texts]
    finally:
        b.close()


def test_a_gf_action_raised_during_a_fence_hold_holds_its_own_com_fail_act_t_first():
    """Review: held for a breach (GF_ACTION 2), GF_ACTION 3 announces "entering Hold for 5
    seconds" and returns 5 s later; it returned on the next tick (the breach's timer)."""
    b = Bench()                                       # GF_ACTION 2, COM_FAIL_ACT_T 5: PX4's
    try:
        b.fly_to_hover()
        assert _go_north(b, 8.0).result == mavlink.MAV_RESULT_ACCEPTED
        assert b.upload(_fence_square(4.0), mavlink.MAV_MISSION_TYPE_FENCE) == \
            mavlink.MAV_MISSION_ACCEPTED
        b.run_until(lambda: b.commander.failsafe is Failsafe.GEOFENCE, 20, "hold on breach")
        b.run(6.0)                                    # longer than COM_FAIL_ACT_T
        b.commander.params.set("GF_ACTION", 3)
        t_hold = b.run_until(lambda: b.texts[-1][1].startswith("Failsafe activated"), 2,
                             "the hold first")
        assert b.texts[-1][1] == "Failsafe activated: entering Hold for 5 seconds"
        t_rtl = b.run_until(lambda: b.commander.nav is NavState.AUTO_RTL, 10, "return")
        assert t_rtl - t_hold == pytest.approx(5.0, abs=2 * b.tick_steps * 1e-3 + 1e-9)
    finally:
        b.close()


def test_a_new_cause_during_the_hold_first_is_announced_with_the_holds_seconds_left():
    """PX4 1.15 notifies every new failsafe action: the battery's landing 2 s into a geofence
    hold says "entering Hold for 3 seconds" and lands when the hold ends, 5 s after it began;
    it had no hold text and the hold started again."""
    b = Bench(GF_ACTION=3, COM_LOW_BAT_ACT=2, SYS_FAILURE_EN=1)
    try:
        b.fly_to_hover()
        assert _go_north(b, 8.0).result == mavlink.MAV_RESULT_ACCEPTED
        assert b.upload(_fence_square(4.0), mavlink.MAV_MISSION_TYPE_FENCE) == \
            mavlink.MAV_MISSION_ACCEPTED
        t_hold = b.run_until(lambda: b.commander.failsafe is Failsafe.GEOFENCE, 20, "breach")
        assert b.texts[-1][1] == "Failsafe activated: entering Hold for 5 seconds"
        b.run(2.0)
        assert b.command(INJECT, BATTERY, WRONG, 0, mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL
                         ).result == mavlink.MAV_RESULT_ACCEPTED
        b.run_until(lambda: b.commander.failsafe is Failsafe.BATTERY, 1, "critical battery")
        b.run(0.1)
        assert [t for _, t in b.texts[-2:]] == [
            "Critical battery level!, landing", "Failsafe activated: entering Hold for 3 seconds"]
        assert b.commander.nav is NavState.AUTO_LOITER
        t_land = b.run_until(lambda: b.commander.nav is NavState.AUTO_LAND, 10, "the landing")
        assert t_land - t_hold == pytest.approx(5.0, abs=2 * b.tick_steps * 1e-3 + 1e-9)
    finally:
        b.close()


def test_arming_refusals_go_out_critical_and_com_arm_wo_gps_0_asks_for_the_fix():
    """QA 45 L2: "Arming denied: ..." at CRITICAL as PX4's mavlink_log_critical; and PX4's
    COM_ARM_WO_GPS: 0 requires the GPS fix, 1 (default) leaves it to the mode, which needs a
    position here."""
    b = Bench(SYS_FAILURE_EN=1)
    try:
        b.run(1.0)
        assert b.command(INJECT, GPS, OFF, 0).result == mavlink.MAV_RESULT_ACCEPTED
        b.run(0.5)
        assert b.arm().result == mavlink.MAV_RESULT_DENIED
        assert (2, "Arming denied: AUTO_LOITER needs a position") in _statustexts(b)
        b.commander.params.set("COM_ARM_WO_GPS", 0)
        assert b.arm().result == mavlink.MAV_RESULT_DENIED
        assert (2, "Arming denied: no GPS fix") in _statustexts(b)
    finally:
        b.close()

"""telemetry.py's pose streams at their edges: saturated and half-even rounded velocities in
GLOBAL_POSITION_INT, and a non-finite state logged as a build error, never raised, the other
streams still sent. The messages sent only when asked (PX4 serves them): ODOMETRY,
GPS_GLOBAL_ORIGIN (SET_GPS_GLOBAL_ORIGIN refused), FLIGHT_INFORMATION, HIGHRES_IMU."""
import dataclasses
import math
import time

import pytest

from inproc import InProcVehicle, Listener, Peer, of_type
from vehicle import frames
from vehicle.link import mavlink


@pytest.fixture
def vehicle():
    """A vehicle that is not flying (ticked by hand), streaming to a listener on its API link."""
    listener = Listener()
    iv = InProcVehicle(speedup=None, run=False, api_remote=listener.addr)
    peer = Peer(iv, port=listener)
    yield iv.v, peer
    iv.stop()
    peer.close()


def _tick(v, state):
    v.clock.advance(v.tick_steps)
    v.state = state
    v.telemetry.update()
    v.conn.flush()


def test_global_position_int_velocity_is_rounded_half_even_and_saturated(vehicle):
    v, _ = vehicle
    cases = {400.0: 32767, -400.0: -32767, 327.67: 32767, -327.675: -32767,
             0.125: 12, 0.375: 38, -0.125: -12, -0.0: 0, 1e300: 32767}
    for speed, cm in cases.items():
        v.state = dataclasses.replace(v.state, velocity=(speed, -speed, speed))
        msg = v.telemetry.global_position_int().message()
        assert (msg.vx, msg.vy, msg.vz) == (cm, -cm, cm), speed


def test_a_non_finite_state_is_a_build_error_logged_not_raised(vehicle, caplog):
    v, peer = vehicle
    good = v.state
    bad = dataclasses.replace(good, velocity=(math.nan, 0.0, 0.0))
    for _ in range(4):          # every stream is due at the first tick, the pose ones after
        _tick(v, bad)
    names = {m.get_type() for m in peer.pump(0.5)}
    assert v.telemetry.build_errors >= 4          # GLOBAL_POSITION_INT twice, GPS_RAW_INT ...
    assert "cannot build GLOBAL_POSITION_INT" in caplog.text
    assert {"ATTITUDE", "HEARTBEAT", "LOCAL_POSITION_NED"} <= names
    assert "GLOBAL_POSITION_INT" not in names
    errors = v.telemetry.build_errors
    for _ in range(4):
        _tick(v, good)
    assert "GLOBAL_POSITION_INT" in {m.get_type() for m in peer.pump(0.5)}
    assert v.telemetry.build_errors == errors


def _ask(v, peer, cmd: int, *params: float) -> list:
    """A command from `peer` to the hand-ticked vehicle, dispatched; what came back."""
    peer.command(cmd, *params)
    for _ in range(100):
        if v.conn.poll():
            break
        time.sleep(0.01)
    v.conn.flush()
    return peer.pump(0.3)


def _acks(msgs, cmd: int) -> list:
    return [m.result for m in msgs if m.get_type() == "COMMAND_ACK" and m.command == cmd]


def _flying_east(v):
    """Yawed 90 deg (facing east), flying north at 2 m/s and climbing 0.5 m/s, off the origin."""
    q = frames.quaternion_from_euler(0.0, 0.0, math.pi / 2)
    return dataclasses.replace(v.state, position=(3.0, -4.0, -12.5), velocity=(2.0, 0.0, -0.5),
                               roll=0.0, pitch=0.0, yaw=math.pi / 2, rates=(0.1, -0.2, 0.3),
                               quaternion=q)


def test_odometry_is_pose_in_local_ned_and_velocity_in_body_frd_on_request(vehicle):
    """PX4's ODOMETRY stream: frame LOCAL_NED, child frame BODY_FRD (velocity rotated into the
    body), body rates, covariances unknown (NaN first), PX4's estimator; decoded by pymavlink
    from the frame the vehicle sent."""
    v, peer = vehicle
    v.state = _flying_east(v)
    got = _ask(v, peer, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_ODOMETRY)
    assert _acks(got, mavlink.MAV_CMD_REQUEST_MESSAGE) == [mavlink.MAV_RESULT_ACCEPTED]
    odom, = of_type(got, "ODOMETRY")
    assert (odom.frame_id, odom.child_frame_id) == (mavlink.MAV_FRAME_LOCAL_NED,
                                                    mavlink.MAV_FRAME_BODY_FRD)
    assert (odom.x, odom.y, odom.z) == (3.0, -4.0, -12.5)
    assert odom.q == pytest.approx([math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)], abs=1e-7)
    # north at 2 m/s while facing east is 2 m/s to the left: body y -2; climbing is body z -0.5
    assert (odom.vx, odom.vy, odom.vz) == pytest.approx((0.0, -2.0, -0.5), abs=1e-6)
    assert (odom.rollspeed, odom.pitchspeed, odom.yawspeed) == pytest.approx((0.1, -0.2, 0.3))
    assert math.isnan(odom.pose_covariance[0]) and math.isnan(odom.velocity_covariance[0])
    assert odom.estimator_type == mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT
    assert odom.reset_counter == 0 and odom.time_usec == v.clock.time_usec


def test_a_position_requested_without_a_gps_fix_is_failed_with_a_reason(vehicle):
    """REQUEST_MESSAGE of ODOMETRY or LOCAL_POSITION_NED with the GPS failed: FAILED and why,
    never an ACCEPTED with nothing after it (nor an exception in the reply)."""
    v, peer = vehicle
    v.table.set("SYS_FAILURE_EN", 1)
    got = _ask(v, peer, mavlink.MAV_CMD_INJECT_FAILURE, mavlink.FAILURE_UNIT_SENSOR_GPS,
               mavlink.FAILURE_TYPE_OFF)
    assert _acks(got, mavlink.MAV_CMD_INJECT_FAILURE) == [mavlink.MAV_RESULT_ACCEPTED]
    for msg_id, name in ((mavlink.MAVLINK_MSG_ID_ODOMETRY, "ODOMETRY"),
                         (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, "LOCAL_POSITION_NED")):
        got = _ask(v, peer, mavlink.MAV_CMD_REQUEST_MESSAGE, msg_id)
        assert _acks(got, mavlink.MAV_CMD_REQUEST_MESSAGE) == [mavlink.MAV_RESULT_FAILED]
        assert [m.text for m in of_type(got, "STATUSTEXT")] == [f"{name}: nothing to report now"]
        assert not of_type(got, name)


def test_odometry_streams_at_the_interval_asked_and_is_off_by_default(vehicle):
    v, peer = vehicle
    state = _flying_east(v)
    for _ in range(20):
        _tick(v, state)
    assert "ODOMETRY" not in {m.get_type() for m in peer.pump(0.3)}     # PX4: 30 Hz; here off
    got = _ask(v, peer, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ODOMETRY,
               50_000)
    assert _acks(got, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL) == [mavlink.MAV_RESULT_ACCEPTED]
    assert of_type(got, "MESSAGE_INTERVAL")[0].interval_us == 50_000
    t0 = v.clock.t
    while v.clock.t < t0 + 2.0 - 1e-9:
        _tick(v, state)
    odoms = of_type(peer.pump(0.5), "ODOMETRY")
    assert len(odoms) in (40, 41)                                       # 20 Hz for 2 s


def test_gps_global_origin_is_the_local_frames_origin_and_cannot_be_set(vehicle):
    v, peer = vehicle
    ltp = v.ltp
    got = _ask(v, peer, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
    assert _acks(got, mavlink.MAV_CMD_REQUEST_MESSAGE) == [mavlink.MAV_RESULT_ACCEPTED]
    origin, = of_type(got, "GPS_GLOBAL_ORIGIN")
    assert (origin.latitude, origin.longitude, origin.altitude) == (
        round(ltp.lat * 1e7), round(ltp.lon * 1e7), round(ltp.alt * 1000))
    assert origin.time_usec == int(v.clock.unix_at_boot * 1e6)
    # SET_GPS_GLOBAL_ORIGIN (MAVSDK's set_gps_global_origin sends the message): a clear no
    peer.send(peer.mav.set_gps_global_origin_encode(v.opts.sysid, 470000000, 80000000, 500000))
    for _ in range(100):
        if v.conn.poll():
            break
        time.sleep(0.01)
    v.conn.flush()
    texts = [m.text for m in of_type(peer.pump(0.3), "STATUSTEXT")]
    assert texts == ["Global origin refused: fixed by --home"]
    # ... and its command (MAV_CMD_DO_SET_GLOBAL_ORIGIN, 611, QGC's first try): DENIED, why
    got = _ask(v, peer, 611, 0, 0, 0, 0, 47.0, 8.0, 500.0)
    assert _acks(got, 611) == [mavlink.MAV_RESULT_DENIED]
    assert [m.text for m in of_type(got, "STATUSTEXT")] == [
        "Global origin refused: fixed by --home"]
    assert (v.ltp.lat, v.ltp.lon, v.ltp.alt) == (ltp.lat, ltp.lon, ltp.alt)


def test_flight_information_times_arming_and_takeoff_and_counts_flights():
    """FLIGHT_INFORMATION as the message defines it: times since boot (us; its *_utc names
    are historical), 0 until they happen; flight_uuid the flight number since boot. A real
    flight at --speedup 10, asked by REQUEST_MESSAGE and streamed by SET_MESSAGE_INTERVAL."""
    iv = InProcVehicle()
    client = Peer(iv)
    try:
        client.heartbeat()
        client.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_FLIGHT_INFORMATION)
        before = client.wait(lambda m: m.get_type() == "FLIGHT_INFORMATION")
        assert (before.arming_time_utc, before.takeoff_time_utc, before.flight_uuid,
                before.landing_time) == (0, 0, 0, 0)
        client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        client.wait(lambda m: m.get_type() == "HEARTBEAT"
                    and m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED, wall=30)
        nan = math.nan
        client.command(mavlink.MAV_CMD_NAV_TAKEOFF, nan, nan, nan, nan, nan, nan, nan)
        client.wait(lambda m: m.get_type() == "EXTENDED_SYS_STATE"
                    and m.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR, wall=30)
        client.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                       mavlink.MAVLINK_MSG_ID_FLIGHT_INFORMATION, 1_000_000)
        ack = client.wait(lambda m: m.get_type() == "COMMAND_ACK"
                          and m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        client.wait(lambda m: m.get_type() == "FLIGHT_INFORMATION")     # the first, at once
        info = client.wait(lambda m: m.get_type() == "FLIGHT_INFORMATION", wall=5)
        assert info.flight_uuid == 1
        assert 0 < info.arming_time_utc < info.takeoff_time_utc < info.time_boot_ms * 1000
        assert info.takeoff_time_utc - info.arming_time_utc < 5_000_000    # takeoff at once
        assert info.landing_time == 0
    finally:
        client.close()
        iv.stop()


def test_flight_information_after_a_touch_and_go_times_the_new_takeoff():
    """A landing without disarming, then a new takeoff (a touch-and-go): as PX4's commander,
    which sets vehicle_status.takeoff_time at every takeoff it detects while armed, the
    takeoff time is the new takeoff's and the landing time 0 again (this flight has not
    landed); the arming time and the flight number stay (there was no new arming)."""
    iv = InProcVehicle(params={"COM_DISARM_LAND": -1.0})     # no disarm after landing
    client = Peer(iv)
    nan = math.nan

    def landed_state(state):
        client.wait(lambda m: m.get_type() == "EXTENDED_SYS_STATE"
                    and m.landed_state == state, wall=60)

    def info():
        client.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_FLIGHT_INFORMATION)
        return client.wait(lambda m: m.get_type() == "FLIGHT_INFORMATION")
    try:
        client.heartbeat()
        client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        client.wait(lambda m: m.get_type() == "HEARTBEAT"
                    and m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED, wall=30)
        client.command(mavlink.MAV_CMD_NAV_TAKEOFF, nan, nan, nan, nan, nan, nan, nan)
        landed_state(mavlink.MAV_LANDED_STATE_IN_AIR)
        first = info()
        client.command(mavlink.MAV_CMD_NAV_LAND, nan, nan, nan, nan, nan, nan, nan)
        landed_state(mavlink.MAV_LANDED_STATE_ON_GROUND)
        down = info()
        assert down.takeoff_time_utc == first.takeoff_time_utc > 0
        assert first.takeoff_time_utc < down.landing_time * 1000 < down.time_boot_ms * 1000
        client.command(mavlink.MAV_CMD_NAV_TAKEOFF, nan, nan, nan, nan, nan, nan, nan)
        landed_state(mavlink.MAV_LANDED_STATE_IN_AIR)
        again = info()
        assert (again.flight_uuid, again.arming_time_utc) == (1, first.arming_time_utc)
        assert down.landing_time * 1000 < again.takeoff_time_utc < again.time_boot_ms * 1000
        assert again.landing_time == 0
    finally:
        client.close()
        iv.stop()


def _isa(alt):
    """(hPa, degC) of the standard atmosphere at alt m AMSL, written out here."""
    kelvin = 288.15 - 0.0065 * alt
    return 1013.25 * (kelvin / 288.15) ** 5.255877, kelvin - 273.15


def test_highres_imu_is_the_plants_specific_force_and_rates_on_request():
    """HIGHRES_IMU (PX4 streams it; MAVSDK's set_rate_imu/imu read it): off by default, at the
    interval asked. A real flight at --speedup 10: on the ground and at hover the accelerometer
    reads the specific force (0, 0, -9.81) in the body FRD frame, while the takeoff climbs
    faster its z is below that (thrust above the weight); gyro the body rates, the magnetometer
    the simple field turned by the heading, pressure and temperature the standard atmosphere's
    at the altitude."""
    iv = InProcVehicle()
    client = Peer(iv)
    imu = lambda m: m.get_type() == "HIGHRES_IMU"    # noqa: E731
    nan = math.nan
    try:
        client.heartbeat()
        assert not any(imu(m) for m in client.pump(0.5))
        client.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_HIGHRES_IMU,
                       20_000)
        ack = client.wait(lambda m: m.get_type() == "COMMAND_ACK"
                          and m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        ground = client.wait(imu)
        assert ground.fields_updated == 0x1FFF
        assert (ground.xacc, ground.yacc) == (0.0, 0.0) and ground.zacc == pytest.approx(-9.81)
        client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        client.wait(lambda m: m.get_type() == "HEARTBEAT"
                    and m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED, wall=30)
        client.command(mavlink.MAV_CMD_NAV_TAKEOFF, nan, nan, nan, nan, nan, nan, nan)
        climb = []
        end = time.monotonic() + 3.0           # 30 s simulated: the climb, then the hover
        while time.monotonic() < end:
            client.heartbeat()                 # 2 s simulated apart: the peer stays live
            climb += [m for m in client.pump(0.2) if imu(m)]
        assert len(climb) > 500
        assert min(m.zacc for m in climb) < -9.81 - 0.5     # accelerating upwards
        pos = client.wait(lambda m: m.get_type() == "GLOBAL_POSITION_INT")
        att = client.wait(lambda m: m.get_type() == "ATTITUDE")
        hover = client.wait(imu)
        assert abs(pos.vz) <= 2 and pos.relative_alt > 2000            # holding, in the air
        assert hover.zacc == pytest.approx(-9.81, abs=0.05)
        assert abs(hover.xacc) < 0.05 and abs(hover.yacc) < 0.05
        assert max(abs(hover.xgyro - att.rollspeed), abs(hover.ygyro - att.pitchspeed),
                   abs(hover.zgyro - att.yawspeed)) < 0.01
        cy, sy = math.cos(att.yaw), math.sin(att.yaw)          # level: the field turned by yaw
        assert (hover.xmag, hover.ymag, hover.zmag) == pytest.approx(
            (0.2 * cy, -0.2 * sy, 0.4), abs=2e-3)
        alt = pos.alt / 1000.0
        hpa, degc = _isa(alt)
        assert hover.pressure_alt == pytest.approx(alt, abs=0.05)
        assert hover.abs_pressure == pytest.approx(hpa, abs=0.01)
        assert hover.temperature == pytest.approx(degc, abs=0.01)
        assert 0.0 <= hover.diff_pressure < 0.001                        # hPa: nearly still
    finally:
        client.close()
        iv.stop()

"""A real MAVSDK client (the native `mavsdk` package) flies the vehicle like PX4 SITL.

Discover, health, takeoff altitude through the param protocol, arm, takeoff, a 5 m offboard
square at alpha = 0.6 ending within 10 cm of every corner, land, disarmed; at --speedup 5 and
10 (MAVSDK's 20 Hz of wall-time setpoints are then 2 Hz of simulated time, PX4's minimum).
"""
import math
import time

import pytest
from conftest import poll

mavsdk = pytest.importorskip("mavsdk")
from mavsdk.plugins.action import Action  # noqa: E402
from mavsdk.plugins.offboard import Offboard, PositionNedYaw  # noqa: E402
from mavsdk.plugins.telemetry import Telemetry  # noqa: E402

ALT = 3.0
CORNERS = [(5.0, 0.0), (5.0, 5.0), (0.0, 5.0), (0.0, 0.0)]


@pytest.mark.parametrize("drone", ["5", "10"], indirect=True)
def test_mavsdk_flies_takeoff_offboard_square_and_land(drone):
    v, system = drone
    tel, action, offboard = Telemetry(system), Action(system), Offboard(system)
    poll(tel.health_all_ok, 180, "health_all_ok")   # generous: a cold numba cache compiles
    action.set_takeoff_altitude(ALT)                       # PARAM_SET MIS_TAKEOFF_ALT
    assert action.get_takeoff_altitude() == pytest.approx(ALT)

    action.arm()
    poll(tel.armed, 5, "armed")
    action.takeoff()
    poll(lambda: tel.in_air() and -tel.position_velocity_ned().position.down_m > ALT - 0.1,
         30, "takeoff altitude")

    offboard.set_position_ned(PositionNedYaw(0.0, 0.0, -ALT, 0.0))
    offboard.start()
    errors = []
    for north, east in CORNERS:
        offboard.set_position_ned(PositionNedYaw(north, east, -ALT, 0.0))

        def settled():
            pv = tel.position_velocity_ned()
            p, vel = pv.position, pv.velocity
            err = math.dist((p.north_m, p.east_m, p.down_m), (north, east, -ALT))
            speed = math.hypot(vel.north_m_s, vel.east_m_s, vel.down_m_s)
            return err if err < 0.1 and speed < 0.05 else None

        poll(settled, 30, f"corner ({north}, {east})")
        time.sleep(0.2)    # one more simulated second at the corner
        p = tel.position_velocity_ned().position
        errors.append(math.dist((p.north_m, p.east_m, p.down_m), (north, east, -ALT)))
    print("corner errors (m):", ", ".join(f"{e:.4f}" for e in errors))
    assert max(errors) < 0.10
    assert abs(tel.attitude_euler().yaw_deg) < 2.0

    offboard.stop()
    action.land()
    poll(lambda: not tel.armed(), 60, "disarmed after landing")
    assert not tel.in_air()
    assert abs(tel.position_velocity_ned().position.down_m) < 0.05
    assert v.alive()


def test_mavsdk_params_goto_body_velocity_and_return_to_launch(drone):
    from mavsdk.plugins.offboard import VelocityBodyYawspeed
    from mavsdk.plugins.param import Param

    v, system = drone
    tel, action, offboard, param = (Telemetry(system), Action(system), Offboard(system),
                                    Param(system))
    poll(tel.health_all_ok, 180, "health_all_ok")
    # The whole table through MAVSDK's param plugin (PX4 bytewise integers).
    everything = param.get_all_params()
    names = {p.name for p in everything.float_params} | {p.name for p in everything.int_params}
    assert {"MIS_TAKEOFF_ALT", "FOS_K1_Z", "FOS_CTRL", "NAV_DLL_ACT"} <= names
    assert param.get_param_int("FOS_CTRL") == 0
    assert param.get_param_int("SYS_AUTOSTART") == 4001
    param.set_param_float("RTL_RETURN_ALT", 4.0)
    assert param.get_param_float("RTL_RETURN_ALT") == pytest.approx(4.0)

    action.arm()
    action.takeoff()
    poll(lambda: -tel.position_velocity_ned().position.down_m > 2.4, 30, "takeoff")
    home = tel.home()
    # goto_location: DO_REPOSITION as COMMAND_INT, AMSL altitude; ~4 m east.
    east_deg = 4.0 / (6371000.0 * math.cos(math.radians(home.latitude_deg)) * math.pi / 180)
    action.goto_location(home.latitude_deg, home.longitude_deg + east_deg,
                         home.absolute_altitude_m + 3.0, 90.0)

    def at_goto():
        p = tel.position_velocity_ned().position
        return math.dist((p.north_m, p.east_m, p.down_m), (0.0, 4.0, -3.0)) < 0.1

    poll(at_goto, 30, "goto location")
    poll(lambda: abs(tel.attitude_euler().yaw_deg - 90.0) < 2.0, 20, "yaw east")

    # Body velocity: forward while facing east moves east.
    offboard.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0))
    offboard.start()
    offboard.set_velocity_body(VelocityBodyYawspeed(1.0, 0.0, 0.0, 0.0))
    poll(lambda: tel.position_velocity_ned().position.east_m > 6.0, 20, "moving east")
    offboard.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0))
    p = tel.position_velocity_ned().position
    assert abs(p.north_m) < 0.2
    offboard.stop()

    action.return_to_launch()
    poll(lambda: not tel.armed(), 90, "landed and disarmed at home")
    p = tel.position_velocity_ned().position
    assert math.hypot(p.north_m, p.east_m) < 0.3 and abs(p.down_m) < 0.05


@pytest.mark.parametrize("drone", ["10"], indirect=True)
def test_mavsdk_offboard_flies_to_a_global_position_as_on_px4(drone):
    """offboard.set_position_global is SET_POSITION_TARGET_GLOBAL_INT, which PX4's offboard
    follows (it was ignored for the PX4 identity, so offboard was lost and the vehicle landed)."""
    from mavsdk.plugins.offboard import PositionGlobalYaw
    from vehicle.frames import LocalTangentPlane

    v, system = drone
    tel, action, offboard = Telemetry(system), Action(system), Offboard(system)
    poll(tel.health_all_ok, 180, "health_all_ok")
    action.set_takeoff_altitude(ALT)
    action.arm()
    action.takeoff()
    poll(lambda: -tel.position_velocity_ned().position.down_m > ALT - 0.1, 30, "takeoff")
    offboard.set_position_ned(PositionNedYaw(0.0, 0.0, -ALT, 0.0))
    offboard.start()
    lat, lon, _ = LocalTangentPlane(47.397742, 8.545594, 488.0).to_global(4.0, -2.0, 0.0)
    target = PositionGlobalYaw(lat, lon, 4.5, 0.0, PositionGlobalYaw.AltitudeType.REL_HOME)
    offboard.set_position_global(target)

    def there():
        p = tel.position_velocity_ned().position
        return math.dist((p.north_m, p.east_m, p.down_m), (4.0, -2.0, -4.5)) < 0.1

    poll(there, 30, "the global target")
    time.sleep(0.3)                                     # 3 simulated seconds: still there
    assert there() and tel.flight_mode().name == "OFFBOARD"
    offboard.stop()
    action.land()
    poll(lambda: not tel.armed(), 60, "disarmed after landing")


def test_mavsdk_sets_the_px4_parameters_ci_scripts_set(drone):
    """MAVSDK's set_param_* (PARAM_SET, then the PARAM_VALUE it waits for: without one it
    raises TIMEOUT after its retries) on each of them; read-only ones take the value in force."""
    from mavsdk.plugins.param import Param, ParamError

    v, system = drone
    tel, param = Telemetry(system), Param(system)
    poll(tel.health_all_ok, 180, "health_all_ok")
    ints = {"COM_OBL_RC_ACT": 5, "COM_RC_IN_MODE": 4, "NAV_RCL_ACT": 0, "CBRK_SUPPLY_CHK": 894281,
            "MAV_SYS_ID": v.sysid, "BAT1_N_CELLS": 4}
    floats = {"MPC_XY_CRUISE": 3.0, "MIS_DIST_1WP": 500.0, "RTL_DESCEND_ALT": 10.0}
    for name, value in ints.items():
        param.set_param_int(name, value)
        assert param.get_param_int(name) == value, name
    for name, value in floats.items():
        param.set_param_float(name, value)
        assert param.get_param_float(name) == pytest.approx(value), name
    param.set_param_int("COM_OBL_ACT", 2)              # PX4 <= 1.13: 2 return
    assert param.get_param_int("COM_OBL_RC_ACT") == 3  # PX4 >= 1.14: 3 return
    with pytest.raises(ParamError):                    # answered with the id in force
        param.set_param_int("MAV_SYS_ID", v.sysid + 1)
    assert param.get_param_int("MAV_SYS_ID") == v.sysid


def test_mavsdk_reads_odometry_the_origin_and_flight_information_as_from_px4(drone):
    """Messages PX4 serves and MAVSDK asks for: set_rate_odometry (SET_MESSAGE_INTERVAL 331)
    then odometry() is the vehicle's position; get_gps_global_origin (REQUEST_MESSAGE 49) is
    --home; subscribe_flight_information (an interval for 264) calls back with the arming and
    takeoff times; set_gps_global_origin (the SET_GPS_GLOBAL_ORIGIN message) changes nothing."""
    from mavsdk.plugins.action import ActionError
    from mavsdk.plugins.info import Info

    v, system = drone
    tel, action, info = Telemetry(system), Action(system), Info(system)
    poll(tel.health_all_ok, 180, "health_all_ok")
    origin = tel.get_gps_global_origin()
    assert (origin.latitude_deg, origin.longitude_deg) == (47.397742, 8.545594)   # --home
    assert origin.altitude_m == pytest.approx(488.0, abs=1e-3)
    with pytest.raises(ActionError):          # refused (a STATUSTEXT); MAVSDK times out
        action.set_gps_global_origin(47.0, 8.0, 500.0)
    assert tel.get_gps_global_origin().latitude_deg == 47.397742
    tel.set_rate_odometry(20.0)
    flights = []
    info.subscribe_flight_information(lambda *args: flights.append(args))   # (info, error)
    action.set_takeoff_altitude(ALT)
    action.arm()
    action.takeoff()
    poll(lambda: tel.in_air() and -tel.position_velocity_ned().position.down_m > ALT - 0.1,
         30, "takeoff altitude")
    odom, pos = tel.odometry(), tel.position_velocity_ned().position
    assert odom.time_usec > 0
    assert math.dist((odom.position_body.x_m, odom.position_body.y_m, odom.position_body.z_m),
                     (pos.north_m, pos.east_m, pos.down_m)) < 0.1
    assert odom.position_body.z_m < -(ALT - 0.2)
    assert odom.q.w == pytest.approx(1.0, abs=0.01)       # level, yaw 0
    time.sleep(0.5)                       # a FLIGHT_INFORMATION after the takeoff altitude
    fi = flights[-1][0]
    print(f"flight {fi.flight_uid}: {fi.duration_since_arming_ms} ms since arming, "
          f"{fi.duration_since_takeoff_ms} ms since takeoff, boot {fi.time_boot_ms} ms")
    assert fi.flight_uid == 1
    assert 0 < fi.duration_since_takeoff_ms < fi.duration_since_arming_ms < fi.time_boot_ms
    action.land()
    poll(lambda: not tel.armed(), 60, "disarmed after landing")


def test_mavsdk_acceleration_setpoint_accelerates_at_the_commanded_rate(drone):
    """offboard.set_acceleration_ned (SET_POSITION_TARGET_LOCAL_NED with only afx..afz used),
    which PX4 flies on a multicopter and this vehicle refused: 1 m/s^2 north after a position
    setpoint, in OFFBOARD, grows the north velocity at 1 m/s^2 (a line fitted to ODOMETRY's
    simulated time and velocity), the altitude held by afz 0. MPC_XY_VEL_MAX 10: the vehicle's
    speed limit (default 2 m/s) is not what is measured."""
    from mavsdk.plugins.offboard import AccelerationNed
    from mavsdk.plugins.param import Param

    v, system = drone
    tel, action, offboard = Telemetry(system), Action(system), Offboard(system)
    poll(tel.health_all_ok, 180, "health_all_ok")
    Param(system).set_param_float("MPC_XY_VEL_MAX", 10.0)
    action.set_takeoff_altitude(ALT)
    tel.set_rate_odometry(50.0)
    action.arm()
    action.takeoff()
    poll(lambda: tel.in_air() and -tel.position_velocity_ned().position.down_m > ALT - 0.1,
         30, "takeoff altitude")
    offboard.set_position_ned(PositionNedYaw(0.0, 0.0, -ALT, 0.0))
    offboard.start()
    poll(lambda: tel.flight_mode().name == "OFFBOARD", 10, "OFFBOARD")
    time.sleep(0.4)                                       # 2 simulated s holding the point
    offboard.set_acceleration_ned(AccelerationNed(1.0, 0.0, 0.0))
    samples = {}
    end = time.monotonic() + 10.0
    while time.monotonic() < end:
        odom = tel.odometry()                             # yaw 0: body x is north
        samples[odom.time_usec] = odom.velocity_body.x_m_s
        if odom.velocity_body.x_m_s > 2.6:
            break
        time.sleep(0.01)
    down = tel.position_velocity_ned().position.down_m
    offboard.set_position_ned(PositionNedYaw(*_here(tel), -ALT, 0.0))
    # past the first 0.3 m/s (the reference's shaping takes the step) and below 2.5 m/s
    # (faster, the loop's tracking lags: 0.93 m/s^2 from 1 to 4 m/s)
    fit = sorted((t * 1e-6, vx) for t, vx in samples.items() if 0.3 < vx < 2.5)
    assert len(fit) > 10, samples
    n, st = len(fit), sum(t for t, _ in fit) / len(fit)
    sv = sum(vx for _, vx in fit) / n
    rate = sum((t - st) * (vx - sv) for t, vx in fit) / sum((t - st) ** 2 for t, _ in fit)
    print(f"north acceleration {rate:.3f} m/s^2 over {fit[-1][0] - fit[0][0]:.2f} s; "
          f"down {down:.3f} m")
    assert rate == pytest.approx(1.0, abs=0.1)
    assert abs(down + ALT) < 0.3
    assert tel.flight_mode().name == "OFFBOARD"
    offboard.stop()
    action.land()
    poll(lambda: not tel.armed(), 60, "disarmed after landing")


def _here(tel):
    p = tel.position_velocity_ned().position
    return p.north_m, p.east_m


def test_mavsdk_reads_the_imu_as_from_px4(drone):
    """set_rate_imu (SET_MESSAGE_INTERVAL 105) then imu() and subscribe_imu read HIGHRES_IMU:
    on the ground the accelerometer reads (0, 0, -9.81) m/s^2 in FRD, level at yaw 0 the
    magnetometer the simple field (0.2, 0, 0.4) gauss, the standard atmosphere's temperature at
    --home's 488 m; while the takeoff climbs faster, down is below -9.81 (thrust above the
    weight)."""
    v, system = drone
    tel, action = Telemetry(system), Action(system)
    poll(tel.health_all_ok, 180, "health_all_ok")
    tel.set_rate_imu(50.0)
    poll(lambda: tel.imu().timestamp_us > 0, 10, "an IMU reading")
    imu = tel.imu()
    acc, mag = imu.acceleration_frd, imu.magnetic_field_frd
    assert (acc.forward_m_s2, acc.right_m_s2) == (0.0, 0.0)
    assert acc.down_m_s2 == pytest.approx(-9.81, abs=1e-5)
    assert imu.angular_velocity_frd.down_rad_s == 0.0
    assert (mag.forward_gauss, mag.right_gauss, mag.down_gauss) == pytest.approx(
        (0.2, 0.0, 0.4), abs=1e-6)
    assert imu.temperature_degc == pytest.approx(15.0 - 0.0065 * 488.0, abs=0.01)
    downs = []
    tel.subscribe_imu(lambda reading, _: downs.append(reading.acceleration_frd.down_m_s2))
    action.set_takeoff_altitude(ALT)
    action.arm()
    action.takeoff()
    poll(lambda: tel.in_air() and -tel.position_velocity_ned().position.down_m > ALT - 0.1,
         30, "takeoff altitude")
    print(f"{len(downs)} readings, down {min(downs):.3f} .. {max(downs):.3f} m/s^2")
    assert min(downs) < -9.81 - 0.5
    action.land()
    poll(lambda: not tel.armed(), 60, "disarmed after landing")

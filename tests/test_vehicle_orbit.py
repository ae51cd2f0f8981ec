"""MAV_CMD_DO_ORBIT as PX4 SITL flies it (nav/orbit.py, commander._cmd_orbit): the circle
measured from LOCAL_POSITION_NED (radius error, angular speed, heading), HEARTBEAT's
POSCTL/ORBIT custom_mode, ORBIT_EXECUTION_STATUS while orbiting, the refusals (each with its
STATUSTEXT, changing nothing), the ArduPilot personality's refusal, and MAVSDK's do_orbit.
"""
import math
import time

import pytest

from conftest import LOITER, Client, mavlink, poll
from vehicle.frames import LocalTangentPlane

NAN = float("nan")
ORBIT = (3 << 16) | (1 << 24)            # PX4 main mode POSCTL, sub mode ORBIT
HOME = LocalTangentPlane(47.397742, 8.545594, 488.0)    # the vehicle's default --home


def _orbit_int(client, *p, frame=mavlink.MAV_FRAME_GLOBAL_INT):
    """DO_ORBIT as COMMAND_INT (MAVSDK's form): p = radius, speed, yaw, lat, lon, alt;
    a NaN lat/lon goes as INT32_MAX. Returns the COMMAND_ACK."""
    r, v, yaw, lat, lon, alt = p
    x = 0x7FFFFFFF if math.isnan(lat) else round(lat * 1e7)
    y = 0x7FFFFFFF if math.isnan(lon) else round(lon * 1e7)
    client.acks.clear()
    client.mav.mav.command_int_send(client.sysid, 1, frame, mavlink.MAV_CMD_DO_ORBIT, 0, 0,
                                    r, v, yaw, NAN, x, y, alt)
    return client.wait(lambda m: m.get_type() == "COMMAND_ACK"
                       and m.command == mavlink.MAV_CMD_DO_ORBIT, 5.0, "DO_ORBIT ack")


def _track(client, sim_seconds, centre):
    """(t, bearing from centre unwrapped, distance, down, yaw) samples over `sim_seconds`."""
    out, last_yaw = [], None
    end = client.t + sim_seconds
    while client.t < end:
        m = client.recv(1.0)
        if m is None or m.get_srcSystem() != client.sysid:
            continue
        if m.get_type() == "ATTITUDE":
            last_yaw = m.yaw
        elif m.get_type() == "LOCAL_POSITION_NED" and last_yaw is not None:
            dx, dy = m.x - centre[0], m.y - centre[1]
            b = math.atan2(dy, dx)
            if out:
                b = out[-1][1] + math.remainder(b - out[-1][1], 2 * math.pi)
            out.append((m.time_boot_ms / 1000.0, b, math.hypot(dx, dy), m.z, last_yaw))
    return out


def _rate(samples):
    """Least-squares slope of the bearing (rad/s)."""
    n = len(samples)
    mt = sum(s[0] for s in samples) / n
    mb = sum(s[1] for s in samples) / n
    return (sum((s[0] - mt) * (s[1] - mb) for s in samples)
            / sum((s[0] - mt) ** 2 for s in samples))


def _fly(client):
    client.heartbeat()
    client.takeoff()
    client.sim_sleep(3.0)


def test_orbit_flies_its_circle_then_a_new_one_and_leaves_on_a_mode_change(client):
    _fly(client)
    lat, lon, _ = HOME.to_global(4.0, 0.0, 0.0)
    ack = _orbit_int(client, 3.0, 1.5, 0, lat, lon, 488.0 + 4.0)   # 4 m up, clockwise
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert client.wait_type("HEARTBEAT", lambda m: m.custom_mode == ORBIT).custom_mode == ORBIT
    st = client.wait_type("ORBIT_EXECUTION_STATUS")
    assert st.radius == pytest.approx(3.0)
    assert st.frame == mavlink.MAV_FRAME_GLOBAL
    assert (st.x, st.y) == (round(lat * 1e7), round(lon * 1e7))
    assert st.z == pytest.approx(492.0, abs=1e-3)

    # approach, climb and the speed ramp: the reference (10 Hz) never steps
    targets, end = [], client.t + 10.0
    while client.t < end:
        m = client.recv(1.0)
        if m is not None and m.get_type() == "POSITION_TARGET_LOCAL_NED":
            targets.append((m.time_boot_ms / 1000.0, (m.vx, m.vy, m.vz)))
    dv = max(math.dist(a[1], b[1]) / (b[0] - a[0]) for a, b in zip(targets, targets[1:]))
    print(f"largest reference acceleration {dv:.2f} m/s^2")
    # the 1 m/s^2 ramps (horizontal and the climb at once) and 1.5^2 / 3 going round, over
    # 10 Hz samples: a step of the speed (1.5 m/s in one sample) would read 15 m/s^2
    assert dv < 2.5
    s = _track(client, 14.0, (4.0, 0.0))
    radius_err = max(abs(d - 3.0) for _, _, d, _, _ in s)
    alt_err = max(abs(z + 4.0) for _, _, _, z, _ in s)
    omega = _rate(s)
    # the front to the centre: yaw = bearing + pi
    yaw_err = max(abs(math.remainder(y - (b + math.pi), 2 * math.pi)) for _, b, _, _, y in s)
    print(f"cw: radius error {radius_err:.3f} m, altitude {alt_err:.3f} m, "
          f"omega {omega:.4f} rad/s (0.5), yaw error {math.degrees(yaw_err):.1f} deg")
    assert radius_err < 0.05
    assert alt_err < 0.05
    assert omega == pytest.approx(0.5, rel=0.01)
    # the heading turns with the circle: the Reference feeds v/r forward as PX4's yawspeed
    # setpoint (measured 0.1 deg; without it the command filter trailed by ~0.6 s, 19 deg)
    assert yaw_err < math.radians(1)
    seen, start = 0, client.t                # PX4's onboard rate, 5 Hz
    while client.t < start + 4.0:
        m = client.recv(1.0)
        seen += m is not None and m.get_type() == "ORBIT_EXECUTION_STATUS"
    assert seen / 4.0 == pytest.approx(5.0, rel=0.2)

    # COMMAND_LONG while orbiting: counter-clockwise 2 m, the heading held; NaN speed, centre
    # and altitude keep those flown (MAVLink: the current centre when already orbiting)
    yaw0 = client.wait_type("ATTITUDE").yaw
    ack = client.command(mavlink.MAV_CMD_DO_ORBIT, -2.0, NAN, 1, NAN, NAN, NAN, NAN)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    st = client.wait_type("ORBIT_EXECUTION_STATUS", lambda m: m.radius < 0)
    assert st.radius == pytest.approx(-2.0)
    assert (st.x, st.y) == (round(lat * 1e7), round(lon * 1e7))
    client.sim_sleep(8.0)
    s = _track(client, 10.0, (4.0, 0.0))
    radius_err = max(abs(d - 2.0) for _, _, d, _, _ in s)
    omega = _rate(s)
    yaw_err = max(abs(math.remainder(y - yaw0, 2 * math.pi)) for *_, y in s)
    print(f"ccw: radius error {radius_err:.3f} m, omega {omega:.4f} rad/s (-0.75), "
          f"heading error {math.degrees(yaw_err):.2f} deg")
    assert radius_err < 0.05
    assert omega == pytest.approx(-0.75, rel=0.01)
    assert yaw_err < math.radians(3)

    assert client.set_mode(4, 3).result == mavlink.MAV_RESULT_ACCEPTED    # AUTO.LOITER
    client.wait_type("HEARTBEAT", lambda m: m.custom_mode == LOITER)
    client.drain()
    client.last.pop("ORBIT_EXECUTION_STATUS", None)
    client.sim_sleep(2.0)
    assert "ORBIT_EXECUTION_STATUS" not in client.last


REFUSALS = [   # (radius, speed, yaw, result, text)
    (0.5, 1.0, 0, mavlink.MAV_RESULT_DENIED, "Orbit radius limit exceeded: 0.5 m, use 1..1000"),
    (-1500.0, 1.0, 0, mavlink.MAV_RESULT_DENIED, "Orbit radius limit exceeded: 1500 m"),
    (0.0, 1.0, 0, mavlink.MAV_RESULT_DENIED, "Orbit radius limit exceeded: 0 m"),
    (5.0, 12.0, 0, mavlink.MAV_RESULT_DENIED, "Orbit speed 12 m/s: use 0..2 (MPC_XY_VEL_MAX"),
    (5.0, -1.0, 0, mavlink.MAV_RESULT_DENIED, "Orbit speed -1 m/s: use 0..2"),
    (5.0, math.inf, 0, mavlink.MAV_RESULT_DENIED, "Command 34: param2 is infinite"),
    (5.0, 1.0, 2, mavlink.MAV_RESULT_DENIED, "Orbit yaw 2 uncontrolled"),
    (5.0, 1.0, 4, mavlink.MAV_RESULT_DENIED, "Orbit yaw 4 RC controlled"),
    (5.0, 1.0, 7, mavlink.MAV_RESULT_DENIED, "Orbit yaw behaviour 7 unknown"),
]


def test_orbit_refusals_say_why_and_change_nothing(client):
    client.heartbeat()
    ack = client.command(mavlink.MAV_CMD_DO_ORBIT, 5.0, 1.0, 0, NAN, NAN, NAN, NAN)
    assert ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert "Orbit command rejected: not flying" in client.texts
    client.takeoff()
    client.sim_sleep(2.0)
    before = client.position()
    for radius, speed, yaw, result, text in REFUSALS:
        client.texts.clear()
        ack = client.command(mavlink.MAV_CMD_DO_ORBIT, radius, speed, yaw, NAN, NAN, NAN, NAN)
        assert ack.result == result, (radius, speed, yaw)
        assert any(t.startswith(text) for t in client.texts), (text, client.texts)
    ack = _orbit_int(client, 5.0, 1.0, 0, 95.0, 8.5, NAN)
    assert ack.result == mavlink.MAV_RESULT_DENIED
    ack = _orbit_int(client, 5.0, 1.0, 0, NAN, NAN, NAN, frame=mavlink.MAV_FRAME_LOCAL_NED)
    assert ack.result == mavlink.MAV_RESULT_DENIED
    client.drain()
    client.last.pop("ORBIT_EXECUTION_STATUS", None)
    client.sim_sleep(2.0)
    assert client.mode() == LOITER
    assert "ORBIT_EXECUTION_STATUS" not in client.last
    assert math.dist(before, client.position()) < 0.05


def test_a_tick_of_no_time_leaves_the_orbit_where_it_is_in_either_phase():
    """dt 0 (nothing to divide by): the approach, as the circle, moves nothing and feeds
    forward no acceleration."""
    from vehicle.nav.base import Situation
    from vehicle.nav.orbit import Orbit
    from vehicle.state import NedState
    s0 = NedState(position=(0.0, 0.0, -5.0), velocity=(0.0, 0.0, 0.0), roll=0.0, pitch=0.0,
                  yaw=0.0, rates=(0.0, 0.0, 0.0), quaternion=(1.0, 0.0, 0.0, 0.0), armed=True)
    o = Orbit({"MPC_Z_VEL_MAX": 1.0, "MPC_XY_CRUISE": 5.0, "MPC_YAWRAUTO_MAX": 45.0})
    prev = o.enter(s0, None)
    o.command((20.0, 0.0), -5.0, 5.0, 1.0, 0, 0.0)
    ref = o.reference(Situation(s0, 0.0, prev, 0.0, True, False, (0.0, 0.0, 0.0)))
    assert not o.circling
    assert ref.position == (0.0, 0.0, -5.0) and ref.acceleration == (0.0, 0.0, 0.0)
    o.command((5.0, 0.0), -5.0, 5.0, 1.0, 0, 0.0)     # the reference is on this circle
    ref = o.reference(Situation(s0, 0.0, prev, 0.0, True, False, (0.0, 0.0, 0.0)))
    assert o.circling
    assert ref.position == pytest.approx((0.0, 0.0, -5.0), abs=1e-12)
    assert ref.acceleration == (0.0, 0.0, 0.0)


def test_ardupilot_refuses_do_orbit_naming_circle_mode(start_vehicle):
    c = Client(start_vehicle("--personality", "ardupilot"))
    c.heartbeat()
    ack = c.command(mavlink.MAV_CMD_DO_ORBIT, 5.0, 1.0, 0, NAN, NAN, NAN, NAN)
    assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED
    assert "DO_ORBIT unsupported: ArduCopter has CIRCLE mode" in c.texts


def test_mavsdk_do_orbit_circles_the_point(drone):
    pytest.importorskip("mavsdk")
    from mavsdk.plugins.action import Action, OrbitYawBehavior
    from mavsdk.plugins.telemetry import Telemetry
    v, system = drone
    tel, action = Telemetry(system), Action(system)
    poll(tel.health_all_ok, 180, "health_all_ok")
    action.arm()
    poll(tel.armed, 5, "armed")
    action.takeoff()
    poll(lambda: tel.in_air() and -tel.position_velocity_ned().position.down_m > 2.4,
         30, "takeoff altitude")
    lat, lon, _ = HOME.to_global(0.0, 3.0, 0.0)
    action.do_orbit(2.0, 1.0, OrbitYawBehavior.HOLD_FRONT_TO_CIRCLE_CENTER, lat, lon, 491.0)
    poll(lambda: abs(-tel.position_velocity_ned().position.down_m - 3.0) < 0.1, 30, "3 m up")
    time.sleep(2.0)                           # 10 simulated seconds at --speedup 5
    dist, bearings = [], []
    for _ in range(30):                       # 6 simulated seconds
        p = tel.position_velocity_ned().position
        dist.append(math.hypot(p.north_m - 0.0, p.east_m - 3.0))
        bearings.append(math.atan2(p.east_m - 3.0, p.north_m))
        time.sleep(0.04)
    print("MAVSDK orbit distances:", f"{min(dist):.3f}..{max(dist):.3f}")
    assert max(abs(d - 2.0) for d in dist) < 0.15
    assert max(bearings) - min(bearings) > 1.0           # it goes round


def test_a_geofence_breach_while_orbiting_holds_as_in_any_mode(client):
    client.heartbeat()
    client.mav.mav.param_set_send(client.sysid, 1, b"GF_MAX_HOR_DIST", 5.0,
                                  mavlink.MAV_PARAM_TYPE_REAL32)
    client.wait_type("PARAM_VALUE", lambda m: m.param_id == "GF_MAX_HOR_DIST")
    client.takeoff()
    lat, lon, _ = HOME.to_global(4.0, 0.0, 0.0)
    # as PX4, an orbit is not checked against the fence: the circle reaches 7 m from home
    assert _orbit_int(client, 3.0, 1.0, 0, lat, lon, NAN).result == mavlink.MAV_RESULT_ACCEPTED
    client.wait_type("HEARTBEAT", lambda m: m.custom_mode == ORBIT)
    client.wait_type("HEARTBEAT", lambda m: m.custom_mode == LOITER, wall=60.0)  # GF_ACTION 2
    assert any(t.startswith("Geofence breached") for t in client.texts), client.texts
    x, y, _ = client.position()
    assert 4.9 < math.hypot(x, y) < 5.6

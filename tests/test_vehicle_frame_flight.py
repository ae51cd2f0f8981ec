"""Frame conventions end to end: fly north, east, up, yaw east, then forward in the body frame,
and check where LOCAL_POSITION_NED, GLOBAL_POSITION_INT and ATTITUDE say the vehicle ended.

Inside, the science flies the paper's ENU/FLU frame; only vehicle/frames.py converts. A sign or
axis swap anywhere would end the vehicle in the wrong place here.
"""
import math
import time

import pytest

from conftest import OFFBOARD, Client, mavlink

HOME_LAT, HOME_LON, HOME_ALT = 47.397742, 8.545594, 488.0
M_PER_DEG_LAT = 6371000.0 * math.pi / 180.0
BODY_VELOCITY_YAWRATE = 1479     # MAVSDK's set_velocity_body type_mask


@pytest.fixture
def client(start_vehicle):
    """The vehicle at --speedup 10 with 5 simulated s of setpoint-loss tolerance: this client
    streams setpoints every 20 ms of wall time, and on a loaded machine one stall of 0.1 s wall
    would otherwise trip the failsafe (COM_OF_LOSS_T = 1 s) this test is not about."""
    c = Client(start_vehicle("--param", "COM_OF_LOSS_T=5"))
    c.heartbeat()
    return c


def fly_to(client, x, y, z, yaw, sim_seconds=10.0):
    """Stream a LOCAL_NED position+yaw setpoint for `sim_seconds` of simulated time."""
    end = client.t + sim_seconds
    while client.t < end:
        client.setpoint(x, y, z, yaw)
        client.pump(0.02)


def _offboard_at_takeoff(client):
    """Take off, stream the takeoff point (PX4 wants setpoints before OFFBOARD), switch."""
    client.takeoff()
    for _ in range(10):
        client.setpoint(0.0, 0.0, -2.5, 0.0)
        client.pump(0.02)
    assert client.set_mode(6).result == mavlink.MAV_RESULT_ACCEPTED


def test_north_east_up_and_yaw_east_end_where_they_should(client):
    _offboard_at_takeoff(client)

    fly_to(client, 4.0, 0.0, -2.5, 0.0)                       # north
    p = client.wait_type("LOCAL_POSITION_NED")
    assert (p.x, p.y, p.z) == pytest.approx((4.0, 0.0, -2.5), abs=0.05)
    g = client.wait_type("GLOBAL_POSITION_INT")
    assert (g.lat / 1e7 - HOME_LAT) * M_PER_DEG_LAT == pytest.approx(4.0, abs=0.05)
    assert g.lon / 1e7 == pytest.approx(HOME_LON, abs=2e-7)

    fly_to(client, 4.0, 3.0, -2.5, 0.0)                       # east
    p = client.wait_type("LOCAL_POSITION_NED")
    assert (p.x, p.y) == pytest.approx((4.0, 3.0), abs=0.05)
    g = client.wait_type("GLOBAL_POSITION_INT")
    east = (g.lon / 1e7 - HOME_LON) * M_PER_DEG_LAT * math.cos(math.radians(HOME_LAT))
    assert east == pytest.approx(3.0, abs=0.05)

    fly_to(client, 4.0, 3.0, -5.0, 0.0)                       # up
    p = client.wait_type("LOCAL_POSITION_NED")
    assert p.z == pytest.approx(-5.0, abs=0.05)
    g = client.wait_type("GLOBAL_POSITION_INT")
    assert g.relative_alt == pytest.approx(5000, abs=50)
    assert g.alt == pytest.approx((HOME_ALT + 5.0) * 1000, abs=50)

    fly_to(client, 4.0, 3.0, -5.0, math.pi / 2)               # yaw east
    a = client.wait_type("ATTITUDE")
    assert a.yaw == pytest.approx(math.pi / 2, abs=0.02)
    assert abs(a.roll) < 0.02 and abs(a.pitch) < 0.02
    g = client.wait_type("GLOBAL_POSITION_INT")
    assert g.hdg == pytest.approx(9000, abs=100)
    p = client.wait_type("LOCAL_POSITION_NED")
    assert (p.x, p.y, p.z) == pytest.approx((4.0, 3.0, -5.0), abs=0.05)

    # Forward at 1 m/s in the body frame for 2 s while facing east: 2 m further east.
    end = client.t + 2.0
    while client.t < end:
        client.setpoint(vx=1.0, mask=BODY_VELOCITY_YAWRATE, frame=mavlink.MAV_FRAME_BODY_NED)
        client.pump(0.02)
    end = client.t + 8.0
    while client.t < end:
        client.setpoint(vx=0.0, mask=BODY_VELOCITY_YAWRATE, frame=mavlink.MAV_FRAME_BODY_NED)
        client.pump(0.02)
    p = client.wait_type("LOCAL_POSITION_NED")
    assert p.x == pytest.approx(4.0, abs=0.1)
    assert p.y == pytest.approx(5.0, abs=0.3)
    assert p.z == pytest.approx(-5.0, abs=0.1)
    assert client.wait_type("HEARTBEAT").custom_mode == OFFBOARD


POS_YAWRATE = 1528      # position + yaw rate, yaw ignored


def test_an_offboard_yaw_rate_turns_the_heading_without_lag(client):
    # 0.5 rad/s clockwise from above, holding position: the heading follows the integrated
    # yaw setpoint (POSITION_TARGET_LOCAL_NED.yaw). Without the rate fed forward the command
    # filter trailed it by ~0.65 s (measured 19.0 degrees); a sign slip in frames would turn
    # it backwards.
    _offboard_at_takeoff(client)
    fly_to(client, 0.0, 0.0, -2.5, 0.0, sim_seconds=5.0)
    errors, rates, target, end = [], [], None, client.t + 14.0
    while client.t < end:
        client.setpoint(0.0, 0.0, -2.5, mask=POS_YAWRATE, yaw_rate=0.5)
        stop = time.monotonic() + 0.02
        while (left := stop - time.monotonic()) > 0.0:
            m = client.recv(left)
            if m is None or m.get_srcSystem() != client.sysid:
                continue
            if m.get_type() == "POSITION_TARGET_LOCAL_NED":
                target = (m.time_boot_ms / 1000.0, m.yaw)
            elif m.get_type() == "ATTITUDE" and target is not None and client.t > end - 8.0:
                want = target[1] + 0.5 * (m.time_boot_ms / 1000.0 - target[0])
                errors.append(math.remainder(m.yaw - want, 2 * math.pi))
                rates.append(m.yawspeed)
    worst = max(abs(e) for e in errors)
    print(f"{len(errors)} samples: heading error {math.degrees(worst):.2f} deg, yaw speed "
          f"{min(rates):.3f}..{max(rates):.3f} rad/s")
    assert len(errors) > 50
    assert worst < math.radians(1.0)        # measured 0.33 deg
    assert min(rates) > 0.49 and max(rates) < 0.51


POSITION_VELOCITY = 2496     # MAVSDK's set_position_velocity_ned: position, velocity, yaw


def test_a_held_position_with_velocity_setpoint_stays_at_its_position(client):
    """MAVSDK resends a held set_position_velocity_ned at 20 Hz with the same values. PX4
    holds the position with the velocity as feed-forward; here each new setpoint is where the
    reference starts again, and between two of them it moves on at the velocity. A repeated
    one used to be no new reference at all, so the reference ran on at 0.5 m/s from the first:
    5 m away after 10 s."""
    _offboard_at_takeoff(client)
    fly_to(client, 0.0, 0.0, -2.5, 0.0, sim_seconds=5.0)
    end = client.t + 10.0
    while client.t < end:
        client.setpoint(0.0, 0.0, -2.5, 0.0, vx=0.5, mask=POSITION_VELOCITY)
        client.pump(0.02)
    p = client.wait_type("LOCAL_POSITION_NED")
    print(f"held position + velocity setpoint: x {p.x:.3f} m, vx {p.vx:.3f} m/s")
    # PX4 settles where its position gain balances the feed-forward: 0.5 / MPC_XY_P 0.95 =
    # 0.53 m ahead; here 0.39 m (setpoints 0.2 simulated s apart at 10x)
    assert abs(p.x) < 1.0
    assert abs(p.vx) < 0.1
    assert abs(p.z + 2.5) < 0.1

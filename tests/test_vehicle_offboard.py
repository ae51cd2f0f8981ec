"""SET_POSITION_TARGET_LOCAL_NED semantics (offboard.parse_setpoint): type_mask bits, frames,
refusals. Pure: a message object and a vehicle state in, a LOCAL_NED Setpoint out."""
import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from vehicle.offboard import SetpointError, parse_setpoint
from vehicle.state import NedState

NAN = float("nan")
POS_YAW = 2552          # MAVSDK set_position_ned
VEL_YAW = 2503          # MAVSDK set_velocity_ned
BODY_VEL_YAWRATE = 1479  # MAVSDK set_velocity_body (frame 8)
POS_VEL_YAW = 2496      # position + velocity feed-forward + yaw
POS_VEL_ACC_YAW = 2048  # position + velocity and acceleration feed-forward + yaw


def state(x=10.0, y=20.0, z=-5.0, yaw=0.0):
    return NedState(position=(x, y, z), velocity=(0.0, 0.0, 0.0), roll=0.0, pitch=0.0,
                        yaw=yaw, rates=(0.0, 0.0, 0.0), quaternion=(1.0, 0.0, 0.0, 0.0),
                        armed=True)


def msg(mask, frame=mavlink.MAV_FRAME_LOCAL_NED, x=1.0, y=2.0, z=-3.0, vx=0.5, vy=-0.5, vz=0.1,
        afx=0.0, afy=0.0, afz=0.0, yaw=0.3, yaw_rate=0.2):
    return mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, frame, mask, x, y, z, vx, vy, vz, afx, afy, afz, yaw, yaw_rate)


def nan_equal(a, b):
    return all((math.isnan(p) and math.isnan(q)) or p == pytest.approx(q) for p, q in zip(a, b))


def test_position_and_yaw_ignores_velocity_and_yaw_rate():
    sp = parse_setpoint(msg(POS_YAW, vx=NAN, yaw_rate=NAN), state())
    assert sp.position == (1.0, 2.0, -3.0) and sp.yaw == 0.3
    assert all(math.isnan(v) for v in sp.velocity) and math.isnan(sp.yaw_rate)


def test_velocity_and_yaw_leaves_position_uncontrolled():
    sp = parse_setpoint(msg(VEL_YAW, x=NAN), state())
    assert all(math.isnan(p) for p in sp.position)
    assert sp.velocity == pytest.approx((0.5, -0.5, 0.1)) and sp.yaw == 0.3


def test_position_with_velocity_feed_forward():
    sp = parse_setpoint(msg(POS_VEL_YAW), state())
    assert sp.position == (1.0, 2.0, -3.0) and sp.velocity == pytest.approx((0.5, -0.5, 0.1))


def test_position_with_velocity_and_acceleration_feed_forward():
    sp = parse_setpoint(msg(POS_VEL_ACC_YAW, afx=0.2, afy=-0.1, afz=0.05), state())
    assert sp.acceleration == pytest.approx((0.2, -0.1, 0.05))
    assert sp.velocity == pytest.approx((0.5, -0.5, 0.1))


def test_body_acceleration_is_rotated_by_the_heading():
    sp = parse_setpoint(msg(POS_VEL_ACC_YAW, frame=mavlink.MAV_FRAME_BODY_NED, afx=1.0, afy=0.0,
                            afz=0.0), state(yaw=math.pi / 2))
    assert sp.acceleration == pytest.approx((0.0, 1.0, 0.0), abs=1e-12)


def test_yaw_rate_when_yaw_is_ignored():
    sp = parse_setpoint(msg(BODY_VEL_YAWRATE, yaw=NAN), state())       # LOCAL_NED frame
    assert math.isnan(sp.yaw) and sp.yaw_rate == pytest.approx(0.2)


def test_body_velocity_is_rotated_by_the_heading():
    # Facing east (yaw 90 deg), forward 1 m/s, right 0.5 m/s: east 1, south 0.5.
    sp = parse_setpoint(msg(BODY_VEL_YAWRATE, frame=mavlink.MAV_FRAME_BODY_NED, vx=1.0, vy=0.5,
                            vz=0.0), state(yaw=math.pi / 2))
    assert sp.velocity == pytest.approx((-0.5, 1.0, 0.0), abs=1e-12)
    assert sp.yaw_rate == pytest.approx(0.2)


def test_body_and_offset_positions_are_relative_to_the_vehicle():
    sp = parse_setpoint(msg(POS_YAW, frame=mavlink.MAV_FRAME_BODY_OFFSET_NED, x=2.0, y=0.0,
                            z=-1.0), state(yaw=math.pi / 2))
    assert sp.position == pytest.approx((10.0, 22.0, -6.0))
    sp = parse_setpoint(msg(POS_YAW, frame=mavlink.MAV_FRAME_LOCAL_OFFSET_NED, x=2.0, y=0.0,
                            z=-1.0), state(yaw=math.pi / 2))
    assert sp.position == pytest.approx((12.0, 20.0, -6.0))


def test_only_some_axes_given():
    sp = parse_setpoint(msg(4095 & ~4, z=-7.0), state())   # z position only
    assert nan_equal(sp.position, (NAN, NAN, -7.0))


@pytest.mark.parametrize("kwargs,why", [
    (dict(mask=POS_YAW, x=NAN), "x is nan"),
    (dict(mask=POS_YAW, yaw=math.inf), "yaw is inf"),
    (dict(mask=VEL_YAW, vz=NAN), "vz is nan"),
    (dict(mask=POS_YAW, z=2.0), "outside"),                      # below the ground
    (dict(mask=POS_YAW, x=2e4), "beyond"),
    (dict(mask=VEL_YAW, vx=50.0), "beyond"),
    (dict(mask=POS_VEL_ACC_YAW, afy=NAN), "afy is nan"),
    (dict(mask=POS_VEL_ACC_YAW, afz=100.0), "afz = 100.0"),
    (dict(mask=1 | 2 | 4 | 8 | 16 | 32 | 512 | 1024 | 2048), "force"),
    (dict(mask=0xFFF), "ignores everything"),
    (dict(mask=0xFFF & ~512), "ignores everything"),             # empty without FORCE
    (dict(mask=POS_YAW, frame=mavlink.MAV_FRAME_GLOBAL_INT), "frame"),
])
def test_bad_setpoints_are_refused_with_a_reason(kwargs, why):
    mask = kwargs.pop("mask")
    with pytest.raises(SetpointError, match=why):
        parse_setpoint(msg(mask, **kwargs), state())


def test_nan_in_an_ignored_field_is_fine():
    sp = parse_setpoint(msg(POS_YAW, vx=NAN, vy=NAN, vz=NAN, afx=NAN, yaw_rate=NAN), state())
    assert sp.position == (1.0, 2.0, -3.0)


# -- references from setpoints (Offboard.reference): the vehicle's Connection without links,
# its STATUSTEXTs read from the frames it sends (Connection.tap, as the tlog reads them) --------

ACC_ONLY = 1 | 2 | 4 | 8 | 16 | 32 | 1024 | 2048   # MAVSDK set_acceleration_ned
DT = 0.01


class Stand:
    """An Offboard on a Connection without links and a clock stepped by hand."""

    def __init__(self, s):
        from vehicle.clock import SimClock
        from vehicle.link import Connection
        from vehicle.offboard import Offboard
        self.conn = Connection([], sysid=1)
        self.frames = []
        self.conn.tap = self.frames.append
        self.clock = SimClock(DT, None)
        self.state = s
        self.off = Offboard(self.conn, self.clock, lambda: self.state)
        self.off.begin(s)

    def send(self, mask, **kwargs):
        self.off._on_setpoint(msg(mask, **kwargs), None)

    def tick(self):
        ref = self.off.reference(self.state, DT)
        self.clock.advance(1)
        return ref

    def texts(self):
        parser = mavlink.MAVLink(None)
        return [m.text for f in self.frames for m in [parser.decode(bytearray(f))]
                if m.get_type() == "STATUSTEXT"]


def moving(x=0.0, y=0.0, z=-5.0, vx=0.0, vy=0.0, vz=0.0):
    return NedState(position=(x, y, z), velocity=(vx, vy, vz), roll=0.0, pitch=0.0, yaw=0.0,
                    rates=(0.0, 0.0, 0.0), quaternion=(1.0, 0.0, 0.0, 0.0), armed=True)


def test_velocity_reference_stops_at_the_altitude_ceiling_and_says_so_once():
    # 0.5 m under the 1000 m ceiling, climbing at 5 m/s: the point may lead by 2 m, not past it.
    st = Stand(moving(z=-999.5))
    st.send(VEL_YAW, vx=0.0, vy=0.0, vz=-5.0, yaw=0.0)
    refs = [st.tick() for _ in range(300)]
    assert refs[-1].position[2] == -1000.0
    assert refs[-1].velocity[2] == 0.0           # no feed-forward through the ceiling
    assert st.texts() == ["Offboard: held at the 1000 m altitude limit"]
    st.send(VEL_YAW, vx=0.0, vy=0.0, vz=1.0, yaw=0.0)      # down: off the ceiling
    assert st.tick().position[2] > -1000.0
    st.send(VEL_YAW, vx=0.0, vy=0.0, vz=-5.0, yaw=0.0)     # a second stretch: said again
    for _ in range(50):
        st.tick()
    assert st.texts() == ["Offboard: held at the 1000 m altitude limit"] * 2


def test_velocity_reference_stops_at_the_horizontal_bound():
    st = Stand(moving(x=6000.0, y=7999.0))     # 10 km from the origin is (6000, 8000)
    st.send(1 | 2 | 4 | 8 | 64 | 128 | 256 | 2048, vy=5.0, vz=0.0, yaw=0.0)   # x held
    for _ in range(300):
        ref = st.tick()
    assert math.hypot(ref.position[0], ref.position[1]) == pytest.approx(10_000.0, abs=1e-9)
    assert ref.position[0] == 6000.0 and ref.position[1] == pytest.approx(8000.0, abs=1e-9)
    assert ref.velocity[:2] == (0.0, 0.0)
    assert st.texts() == ["Offboard: held at 10000 m from the origin"]


def test_acceleration_only_setpoint_is_taken():
    sp = parse_setpoint(msg(ACC_ONLY, afx=1.5, afy=-0.5, afz=0.25), state())
    assert sp.acceleration == pytest.approx((1.5, -0.5, 0.25))
    assert all(math.isnan(v) for v in sp.position + sp.velocity)
    assert math.isnan(sp.yaw) and math.isnan(sp.yaw_rate)


def test_acceleration_only_integrates_velocity_and_position_from_the_vehicles_velocity():
    # x, y accelerations and a z position mixed; x starts at the vehicle's 1 m/s.
    st = Stand(moving(vx=1.0))
    st.send(1 | 2 | 8 | 16 | 32 | 256 | 1024 | 2048, z=-7.0, afx=2.0, afy=-1.0)
    ref = st.tick()
    assert ref.velocity == pytest.approx((1.0 + 2.0 * DT, -1.0 * DT, 0.0), abs=1e-12)
    assert ref.acceleration == (2.0, -1.0, 0.0)
    assert ref.position[:2] == pytest.approx(((1.0 + 2.0 * DT) * DT, -1.0 * DT * DT), abs=1e-12)
    assert ref.position[2] == -7.0 and ref.yaw == 0.0   # yaw ignored: the heading is held
    for _ in range(99):      # the vehicle keeps up in speed, not in place: the lead is capped
        st.state = moving(vx=ref.velocity[0], vy=ref.velocity[1])
        ref = st.tick()
    assert ref.velocity[:2] == pytest.approx((1.0 + 2.0 * 100 * DT, -1.0 * 100 * DT), abs=1e-9)
    assert ref.position[0] == 2.0                # CARROT_LEAD ahead of the vehicle
    assert ref.position[1] == pytest.approx(-sum(k * DT * DT for k in range(1, 101)), abs=1e-9)


def test_acceleration_only_speed_is_capped_at_max_speed_and_then_not_fed_forward():
    from vehicle.offboard import MAX_SPEED
    st = Stand(moving())
    st.send(ACC_ONLY, afx=20.0, afy=0.0, afz=0.0)
    ref = st.tick()
    for _ in range(199):                         # 2 s at 20 m/s^2: 40 m/s wanted
        st.state = moving(vx=ref.velocity[0])    # the vehicle keeps up
        ref = st.tick()
    assert ref.velocity[0] == MAX_SPEED and ref.acceleration[0] == 0.0
    assert ref.velocity[2] == 0.0 and ref.position[2] == -5.0   # afz 0 from rest: holds


def test_acceleration_only_climb_stops_at_the_ceiling_and_winds_nothing_up():
    st = Stand(moving(z=-999.9))
    st.send(ACC_ONLY, afx=0.0, afy=0.0, afz=-3.0)
    for _ in range(100):
        ref = st.tick()
    assert ref.position[2] == -1000.0
    assert ref.velocity[2] == 0.0 and ref.acceleration[2] == 0.0
    assert st.texts() == ["Offboard: held at the 1000 m altitude limit"]
    st.send(ACC_ONLY, afx=0.0, afy=0.0, afz=1.0)  # down from the ceiling: from rest, not -30 m/s
    ref = st.tick()
    assert ref.velocity[2] == pytest.approx(1.0 * DT, abs=1e-12)


def test_acceleration_only_velocity_leads_the_vehicles_by_at_most_velocity_lead():
    # The vehicle cannot follow (its speed limit, MPC_XY_VEL_MAX, holds it at rest here): 10 s
    # at 1 m/s^2 must not wind the reference up to 10 m/s, or a braking command would take 10 s.
    from vehicle.offboard import VELOCITY_LEAD
    st = Stand(moving())
    st.send(ACC_ONLY, afx=1.0, afy=0.0, afz=0.0)
    for _ in range(1000):
        ref = st.tick()
    assert ref.velocity[0] == VELOCITY_LEAD
    assert ref.acceleration[0] == 1.0            # still the commanded acceleration
    st.send(ACC_ONLY, afx=-1.0, afy=0.0, afz=0.0)
    for _ in range(110):                         # braking reverses within VELOCITY_LEAD / 1 m/s^2
        ref = st.tick()
    assert ref.velocity[0] == pytest.approx(VELOCITY_LEAD - 1.1, abs=1e-9)


def test_a_new_offboard_stretch_starts_from_the_vehicles_velocity_again():
    st = Stand(moving())
    st.send(ACC_ONLY, afx=1.0, afy=0.0, afz=0.0)
    for _ in range(100):
        st.tick()
    st.off.begin(moving(vx=0.25))
    st.state = moving(vx=0.25)
    assert st.tick().velocity[0] == pytest.approx(0.25 + DT, abs=1e-12)


def test_acceleration_only_global_int_setpoint_is_taken():
    # SET_POSITION_TARGET_GLOBAL_INT with lat, lon and alt ignored: the same acceleration.
    st = Stand(moving())
    st.off.take_global(lambda lat, lon, alt: (0.0, 0.0, 0.0), lambda: 488.0)
    st.off._on_global(mavlink.MAVLink_set_position_target_global_int_message(
        0, 1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, ACC_ONLY, 0, 0, 0.0, 0.0, 0.0, 0.0,
        0.5, 0.0, -0.25, 0.0, 0.0), None)
    assert st.off.refused == 0
    assert st.off.setpoint.acceleration == pytest.approx((0.5, 0.0, -0.25))
    assert st.tick().velocity == pytest.approx((0.5 * DT, 0.0, -0.25 * DT), abs=1e-12)


POS_YAWRATE = 1528      # position + yaw rate (yaw ignored)
POS_YAW_YAWRATE = 504   # position + yaw + yaw rate


def test_a_yaw_rate_is_integrated_and_fed_forward_in_the_reference():
    st = Stand(state(yaw=0.1))
    st.send(POS_YAWRATE, yaw_rate=0.4)
    refs = [st.tick() for _ in range(10)]
    assert [r.yaw_rate for r in refs] == [0.4] * 10
    assert refs[-1].yaw == pytest.approx(0.1 + 0.4 * 10 * DT)
    # both: the angle is held and its rate not fed forward. The loop turns its yaw point at a
    # fed-forward rate until the next reference, and a setpoint held unchanged is one
    # reference (Plant skips repeats): yaw 0.5 with yaw_rate -0.3 would turn round and round.
    st.send(POS_YAW_YAWRATE, yaw=0.5, yaw_rate=-0.3)
    refs = [st.tick() for _ in range(50)]
    assert {(r.yaw, r.yaw_rate) for r in refs} == {(0.5, None)}
    st.send(POS_YAW, yaw=0.5)                            # no rate: none fed forward
    assert st.tick().yaw_rate is None

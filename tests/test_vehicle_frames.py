"""frames.py: the paper's ENU/FLU against MAVLink's NED/FRD, and the local tangent plane."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vehicle import frames

T_WORLD = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])   # ENU -> NED
T_BODY = np.diag([1.0, -1.0, -1.0])                                        # FRD -> FLU


def test_enu_north_is_ned_x():
    assert frames.enu_to_ned([0.0, 1.0, 0.0]).tolist() == [1.0, 0.0, 0.0]
    assert frames.enu_to_ned([1.0, 0.0, 0.0]).tolist() == [0.0, 1.0, 0.0]
    assert frames.enu_to_ned([0.0, 0.0, 2.0]).tolist() == [0.0, 0.0, -2.0]
    assert frames.ned_to_enu(frames.enu_to_ned([1.0, 2.0, 3.0])).tolist() == [1.0, 2.0, 3.0]


def test_yaw_east_is_ninety_degrees():
    # psi = 0 points east in the paper; MAVLink's yaw of east is +90 deg.
    assert frames.yaw_enu_to_ned(0.0) == pytest.approx(math.pi / 2)
    assert frames.yaw_enu_to_ned(math.pi / 2) == pytest.approx(0.0)
    assert frames.yaw_ned_to_enu(frames.yaw_enu_to_ned(0.3)) == pytest.approx(0.3)


@pytest.mark.parametrize("phi,theta,psi", [(0.1, 0.0, 0.0), (0.0, 0.2, 0.0), (0.0, 0.0, 0.7),
                                           (0.15, -0.25, 2.0), (-0.3, 0.4, -1.2)])
def test_euler_conversion_is_the_same_rotation(phi, theta, psi):
    R_enu_flu = frames.rotation_from_euler(phi, theta, psi)
    R_ned_frd = T_WORLD @ R_enu_flu @ T_BODY
    roll, pitch, yaw = frames.euler_enu_to_ned(phi, theta, psi)
    np.testing.assert_allclose(frames.rotation_from_euler(roll, pitch, yaw), R_ned_frd, atol=1e-12)


def test_quaternion_matches_rotation():
    roll, pitch, yaw = 0.2, -0.1, 1.0
    w, x, y, z = frames.quaternion_from_euler(roll, pitch, yaw)
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    np.testing.assert_allclose(R, frames.rotation_from_euler(roll, pitch, yaw), atol=1e-12)


def test_body_rates_flip_with_the_body_axes():
    assert frames.rates_flu_to_frd(0.1, 0.2, 0.3) == (0.1, -0.2, -0.3)


def test_tangent_plane_round_trip_and_scale():
    ltp = frames.LocalTangentPlane(47.397742, 8.545594, 488.0)
    lat, lon, alt = ltp.to_global(100.0, 0.0, 0.0)
    # Due north, 100 m is 100 / (R pi / 180) degrees of latitude.
    assert lat - 47.397742 == pytest.approx(100.0 / (frames.EARTH_RADIUS * math.pi / 180), rel=1e-9)
    assert lon == pytest.approx(8.545594, abs=1e-12)
    lat, lon, alt = ltp.to_global(100.0, -50.0, -10.0)
    assert lon < 8.545594 and alt == pytest.approx(498.0)
    n, e, d = ltp.to_local(lat, lon, alt)
    assert (n, e, d) == pytest.approx((100.0, -50.0, -10.0), abs=1e-6)


def test_the_plants_state_is_the_frames_conversions_of_its_loop_to_the_bit():
    """plant.state() is frames' conversions of its loop's kinematics (with enu_to_ned and
    rates_flu_to_frd written out): in a climbing, turning, tilted flight it gives exactly what
    the frames functions give."""
    from vehicle.plant import Plant
    from vehicle.state import Reference
    plant = Plant(alpha=0.6, dt=1e-3)
    plant.reset((0.0, 0.0, 0.0), 0.7)
    plant.armed = True
    plant.set_reference(Reference((3.0, -2.0, -5.0), 1.9))
    checked = 0
    for _ in range(30):
        plant.step(50)
        (x, y, z, phi, theta, psi), (vx, vy, vz, dphi, dtheta, dpsi) = plant.loop.kinematics()
        roll, pitch, yaw = frames.euler_enu_to_ned(phi, theta, psi)
        p, q, r = frames.euler_rates_to_body(phi, theta, dphi, dtheta, dpsi)
        s = plant.state()
        assert s.position == tuple(frames.enu_to_ned([x, y, z]).tolist())
        assert s.velocity == tuple(frames.enu_to_ned([vx, vy, vz]).tolist())
        assert (s.roll, s.pitch, s.yaw) == (roll, pitch, yaw)
        assert s.rates == frames.rates_flu_to_frd(p, q, r)
        assert s.quaternion == frames.quaternion_from_euler(roll, pitch, yaw)
        checked += abs(roll) > 1e-3 and abs(pitch) > 1e-3 and abs(r) > 1e-3
    assert checked >= 5          # the flight did tilt and turn


_PLANTS = []


def _plants():
    """Two Plants for every example (a ClosedLoop takes milliseconds to build): one before
    warm_up (state() runs _ned_state's Python body), one after (its compiled version)."""
    if not _PLANTS:
        from vehicle.plant import Plant
        _PLANTS.extend(Plant(alpha=0.6, dt=1e-3) for _ in range(2))
        _PLANTS[1].warm_up()
        assert _PLANTS[0]._read is None and _PLANTS[1]._read is not None
    return _PLANTS


_angle = st.floats(-math.pi, math.pi, allow_nan=False)
_rate = st.floats(-20.0, 20.0, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(phi=_angle, theta=st.floats(-1.5, 1.5), psi=_angle, dphi=_rate, dtheta=_rate, dpsi=_rate,
       x=_rate, v=_rate, armed=st.booleans())
def test_plant_state_is_the_frames_functions_to_the_bit(phi, theta, psi, dphi, dtheta, dpsi,
                                                       x, v, armed):
    """Plant.state inlines frames' conversions in one compiled call for speed (every tick;
    before warm_up, the same function's Python body): it must stay the same operations, so
    that every frame a client reads is what frames.py defines of the loop's kinematics().
    The loops' pose and pose a period earlier are written in place (white box: as a step
    writes them), for any attitude and rates."""
    states = []
    pose = np.array([x, -x, v, phi, theta, psi])
    for plant in _plants():
        loop = plant.loop
        loop._y[0:6] = pose
        loop._qprev[:] = pose - np.array([v, x, -v, dphi, dtheta, dpsi]) * loop.config.dt
        loop.armed = armed
        states.append(plant.state())
    cold, s = states
    assert cold == s        # dataclass equality: every field, float for float
    (x, y, z, phi, theta, psi), (vx, vy, vz, dphi, dtheta, dpsi) = loop.kinematics()
    assert [x, y, z, phi, theta, psi] == pose.tolist()
    roll, pitch, yaw = frames.euler_enu_to_ned(phi, theta, psi)
    p, q, r = frames.euler_rates_to_body(phi, theta, dphi, dtheta, dpsi)
    assert s.position == tuple(frames.enu_to_ned((x, y, z)))
    assert s.velocity == tuple(frames.enu_to_ned((vx, vy, vz)))
    assert (s.roll, s.pitch, s.yaw) == (roll, pitch, yaw)
    assert s.rates == frames.rates_flu_to_frd(p, q, r)
    assert s.quaternion == frames.quaternion_from_euler(roll, pitch, yaw)
    for s in states:
        assert s.armed is armed
        assert all(type(f) is float for f in (*s.position, *s.velocity, s.roll, s.pitch, s.yaw,
                                              *s.rates, *s.quaternion))

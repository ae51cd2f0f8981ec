"""Quad-X mixer (ArduPilot order) and the thrust-to-PWM map, against docs/notes.md §3."""
import math

import numpy as np
import pytest

from fosmc_sitl.mixer import mix, thrust_to_pwm, unmix
from fosmc_sitl.model import VehicleParams
from fosmc_sitl.sim import ClosedLoop, LoopConfig

V = VehicleParams()


def ardupilot_pwm(f, fmax=7.0, e=0.65, spin_min=0.15, spin_max=0.95, lo=1000.0, hi=2000.0):
    """docs/notes.md §3, written out independently of the package."""
    a = ((e - 1) + math.sqrt((1 - e) ** 2 + 4 * e * f / fmax)) / (2 * e)
    return lo + (hi - lo) * (spin_min + (spin_max - spin_min) * a)


def _rotor_forces(U):
    """The unsaturated forces of the docstring's mixing matrix, inverted independently."""
    lxy, c = V.arm_length / math.sqrt(2.0), V.yaw_coefficient
    M = np.array([[1, 1, 1, 1], [-lxy, lxy, lxy, -lxy], [-lxy, lxy, -lxy, lxy], [-c, -c, c, c]])
    return np.linalg.solve(M, U)


def test_round_trip_is_exact_within_the_motor_limits():
    """Demands drawn inside the motor limits (every rotor force strictly between 0 and the
    maximum, checked by the exact inverse of the X mixing matrix) come back exactly."""
    rng = np.random.default_rng(1)
    inside = 0
    while inside < 200:
        U = np.array([rng.uniform(4.0, 24.0), rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3),
                      rng.uniform(-0.02, 0.02)])
        if not np.all((_rotor_forces(U) > 0) & (_rotor_forces(U) < V.max_motor_thrust)):
            continue                         # would saturate: test_saturated_demand_... covers it
        inside += 1
        np.testing.assert_allclose(mix(U), _rotor_forces(U), rtol=0, atol=1e-12)
        np.testing.assert_allclose(unmix(mix(U)), U, rtol=0, atol=1e-12)


def test_saturated_demand_keeps_every_motor_in_range_and_reports_what_is_applied():
    f = mix([40.0, 1.0, -1.0, 0.5])
    assert np.all(f >= 0.0) and np.all(f <= V.max_motor_thrust)
    U = unmix(f)
    assert U[0] <= 4 * V.max_motor_thrust + 1e-12
    np.testing.assert_allclose(mix(U), f, atol=1e-12)  # what is applied mixes to itself


def test_yaw_is_given_up_before_roll_and_pitch():
    U = np.array([9.81, 0.2, -0.1, 0.2])  # the yaw demand alone would need 12.5 N per motor
    got = unmix(mix(U))
    np.testing.assert_allclose(got[:3], U[:3], atol=1e-12)
    assert 0.0 < got[3] < U[3]


def test_motor_directions_follow_ardupilot_quad_x():
    hover = V.weight
    f_roll = mix([hover, 0.1, 0.0, 0.0])  # +roll about x forward lifts the left side
    assert f_roll[1] > f_roll[0] and f_roll[2] > f_roll[3]  # M2 back-left, M3 front-left up
    f_pitch = mix([hover, 0.0, 0.1, 0.0])  # +pitch about y-left: nose down, back motors up
    assert f_pitch[1] > f_pitch[2] and f_pitch[3] > f_pitch[0]
    f_yaw = mix([hover, 0.0, 0.0, 0.01])  # +yaw (CCW seen from above): CW rotors M3, M4 up
    assert f_yaw[2] > f_yaw[0] and f_yaw[3] > f_yaw[1]


def test_hover_pwm_is_1560_us_and_the_map_value():
    per_motor = V.weight / 4.0
    pwm = thrust_to_pwm([per_motor] * 4)
    assert abs(pwm[0] - ardupilot_pwm(per_motor)) < 1e-9
    assert abs(pwm[0] - 1560.0) < 10.0  # docs/notes.md §3: 2.45 N per motor = 1560 us


def test_hovering_loop_reports_pwm_within_10_us_of_the_map():
    loop = ClosedLoop(LoopConfig(alpha=1.0, horizon=60.0))
    loop.reset((0.0, 0.0, 0.0))
    loop.armed = True
    loop.set_reference((0.0, 0.0, 1.0))
    loop.step(15000)
    expected = ardupilot_pwm(V.weight / 4.0)
    assert np.all(np.abs(loop.outputs.pwm - expected) < 10.0), loop.outputs.pwm


def test_disarmed_motors_sit_at_pwm_min():
    assert np.all(thrust_to_pwm([3.0] * 4, armed=False) == V.pwm_min)


def test_thrust_map_endpoints_are_spin_min_and_spin_max():
    lo, hi = thrust_to_pwm([0.0, V.max_motor_thrust, 0.0, 0.0])[:2]
    assert lo == pytest.approx(1150.0) and hi == pytest.approx(1950.0)

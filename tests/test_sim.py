"""ClosedLoop as the vehicle uses it: ground, arming, setpoints, limits, safety, statuses."""
import math

import numpy as np
import pytest

from fosmc_sitl.controllers import Limits
from fosmc_sitl.model import Disturbance, Disturbances
from fosmc_sitl.references import spiral_trajectory
from fosmc_sitl.sim import REC_COLUMNS, ClosedLoop, ExitStatus, LoopConfig

C = REC_COLUMNS.index


def flying(alpha=0.6, **cfg):
    cfg.setdefault("horizon", 120.0)
    loop = ClosedLoop(LoopConfig(alpha=alpha, **cfg))
    loop.reset((0.0, 0.0, 0.0), yaw=0.0)
    loop.armed = True
    return loop


def test_disarmed_vehicle_rests_on_the_ground_with_rotors_off():
    loop = ClosedLoop(LoopConfig(horizon=10.0))
    loop.reset((1.0, 2.0, 0.0), yaw=0.3)
    loop.set_reference((1.0, 2.0, 3.0))
    assert loop.step(2000) is ExitStatus.OK
    s = loop.state
    assert s.on_ground and np.array_equal(s.position, [1.0, 2.0, 0.0])
    assert np.all(loop.outputs.pwm == 1000.0) and np.all(loop.outputs.rotor_forces == 0.0)


def test_armed_with_a_ground_level_reference_stays_on_the_ground():
    loop = flying()
    loop.set_reference((0.0, 0.0, 0.0))
    loop.step(3000)
    assert loop.on_ground and loop.state.position[2] == 0.0


@pytest.mark.parametrize("alpha", [0.6, 1.0])
def test_setpoint_step_gives_a_smooth_speed_limited_climb(alpha):
    loop = flying(alpha, limits=Limits(max_speed_z=1.0))
    loop.set_reference((0.0, 0.0, 1.25))
    status, rec = loop.run(8000)
    assert status is ExitStatus.OK
    z = rec[:, C("z")]
    vz = np.diff(z) / 1e-3
    assert np.max(vz) <= 1.0 + 0.02  # the 1 m/s limit (2 % for tracking)
    assert np.max(z) <= 1.25 + 0.01  # no overshoot beyond 1 cm
    assert abs(z[-1] - 1.25) < 1e-3
    assert np.max(np.abs(np.diff(rec[:, C("u_mu")]))) < 0.05  # N per ms: no thrust steps


def test_moves_east_for_positive_x_and_turns_counter_clockwise_for_positive_yaw():
    loop = flying(1.0)
    loop.set_reference((0.0, 0.0, 1.0))
    loop.step(4000)
    loop.set_reference((2.0, 0.0, 1.0), yaw=math.pi / 2)
    loop.step(6000)
    s = loop.state
    np.testing.assert_allclose(s.position, [2.0, 0.0, 1.0], atol=1e-3)
    assert s.attitude[2] == pytest.approx(math.pi / 2, abs=1e-3)


def test_yaw_setpoint_takes_the_short_way_round():
    loop = flying(1.0)
    loop.set_reference((0.0, 0.0, 1.0), yaw=math.radians(-170.0))
    loop.step(3000)
    loop.set_reference((0.0, 0.0, 1.0), yaw=math.radians(170.0))  # 20 degrees, not 340
    status, rec = loop.run(3000)
    assert np.min(rec[:, C("psi")]) < math.radians(-179.0) - 0.0  # went through -180
    assert loop.state.attitude[2] == pytest.approx(math.radians(-190.0), abs=1e-3)


def test_velocity_setpoint_moves_at_that_speed():
    loop = flying(1.0)
    loop.set_reference((0.0, 0.0, 1.0))
    loop.step(4000)
    loop.set_reference(velocity=(0.5, 0.0, 0.0))
    loop.step(6000)
    assert loop.state.velocity[0] == pytest.approx(0.5, abs=1e-3)


@pytest.mark.parametrize("alpha", [0.6, 1.0])
def test_streamed_position_and_velocity_setpoints_track_a_ramp_without_filter_lag(alpha):
    # 5 Hz of position + velocity setpoints on a 0.5 m/s ramp, as MAVSDK streams at 10x
    # speedup. Without feed-forward the w = 3, zeta = 0.8 filter would trail by
    # 2 zeta / w * v = 0.27 m.
    loop = flying(alpha)
    loop.set_reference((0.0, 0.0, 1.0))
    loop.step(5000)
    errors = []
    for k in range(60):
        t = 0.2 * k
        loop.set_reference((0.5 * t, 0.0, 1.0), 0.0, (0.5, 0.0, 0.0))
        loop.step(200)
        if t >= 6.0:
            errors.append(loop.state.position[0] - 0.5 * (t + 0.2))
    assert max(abs(e) for e in errors) < 0.01


def test_acceleration_feed_forward_tracks_a_curve_that_velocity_alone_trails():
    # The spiral's y = 2 cos(0.2 t) streamed at 5 Hz: with velocity only, the filter trails
    # the curve by about a / w^2 (9 mm at a = 0.08 m/s^2, w = 3); with acceleration too it
    # follows within a millimetre.
    worst = {}
    for with_acc in (False, True):
        loop = flying(0.6)
        loop.set_reference((0.0, 2.0, 1.0))
        loop.step(8000)
        errors = []
        for k in range(150):
            t = 0.2 * k
            y, vy, ay = 2 * math.cos(0.2 * t), -0.4 * math.sin(0.2 * t), -0.08 * math.cos(0.2 * t)
            loop.set_reference((0.0, y, 1.0), 0.0, (0.0, vy, 0.0),
                               (0.0, ay, 0.0) if with_acc else None)
            loop.step(200)
            if t >= 10.0:
                errors.append(abs(loop.state.position[1] - 2 * math.cos(0.2 * (t + 0.2))))
        worst[with_acc] = max(errors)
    assert worst[True] < 1.5e-3
    assert worst[False] > 4 * worst[True]


@pytest.mark.parametrize("alpha", [0.6, 1.0])
def test_a_yaw_rate_feed_forward_tracks_a_turning_yaw_stream_that_yaw_alone_trails(alpha):
    # A heading turning at 0.5 rad/s (an orbit of 2 m at 1 m/s), streamed at 5 Hz and read
    # at the end of each 0.2 s against the heading the stream has reached then. Yaw alone
    # is a staircase through the w = 3, zeta = 0.8 filter: 2 zeta / w = 0.53 s behind (15
    # degrees) plus the staircase's 0.2 s, measured 22.8 degrees. With the rate fed forward
    # the heading keeps up (measured 0.04 degrees).
    worst = {}
    for with_rate in (False, True):
        loop = flying(alpha)
        loop.set_reference((0.0, 0.0, 1.0), 0.0)
        loop.step(5000)
        errors = []
        for k in range(100):
            t = 0.2 * k
            loop.set_reference((0.0, 0.0, 1.0), 0.5 * t, yaw_rate=0.5 if with_rate else None)
            loop.step(200)
            if t >= 10.0:
                errors.append(math.remainder(loop.state.attitude[2] - 0.5 * (t + 0.2),
                                             2 * math.pi))
        worst[with_rate] = max(abs(e) for e in errors)
    assert worst[False] > math.radians(20.0)
    assert worst[True] < math.radians(0.5)


def test_a_yaw_rate_alone_turns_the_heading_at_that_rate_clipped_to_the_limit():
    loop = flying(1.0, limits=Limits(max_yaw_rate=1.0))
    loop.set_reference((0.0, 0.0, 1.0), 0.0)
    loop.step(4000)
    loop.set_reference(yaw_rate=0.4)
    loop.step(4000)
    assert loop.state.rates[2] == pytest.approx(0.4, abs=1e-3)
    loop.set_reference(yaw_rate=-3.0)          # beyond max_yaw_rate
    loop.step(4000)
    assert loop.state.rates[2] == pytest.approx(-1.0, abs=1e-3)
    loop.set_reference(yaw_rate=None)          # no rate: the heading stops where it is
    psi = loop.state.attitude[2]
    loop.step(4000)
    assert abs(loop.state.rates[2]) < 1e-3
    assert loop.state.attitude[2] == pytest.approx(psi, abs=0.6)
    with pytest.raises(ValueError, match="yaw_rate"):
        loop.set_reference(yaw_rate=math.nan)


def test_an_acceleration_without_a_velocity_is_refused():
    loop = flying(1.0)
    with pytest.raises(ValueError, match="needs a velocity"):
        loop.set_reference((0.0, 0.0, 1.0), 0.0, None, (0.1, 0.0, 0.0))


def test_tilt_never_exceeds_the_limit_on_a_far_setpoint():
    loop = flying(1.0, limits=Limits(max_tilt=math.radians(15.0), max_speed_xy=20.0))
    loop.set_reference((0.0, 0.0, 1.0))
    loop.step(3000)
    loop.set_reference((30.0, -20.0, 1.0))
    status, rec = loop.run(6000)
    assert status is ExitStatus.OK
    tilt = np.arccos(np.cos(rec[:, C("phi")]) * np.cos(rec[:, C("theta")]))
    # the limit bounds the attitude references; the vehicle's tilt exceeds it only by the
    # filter's overshoot and the tracking error of this hard transient (16.0 deg measured)
    assert np.max(tilt) <= math.radians(15.0 + 1.5)
    assert np.max(tilt) > math.radians(14.0)  # the limit was reached
    assert np.max(np.abs(rec[:, C("phi_d")])) <= math.radians(15.0) * 1.02


def test_descending_to_the_ground_lands_at_rest():
    loop = flying(0.6)
    loop.set_reference((0.0, 0.0, 1.0))
    loop.step(6000)
    assert not loop.on_ground
    loop.set_reference((0.0, 0.0, -0.2))  # below the ground: land
    loop.step(6000)
    s = loop.state
    assert s.on_ground and s.position[2] == 0.0 and np.all(s.fractional == 0.0)


def test_disarming_in_flight_falls_to_the_ground():
    loop = flying(1.0)
    loop.set_reference((0.0, 0.0, 2.0))
    loop.step(6000)
    loop.armed = False
    loop.step(1000)  # free fall from 2 m takes 0.64 s
    assert loop.on_ground and np.all(loop.outputs.pwm == 1000.0)


def test_non_finite_control_is_never_applied_and_is_reported():
    loop = flying(1.0)
    loop.set_reference((0.0, 0.0, 1.0))
    loop.step(3000)
    held = loop.outputs.thrust
    loop._par.G[:, :] = np.nan  # white box: no public input can make the law non-finite
    status = loop.step(10)
    assert status is ExitStatus.NONFINITE_CONTROL
    assert np.all(np.isfinite(loop.state.position))
    assert loop.outputs.thrust == pytest.approx(held, rel=1e-2)


def test_diverging_state_ends_the_run_as_diverged_until_reset():
    loop = flying(1.0, disturbances=Disturbances(z=(Disturbance("constant", 1e6),)))
    loop.set_reference((0.0, 0.0, 1.0))
    assert loop.step(100000) is ExitStatus.DIVERGED
    t = loop.t
    assert t < 100.0
    assert loop.step(10) is ExitStatus.DIVERGED and loop.t == t
    loop.reset((0.0, 0.0, 0.0))
    assert loop.step(10) is ExitStatus.OK


def test_stepping_past_the_horizon_stops_with_horizon_status():
    loop = flying(0.6, horizon=1.0)
    loop.set_trajectory(spiral_trajectory())
    status = loop.step(3000)
    assert status is ExitStatus.HORIZON
    assert 0.9 <= loop.t <= 1.001
    assert loop.step(1) is ExitStatus.HORIZON


def test_reset_forgets_everything_so_runs_repeat_exactly():
    def run(loop):
        loop.reset((0.0, 0.0, 0.0))
        loop.set_trajectory(spiral_trajectory())
        loop.armed = True
        return loop.run(3000)[1]
    loop = ClosedLoop(LoopConfig(horizon=10.0))
    first = run(loop)
    loop.step(500)
    np.testing.assert_array_equal(run(loop), first)


def test_controller_switch_in_flight_keeps_flying():
    loop = flying(0.6)
    loop.set_reference((0.0, 0.0, 1.0))
    loop.step(5000)
    loop.update(controller="twisting")
    loop.step(5000)
    assert abs(loop.state.position[2] - 1.0) < 0.01


@pytest.mark.parametrize("change, words", [
    (dict(alpha=0.5), ["alpha", "new ClosedLoop"]),
    (dict(controller="pid"), ["'pid'", "fosmc", "twisting"]),
])
def test_invalid_runtime_changes_say_what_and_what_is_accepted(change, words):
    loop = flying()
    with pytest.raises(ValueError) as err:
        loop.update(**change)
    for w in words:
        assert w in str(err.value)


def test_invalid_gain_names_the_channel_value_and_range():
    loop = flying()
    with pytest.raises(ValueError, match=r"k3\[theta\]=-1.0 is outside the accepted range"):
        loop.set_gains(k3=(5, 5, 5, 10, -1, 10))
    assert loop.config.gains.k3[4] == 10.0  # unchanged after the refusal


def test_state_velocity_is_the_time_derivative_not_the_fractional_state():
    loop = flying(0.6)
    loop.set_reference(velocity=(0.0, 0.0, 0.5))
    loop.step(5000)
    s = loop.state
    assert s.velocity[2] == pytest.approx(0.5, abs=5e-3)
    assert abs(s.fractional[2] - s.velocity[2]) > 0.05  # x2 = D^0.6 z is not the velocity


def test_body_rates_are_the_euler_rates_mapped_to_the_body_axes():
    loop = flying(1.0)
    loop.set_reference((0.0, 0.0, 1.0))
    loop.step(3000)
    loop.set_reference((0.0, 0.0, 1.0), yaw=1.0)  # a pure yaw turn at level attitude
    loop.step(500)
    s = loop.state
    assert s.rates[2] > 0.1
    assert s.body_rates[2] == pytest.approx(s.rates[2] * math.cos(s.attitude[0])
                                            * math.cos(s.attitude[1])
                                            - s.rates[1] * math.sin(s.attitude[0]), rel=1e-9)
    assert abs(s.body_rates[0]) < 1e-2 and abs(s.body_rates[1]) < 1e-2


def test_kinematics_are_the_states_numbers_after_flights_and_resets():
    """kinematics() (plain floats every tick, from views made once) holds exactly what
    `state` holds: in flight, after a reset to a new pose (written in place), and after
    flying again from there."""
    loop = flying(0.6)
    loop.set_reference((1.0, -0.5, 2.0), yaw=0.8)
    seen = []
    for reset in (None, ((3.0, 4.0, 0.0), -1.1), None):
        if reset is not None:
            loop.reset(*reset)
            loop.armed = True
            loop.set_reference((2.5, 4.5, 1.0), yaw=-0.4)
        for n in (0, 700):
            loop.step(n)
            pose, rate = loop.kinematics()
            s = loop.state
            assert pose == s.position.tolist() + s.attitude.tolist()
            assert rate == s.velocity.tolist() + s.rates.tolist()
            assert all(type(v) is float for v in pose + rate)
            seen.append(pose)
    assert seen[2][0:3] == [3.0, 4.0, 0.0] and seen[2][5] == -1.1   # the reset's pose
    assert seen[1][2] > 0.2 and seen[5][2] > 0.2 and seen[1] != seen[5]  # flown after each


def test_thrust_pwm_are_the_outputs_numbers_in_flight_disarmed_and_after_a_reset():
    loop = flying(0.6)
    loop.set_reference((0.0, 0.0, 1.5))
    seen = []
    for stage in ("climb", "disarmed", "reset", "armed again"):
        if stage == "disarmed":
            loop.armed = False
        elif stage == "reset":
            loop.reset((1.0, 1.0, 0.0))
        elif stage == "armed again":
            loop.armed = True
            loop.set_reference((1.0, 1.0, 1.0))
        loop.step(400)
        thrust, pwm = loop.thrust_pwm()
        o = loop.outputs
        assert type(thrust) is float and thrust == o.thrust
        assert pwm == o.pwm.tolist() and all(type(v) is float for v in pwm)
        seen.append((thrust, pwm))
    assert min(seen[0][1]) > 1100.0 and seen[0][0] > 5.0        # climbing
    assert seen[1][1] == seen[2][1] == [1000.0] * 4             # rotors off
    assert seen[3][1] != seen[0][1] and min(seen[3][1]) > 1100.0


ROTORS = [C(f"f_{i}") for i in range(1, 5)]


def test_a_weak_motor_produces_exactly_its_share_of_the_command():
    loop = flying(1.0)  # instantaneous motors: produced = efficiency * commanded
    loop.set_reference((0.0, 0.0, 1.0))
    loop.step(3000)
    loop.update(motor_efficiency=(1.0, 0.7, 1.0, 1.0))
    status, rec = loop.run(1)
    commanded = loop.outputs.rotor_forces
    produced = rec[0, ROTORS]
    assert status is ExitStatus.OK and commanded[1] > 1.0
    np.testing.assert_allclose(produced, commanded * [1.0, 0.7, 1.0, 1.0], rtol=1e-12)
    # the airframe receives what the rotors produce, not what was commanded
    assert rec[0, C("U_mu")] == pytest.approx(produced.sum(), rel=1e-12)
    assert rec[0, C("U_mu")] < commanded.sum() - 0.25 * commanded[1]


def test_a_motor_switched_off_loses_the_hover_that_healthy_motors_hold():
    drift = {}
    for eff in ((1.0, 1.0, 1.0, 1.0), (0.0, 1.0, 1.0, 1.0)):
        loop = flying(1.0)
        loop.set_reference((0.0, 0.0, 1.0))
        loop.step(4000)
        loop.update(motor_efficiency=eff)
        status, rec = loop.run(2000)
        drift[eff[0]] = np.max(np.abs(rec[:, C("z")] - 1.0))
    assert drift[1.0] < 1e-3
    assert drift[0.0] > 0.1


@pytest.mark.parametrize("bad", [(1.0, 1.0, 1.0), (1.0, 1.2, 1.0, 1.0), (1.0, -0.1, 1.0, 1.0),
                                 (1.0, math.nan, 1.0, 1.0), "fast"])
def test_a_motor_efficiency_outside_0_to_1_is_refused_and_the_loop_unchanged(bad):
    loop = flying(1.0)
    with pytest.raises(ValueError, match=r"motor_efficiency=.*in \[0, 1\]"):
        loop.update(motor_efficiency=bad)
    assert loop.config.motor_efficiency == (1.0, 1.0, 1.0, 1.0)
    assert np.array_equal(loop._par.E, np.ones(4))


def test_ticks_through_the_compiled_entry_point_fly_the_dispatched_flight_bit_for_bit():
    """After its first call a loop calls run_loop's compiled version directly (no typing of
    its ~45 arrays per tick): the same flight, bit for bit, as through numba's dispatcher,
    over ticks, recorded runs and a reference change."""
    from fosmc_sitl import stages
    direct, dispatched = ClosedLoop(), ClosedLoop()
    logs = []
    for loop in (direct, dispatched):
        loop.armed = True
        loop.set_reference(position=(0.0, 0.0, 1.0), yaw=0.0)
        for k in range(150):
            if loop is dispatched:
                loop._kernel = stages.run_loop
            if k == 80:
                loop.set_reference(position=(0.5, -0.3, 1.5), yaw=0.4)
            if k % 50 == 7:
                logs.append(loop.run(10)[1])
            else:
                assert loop.step(10) is ExitStatus.OK
    assert direct._kernel is not stages.run_loop     # the direct call was the one flown
    assert dispatched.state.position[2] > 0.5      # it flew: climbing to 1 m
    def arrays(args):      # every array of the kernel's arguments (banks are nested)
        for a in args:
            yield from arrays(a) if isinstance(a, tuple) else (a,)
    pairs = list(zip(arrays(direct._args), arrays(dispatched._args)))
    assert len(pairs) > 40
    for x, y in pairs:
        assert np.array_equal(x, y, equal_nan=True)
    for a, b in zip(logs[:3], logs[3:]):
        assert np.array_equal(a, b)


def test_arguments_of_other_types_keep_numba_dispatching():
    """The direct call is taken only for exactly the types numba compiled for: anything else
    (here a float32 record) gets the dispatcher, which checks and converts."""
    from fosmc_sitl import sim, stages
    loop = ClosedLoop()
    loop.step(1)
    args = (1, *loop._args, np.zeros((len(REC_COLUMNS), 0), dtype=np.float32))
    assert sim._entry_point(stages.run_loop, args) is stages.run_loop
    good = (1, *loop._args, np.zeros((len(REC_COLUMNS), 0)))
    assert sim._entry_point(stages.run_loop, good) is loop._kernel

"""vehicle.plant.Plant's per-tick readings: the loop's own numbers, in MAVLink's units."""
import pytest

from vehicle.plant import Plant
from vehicle.state import Reference


def flying_plant():
    plant = Plant(alpha=0.6, dt=1e-3, horizon=60.0)
    plant.reset((0.0, 0.0, 0.0), 0.0)
    plant.armed = True
    plant.set_reference(Reference((1.0, 2.0, -3.0), 0.5))
    return plant


def test_actuators_are_the_mixers_pwm_and_the_thrust_over_its_maximum():
    plant = flying_plant()
    max_thrust = 4.0 * plant.config.vehicle.max_motor_thrust
    for armed in (True, False):
        plant.armed = armed
        plant.step(600)
        a, o = plant.actuators(), plant.loop.outputs
        assert a.pwm == tuple(o.pwm.tolist()) and all(type(v) is float for v in a.pwm)
        assert a.thrust_fraction == o.thrust / max_thrust
        if armed:
            assert min(a.pwm) > 1100.0 and 0.2 < a.thrust_fraction < 0.9
        else:
            assert a.pwm == (1000.0,) * 4 and a.thrust_fraction == 0.0


@pytest.mark.parametrize("warm", [False, True])
def test_state_follows_the_loop_through_steps_resets_and_arming(warm):
    """state() reads views of the loop's arrays made once, in Python before warm_up and
    compiled after: every step, reset() and arming shows in the next state, and nobody can
    write the loop through them."""
    plant = flying_plant()
    if warm:
        plant.warm_up()
    assert (plant._read is not None) is warm
    plant.step(800)
    up = plant.state()
    assert up.armed is True and up.position[2] < -0.2 and up.velocity[2] < -0.1
    plant.reset((5.0, -3.0, 0.0), 1.0)
    s = plant.state()
    assert s.position == (5.0, -3.0, 0.0) and s.velocity == (0.0, 0.0, 0.0)
    assert s.yaw == pytest.approx(1.0, abs=1e-15) and s.armed is False
    plant.armed = True
    assert plant.state().armed is True
    plant.set_reference(Reference((5.0, -3.0, -2.0), 1.0))
    plant.step(800)
    assert plant.state().position[2] < -0.2
    pose, earlier, h, armed = plant.loop.kinematics_arrays()
    assert h == 1e-3
    for view in (pose, earlier, armed):
        with pytest.raises(ValueError, match="read-only"):
            view[0] = 0.0

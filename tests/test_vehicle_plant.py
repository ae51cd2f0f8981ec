"""vehicle.plant.Plant's per-tick readings: the loop's own numbers, in MAVLink's units."""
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

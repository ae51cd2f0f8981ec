"""BatchLoop: many vehicles in one compiled call, each flying exactly as its own ClosedLoop."""
import math

import numpy as np
import pytest

from fosmc_sitl.controllers import Gains, Limits
from fosmc_sitl.model import Disturbance, Disturbances, VehicleParams
from fosmc_sitl.references import hover_trajectory, spiral_trajectory
from fosmc_sitl.sim import BatchLoop, ClosedLoop, ExitStatus, LoopConfig

# Mixed alphas (so SOE tables of different sizes), controllers, gains, disturbances, model
# uncertainty, motor lag and a weak motor, all in one batch.
UNCERTAIN = dict(plant=VehicleParams(mass=1.15, Jx=1.9e-2, motor_time_constant=0.02),
                 vehicle=VehicleParams(motor_time_constant=0.02))
GUSTS = Disturbances(x=(Disturbance("random", 0.1, hold=0.05, seed=3),),
                     z=(Disturbance("constant", -0.2, start=1.0),),
                     psi=(Disturbance("sinusoid", 0.3, 2.0),))
CONFIGS = [
    LoopConfig(alpha=0.6, horizon=30.0),
    LoopConfig(alpha=1.0, horizon=30.0, controller="twisting"),
    LoopConfig(alpha=0.8, horizon=30.0, disturbances=GUSTS, **UNCERTAIN),
    LoopConfig(alpha=0.6, horizon=30.0, controller="twisting", disturbances=GUSTS),
    LoopConfig(alpha=0.7, horizon=30.0, gains=Gains(k3=(3, 4, 6, 8, 9, 12), boundary=0.05),
               limits=Limits(max_speed_xy=1.0), motor_efficiency=(1.0, 0.95, 1.0, 1.0)),
    LoopConfig(alpha=1.0, horizon=30.0, ground=False, **UNCERTAIN),
]


def prepare(i, loop):
    """Vehicle i's own start: scripted trajectories for some, setpoints for the others."""
    loop.reset((0.1 * i, -0.2 * i, 0.0 if loop.config.ground else 1.0), yaw=0.1 * i)
    if i % 2 == 0:
        loop.set_trajectory(spiral_trajectory() if i % 4 == 0 else hover_trajectory(1.0 + 0.1 * i))
    else:
        loop.set_reference((1.0, 0.5 * i, 1.5), yaw=-0.3 * i)
    loop.armed = True


def new_setpoint(i, loop):
    if i % 2 == 1:   # vehicle 3 also turns at a yaw rate
        loop.set_reference((0.5, -0.5, 1.2), yaw=0.2, velocity=(0.1, 0.0, 0.0),
                           yaw_rate=0.4 if i == 3 else None)


def fly_alone(i, config, chunks):
    loop = ClosedLoop(config)
    prepare(i, loop)
    logs = []
    for k, n in enumerate(chunks):
        if k:
            new_setpoint(i, loop)
        status, rec = loop.run(n)
        logs.append(rec)
    return status, np.vstack(logs), loop


def test_every_vehicle_of_a_mixed_batch_flies_as_its_own_loop():
    chunks = (3000, 2500)
    batch = BatchLoop(CONFIGS)
    for i, loop in enumerate(batch):
        prepare(i, loop)
    logs = [[] for _ in CONFIGS]
    for k, n in enumerate(chunks):
        if k:
            for i, loop in enumerate(batch):
                new_setpoint(i, loop)
        statuses, recs = batch.run(n)
        for i, rec in enumerate(recs):
            logs[i].append(rec)
    for i, config in enumerate(CONFIGS):
        status, alone, loop = fly_alone(i, config, chunks)
        together = np.vstack(logs[i])
        assert statuses[i] is status is ExitStatus.OK
        assert together.shape == alone.shape == (sum(chunks), alone.shape[1])
        assert np.max(np.abs(together - alone)) <= 1e-12, f"vehicle {i}"
        s, b = loop.state, batch[i].state
        np.testing.assert_allclose(b.position, s.position, rtol=0, atol=1e-12)
        np.testing.assert_allclose(b.fractional, s.fractional, rtol=0, atol=1e-12)
        np.testing.assert_allclose(batch[i].outputs.pwm, loop.outputs.pwm, rtol=0, atol=1e-9)
    # the vehicles really differ: the batch did not fly one configuration six times
    finals = np.array([s.position for s in batch.states])
    assert np.min(np.ptp(finals, axis=0)) > 0.05


def test_a_diverging_vehicle_stops_alone_and_the_others_fly_on():
    boom = LoopConfig(alpha=1.0, horizon=30.0,
                      disturbances=Disturbances(z=(Disturbance("constant", 1e6),)))
    batch = BatchLoop([CONFIGS[0], boom, CONFIGS[2]])
    for i, loop in enumerate(batch):
        prepare(i, loop)
    first = batch.step(4000)
    assert first[1] is ExitStatus.DIVERGED and first[0] is first[2] is ExitStatus.OK
    t_boom = batch[1].t
    assert batch.step(1000)[1] is ExitStatus.DIVERGED and batch[1].t == t_boom
    for i in (0, 2):
        _, alone, loop = fly_alone(i, batch[i].config, (5000,))
        assert batch[i].t == loop.t == pytest.approx(5.0)
        np.testing.assert_allclose(batch[i].state.position, loop.state.position, rtol=0,
                                   atol=1e-12)


def test_a_vehicle_reaching_its_horizon_stops_there():
    short = LoopConfig(alpha=0.6, horizon=1.0)
    batch = BatchLoop([short, CONFIGS[0]])
    for i, loop in enumerate(batch):
        prepare(0, loop)
    statuses = batch.step(2000)
    assert statuses == [ExitStatus.HORIZON, ExitStatus.OK]
    assert batch[0].t < 1.01 and batch[1].t == pytest.approx(2.0)


@pytest.mark.parametrize("bad", [[], [LoopConfig(), "alpha=0.6"], None])
def test_a_batch_needs_a_list_of_loop_configs(bad):
    with pytest.raises(ValueError, match="non-empty list of LoopConfig"):
        BatchLoop(bad)


def test_a_bad_step_count_is_refused_with_the_value():
    batch = BatchLoop([LoopConfig(horizon=10.0)])
    with pytest.raises(ValueError, match="n_steps=-1"):
        batch.step(-1)
    assert batch[0].t == 0.0 and math.isfinite(batch[0].state.position[2])


def test_statuses_follow_each_vehicle_through_non_finite_control_divergence_and_reset():
    """A batch's statuses are each loop's own, every step: NONFINITE_CONTROL for the vehicle
    whose law went non-finite (each step, until reset() with finite gains), DIVERGED for the
    one that diverged until its reset() lets it fly again, OK for the healthy one throughout."""
    boom = LoopConfig(alpha=1.0, horizon=30.0,
                      disturbances=Disturbances(z=(Disturbance("constant", 1e6),)))
    batch = BatchLoop([CONFIGS[1], boom, CONFIGS[0]])
    for i, loop in enumerate(batch):
        prepare(i, loop)
    ok, nf, div = ExitStatus.OK, ExitStatus.NONFINITE_CONTROL, ExitStatus.DIVERGED
    assert batch.step(1000) == [ok, div, ok]
    gains = batch[0]._par.G.copy()
    batch[0]._par.G[:, :] = np.nan   # white box: no public input makes the law non-finite
    assert batch.step(10) == batch.step(10) == [nf, div, ok]
    batch[0]._par.G[:, :] = gains
    prepare(0, batch[0])
    assert batch.step(10) == [ok, div, ok]
    batch[1].reset((0.0, 0.0, 0.0))
    assert batch.step(10) == [ok, ok, ok] and batch[1].t == pytest.approx(0.01)

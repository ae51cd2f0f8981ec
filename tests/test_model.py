"""The plant (eq. 3), its disturbances, and the closed loop's integrator against references."""
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fosmc_sitl.model import Disturbance, Disturbances, VehicleParams, disturbance_at, plant_rhs
from fosmc_sitl.references import spiral_trajectory
from fosmc_sitl.scenarios import hover_disturbances
from fosmc_sitl.sim import REC_COLUMNS, ClosedLoop, LoopConfig

V = VehicleParams()


def rhs(y, U, d=np.zeros(6), vehicle=V):
    out = np.empty(12)
    plant_rhs(np.asarray(y, float), np.asarray(U, float), np.asarray(d, float),
              vehicle.packed(), out)
    return out


def test_level_hover_thrust_balances_gravity():
    f = rhs(np.zeros(12), [V.weight, 0, 0, 0])
    np.testing.assert_allclose(f, 0.0, atol=1e-15)


def test_gyroscopic_coupling_uses_both_rates():
    J = VehicleParams(Jx=0.01, Jy=0.02, Jz=0.04)
    y = np.zeros(12)
    y[9:12] = (0.3, -0.7, 0.5)  # phi2, theta2, psi2
    f = rhs(y, [J.weight, 0, 0, 0], vehicle=J)
    assert f[9] == pytest.approx(-0.7 * 0.5 * (0.02 - 0.04) / 0.01)
    assert f[10] == pytest.approx(0.3 * 0.5 * (0.04 - 0.01) / 0.02)
    assert f[11] == pytest.approx(0.3 * -0.7 * (0.01 - 0.02) / 0.04)


def test_thrust_direction_follows_zyx_euler_angles_in_enu():
    y = np.zeros(12)
    y[3:6] = (0.0, 0.2, math.pi / 2)  # pitch forward, nose to the north (y)
    f = rhs(y, [10.0, 0, 0, 0])
    assert f[6] == pytest.approx(0.0, abs=1e-12)  # no east acceleration
    assert f[7] == pytest.approx(10.0 * math.sin(0.2))  # north
    assert f[8] == pytest.approx(10.0 * math.cos(0.2) - V.gravity)


def d_at(D, t):
    out = np.empty(6)
    disturbance_at(D.packed(), t, out)
    return out


def test_sinusoidal_disturbance_acts_only_in_its_window_and_channel():
    D = Disturbances(y=(Disturbance("sinusoid", 0.2, 1.0, 0.0, start=5.0, stop=8.0),))
    assert np.all(d_at(D, 4.999) == 0.0)
    assert d_at(D, 6.0)[1] == pytest.approx(0.2 * math.sin(6.0))
    assert np.count_nonzero(d_at(D, 6.0)) == 1
    assert np.all(d_at(D, 8.0) == 0.0)


def test_terms_in_one_channel_add():
    D = Disturbances(z=(Disturbance("constant", 0.5), Disturbance("sinusoid", 0.1, 2.0)))
    assert d_at(D, 1.0)[2] == pytest.approx(0.5 + 0.1 * math.sin(2.0))


def test_random_disturbance_is_reproducible_held_and_seeded():
    def draws(seed):
        D = Disturbances(x=(Disturbance("random", 1.0, hold=0.1, seed=seed),))
        return np.array([d_at(D, t)[0] for t in np.arange(0.0, 200.0, 0.1) + 0.05])
    a, b = draws(7), draws(7)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, draws(8))
    assert abs(a.mean()) < 0.1 and abs(a.std() - 1.0) < 0.1  # 2000 draws of N(0, 1)
    D = Disturbances(x=(Disturbance("random", 1.0, hold=0.1, seed=7),))
    assert d_at(D, 0.01)[0] == d_at(D, 0.09)[0]  # held for `hold` seconds


def test_alpha_one_loop_matches_scipy_with_the_control_held_over_each_step():
    """The fractional PECE at alpha = 1 is the classical loop. Loop B runs the same controller
    but its plant is scipy's RK45 over each step with the applied input held (the controller
    reads B's state, which we overwrite with scipy's before every period); loop A is ours.
    10 s of the spiral from rest at the origin (2 m start offset), disturbed in x, y, z."""
    cfg = LoopConfig(alpha=1.0, horizon=11.0, ground=False,
                     disturbances=hover_disturbances(starts=(2.0, 4.0, 6.0)))

    def start():
        loop = ClosedLoop(cfg)
        loop.reset((0.0, 0.0, 0.0))
        loop.set_trajectory(spiral_trajectory())
        loop.armed = True
        return loop
    status, rec_a = start().run(10000)
    assert status.name == "OK"
    b = start()
    D, h = cfg.disturbances, cfg.dt
    c = REC_COLUMNS.index
    y = np.zeros(12)
    worst = 0.0
    for k in range(10000):
        worst = max(worst, float(np.max(np.abs(y[:3] - rec_a[k, 1:4]))))
        b._y[:] = y
        U = b.run(1)[1][0, c("U_mu"):c("U_psi") + 1]
        sol = solve_ivp(lambda t, s: rhs(s, U, d_at(D, t)), (k * h, (k + 1) * h), y,
                        method="RK45", rtol=1e-12, atol=1e-13)
        y = sol.y[:, -1]
    assert worst < 1e-5, worst


@pytest.mark.parametrize("alpha", [0.6])
def test_fast_history_matches_exact_history_in_closed_loop(alpha):
    def fly(exact):
        loop = ClosedLoop(LoopConfig(alpha=alpha, horizon=4.0, exact=exact))
        loop.reset((0.0, 0.0, 0.0))
        loop.set_trajectory(spiral_trajectory())
        loop.armed = True
        return loop.run(4000)[1]
    fast, exact = fly(False), fly(True)
    assert np.max(np.abs(fast[:, 1:4] - exact[:, 1:4])) < 1e-7

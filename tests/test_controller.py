"""FO-SMC and twisting on the paper's scenarios: the issue's "must show" numbers.

Runs are shared per module (a 30 s hover or 60 s spiral takes about 0.3 s once compiled).
"""
import math
from functools import lru_cache

import numpy as np
import pytest

from fosmc_sitl.controllers import Gains, extract_attitude, surface_term
from fosmc_sitl.controllers import Limits
from fosmc_sitl.metrics import INPUTS, settling_time
from fosmc_sitl.scenarios import run_scenario
from fosmc_sitl.sim import ExitStatus


@lru_cache(maxsize=None)
def flight(scenario, alpha, controller="fosmc", surface="corrected", duration=None, ground=True):
    return run_scenario(scenario, alpha=alpha, controller=controller, surface=surface,
                        duration=duration, ground=ground)


@pytest.mark.parametrize("alpha", [0.6, 1.0])
def test_hover_reaches_1_25_m_within_1_cm_by_6_s(alpha):
    r = flight("hover", alpha)
    assert r.status.name == "OK"
    ts = settling_time(r.t, r.column("z") - 1.25, 0.01)
    assert ts is not None and ts <= 6.0, ts


@pytest.mark.parametrize("alpha", [0.6, 1.0])
def test_hover_holds_every_axis_within_5_mm_after_10_s_despite_disturbances(alpha):
    r = flight("hover", alpha)
    late = r.t >= 10.0
    for axis in ("x", "y", "z"):
        assert np.max(np.abs(r.error(axis)[late])) <= 5e-3, axis
    # the disturbances (0.2 sin from 10, 15, 20 s) really act: x, y would not move otherwise
    assert np.max(np.abs(r.column("x")[late])) > 1e-6


@pytest.mark.parametrize("alpha", [0.6, 1.0])
def test_spiral_rmse_after_20_s_is_below_1_cm_on_every_axis(alpha):
    r = flight("spiral", alpha)
    assert r.status.name == "OK"
    m = r.metrics(late_from=20.0)["metrics"]
    for axis in ("x", "y", "z"):
        assert m[axis]["rmse"] < 0.01, (axis, m[axis]["rmse"])


@pytest.mark.parametrize("alpha", [0.6, 1.0])
def test_fosmc_total_variation_is_below_twisting_on_all_four_inputs(alpha):
    fo = flight("spiral", alpha).metrics(late_from=20.0)["inputs"]
    tw = flight("spiral", alpha, "twisting").metrics(late_from=20.0)["inputs"]
    for name in INPUTS:
        assert fo[name]["tv"] < tw[name]["tv"], (name, fo[name]["tv"], tw[name]["tv"])


@pytest.mark.parametrize("alpha", [0.6, 1.0])
@pytest.mark.parametrize("ground", [True, False])
def test_printed_surface_does_not_take_off(alpha, ground):
    """Eq. (14) as printed: from rest e2 = 0, so g = (...) sign(e2) = 0 and s stays 0."""
    r = flight("hover", alpha, surface="printed", duration=20.0, ground=ground)
    # the whole 20 s flown (a run that diverged or stopped early would also end "low")
    assert r.status is ExitStatus.OK and r.t[-1] == pytest.approx(20.0, abs=2e-3)
    assert r.column("z")[-1] < 0.1
    assert np.max(r.column("z")) < 0.1


def test_printed_surface_term_vanishes_at_rest_whatever_the_position_error():
    for e1 in (-1.25, 0.3, 5.0):
        assert surface_term(True, False, e1, 0.0, 0.0, 2.0, 2.0, 0.7) == 0.0
        assert surface_term(False, False, e1, 0.0, 0.0, 2.0, 2.0, 0.7) != 0.0


def test_boundary_layer_zero_is_pure_sign_and_chatters_more():
    smooth = flight("spiral", 0.6).metrics(late_from=20.0)["inputs"]["u_mu"]["tv"]
    r = run_scenario("spiral", alpha=0.6, duration=30.0, gains=Gains(boundary=0.0))
    sign = r.metrics(late_from=20.0)["inputs"]["u_mu"]["tv"]
    assert sign > 10 * smooth * (10.0 / 40.0), (sign, smooth)  # per second of run


def test_attitude_extraction_inverts_the_model_exactly():
    rng = np.random.default_rng(3)
    L = Limits(max_tilt=math.radians(80.0)).packed(28.0)  # no limit active
    out = np.empty(6)
    for _ in range(100):
        phi, theta, psi = rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-3, 3)
        U = rng.uniform(5.0, 15.0)
        cph, sph, cth, sth = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta)
        ux = U * (cph * sth * math.cos(psi) + sph * math.sin(psi))
        uy = U * (cph * sth * math.sin(psi) - sph * math.cos(psi))
        uz = U * cph * cth - 9.81
        extract_attitude(ux, uy, uz, psi, 1.0, 9.81, L, out)
        assert out[0] == pytest.approx(U, abs=1e-12)
        assert out[1] == pytest.approx(phi, abs=1e-12)
        assert out[2] == pytest.approx(theta, abs=1e-12)


def test_extraction_keeps_tilt_and_lift_within_the_limits():
    L = Limits(max_tilt=math.radians(20.0), min_lift=1.0).packed(28.0)
    out = np.empty(6)
    extract_attitude(50.0, 0.0, -30.0, 0.0, 1.0, 9.81, L, out)  # sideways, diving
    assert abs(out[2]) <= math.radians(20.0) + 1e-12
    assert out[5] + 9.81 >= 1.0 - 1e-12
    extract_attitude(0.0, 0.0, 100.0, 0.0, 1.0, 9.81, L, out)
    assert out[0] <= 28.0 + 1e-12


@pytest.mark.parametrize("alpha", [0.6, 1.0])
def test_parametric_model_uncertainty_is_rejected(alpha):
    """The plant is 10 % heavier with 20 % more inertia than the controller's model."""
    from fosmc_sitl.model import VehicleParams
    heavy = VehicleParams(mass=1.1, Jx=2.0e-2, Jy=2.0e-2, Jz=2.8e-2)
    r = run_scenario("hover", alpha=alpha, plant=heavy)
    late = r.t >= 10.0
    for axis in ("x", "y", "z"):
        assert np.max(np.abs(r.error(axis)[late])) <= 5e-3, axis


def test_motor_lag_delays_the_applied_thrust_and_the_loop_still_holds():
    from fosmc_sitl.model import VehicleParams
    tau = 0.02
    r = run_scenario("hover", alpha=1.0, vehicle=VehicleParams(motor_time_constant=tau))
    first = r.column("U_mu")[0] / r.column("u_mu")[0]
    assert first == pytest.approx(1.0 - math.exp(-1e-3 / tau), rel=1e-9)  # from rest
    late = r.t >= 10.0
    for axis in ("x", "y", "z"):
        assert np.max(np.abs(r.error(axis)[late])) <= 5e-3, axis

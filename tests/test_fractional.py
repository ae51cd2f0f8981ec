"""The fractional engine against exact solutions, its own exact-history mode and scipy.

Exact solutions are from docs/notes.md §2; Mittag-Leffler values come from pymittagleffler
(Garrappa's algorithm), an implementation independent of ours.
"""
import math

import numba
import numpy as np
import pytest
from pymittagleffler import mittag_leffler
from scipy.integrate import solve_ivp
from scipy.special import gamma

from fosmc_sitl.fractional import (
    CaputoDerivative,
    FDESolver,
    HorizonError,
    RLIntegral,
    Status,
    soe_table,
    solve_fde,
)
from fosmc_sitl.fractional.soe import kernel


def ml(z, a, b=1.0):
    return np.real(mittag_leffler(np.asarray(z, dtype=float), a, b))


def observed_order(errors, steps):
    """Least-squares slope of log(error) against log(h)."""
    return float(np.polyfit(np.log(steps), np.log(errors), 1)[0])


def stream(op, signal, n):
    h = op.h
    return np.array([op.step(signal(k * h)) for k in range(n + 1)])


# --- SOE kernel tables ---------------------------------------------------------------------

@pytest.mark.parametrize("mu", [0.1, 0.3, 0.6, 0.9, 1.3, 1.6, 1.9])
def test_soe_table_meets_its_tolerance_at_points_it_was_not_checked_on(mu):
    tab = soe_table(mu, 1e-3, 600.0, 1e-9)
    rng = np.random.default_rng(0)
    t = np.exp(rng.uniform(np.log(1e-3), np.log(600.0), 5000))
    rel = np.abs(tab(t) - kernel(mu, t)) / kernel(mu, t)
    assert rel.max() <= 1e-9


def test_soe_table_for_a_million_second_horizon_stays_small():
    tab = soe_table(0.6, 1e-3, 1e6, 1e-9)
    assert tab.size <= 64  # the trapezoid rule alone: over 100 terms
    assert tab.max_rel_error <= 1e-9


@pytest.mark.parametrize("mu, horizon", [(0.05, 1e8), (0.4, 1e6), (0.95, 1e6), (1.5, 1e8)])
def test_soe_table_gauss_part_keeps_a_positive_sum_accurate_to_the_horizon(mu, horizon):
    tab = soe_table(mu, 1e-3, horizon, 1e-9)
    assert np.all(tab.lam > 0) and np.all(tab.w > 0)  # completely monotone, like the kernel
    t = np.geomspace(horizon / 50, horizon, 2000)  # where only the slow (Gauss) terms matter
    rel = np.abs(tab(t) - kernel(mu, t)) / kernel(mu, t)
    assert rel.max() <= 1e-9


@pytest.mark.parametrize("mu, h, horizon, tol", [
    (0.6, 1e-3, 600.6, 1e-9), (0.4, 0.016, 600.6, 1e-6), (0.05, 1e-3, 1e6, 1e-9),
    (0.5, 0.01, 0.02, 1e-4)])  # the last: too few slow exponentials to compress
def test_soe_table_reports_its_own_error_on_the_check_grid_bit_for_bit(mu, h, horizon, tol):
    """The build evaluates the exponentials it keeps once for all its trials: the error it
    reports is still exactly the table's own, evaluated plainly on the 4000-point grid."""
    tab = soe_table(mu, h, horizon, tol)
    grid = np.geomspace(h, horizon, 4000)
    exact = kernel(mu, grid)
    plain = np.exp(-np.multiply.outer(grid, tab.lam)) @ tab.w
    assert float(np.max(np.abs(plain - exact) / exact)) == tab.max_rel_error <= 0.5 * tol


def test_soe_tables_of_other_keys_differ():
    base = soe_table(0.6, 1e-3, 100.0, 1e-8)
    for other in (soe_table(0.7, 1e-3, 100.0, 1e-8), soe_table(0.6, 2e-3, 100.0, 1e-8),
                  soe_table(0.6, 1e-3, 200.0, 1e-8), soe_table(0.6, 1e-3, 100.0, 1e-6)):
        assert other is not base
        assert other.lam.size != base.lam.size or not np.array_equal(other.w, base.w)


def test_soe_table_is_built_once_per_key():
    assert soe_table(0.4, 1e-3, 100.0, 1e-8) is soe_table(0.4, 1e-3, 100.0, 1e-8)


def test_soe_table_of_order_one_is_the_exact_constant():
    tab = soe_table(1.0, 1e-3, 100.0)
    assert tab.size == 1 and tab(np.array([0.5, 50.0])) == pytest.approx([1.0, 1.0], abs=0)


@pytest.mark.parametrize("args, match", [
    ((0.0, 1e-3, 1.0), "outside the supported range"),
    ((2.0, 1e-3, 1.0), "outside the supported range"),
    ((0.5, -1e-3, 1.0), "positive finite"),
    ((0.5, 1e-3, 1e-4), "at least the step"),
    ((0.5, 1e-3, float("inf")), "finite"),
])
def test_soe_table_rejects_bad_arguments_with_the_value(args, match):
    with pytest.raises(ValueError, match=match):
        soe_table(*args)


# --- Fast history against exact history ----------------------------------------------------

@pytest.mark.parametrize("operator, order", [(RLIntegral, mu) for mu in (0.3, 0.6, 0.9, 1.3, 1.6)]
                         + [(CaputoDerivative, nu) for nu in (0.3, 0.6, 0.9)])
def test_fast_operator_matches_exact_history_to_1e_9(operator, order):
    n, h = 3000, 1e-3
    sig = lambda t: np.array([math.sin(3.0 * t), math.cos(t) + 0.5 * t])
    fast = stream(operator(order, h, n * h, 2), sig, n)
    exact = stream(operator(order, h, n * h, 2, exact=True), sig, n)
    assert np.max(np.abs(fast - exact)) <= 1e-9 * np.max(np.abs(exact))


@pytest.mark.parametrize("window", [1, 5, 8, 13, 24])
def test_fast_operator_matches_exact_history_to_1e_9_at_any_window(window):
    # windows below, at, between and at multiples of the eight lags the window sum takes
    # per pass (bank.base_raw), so every path of it carries the result
    n, h = 2000, 1e-3
    sig = lambda t: np.array([math.sin(3.0 * t), math.cos(t) + 0.5 * t, math.exp(-t)])
    fast = stream(RLIntegral(0.6, h, n * h, 3, window=window), sig, n)
    exact = stream(RLIntegral(0.6, h, n * h, 3, exact=True), sig, n)
    assert np.max(np.abs(fast - exact)) <= 1e-9 * np.max(np.abs(exact))


@numba.njit(cache=True)
def _oscillators(t, y):
    out = np.empty(y.size)
    for p in range(y.size // 2):
        out[2 * p] = y[2 * p + 1]
        out[2 * p + 1] = -(1.0 + p) * y[2 * p]
    return out


@pytest.mark.parametrize("alpha", [0.3, 0.6, 0.9])
def test_fast_solver_matches_exact_history_to_1e_9(alpha):
    y0 = np.array([1.0, 0.0, 0.5, 0.2, -1.0, 0.0])
    _, fast = solve_fde(_oscillators, alpha, (0.0, 5.0), y0, 1e-3)
    _, exact = solve_fde(_oscillators, alpha, (0.0, 5.0), y0, 1e-3, exact=True)
    assert np.max(np.abs(fast - exact)) <= 1e-9 * np.max(np.abs(exact))


# --- The solver against exact solutions ----------------------------------------------------

@pytest.mark.parametrize("alpha", [0.3, 0.6, 0.9])
def test_relaxation_converges_to_mittag_leffler_at_order_one_plus_alpha(alpha):
    errs, hs = [], [1e-2, 5e-3, 2.5e-3]
    for h in hs:
        t, y = solve_fde(lambda t, y: -y, alpha, (0.0, 2.0), [1.0], h)
        far = t >= 0.5
        errs.append(np.max(np.abs(y[far, 0] - ml(-t[far] ** alpha, alpha))))
    assert errs[-1] < 1e-4
    assert observed_order(errs, hs) >= 1.0 + alpha - 0.1


def test_alpha_one_is_a_second_order_method():
    errs, hs = [], [1e-2, 5e-3, 2.5e-3]
    for h in hs:
        t, y = solve_fde(lambda t, y: -y, 1.0, (0.0, 2.0), [1.0], h)
        errs.append(np.max(np.abs(y[:, 0] - np.exp(-t))))
    assert observed_order(errs, hs) == pytest.approx(2.0, abs=0.05)


@pytest.mark.parametrize("alpha", [0.6, 0.9])
def test_fractional_oscillator_pairs_follow_their_mittag_leffler_solution(alpha):
    t, y = solve_fde(_oscillators, alpha, (0.0, 4.0), [1.0, 0.0, 1.0, 0.0], 1e-3)
    for p, k in enumerate([1.0, 2.0]):
        x1 = ml(-k * t ** (2 * alpha), 2 * alpha)
        x2 = -k * t**alpha * ml(-k * t ** (2 * alpha), 2 * alpha, 1 + alpha)
        assert np.max(np.abs(y[:, 2 * p] - x1)) < 1e-4
        assert np.max(np.abs(y[200:, 2 * p + 1] - x2[200:])) < 1e-3


@pytest.mark.parametrize("alpha", [0.3, 0.6, 0.9])
def test_diethelm_ford_freed_nonlinear_benchmark(alpha):
    a = alpha

    def f(t, y):
        yy = max(y[0], 0.0)
        return np.array([
            40320.0 / gamma(9 - a) * t ** (8 - a)
            - 3.0 * gamma(5 + a / 2) / gamma(5 - a / 2) * t ** (4 - a / 2)
            + 9.0 / 4.0 * gamma(a + 1) + (1.5 * t ** (a / 2) - t**4) ** 3 - yy**1.5
        ])

    errs, hs = [], [1 / 80, 1 / 160, 1 / 320]
    for h in hs:
        t, y = solve_fde(f, a, (0.0, 1.0), [0.0], h)
        exact = t**8 - 3.0 * t ** (4 + a / 2) + 9.0 / 4.0 * t**a
        errs.append(abs(y[-1, 0] - exact[-1]))
    assert errs[-1] < 1e-3
    assert observed_order(errs, hs) >= 1.0 + a - 0.1


def test_alpha_one_matches_scipy_solve_ivp_on_a_nonlinear_system():
    def vdp(t, y):
        return np.array([y[1], 1.5 * (1 - y[0] ** 2) * y[1] - y[0]])

    t, y = solve_fde(vdp, 1.0, (0.0, 5.0), [2.0, 0.0], 1e-4)
    ref = solve_ivp(vdp, (0.0, 5.0), [2.0, 0.0], method="DOP853", rtol=1e-12, atol=1e-12,
                    t_eval=t[::1000])
    assert np.max(np.abs(y[::1000] - ref.y.T)) <= 1e-6


def test_implicit_corrector_is_stable_where_explicit_pece_blows_up():
    lam, alpha, h = 300.0, 0.6, 1e-3  # lam h^alpha = 4.8, past explicit PECE's 1.4
    explicit = FDESolver(lambda t, y: -lam * y, alpha, [1.0], h, horizon=1.0)
    with np.errstate(over="ignore", invalid="ignore"):
        explicit.run(1000)
    implicit = FDESolver(lambda t, y: -lam * y, alpha, [1.0], h, horizon=1.0, implicit=True,
                         jac=lambda t, y: np.array([[-lam]]))
    implicit.run(1000)
    assert explicit.status is Status.DIVERGED or abs(explicit.y[0]) > 1e3
    assert implicit.status is Status.RUNNING
    assert implicit.y[0] == pytest.approx(ml(-lam * 1.0**alpha, alpha), rel=2e-2)


# --- Operators against exact values --------------------------------------------------------

@pytest.mark.parametrize("nu", [0.3, 0.6, 0.9])
def test_caputo_derivative_of_t_squared_converges_at_order_two_minus_nu(nu):
    errs, hs = [], [1e-2, 5e-3, 2.5e-3]
    for h in hs:
        n = int(round(2.0 / h))
        v = stream(CaputoDerivative(nu, h, 2.0), lambda t: [t * t], n)[:, 0]
        t = h * np.arange(n + 1)
        errs.append(np.max(np.abs(v - 2.0 / gamma(3 - nu) * t ** (2 - nu))))
    assert observed_order(errs, hs) >= 2.0 - nu - 0.1


@pytest.mark.parametrize("mu", [0.3, 0.6, 0.9, 1.5])
def test_integral_of_a_power_law(mu):
    h, b = 1e-3, 1.0
    n = 2000
    v = stream(RLIntegral(mu, h, n * h), lambda t: [t**b], n)[:, 0]
    t = h * np.arange(n + 1)
    # The trapezoid rule is exact on piecewise-linear data, so only rounding remains.
    assert np.max(np.abs(v - gamma(b + 1) / gamma(b + 1 + mu) * t ** (b + mu))) < 1e-10


@pytest.mark.parametrize("g", [0.3, 0.6, 0.9])
def test_caputo_derivative_of_a_sine_converges_at_order_two_minus_g(g):
    w, errs, hs = 2.0, [], [4e-3, 2e-3, 1e-3]
    for h in hs:
        n = int(round(5.0 / h))
        v = stream(CaputoDerivative(g, h, n * h), lambda t: [math.sin(w * t)], n)[:, 0]
        t = h * np.arange(n + 1)
        exact = w * t ** (1 - g) * ml(-(w**2) * t**2, 2.0, 2.0 - g)
        errs.append(np.max(np.abs(v - exact)))
    assert errs[-1] < 1e-3
    assert observed_order(errs, hs) >= 2.0 - g - 0.1


@pytest.mark.parametrize("m", [0.3, 0.6, 1.4])
def test_integral_of_a_sine(m):
    w, h, n = 2.0, 1e-3, 5000
    v = stream(RLIntegral(m, h, n * h), lambda t: [math.sin(w * t)], n)[:, 0]
    t = h * np.arange(n + 1)
    exact = w * t ** (1 + m) * ml(-(w**2) * t**2, 2.0, 2.0 + m)
    assert np.max(np.abs(v - exact)) < 1e-6


def test_caputo_derivative_above_one_uses_the_supplied_first_derivative():
    nu, h, n = 1.4, 1e-3, 2000
    op = CaputoDerivative(nu, h, n * h)
    v = np.array([op.step([(k * h) ** 3], dx=[3 * (k * h) ** 2])[0] for k in range(n + 1)])
    t = h * np.arange(n + 1)
    assert np.max(np.abs(v - 6.0 / gamma(4 - nu) * t ** (3 - nu))) < 1e-3


# --- Bounded memory, horizon and input errors ----------------------------------------------

def test_history_does_not_grow_with_the_number_of_steps():
    sol = FDESolver(_oscillators, 0.6, np.ones(12), 1e-3, horizon=1000.0)
    sol.run(1000)
    shapes = [a.shape for a in sol.bank]
    sol.run(50_000)
    assert [a.shape for a in sol.bank] == shapes
    assert sum(a.size for a in sol.bank) < 12 * (2 * 120 + 20) + 100


def test_stepping_past_the_horizon_raises_instead_of_degrading():
    op = RLIntegral(0.5, 0.1, 1.0)
    for k in range(11):
        op.step([1.0])
    with pytest.raises(HorizonError, match="past the horizon"):
        op.step([1.0])
    sol = FDESolver(lambda t, y: -y, 0.5, [1.0], 0.1, horizon=1.0)
    sol.run(10)
    with pytest.raises(HorizonError, match="horizon"):
        sol.step()


def test_reset_moves_the_lower_terminal():
    op = RLIntegral(0.5, 1e-2, 10.0)
    first = [op.step([1.0])[0] for _ in range(101)]
    op.reset()
    again = [op.step([1.0])[0] for _ in range(101)]
    assert again == pytest.approx(first, abs=1e-15)


def test_non_finite_samples_and_orders_are_refused_with_the_value():
    op = RLIntegral(0.5, 1e-3, 1.0, n_signals=2)
    with pytest.raises(ValueError, match="non-finite"):
        op.step([1.0, float("nan")])
    with pytest.raises(ValueError, match="expected 2 samples"):
        op.step([1.0])
    with pytest.raises(ValueError, match="alpha=1.5"):
        FDESolver(lambda t, y: y, 1.5, [1.0], 1e-3, 1.0)
    with pytest.raises(ValueError, match="nu=1.0"):
        CaputoDerivative(1.0, 1e-3, 1.0)
    with pytest.raises(ValueError, match="y0"):
        FDESolver(lambda t, y: y, 0.5, [float("inf")], 1e-3, 1.0)


def test_a_diverging_solution_reports_it():
    sol = FDESolver(lambda t, y: y * y, 0.8, [1.0], 1e-2, horizon=100.0)
    with np.errstate(over="ignore", invalid="ignore"):
        sol.run(5000)
    assert sol.status is Status.DIVERGED
    assert not np.isfinite(sol.y[0]) or abs(sol.y[0]) > 1e100

"""Fractional engine speed: SOE history against exact history and against PyPI's fodeint.

Problem (issue 2): six pairs D^a x1 = x2, D^a x2 = -k x1 (12 states), a = 0.6, h = 1 ms.
Prints seconds, steps per second, per-step cost early vs late, accuracy against the
Mittag-Leffler solution, and ratios measured side by side in this one run.
"""
from __future__ import annotations

import argparse
import time

import numba
import numpy as np
from pymittagleffler import mittag_leffler

from fosmc_sitl.fractional import FDESolver

ALPHA, H = 0.6, 1e-3
K = np.array([1.0, 2.0, 4.0, 0.5, 3.0, 1.5])
Y0 = np.zeros(12)
Y0[::2] = 1.0


@numba.njit(cache=True)
def pairs(t, y):
    out = np.empty(12)
    for p in range(6):
        out[2 * p] = y[2 * p + 1]
        out[2 * p + 1] = -K[p] * y[2 * p]
    return out


def exact_x1(t):
    z = -np.multiply.outer(np.atleast_1d(t) ** (2 * ALPHA), K)
    return np.real(mittag_leffler(z, 2 * ALPHA, 1.0))


def ours(n, exact=False):
    sol = FDESolver(pairs, ALPHA, Y0, H, horizon=n * H, exact=exact)
    t0 = time.perf_counter()
    sol.run(n)
    return time.perf_counter() - t0, sol.y[::2].copy()


def per_step_cost(n_total, probe=2000, repeats=5):
    """Seconds per step in a probe of `probe` steps near step 1000 and near the end."""
    sol = FDESolver(pairs, ALPHA, Y0, H, horizon=n_total * H)
    sol.run(1000 - probe // 2)
    early = min(_timed(sol, probe // repeats) for _ in range(repeats))
    sol.run(n_total - sol.n - probe)
    late = min(_timed(sol, probe // repeats) for _ in range(repeats))
    return early, late


def _timed(sol, k):
    t0 = time.perf_counter()
    sol.run(k)
    return (time.perf_counter() - t0) / k


def fodeint_run(n):
    import fodeint

    def f(y, t):
        return np.asarray(pairs(t, y))

    tspan = np.linspace(0.0, n * H, n + 1)
    t0 = time.perf_counter()
    y = fodeint.fodeint(ALPHA, f, Y0.copy(), tspan)
    return time.perf_counter() - t0, y[-1, ::2]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=600_000, help="fast-history run (default 600k)")
    ap.add_argument("--exact-steps", type=int, default=60_000, help="exact-history run")
    ap.add_argument("--fodeint-steps", type=int, default=10_000, help="fodeint run")
    a = ap.parse_args()

    ours(100)  # compile (or load the numba cache) outside the timings
    ours(100, exact=True)
    sec, x = ours(a.steps)
    err = np.max(np.abs(x - exact_x1(a.steps * H)))
    print(f"SOE history   {a.steps:>8d} steps  {sec:7.3f} s  {a.steps / sec:10.0f} steps/s  "
          f"{a.steps * H / sec:7.0f}x real time  |x1 - exact| = {err:.2e}")
    early, late = per_step_cost(a.steps)
    print(f"per-step cost near step 1000: {early * 1e9:.0f} ns, near step {a.steps}: "
          f"{late * 1e9:.0f} ns, late/early = {late / early:.2f}")

    n = a.exact_steps
    sec_f, x_f = ours(n)
    sec_e, x_e = ours(n, exact=True)
    ex = exact_x1(n * H)
    print(f"N = {n}: SOE {sec_f:.3f} s (err {np.max(np.abs(x_f - ex)):.2e}), exact history "
          f"{sec_e:.3f} s (err {np.max(np.abs(x_e - ex)):.2e}), |SOE - exact| = "
          f"{np.max(np.abs(x_f - x_e)):.2e};  speed ratio exact/SOE = {sec_e / sec_f:.0f}x")

    n = a.fodeint_steps
    sec_f, x_f = ours(n)
    sec_o, x_o = fodeint_run(n)
    ex = exact_x1(n * H)
    print(f"N = {n}: SOE {sec_f:.4f} s (err {np.max(np.abs(x_f - ex)):.2e}), fodeint 0.1.0 "
          f"{sec_o:.3f} s (err {np.max(np.abs(x_o - ex)):.2e});  speed ratio fodeint/SOE = "
          f"{sec_o / sec_f:.0f}x")


if __name__ == "__main__":
    main()

"""The libm floor of a closed-loop period: the transcendental calls alone, beside the kernel.

The 10-minute spiral at alpha = 0.6 with FO-SMC (bench_batch.py's set-up) makes, per control
period once armed and flying, these libm calls and no others (counted from the code and by
counting wrappers bound to libm's names in a freshly compiled run_loop: 36 per period, the
same in every period). LLVM fuses a sin and a cos of one argument into one sincos, and the
two sin of one argument in references.scripted_at into one; sqrt is the sqrtsd instruction
(extract_attitude 2, pwm_jit 4), the motor lag's expm1 is skipped (motor_time_constant 0), the
disturbances' sin / log / cos are skipped (none configured), integer powers are multiplies.

    pow     19   1 in _frac_references (t^(1-2a)), per channel 2 in surface_term's sig(e1),
                 sig(D^(1-a) e2) (|.|^beta) and 1 in reaching_law (|s|^gamma): 6 x 3
    sincos  14   4 in scripted_at (one per axis x, y, z, psi), 1 in extract_attitude (psi_d),
                 3 per plant_rhs (phi, theta, psi) x 3 evaluations: the first half of the
                 PECE step, the corrector pass, the final evaluation
    tan      1   extract_attitude (the tilt limit)
    asin     1   extract_attitude (phi_d)
    atan2    1   extract_attitude (theta_d)

A compiled loop makes exactly that mix per "period", with arguments in the ranges the flight
has them (recorded from the kernel's calls over its first minute and the trajectory's over
600 s: many are exact zeros, the yaw channel's errors and angles, which libm returns at once),
read from a table of 512 periods so that nothing can be hoisted, every result summed so that
nothing can be dropped. Printed side by side in one run, each row the thread's CPU time
(time.thread_time) per period:

  empty     the same loop reading and summing the arguments, no calls (subtracted below)
  floor     the calls, independent of each other as most of the kernel's are (the CPU may
            overlap them): the lower bound on what the calls cost
  chained   each call's argument depends on the previous call's result (x + 0.0 * r): no
            overlap, the upper bound
  kernel    the real thing: ClosedLoop on the spiral at alpha 0.6 (bench_batch.py's "alone")

against the budget of issue 10 / 11 (1.0 us per vehicle-period per core), and each libm
function alone: ns per call (the period's calls of that function, minus the empty loop).

    .venv/bin/python benchmarks/bench_floor.py [--periods 1e6] [--kernel-periods 3e5] [--rounds 3]
"""
from __future__ import annotations

import argparse
import math
import time

import numba
import numpy as np

from fosmc_sitl.references import spiral_trajectory
from fosmc_sitl.sim import ClosedLoop, LoopConfig

CONFIG = LoopConfig(alpha=0.6, dt=1e-3, horizon=601.0)
BUDGET_US = 1.0
ROWS = 512  # periods of arguments in the table (229 kB: stays in L2)

# Columns of a row of the argument table: 19 pow (base, exponent), 14 sincos, tan, asin,
# atan2 (y, x).
N_POW, N_SC = 19, 14
C_POW = 0
C_SC = C_POW + 2 * N_POW
C_TAN = C_SC + N_SC
C_ASIN = C_TAN + 1
C_ATAN2 = C_ASIN + 1
N_COL = C_ATAN2 + 2
FUNCS = ("pow", "sincos", "tan", "asin", "atan2")


def argument_table(rows: int = ROWS, seed: int = 1) -> np.ndarray:
    """Arguments of `rows` periods, each call site's in the range the spiral flies it
    (log-uniform between the bounds seen; exact zeros where the flight has them)."""
    rng = np.random.default_rng(seed)
    A = np.empty((rows, N_COL))

    def logu(lo, hi):
        return np.exp(rng.uniform(math.log(lo), math.log(hi), rows))

    t = np.sort(rng.uniform(0.0, 600.0, rows))  # the periods' times over the 10 minutes
    alpha, beta, gamma = CONFIG.alpha, 0.7, 0.5
    pw = [(np.maximum(t, 1e-3), 1.0 - 2.0 * alpha)]  # _frac_references: max(t, h)^(1 - 2a)
    for ch in range(6):  # |e1|^beta, |D^(1-a) e2|^beta, |s|^gamma
        if ch < 3:  # x, y, z: m, m/s^a
            sites = ((1e-10, 1e-3, beta), (1e-10, 1e-3, beta), (1e-7, 1e-3, gamma))
        elif ch < 5:  # phi, theta: rad
            sites = ((1e-11, 3e-4, beta), (1e-9, 3e-4, beta), (1e-10, 2e-6, gamma))
        else:  # psi: the spiral holds yaw at exactly 0
            sites = ((0.0, 0.0, beta), (0.0, 0.0, beta), (0.0, 0.0, gamma))
        for lo, hi, e in sites:
            pw.append((logu(lo, hi) if hi > 0 else np.zeros(rows), e))
    for j, (base, e) in enumerate(pw):
        A[:, C_POW + 2 * j] = base
        A[:, C_POW + 2 * j + 1] = e
    sc = [0.15 * t, 0.2 * t + math.pi / 2, np.zeros(rows), np.zeros(rows),  # scripted_at
          np.zeros(rows)]  # extract_attitude: psi_d
    for _ in range(3):  # plant_rhs x 3: phi, theta, psi
        sc += [logu(1e-4, 0.0122), logu(1e-3, 0.055), np.zeros(rows)]
    for j, x in enumerate(sc):
        A[:, C_SC + j] = x
    A[:, C_TAN] = CONFIG.limits.max_tilt
    A[:, C_ASIN] = logu(1e-3, 0.052) * rng.choice((-1.0, 1.0), rows)
    A[:, C_ATAN2] = logu(2e-3, 0.5) * rng.choice((-1.0, 1.0), rows)
    A[:, C_ATAN2 + 1] = rng.uniform(9.78, 9.84, rows)
    return A


def make_loop(chained: bool, calls: tuple):
    """A compiled loop of n periods over the argument table making the calls of the functions
    in `calls` (the others' arguments only summed, as the empty loop does)."""
    do_pow, do_sc, do_tan, do_asin, do_atan2 = (f in calls for f in FUNCS)

    @numba.njit(cache=True)
    def periods(n, A):
        acc = 0.0
        d = 0.0  # 0.0 * the previous result when chained, else the constant 0.0
        row = 0
        for _ in range(n):
            a = A[row]
            for j in range(N_POW):
                x = a[C_POW + 2 * j] + d
                if do_pow:
                    r = math.pow(x, a[C_POW + 2 * j + 1])
                    acc += r
                    if chained:
                        d = r * 0.0
                else:
                    acc += x + a[C_POW + 2 * j + 1]
            for j in range(N_SC):
                x = a[C_SC + j] + d
                if do_sc:
                    s, c = math.sin(x), math.cos(x)  # one sincos, as in the kernel
                    acc += s + c
                    if chained:
                        d = (s + c) * 0.0
                else:
                    acc += x
            x = a[C_TAN] + d
            if do_tan:
                r = math.tan(x)
                acc += r
                if chained:
                    d = r * 0.0
            else:
                acc += x
            x = a[C_ASIN] + d
            if do_asin:
                r = math.asin(x)
                acc += r
                if chained:
                    d = r * 0.0
            else:
                acc += x
            x = a[C_ATAN2] + d
            if do_atan2:
                r = math.atan2(x, a[C_ATAN2 + 1])
                acc += r
                if chained:
                    d = r * 0.0
            else:
                acc += x + a[C_ATAN2 + 1]
            row += 1
            if row == A.shape[0]:
                row = 0
        return acc

    return periods


def cpu_per_period(fn, n: int, A: np.ndarray) -> float:
    """This thread's CPU microseconds per period of fn(n, A)."""
    c0 = time.thread_time()
    fn(n, A)
    return (time.thread_time() - c0) / n * 1e6


def kernel_per_period(n: int, chunk: int = 1000) -> float:
    """This thread's CPU microseconds per period of the real loop on the spiral."""
    loop = ClosedLoop(CONFIG)
    loop.reset((0.0, 0.0, 0.0))
    loop.set_trajectory(spiral_trajectory())
    loop.armed = True
    c0 = time.thread_time()
    left = n
    while left > 0:
        k = min(chunk, left)
        status = loop.step(k)
        if status.name != "OK":
            raise SystemExit(f"the vehicle stopped: {status.name}")
        left -= k
    return (time.thread_time() - c0) / n * 1e6


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--periods", type=float, default=1e6, help="periods of each floor loop")
    ap.add_argument("--kernel-periods", type=float, default=3e5,
                    help="periods of the real kernel (default 3e5: 300 s of the spiral)")
    ap.add_argument("--rounds", type=int, default=3, help="rounds, alternating every row")
    args = ap.parse_args()
    n, nk = int(args.periods), int(args.kernel_periods)

    A = argument_table()
    loops = {"empty": make_loop(False, ()), "floor": make_loop(False, FUNCS),
             "chained": make_loop(True, FUNCS)}
    alone = {f: make_loop(False, (f,)) for f in FUNCS}
    per = {"pow": N_POW, "sincos": N_SC, "tan": 1, "asin": 1, "atan2": 1}
    for fn in list(loops.values()) + list(alone.values()):  # compile outside the timing
        fn(10, A)
    kernel_per_period(10)

    rows = {k: [] for k in ("kernel", "empty", "floor", "chained")}
    each = {f: [] for f in FUNCS}
    for _ in range(args.rounds):
        rows["kernel"].append(kernel_per_period(nk))
        for name, fn in loops.items():
            rows[name].append(cpu_per_period(fn, n, A))
        for f, fn in alone.items():
            each[f].append(cpu_per_period(fn, n, A))
    best = {k: min(v) for k, v in rows.items()}
    empty = best["empty"]

    print(f"spiral, alpha = {CONFIG.alpha:g}, dt = 1 ms, FO-SMC: per period 19 pow, 14 sincos, "
          f"1 tan, 1 asin, 1 atan2 (36 libm calls); thread CPU, best of {args.rounds} rounds")
    print(f"{'':>30s}{'us/period':>11s}{'- empty':>9s}{'vs budget':>11s}{'vs kernel':>11s}"
          f"   rounds")
    for name, label in (("empty", "empty loop (table, sums)"),
                        ("floor", "floor: calls independent"),
                        ("chained", "chained: each on the last"),
                        ("kernel", "kernel (ClosedLoop, alone)")):
        v = best[name]
        net = v if name == "kernel" else v - empty
        print(f"{label:>30s}{v:11.3f}{net:9.3f}{net / BUDGET_US:10.2f}x"
              f"{net / best['kernel']:10.2f}x   " + " ".join(f"{x:.3f}" for x in rows[name]))
    print(f"{'budget (issues 10, 11)':>30s}{BUDGET_US:11.3f}")
    print("\neach function alone (the period's calls of it, the others' arguments summed):")
    total = 0.0
    for f in FUNCS:
        v = min(each[f]) - empty
        total += v
        print(f"   {f:>7s} x {per[f]:2d}: {v:6.3f} us/period, {v / per[f] * 1e3:6.1f} ns per call")
    print(f"   sum of the five: {total:.3f} us/period (floor {best['floor'] - empty:.3f})")
    print("(figures from a shared 2-core machine: compare the rows of one run, not runs)")


if __name__ == "__main__":
    main()

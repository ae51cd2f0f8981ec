"""Caputo FDE systems D^alpha y = f(t, y), 0 < alpha <= 1, as a stepper in the spirit of scipy.

The equation is the Volterra form y(t) = y0 + I^alpha f(t, y(t)); the product trapezoid rule
on f (fractional Adams-Bashforth-Moulton, Diethelm, Ford & Freed 2002) with an SOE history
(bank.py) gives, at each step,

    y_{n+1} = y0 + base_{n+1} + c0 * f(t_{n+1}, y_{n+1}),   c0 = h^alpha / Gamma(alpha + 2),

where base holds every known sample. The predictor takes f_{n+1} = f_n; each corrector pass
re-evaluates f at the new estimate (P(EC)^k E with `passes = k`, default 1). At alpha = 1 this
is Heun's method (second order). `implicit=True` solves the corrector equation by Newton's
method instead, for stiff parts: explicit PECE is only stable for lam h^alpha below about 1.4 at
alpha = 0.6.

    sol = FDESolver(fun, alpha=0.6, y0=np.zeros(12), h=1e-3, horizon=600.0)
    while sol.t < 10.0:
        sol.step()                          # sol.t (s), sol.y (shape (n,))

When `fun` is a numba-compiled function, `run(n_steps)` and `solve_fde` step inside compiled
code (about a microsecond per step for 12 states); a plain Python `fun` works everywhere.

`pece_stepper(fun)` makes that compiled step on its own, for compiled loops that own their
banks: the closed loop (stages.py) integrates the plant and its attitude filter with it, and
run() uses it too, so the tests of this solver cover the integrator that flies.
"""
from __future__ import annotations

import math
from enum import Enum
from functools import lru_cache

import numba
import numpy as np
from numba.core.registry import CPUDispatcher

from .bank import bank_advance, bank_base, bank_commit, integral_bank
from .operators import HorizonError

__all__ = ["FDESolver", "solve_fde", "Status", "pece_stepper"]


class Status(Enum):
    """Solver status; each member carries the message a user reads."""

    RUNNING = "running"
    DIVERGED = "the solution became non-finite"
    NEWTON_FAILED = "the implicit corrector did not converge"


def pece_stepper(fun, cache=True):
    """The compiled P(EC)^k E step of the Volterra form y = known + c0 f(t, y) for one `fun`.

    fun(t, y, args, out) is a numba-compiled function that writes f(t, y) into out (n,);
    args is any tuple it needs (inputs held over the step, parameters). The returned
    compiled function

        pece_step(args, t, known, c0, f_n, passes, y_new, f_new)

    takes known (n,): every term of y_{n+1} but the newest sample's (y0 + base: the history at
    the new index), c0: that sample's weight, f_n (n,): the slope at the previous sample (the
    predictor's guess); on return y_new holds y_{n+1} and f_new the slope f(t, y_{n+1}) to
    commit as the bank's newest sample. (A factory, not a function taking `fun`: numba caches
    neither first-class functions nor functions that take one.)
    """
    @numba.njit(cache=cache, _nrt=False, no_cpython_wrapper=True, no_cfunc_wrapper=True)
    def pece_step(args, t, known, c0, f_n, passes, y_new, f_new):
        n = known.size
        for i in range(n):
            y_new[i] = known[i] + c0 * f_n[i]
        for _ in range(passes):
            fun(t, y_new, args, f_new)
            for i in range(n):
                y_new[i] = known[i] + c0 * f_new[i]
        fun(t, y_new, args, f_new)

    return pece_step


@lru_cache(maxsize=32)
def _compiled_steps(fun):
    """n_steps of the compiled pece_step for a user's compiled fun(t, y) -> array."""
    @numba.njit
    def f_out(t, y, args, out):
        r = fun(t, y)
        for i in range(out.size):
            out[i] = r[i]

    step = pece_stepper(f_out, cache=False)

    @numba.njit
    def steps(bank, t0, h, y0, y, f, n_steps, passes, record):
        """Advance n_steps; y, f (shape (n,)) hold the newest state and slope. Returns the
        number of steps taken (fewer if the state became non-finite)."""
        n = y.size
        base = np.empty(n)
        known = np.empty(n)
        y_new = np.empty(n)
        fn = np.empty(n)
        for k in range(n_steps):
            bank_advance(bank)
            idx = bank.ctr[0]
            t = t0 + idx * h
            bank_base(bank, base)
            c0 = bank.loc[0, 0]
            for i in range(n):
                known[i] = y0[i] + base[i]
            step((0.0,), t, known, c0, f, passes, y_new, fn)
            ok = True
            for i in range(n):
                y[i] = y_new[i]
                f[i] = fn[i]
                if not (math.isfinite(y_new[i]) and math.isfinite(fn[i])):
                    ok = False
            bank_commit(bank, f)
            if record.shape[0] > 0:
                record[k, :] = y
            if not ok:
                return k + 1
        return n_steps

    return steps


class FDESolver:
    """Stepper for D^alpha y = fun(t, y), y(t0) = y0 (Caputo, lower terminal t0).

    fun(t, y) -> array of shape (n,). alpha: order, 0 < alpha <= 1. y0: shape (n,). h: step
    (s). horizon: the longest run (s) the history must be accurate for; stepping past it raises
    HorizonError. tol: relative SOE tolerance (default 1e-9). window: newest steps integrated
    exactly (default 16). exact: full history (O(n) per step; the reference). passes: corrector
    passes. implicit: Newton corrector, with jac(t, y) -> (n, n) or finite differences.
    """

    def __init__(self, fun, alpha, y0, h, horizon, t0=0.0, tol=1e-9, window=None, exact=False,
                 passes=1, implicit=False, jac=None, newton_tol=1e-12, newton_maxiter=20):
        alpha = float(alpha)
        if not (0.0 < alpha <= 1.0):
            raise ValueError(f"order alpha={alpha!r} is outside the supported range 0 < alpha <= 1")
        if not (isinstance(passes, (int, np.integer)) and passes >= 1):
            raise ValueError(f"passes={passes!r} must be a positive integer")
        y0 = np.array(y0, dtype=float).reshape(-1)
        if not np.all(np.isfinite(y0)):
            raise ValueError(f"initial state y0={y0.tolist()} must be finite")
        if not math.isfinite(t0):
            raise ValueError(f"t0={t0!r} must be finite")
        self.fun, self.alpha, self.h, self.horizon = fun, alpha, float(h), float(horizon)
        self.t0, self.y0, self.passes = float(t0), y0, int(passes)
        self.implicit, self.jac = bool(implicit), jac
        self.newton_tol, self.newton_maxiter = newton_tol, newton_maxiter
        self.bank = integral_bank(alpha, h, horizon, y0.size, tol, window, exact)
        self.y = y0.copy()
        self.f = self._eval(self.t0, self.y)
        bank_commit(self.bank, self.f)
        self.status = Status.RUNNING if np.all(np.isfinite(self.f)) else Status.DIVERGED
        self._compiled = isinstance(fun, CPUDispatcher)

    @property
    def n(self) -> int:
        """Steps taken."""
        return int(self.bank.ctr[0])

    @property
    def t(self) -> float:
        """Current time (s), t0 + n h (no accumulated rounding)."""
        return self.t0 + self.n * self.h

    def _eval(self, t, y) -> np.ndarray:
        return np.asarray(self.fun(t, y), dtype=float).reshape(-1)

    def _check_horizon(self, n_steps: int) -> None:
        if self.n + n_steps > self.bank.par[1]:
            raise HorizonError(
                f"FDESolver: stepping to t = {self.t0 + (self.n + n_steps) * self.h:.6g} s passes "
                f"the horizon {self.horizon:.6g} s its history was built for; build with a "
                "longer horizon")

    def _newton(self, t, rhs, c0, y):
        n = y.size
        for _ in range(self.newton_maxiter):
            fy = self._eval(t, y)
            g = y - rhs - c0 * fy
            if self.jac is not None:
                J = np.asarray(self.jac(t, y), dtype=float)
            else:
                J = np.empty((n, n))
                for i in range(n):
                    d = 1e-7 * max(1.0, abs(y[i]))
                    yp = y.copy()
                    yp[i] += d
                    J[:, i] = (self._eval(t, yp) - fy) / d
            dy = np.linalg.solve(np.eye(n) - c0 * J, -g)
            y = y + dy
            if np.max(np.abs(dy)) <= self.newton_tol * max(1.0, np.max(np.abs(y))):
                return y, True
        return y, False

    def step(self) -> Status:
        """Advance one step of h; returns the status (RUNNING while the state is finite)."""
        if self.status is not Status.RUNNING:
            return self.status
        self._check_horizon(1)
        bank_advance(self.bank)
        t = self.t
        base = np.empty(self.y.size)
        bank_base(self.bank, base)
        c0 = self.bank.loc[0, 0]
        rhs = self.y0 + base
        y = rhs + c0 * self.f
        if self.implicit:
            y, ok = self._newton(t, rhs, c0, y)
            if not ok:
                self.status = Status.NEWTON_FAILED
        else:
            for _ in range(self.passes):
                y = rhs + c0 * self._eval(t, y)
        self.y = y
        self.f = self._eval(t, y)
        bank_commit(self.bank, self.f)
        if not (np.all(np.isfinite(y)) and np.all(np.isfinite(self.f))):
            self.status = Status.DIVERGED
        return self.status

    def run(self, n_steps: int, record: bool = False):
        """Take n_steps steps; with record=True return the states after each, shape (k, n)."""
        self._check_horizon(n_steps)
        if self._compiled and not self.implicit and self.status is Status.RUNNING:
            rec = np.empty((n_steps if record else 0, self.y.size))
            taken = _compiled_steps(self.fun)(self.bank, self.t0, self.h, self.y0, self.y,
                                              self.f, n_steps, self.passes, rec)
            if not (np.all(np.isfinite(self.y)) and np.all(np.isfinite(self.f))):
                self.status = Status.DIVERGED
            return rec[:taken] if record else None
        rows = []
        for _ in range(n_steps):
            status = self.step()
            if record:
                rows.append(self.y.copy())
            if status is not Status.RUNNING:
                break
        return np.array(rows).reshape(-1, self.y.size) if record else None


def solve_fde(fun, alpha, t_span, y0, h, **options):
    """Solve D^alpha y = fun(t, y) on t_span = (t0, t1) with step h; return (t, y).

    t: shape (N + 1,), y: shape (N + 1, n) including the initial state. Options are those of
    FDESolver (tol, window, exact, passes, implicit, jac); the horizon is the span.
    """
    t0, t1 = float(t_span[0]), float(t_span[1])
    if not (t1 > t0):
        raise ValueError(f"t_span={t_span!r} must have t1 > t0")
    n_steps = int(round((t1 - t0) / h))
    if n_steps < 1 or abs(n_steps * h - (t1 - t0)) > 1e-9 * max(1.0, t1 - t0):
        raise ValueError(f"span {t1 - t0} s is not a whole number of steps h={h}")
    sol = FDESolver(fun, alpha, y0, h, horizon=max(t1 - t0, h), t0=t0, **options)
    ys = sol.run(n_steps, record=True)
    y = np.vstack([sol.y0[None, :], ys])
    t = t0 + h * np.arange(y.shape[0])
    return t, y

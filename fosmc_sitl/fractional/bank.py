"""Product-integration banks: the one numerical kernel behind every fractional operator here.

A bank holds S signals sampled every h seconds and returns, at the current sample index n,

    V_n[s] = integral_0^{t_n} K(t_n - tau) f_s(tau) dtau,   K(t) = t^(mu-1)/Gamma(mu),

where f_s is the piecewise-linear interpolant of the samples (Riemann-Liouville integral I^mu,
product trapezoid rule) or, with difference weights, the L1 Caputo derivative (f' piecewise
constant). The last `window` intervals are integrated with exact product-integration weights;
everything older lives in per-exponential accumulators of an SOE table (soe.py), so a step costs
O(window + size) whatever n is. With `size = 0` and a window as long as the run, the same code is
the exact full-history method, which the tests use as the reference.

The bank is a NamedTuple of arrays so that numba-compiled loops (the FDE solver, the closed-loop
vehicle) can own and step it without Python in between. Functions here are the bank's whole
interface:

    bank_advance(bank)        move the evaluation index from n to n+1 (folds one interval into
                              the history when it leaves the window)
    bank_base(bank, out)      V_{n} without the newest sample's term (out: (S,))
    bank_commit(bank, x)      store the newest sample f_n (x: (S,))
    bank_value(bank, out)     V_n with every sample stored
    bank_c0(bank)             the newest sample's weight, so that V_n = base + c0 * f_n
                              (the constant bank.loc[0, 0] once a sample is stored)
    bank_reset(bank)          forget every sample (a new lower terminal)

Reading a NamedTuple field inside a compiled call costs an atomic reference-count pair; a
bank_advance pays about 100 ns for it, as much as its arithmetic on a small bank. A hot loop
that owns several banks therefore unpacks each once (`coef, loc, acc, buf, hist, ctr, par =
bank`) and calls the array forms advance_raw, base_raw, commit_raw, reset_raw, which the
functions above wrap.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

from .soe import check_kernel_args, soe_table

__all__ = [
    "Bank",
    "integral_bank",
    "caputo_bank",
    "bank_advance",
    "bank_base",
    "bank_commit",
    "bank_value",
    "bank_c0",
    "bank_reset",
    "advance_raw",
    "base_raw",
    "commit_raw",
    "reset_raw",
]

_GL_X, _GL_W = np.polynomial.legendre.leggauss(24)


# Rows of Bank.coef, per exponential j.
C_DECAY, C_AR, C_AL, C_BR, C_BL, C_P, C_Q = range(7)


class Bank(NamedTuple):
    """State of one product-integration bank (see module docstring), in few arrays because a
    compiled call pays a reference-count pair for every field it reads.

    coef: (7, m), per exponential j (m = SOE size, 0 in exact mode): decay e^(-lam h), the
      interval weights aR, aL (and bR, bL for 1 < mu < 2) of the newer/older sample, the read
      weights p (and q) at lag `window` (rows C_DECAY, C_AR, ...).
    loc: (3, window), local weights of the newer (row 0, "R") and older (row 1, "L") end of the
      interval at each lag; loc[0, 0] is the newest sample's weight c0. Row 2: the weight of
      the sample at lag l + 1 once the window is full, R[l + 1] + L[l] (R[window] = 0).
    acc: (2, S, m), history accumulators A (and B, used only for 1 < mu < 2).
    buf: (window + 1, S), ring buffer of the newest samples.
    hist: (S,), the history part of the value, refreshed by bank_advance.
    ctr: int64 (4,): evaluation index n, samples stored (n or n + 1), 1 when B is used, and
      n's ring-buffer slot n % (window + 1), kept so that no step pays an integer division.
    par: float64 (2,): step h (s), last supported evaluation index (horizon / h).
    """

    coef: np.ndarray
    loc: np.ndarray
    acc: np.ndarray
    buf: np.ndarray
    hist: np.ndarray
    ctr: np.ndarray
    par: np.ndarray

    @property
    def size(self) -> int:
        """Number of exponentials (0 in exact mode)."""
        return self.coef.shape[1]

    @property
    def window(self) -> int:
        return self.loc.shape[1]


def _gamma_k(z: np.ndarray, k: int) -> np.ndarray:
    """integral_0^1 v^k e^(-z v) dv for z >= 0, accurate for small and large z."""
    z = np.asarray(z, dtype=float)
    out = np.empty_like(z)
    small = z < 1.0
    zs = z[small]
    term = np.ones_like(zs)
    acc = term / (k + 1)
    for m in range(1, 30):
        term = term * (-zs) / m
        acc = acc + term / (m + k + 1)
    out[small] = acc
    zl = z[~small]
    e = np.exp(-zl)
    if k == 0:
        out[~small] = -np.expm1(-zl) / zl
    elif k == 1:
        out[~small] = (1.0 - e * (1.0 + zl)) / zl**2
    else:
        out[~small] = (2.0 - e * (2.0 + 2.0 * zl + zl**2)) / zl**3
    return out


def _local_weights(mu: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Weights of the newer (R) and older (L) end of the interval at lags 0..n-1, in units of
    h^mu/Gamma(mu): integral_i^{i+1} u^(mu-1) (i+1-u) du and integral_i^{i+1} u^(mu-1) (u-i) du.
    """
    R = np.empty(n)
    L = np.empty(n)
    R[0] = 1.0 / (mu * (mu + 1.0))
    L[0] = 1.0 / (mu + 1.0)
    if n > 1:
        i = np.arange(1, n, dtype=float)[:, None]
        v = 0.5 * (_GL_X + 1.0)  # nodes on [0, 1]
        u = i + v
        f = u ** (mu - 1.0) * (0.5 * _GL_W)
        R[1:] = f @ (1.0 - v)
        L[1:] = f @ v
    return R, L


def _check_signals(n_signals: int, window: int | None) -> None:
    if not (isinstance(n_signals, (int, np.integer)) and n_signals >= 1):
        raise ValueError(f"n_signals={n_signals!r} must be a positive integer")
    if window is not None and not (isinstance(window, (int, np.integer)) and window >= 1):
        raise ValueError(f"window={window!r} must be a positive integer number of steps")


def _make(mu, h, horizon, tol, n_signals, window, exact, difference):
    _check_signals(n_signals, window)
    # validates mu, h, horizon and tol with clear messages; building the (mu, h) table only to
    # validate cost a second SOE build per bank (the bank's own table starts at window * h)
    check_kernel_args(mu, h, horizon, tol)
    if exact:
        window = int(math.ceil(horizon / h)) + 1
        table, m = None, 0
    else:
        if window is None:  # order 1: the single exponential (lam = 0) is exact at any lag
            window = 1 if mu == 1.0 else 16
        window = int(window)
        # History is only read at lags >= window: the table need not be accurate below it.
        table = soe_table(mu, min(window * h, horizon), horizon, tol)
        m = table.size
    scale = h**mu / math.gamma(mu)
    R, L = _local_weights(mu, window)
    R, L = R * scale, L * scale
    if difference:  # L1: f' = (f_new - f_old)/h on each interval, constant over it
        W = (R + L) / h
        R, L = W, -W
    lam = table.lam if m else np.zeros(0)
    w = table.w if m else np.zeros(0)
    linear = bool(table is not None and table.linear)
    z = lam * h
    g0, g1, g2 = (_gamma_k(z, k) for k in range(3))
    decay = np.exp(-z)
    if difference:
        aR = h * g0 / h
        aL = -aR
    else:
        aR, aL = h * (g0 - g1), h * g1
    bR, bL = h * h * (g1 - g2), h * h * g2
    far = w * np.exp(-lam * window * h)  # exponentials read at lag `window`
    if linear and m:
        p, q = far * window * h, far.copy()
    else:
        p, q = far, np.zeros_like(far)
    ctr = np.zeros(4, dtype=np.int64)
    ctr[2] = 1 if (linear and m) else 0
    full = L + np.append(R[1:], 0.0)  # sample at lag l + 1 ends intervals l and l + 1
    coef = np.ascontiguousarray(np.vstack([decay, aR, aL, bR, bL, p, q]).reshape(7, m))
    return Bank(
        coef, np.ascontiguousarray(np.vstack([R, L, full])), np.zeros((2, n_signals, m)),
        np.zeros((window + 1, n_signals)), np.zeros(n_signals), ctr,
        np.array([h, math.floor(horizon / h * (1.0 + 1e-12))]),
    )


def integral_bank(mu, h, horizon, n_signals, tol=1e-9, window=None, exact=False) -> Bank:
    """Bank for the Riemann-Liouville integral I^mu, 0 < mu < 2, of n_signals signals.

    h: step (s); horizon: the longest time (s) the bank is accurate for; tol: relative SOE
    tolerance; window: steps integrated exactly (default 16; 1 for mu = 1); exact: full history instead of SOE.
    """
    return _make(mu, h, horizon, tol, n_signals, window, exact, difference=False)


def caputo_bank(nu, h, horizon, n_signals, tol=1e-9, window=None, exact=False) -> Bank:
    """Bank for the Caputo derivative D^nu, 0 < nu < 1, by the L1 scheme (order 2 - nu)."""
    nu = float(nu)
    if not (0.0 < nu < 1.0):
        raise ValueError(f"Caputo order nu={nu!r} is outside 0 < nu < 1 (for 1 < nu < 2 feed "
                         "the first derivative to a bank of order nu - 1)")
    return _make(1.0 - nu, h, horizon, tol, n_signals, window, exact, difference=True)


_FAST = {"reassoc", "contract"}  # lets the j-loops vectorise; no NaN/Inf assumptions


@numba.njit(cache=True, fastmath=_FAST, _nrt=False)
def advance_raw(coef, acc, buf, hist, ctr, par):
    n = ctr[0]
    size = buf.shape[0]
    win = size - 1
    k = n - win  # the interval [t_k, t_{k+1}] leaves the window when n becomes n + 1
    m = coef.shape[1]
    slot = ctr[3]  # n % size
    nxt = slot + 1 if slot + 1 < size else 0
    if k >= 0 and m > 0:
        iL = nxt  # k % size: k = n + 1 - size
        iR = iL + 1 if iL + 1 < size else 0
        use_b = ctr[2] == 1
        h_step = par[0]
        if m == 1 and not use_b:
            # One exponential (order 1: the plain running integral): the same arithmetic as
            # the loop below, with the signals innermost so that it vectorises over them
            # instead of paying a one-trip j-loop per signal (alpha = 1 flies this).
            d, ar, al, p = coef[C_DECAY, 0], coef[C_AR, 0], coef[C_AL, 0], coef[C_P, 0]
            for s in range(acc.shape[1]):
                a_new = d * acc[0, s, 0] + ar * buf[iR, s] + al * buf[iL, s]
                acc[0, s, 0] = a_new
                hist[s] = 0.0 + p * a_new
            ctr[0] = n + 1
            ctr[3] = nxt
            return
        for s in range(acc.shape[1]):
            l_val = buf[iL, s]
            r_val = buf[iR, s]
            total = 0.0
            if use_b:  # 1 < mu < 2: B needs A before its own update
                for j in range(m):
                    b_new = coef[C_DECAY, j] * (acc[1, s, j] + h_step * acc[0, s, j]) \
                        + coef[C_BR, j] * r_val + coef[C_BL, j] * l_val
                    acc[1, s, j] = b_new
                    total += coef[C_Q, j] * b_new
            for j in range(m):
                a_new = coef[C_DECAY, j] * acc[0, s, j] + coef[C_AR, j] * r_val \
                    + coef[C_AL, j] * l_val
                acc[0, s, j] = a_new
                total += coef[C_P, j] * a_new
            hist[s] = total
    ctr[0] = n + 1
    ctr[3] = nxt


@numba.njit(cache=True, fastmath=_FAST, _nrt=False)
def base_raw(loc, buf, hist, ctr, out):
    n = ctr[0]
    size = buf.shape[0]
    win = size - 1
    S = out.size
    for s in range(S):
        out[s] = hist[s]
    if n == 0:
        return
    # ring-buffer slots walked down from the newest sample, without a modulo per lag
    inew = ctr[3]  # n % size
    io = inew - 1 if inew > 0 else win
    if n >= win:  # full window: one combined weight per sample (lags 1..win)
        # Eight lags per pass over the signals: each out[s] still adds its lags one by one
        # in lag order (the same multiply-adds, bit for bit), but is loaded and stored once
        # per eight lags instead of once per lag (measured 30 % faster at window 16).
        i = 0
        while i + 8 <= win:
            i1 = io - 1 if io > 0 else win
            i2 = i1 - 1 if i1 > 0 else win
            i3 = i2 - 1 if i2 > 0 else win
            i4 = i3 - 1 if i3 > 0 else win
            i5 = i4 - 1 if i4 > 0 else win
            i6 = i5 - 1 if i5 > 0 else win
            i7 = i6 - 1 if i6 > 0 else win
            w0, w1, w2, w3 = loc[2, i], loc[2, i + 1], loc[2, i + 2], loc[2, i + 3]
            w4, w5, w6, w7 = loc[2, i + 4], loc[2, i + 5], loc[2, i + 6], loc[2, i + 7]
            b0, b1, b2, b3 = buf[io], buf[i1], buf[i2], buf[i3]
            b4, b5, b6, b7 = buf[i4], buf[i5], buf[i6], buf[i7]
            for s in range(S):
                out[s] = out[s] + w0 * b0[s] + w1 * b1[s] + w2 * b2[s] + w3 * b3[s] \
                    + w4 * b4[s] + w5 * b5[s] + w6 * b6[s] + w7 * b7[s]
            io = i7 - 1 if i7 > 0 else win
            i += 8
        while i < win:
            wi = loc[2, i]
            for s in range(S):
                out[s] += wi * buf[io, s]
            io = io - 1 if io > 0 else win
            i += 1
        return
    for i in range(n):  # filling up: interval i has the samples at lags i and i + 1
        li = loc[1, i]
        if i > 0:
            ri = loc[0, i]
            for s in range(S):
                out[s] += ri * buf[inew, s] + li * buf[io, s]
        else:
            for s in range(S):
                out[s] += li * buf[io, s]
        inew = io
        io = io - 1 if io > 0 else win


@numba.njit(cache=True, _nrt=False, inline="always")  # a copy: not worth a call per bank
def commit_raw(buf, ctr, x):
    n = ctr[0]
    slot = ctr[3]  # n % buf.shape[0]
    for s in range(x.size):
        buf[slot, s] = x[s]
    ctr[1] = n + 1


@numba.njit(cache=True)
def reset_raw(acc, buf, hist, ctr):
    acc[:] = 0.0
    buf[:] = 0.0
    hist[:] = 0.0
    ctr[0] = 0
    ctr[1] = 0
    ctr[3] = 0


@numba.njit(cache=True)
def bank_advance(bank):
    advance_raw(bank.coef, bank.acc, bank.buf, bank.hist, bank.ctr, bank.par)


@numba.njit(cache=True)
def bank_base(bank, out):
    base_raw(bank.loc, bank.buf, bank.hist, bank.ctr, out)


@numba.njit(cache=True)
def bank_commit(bank, x):
    commit_raw(bank.buf, bank.ctr, x)


@numba.njit(cache=True)
def bank_c0(bank):
    return bank.loc[0, 0] if bank.ctr[0] > 0 else 0.0


@numba.njit(cache=True)
def bank_value(bank, out):
    bank_base(bank, out)
    n = bank.ctr[0]
    if n > 0:
        c0 = bank.loc[0, 0]
        buf = bank.buf
        slot = bank.ctr[3]
        for s in range(out.size):
            out[s] += c0 * buf[slot, s]


@numba.njit(cache=True)
def bank_reset(bank):
    """Forget every sample: the next commit is f(0) of a new run (lower terminal moves)."""
    reset_raw(bank.acc, bank.buf, bank.hist, bank.ctr)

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
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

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


@intrinsic
def _fma(typingctx, a, b, c):
    """a * b + c rounded once (llvm.fma)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        return builder.fma(*args)

    return sig, codegen


@numba.njit(cache=True, _nrt=False, fastmath=False, forceinline=True)
def _moved(d, ar, al, a, j, r_val, l_val):
    """Accumulator j of one signal moved on by one interval, and stored: the loop's
    d a + aR r + aL l in the order and roundings LLVM compiled it to under reassoc + contract
    (aR r first, d a fused onto it, aL l fused last)."""
    a_new = _fma(al[j], l_val, _fma(d[j], a[j], ar[j] * r_val))
    a[j] = a_new
    return a_new


@intrinsic
def _history_pair(typingctx, d, ar, al, p, x, y, m8, lx, rx, ly, ry):
    """advance_raw's sum over the first m8 (a multiple of 8) exponentials of two signals x, y
    (accumulator rows, moved on in place; (lx, rx), (ly, ry) their interval's samples), in
    the order in which LLVM vectorised the loop `total += p[j] * a_new` under reassoc (the
    flights were flown with it): lanes j % 8 summed in two four-wide registers, those added,
    then the halves, then the two lanes. Written out with four-wide vectors because the
    coefficient rows are then loaded once for both signals (numba runs no SLP vectoriser,
    so scalar code spelling the lanes out stays scalar)."""
    if not all(isinstance(a, types.Array) and a.layout == "C" for a in (d, ar, al, p, x, y)):
        return None  # it loads four neighbours at once: contiguous rows only
    f8 = types.float64
    sig = types.UniTuple(f8, 2)(d, ar, al, p, x, y, m8, lx, rx, ly, ry)

    def codegen(context, builder, signature, args):
        aty = signature.args
        v4 = ir.VectorType(ir.DoubleType(), 4)
        fma4 = cgutils.get_or_insert_function(builder.module, ir.FunctionType(v4, [v4] * 3),
                                              "llvm.fma.v4f64")
        ptrs = [context.make_array(aty[i])(context, builder, args[i]).data for i in range(6)]
        dp, arp, alp, pp, xp, yp = ptrs

        def splat(v):
            vec = ir.Constant(v4, ir.Undefined)
            for k in range(4):
                vec = builder.insert_element(vec, v, ir.Constant(ir.IntType(32), k))
            return vec

        lxv, rxv, lyv, ryv = (splat(v) for v in args[7:11])
        lo0 = ir.Constant(v4, [0.0, -0.0, -0.0, -0.0])  # total starts at 0.0
        hi0 = ir.Constant(v4, [-0.0] * 4)
        sums = [cgutils.alloca_once_value(builder, c) for c in (lo0, hi0, lo0, hi0)]
        i64 = ir.IntType(64)
        n_blocks = builder.udiv(args[6], ir.Constant(i64, 8))
        with cgutils.for_range(builder, n_blocks) as loop:
            j = builder.mul(loop.index, ir.Constant(i64, 8))
            for half in (0, 1):
                jj = builder.add(j, ir.Constant(i64, 4 * half))

                def ref(base):
                    return builder.bitcast(builder.gep(base, [jj]), v4.as_pointer())

                D, AR, AL, P = (builder.load(ref(b), align=8) for b in (dp, arp, alp, pp))
                for row, lv, rv, slot in ((xp, lxv, rxv, sums[half]),
                                          (yp, lyv, ryv, sums[2 + half])):
                    inner = builder.call(fma4, [D, builder.load(ref(row), align=8),
                                                builder.fmul(AR, rv)])
                    moved = builder.call(fma4, [AL, lv, inner])
                    builder.store(moved, ref(row), align=8)
                    builder.store(builder.call(fma4, [moved, P, builder.load(slot)]), slot)
        totals = []
        for lo, hi in ((sums[0], sums[1]), (sums[2], sums[3])):
            v = builder.fadd(builder.load(lo), builder.load(hi))
            e = [builder.extract_element(v, ir.Constant(ir.IntType(32), k)) for k in range(4)]
            totals.append(builder.fadd(builder.fadd(e[0], e[2]), builder.fadd(e[1], e[3])))
        return context.make_tuple(builder, signature.return_type, totals)

    return sig, codegen


@intrinsic
def _window_sum(typingctx, w, buf, hist, out, io, n4):
    """base_raw's full-window sum for signals 0 .. 4 n4 - 1, four at a time: out[s] =
    hist[s] + w[0] buf[io, s] + w[1] buf[io - 1, s] + ... (lags in order, ring slots walked
    down from io), each term fused onto the running sum as the reassoc loop did it, with the
    whole window in one pass: no store and reload of out every eight lags, and none of the
    run-time overlap checks LLVM put before each pass (one per ring row)."""
    if not all(isinstance(a, types.Array) and a.layout == "C" for a in (w, buf, hist, out)):
        return None  # it walks the rows' memory: contiguous arrays only
    sig = types.void(w, buf, hist, out, io, n4)

    def codegen(context, builder, signature, args):
        aty = signature.args
        i64 = ir.IntType(64)
        v4 = ir.VectorType(ir.DoubleType(), 4)
        fma4 = cgutils.get_or_insert_function(builder.module, ir.FunctionType(v4, [v4] * 3),
                                              "llvm.fma.v4f64")
        arrs = [context.make_array(aty[i])(context, builder, args[i]) for i in range(4)]
        wp, bp, hp, op = (a.data for a in arrs)
        win = cgutils.unpack_tuple(builder, arrs[0].shape, 1)[0]
        S = cgutils.unpack_tuple(builder, arrs[1].shape, 2)[1]  # a ring row's length
        zero, one, four = (ir.Constant(i64, v) for v in (0, 1, 4))

        def ref(base, idx):
            return builder.bitcast(builder.gep(base, [idx]), v4.as_pointer())

        # Groups of four, two, one chunk of four signals: each lag adds to G independent
        # sums, so the fused multiply-adds of a group overlap instead of waiting on one
        # another (one sum is a chain of win dependent ones).
        sums = [cgutils.alloca_once(builder, v4) for _ in range(4)]
        row_slot = cgutils.alloca_once(builder, ir.DoubleType().as_pointer())
        done = cgutils.alloca_once_value(builder, zero)
        io1 = builder.add(args[4], one)
        n_run1 = builder.select(builder.icmp_signed("<", io1, win), io1, win)
        n_run2 = builder.sub(win, n_run1)
        for G in (4, 2, 1):
            left = builder.sub(args[5], builder.load(done))
            n_groups = builder.udiv(left, ir.Constant(i64, G))
            first = builder.load(done)
            with cgutils.for_range(builder, n_groups) as group:
                c = builder.add(first, builder.mul(group.index, ir.Constant(i64, G)))
                starts = [builder.mul(builder.add(c, ir.Constant(i64, g)), four)
                          for g in range(G)]
                for g in range(G):
                    builder.store(builder.load(ref(hp, starts[g]), align=8), sums[g])
                # the ring's rows io, io - 1, ..., 0, then win, win - 1, ...: two straight
                # runs, so each lag only steps a row pointer down
                for run_first, run_lag0, run_n in ((args[4], zero, n_run1),
                                                   (win, n_run1, n_run2)):
                    builder.store(builder.gep(bp, [builder.mul(run_first, S)]), row_slot)
                    with cgutils.for_range(builder, run_n) as lag:
                        rp = builder.load(row_slot)
                        wi = builder.load(builder.gep(wp, [builder.add(run_lag0, lag.index)]))
                        wv = builder.shuffle_vector(
                            builder.insert_element(ir.Constant(v4, ir.Undefined), wi,
                                                   ir.Constant(ir.IntType(32), 0)),
                            ir.Constant(v4, ir.Undefined),
                            ir.Constant(ir.VectorType(ir.IntType(32), 4), [0, 0, 0, 0]))
                        for g in range(G):
                            b = builder.load(ref(rp, starts[g]), align=8)
                            builder.store(builder.call(fma4, [wv, b, builder.load(sums[g])]),
                                          sums[g])
                        builder.store(builder.gep(rp, [builder.neg(S)]), row_slot)
                for g in range(G):
                    builder.store(builder.load(sums[g]), ref(op, starts[g]), align=8)
            builder.store(builder.add(first, builder.mul(n_groups, ir.Constant(i64, G))), done)
        return context.get_dummy_value()

    return sig, codegen


# _moved, _pairs and _full_window spell out the order of their sums, so they say
# fastmath=False: numba puts a function's fastmath flags on every float instruction it
# lowers, an intrinsic's too, a callee that sets none inherits its caller's (advance_raw's,
# base_raw's), and reassoc would let LLVM reorder the sums. The tests check the order
# against the reassoc loop and against exact arithmetic.
@numba.njit(cache=True, _nrt=False, fastmath=False, forceinline=True)
def _pairs(coef, acc, buf, hist, iL, iR):
    """advance_raw's A-accumulators and history of signals 0, 1 / 2, 3 / ...: returns the
    first signal not done (S - 1 for an odd S, else S)."""
    S, m = acc.shape[1], coef.shape[1]
    d, ar, al, p = coef[C_DECAY], coef[C_AR], coef[C_AL], coef[C_P]
    m8 = m - m % 8
    s0 = 0
    while s0 + 1 < S:
        x, y = acc[0, s0], acc[0, s0 + 1]
        lx, rx, ly, ry = buf[iL, s0], buf[iR, s0], buf[iL, s0 + 1], buf[iR, s0 + 1]
        tx, ty = _history_pair(d, ar, al, p, x, y, m8, lx, rx, ly, ry)
        for j in range(m8, m):  # the remainder, one exponential after the other
            tx = _fma(_moved(d, ar, al, x, j, rx, lx), p[j], tx)
            ty = _fma(_moved(d, ar, al, y, j, ry, ly), p[j], ty)
        hist[s0] = tx
        hist[s0 + 1] = ty
        s0 += 2
    return s0


@numba.njit(cache=True, _nrt=False, fastmath=False, forceinline=True)
def _full_window(loc, buf, hist, out, io):
    """base_raw with a full window: out[s] = hist[s] + its lags one by one in lag order,
    each product fused onto the sum (the multiply-adds the flights were flown with, bit for
    bit), four signals at a time over the whole window (_window_sum), the last S % 4 here."""
    S = out.size
    win = buf.shape[0] - 1
    n4 = S // 4
    _window_sum(loc[2], buf, hist, out, io, n4)
    for s in range(4 * n4, S):
        v = hist[s]
        r = io
        for i in range(win):
            v = _fma(loc[2, i], buf[r, s], v)
            r = r - 1 if r > 0 else win
        out[s] = v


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
        S = acc.shape[1]
        # signals two by two (_pairs), the same sums; a last odd one by the loop below
        s0 = 0 if use_b else _pairs(coef, acc, buf, hist, iL, iR)
        for s in range(s0, S):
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
    # ring-buffer slots walked down from the newest sample, without a modulo per lag
    inew = ctr[3]  # n % size
    io = inew - 1 if inew > 0 else win
    if n >= win:  # full window: one combined weight per sample (lags 1..win)
        _full_window(loc, buf, hist, out, io)
        return
    for s in range(S):
        out[s] = hist[s]
    if n == 0:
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

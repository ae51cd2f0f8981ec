"""Sum-of-exponentials (SOE) compression of the fractional kernel t^(mu-1)/Gamma(mu).

For 0 < mu < 1 the kernel is completely monotone:

    t^(mu-1)/Gamma(mu) = (sin(pi mu)/pi) * integral over x of exp((1-mu) x - e^x t) dx,

and the trapezoid rule in x (Jiang, Zhang, Zhang, Zhang, CiCP 21:650, 2017) turns it into
sum_j w_j exp(-lam_j t) with lam_j = e^(x_j). The integrand is analytic in the strip
|Im x| < pi/2, so the rule converges like exp(-pi^2/dx); its right tail dies like exp(-e^x h)
and its left tail, where e^x T_max is tiny, is a geometric series that we fold into one exact
constant term (lam = 0).

The trapezoid rule spends about half its nodes on the slow exponentials, lam T_max below a
few units, where every exp(-lam t), t <= T_max, is a smooth function of lam: their sum is the
integral of exp(-lam t) against a discrete measure on [0, 4/T_max], and the n-point Gauss rule
of that measure (Golub-Welsch on the Jacobi matrix from Lanczos) reproduces it to about
(4 t/T_max)^(2n)/(2n)!. n is the smallest (from 2) that meets the tolerance; the tables come
out 30-55% smaller than the plain rule, and every step of a bank costs in proportion.

For 1 < mu < 2 the kernel is t times the (mu-1) kernel divided by (mu-1), and the table stores
the (mu-1) exponentials with a flag; mu = 1 is the constant 1.

Every table is checked against the kernel on a dense logarithmic grid of [h, T_max] and must
meet half the tolerance there: the reported `max_rel_error` is measured, not promised.
"""
from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from . import tablecache

__all__ = ["SOETable", "soe_table", "kernel", "check_kernel_args"]


@dataclass(frozen=True)
class SOETable:
    """Exponentials approximating t^(mu-1)/Gamma(mu) on [h, horizon] to a relative tolerance.

    The approximation is K(t) = t^linear * sum_j w[j] exp(-lam[j] t), where `linear` is 1 for
    1 < mu < 2 and 0 otherwise. lam, w: shape (size,), lam in 1/s, w in s^(mu-1) (or s^(mu-2)).
    """

    mu: float
    h: float
    horizon: float
    tol: float
    lam: np.ndarray
    w: np.ndarray
    linear: bool
    max_rel_error: float

    @property
    def size(self) -> int:
        return int(self.lam.size)

    def __call__(self, t: np.ndarray) -> np.ndarray:
        """Evaluate the approximation at times t (any shape, seconds)."""
        t = np.asarray(t, dtype=float)
        s = np.exp(-np.multiply.outer(t, self.lam)) @ self.w
        return t * s if self.linear else s


def kernel(mu: float, t: np.ndarray) -> np.ndarray:
    """The exact kernel t^(mu-1)/Gamma(mu)."""
    return np.asarray(t, dtype=float) ** (mu - 1.0) / math.gamma(mu)


def check_kernel_args(mu, h, horizon, tol) -> tuple[float, float, float, float]:
    """(mu, h, horizon, tol) as floats, or ValueError saying which is out of range: what
    soe_table accepts, checked without building a table."""
    mu, h, horizon, tol = float(mu), float(h), float(horizon), float(tol)
    _check(mu, h, horizon, tol)
    return mu, h, horizon, tol


def _check(mu: float, h: float, horizon: float, tol: float) -> None:
    if not (0.0 < mu < 2.0) or not math.isfinite(mu):
        raise ValueError(f"kernel order mu={mu!r} is outside the supported range 0 < mu < 2")
    if not (h > 0.0 and math.isfinite(h)):
        raise ValueError(f"step h={h!r} must be a positive finite number of seconds")
    if not (horizon >= h and math.isfinite(horizon)):
        raise ValueError(f"horizon={horizon!r} s must be finite and at least the step h={h} s")
    if not (0.0 < tol < 1e-2):
        raise ValueError(f"tolerance tol={tol!r} must lie in (0, 1e-2)")


def _trapezoid_table(nu: float, h: float, horizon: float, tol: float, dx: float):
    """Trapezoid nodes for t^(nu-1)/Gamma(nu), 0 < nu < 1, with the left tail folded to lam = 0."""
    c = math.sin(math.pi * nu) / math.pi
    # Right end: exp(-e^x h) below tol e^-3.
    x_hi = math.log((math.log(1.0 / tol) + 3.0) / h)
    # Left end: treat exp(-e^x t) as 1 for e^x*T_max below about tol^(1/(2-nu)) / 1000 (these
    # nodes cost nothing: the Gauss step below replaces all the slow ones).
    x_lo = math.log(1e-3 * tol ** (1.0 / (2.0 - nu)) / horizon)
    n = int(math.ceil((x_hi - x_lo) / dx))
    x = x_hi - dx * np.arange(n + 1)[::-1]
    lam = np.exp(x)
    w = c * dx * np.exp((1.0 - nu) * x)
    # Nodes left of x[0], all with exp(-lam t) ~ 1 on [h, T]: a geometric series of weights.
    q = math.exp(-(1.0 - nu) * dx)
    tail = c * dx * math.exp((1.0 - nu) * x[0]) * q / (1.0 - q)
    lam = np.concatenate(([0.0], lam))
    w = np.concatenate(([tail], w))
    # Drop exponentials negligible everywhere on [h, T]: the largest share w e^{-lam t} / K(t)
    # of a node is at t = (1 - nu)/lam, clipped to [h, T].
    with np.errstate(divide="ignore"):
        t_peak = np.clip((1.0 - nu) / lam, h, horizon)
    share = w * np.exp(-lam * t_peak) * t_peak ** (1.0 - nu) * math.gamma(nu)
    keep = share > 1e-3 * tol
    return lam[keep], w[keep]


def _gauss_rule(lam: np.ndarray, w: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The n-point Gauss rule (nodes, weights) of the measure sum_k w_k delta(lam - lam_k),
    w_k > 0: Lanczos on diag(lam) from sqrt(w) (with full reorthogonalisation) gives the Jacobi
    matrix, whose eigenpairs are the rule (Golub-Welsch). Fewer nodes if the measure has them."""
    scale = float(lam.max())
    d = lam / scale
    mass = float(w.sum())
    Q = np.zeros((n, lam.size))
    Q[0] = np.sqrt(w / mass)
    diag, off = np.zeros(n), np.zeros(n - 1)
    for j in range(n):
        v = d * Q[j]
        diag[j] = Q[j] @ v
        v -= Q[: j + 1].T @ (Q[: j + 1] @ v)
        if j + 1 == n:
            break
        off[j] = np.linalg.norm(v)
        if off[j] <= 1e-13:  # the measure has only j + 1 points (to rounding)
            n = j + 1
            break
        Q[j + 1] = v / off[j]
    from scipy.linalg import eigh_tridiagonal  # 0.13 s to import: only where a table is built
    nodes, vecs = eigh_tridiagonal(diag[:n], off[: n - 1])
    return np.clip(nodes, 0.0, None) * scale, mass * vecs[0] ** 2


# lam T_max at or below which an exponential is slow (replaced by the Gauss rule)
_SLOW = 4.0


def _compressed(lam, w, n_gauss, horizon):
    """The table with its slow exponentials (lam T_max <= _SLOW) replaced by their Gauss rule:
    the rule's nodes first, then the other exponentials of lam as they were."""
    slow = lam * horizon <= _SLOW
    if np.count_nonzero(slow) <= n_gauss:
        return lam, w
    gl, gw = _gauss_rule(lam[slow], w[slow], n_gauss)
    return np.concatenate((gl, lam[~slow])), np.concatenate((gw, w[~slow]))


@lru_cache(maxsize=256)
def _table(mu: float, h: float, horizon: float, tol: float) -> SOETable:
    """The table from the on-disk cache (tablecache.py) when it holds this one, else built
    (and stored there for the next process): the same bits either way."""
    key = None if mu == 1.0 else _cache_key(mu, h, horizon, tol)  # mu = 1: nothing to build
    if key is not None:
        stored = tablecache.load(key)
        if stored is not None and len(stored) == 3 and stored[2].size == 2 \
                and stored[0].shape == stored[1].shape:
            lam, w, (linear, err) = stored
            return SOETable(mu, h, horizon, tol, lam, w, bool(linear), float(err))
    table = _build(mu, h, horizon, tol)
    if key is not None:
        tablecache.store(key, (table.lam, table.w,
                               np.array([float(table.linear), table.max_rel_error])))
    return table


@lru_cache(maxsize=1)
def _code_digest() -> str | None:
    """sha256 of this module's source: what builds a table (None when it cannot be read)."""
    try:
        with open(__file__, "rb") as f:
            return hashlib.sha256(f.read()).hexdigest()
    except OSError:  # pragma: no cover - a frozen or zipped install: no cache then
        return None


@lru_cache(maxsize=1)
def _environment() -> dict:
    return tablecache.environment()


def _cache_key(mu, h, horizon, tol) -> dict | None:
    """Everything a table's bits depend on: its arguments (exactly, as hex floats), this
    module's code and the numerical environment. None: do not cache."""
    code = _code_digest()
    if code is None:
        return None
    return {"what": "soe_table", "args": [float(v).hex() for v in (mu, h, horizon, tol)],
            "code": code, "env": _environment()}


def _build(mu: float, h: float, horizon: float, tol: float) -> SOETable:
    """Build the table (soe_table without any cache)."""
    if mu == 1.0:
        return SOETable(mu, h, horizon, tol, np.zeros(1), np.ones(1), False, 0.0)
    linear = mu > 1.0
    nu = mu - 1.0 if linear else mu
    scale = 1.0 / nu if linear else 1.0  # t^(mu-1)/Gamma(mu) = t * t^(nu-1)/Gamma(nu) / nu
    grid = np.geomspace(h, horizon, 4000) if horizon > h else np.array([h])
    exact = kernel(nu, grid)
    dx = math.pi**2 / math.log(10.0 / tol)
    for _ in range(12):
        lam_t, w_t = _trapezoid_table(nu, h, horizon, tol, dx)
        # the exponentials every n_gauss tried keeps (the tail of lam, see _compressed) are
        # evaluated on the grid once: most of a check's cost, and the same values each time
        kept = np.exp(-np.multiply.outer(grid, lam_t[~(lam_t * horizon <= _SLOW)]))
        for n_gauss in range(2, 13):
            lam, w = _compressed(lam_t, w_t, n_gauss, horizon)
            head = np.exp(-np.multiply.outer(grid, lam[: lam.size - kept.shape[1]]))
            approx = np.concatenate((head, kept), axis=1) @ w
            err = float(np.max(np.abs(approx - exact) / exact))
            if err <= 0.5 * tol:
                break
        if err <= 0.5 * tol:
            break
        dx *= 0.85
    else:  # pragma: no cover - the rule converges geometrically; this guards future edits
        raise RuntimeError(f"SOE build did not reach tol={tol} for mu={mu}, h={h}, T={horizon}")
    lam.setflags(write=False)
    w = w * scale
    w.setflags(write=False)
    return SOETable(mu, h, horizon, tol, lam, w, linear, err)


def soe_table(mu: float, h: float, horizon: float, tol: float = 1e-9) -> SOETable:
    """Build (or fetch from the in-process cache) the SOE table for (mu, h, horizon, tol).

    mu: kernel order, 0 < mu < 2. h: step (s). horizon: longest kernel argument that must be
    accurate (s), at least h. tol: relative tolerance on [h, horizon]. Building takes a few
    milliseconds (and scipy.linalg, 0.1 s to import); an in-process cache makes repeated
    constructions free, and an on-disk one (tablecache.py) the next process's.
    """
    return _table(*check_kernel_args(mu, h, horizon, tol))

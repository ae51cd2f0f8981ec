"""Streaming fractional operators: construct once, feed one sample per step, read the value.

    I = RLIntegral(mu=0.4, h=1e-3, horizon=600.0, n_signals=6)
    for k in range(n):                      # samples at t_k = k h, the first one at t = 0
        v = I.step(x_k)                     # x_k, v: shape (n_signals,)

Lower terminal: t = 0 is the time of the first sample. Past the horizon the SOE tolerance no
longer holds, so `step` raises HorizonError instead of returning a silently degraded value;
build with a longer horizon (10^6 s costs about 20 more exponentials than 600 s) or call
`reset()` to start a new run with a new lower terminal.
"""
from __future__ import annotations

import numpy as np

from .bank import Bank, bank_advance, bank_commit, bank_reset, bank_value, caputo_bank, integral_bank

__all__ = ["HorizonError", "RLIntegral", "CaputoDerivative"]


class HorizonError(RuntimeError):
    """A fractional operator was stepped past the horizon its kernel table was built for."""


def _as_samples(x, n_signals: int, what: str) -> np.ndarray:
    x = np.asarray(x, dtype=float).reshape(-1)
    if x.size != n_signals:
        raise ValueError(f"{what}: expected {n_signals} samples, got shape {x.size}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{what}: non-finite sample {x.tolist()} (only finite values are accepted)")
    return x


class _Streaming:
    """Shared stepping of a bank: one sample in, the operator's current value out."""

    bank: Bank
    n_signals: int

    def __init__(self, h: float, horizon: float) -> None:
        self.h = float(h)
        self.horizon = float(horizon)
        self._out = np.zeros(self.n_signals)

    @property
    def n(self) -> int:
        """Number of samples taken so far."""
        return int(self.bank.ctr[1])

    @property
    def t(self) -> float:
        """Time of the newest sample (s), or -h before the first one."""
        return (self.n - 1) * self.h

    @property
    def history_size(self) -> int:
        """Floats held per signal: accumulators plus the local window (bounded, not growing)."""
        b = self.bank
        return b.size * (2 if b.ctr[2] else 1) + b.buf.shape[0]

    def _push(self, x: np.ndarray) -> np.ndarray:
        if self.n > 0:
            if self.n > self.bank.par[1]:
                raise HorizonError(
                    f"{type(self).__name__}: t = {self.n * self.h:.6g} s is past the horizon "
                    f"{self.horizon:.6g} s the kernel table was built for; build with a longer "
                    "horizon or reset() for a new run")
            bank_advance(self.bank)
        bank_commit(self.bank, x)
        bank_value(self.bank, self._out)
        return self._out.copy()

    def reset(self) -> None:
        """Forget all samples; the next sample is t = 0 of a new run."""
        bank_reset(self.bank)


class RLIntegral(_Streaming):
    """Riemann-Liouville integral I^mu x(t) = 1/Gamma(mu) integral_0^t (t-s)^(mu-1) x(s) ds.

    mu: order, 0 < mu < 2. h: step (s). horizon: longest run (s). n_signals: signals integrated
    side by side. tol: relative tolerance of the SOE kernel (default 1e-9). window: newest steps
    integrated exactly (default 16). exact: keep the full history instead (O(n) per step; the
    reference mode). Product trapezoid rule: second order for smooth x.
    """

    def __init__(self, mu, h, horizon, n_signals=1, tol=1e-9, window=None, exact=False):
        self.mu = float(mu)
        self.n_signals = int(n_signals)
        self.bank = integral_bank(mu, h, horizon, n_signals, tol, window, exact)
        super().__init__(h, horizon)

    def step(self, x) -> np.ndarray:
        """Take the next sample x (shape (n_signals,)); return I^mu x at its time."""
        return self._push(_as_samples(x, self.n_signals, "RLIntegral.step"))


class CaputoDerivative(_Streaming):
    """Caputo derivative D^nu x, 0 < nu < 1 (L1 scheme), or 1 < nu < 2 from x' (step(x, dx)).

    For 1 < nu < 2 the Caputo derivative is D^(nu-1) of the first derivative, so the caller
    supplies x' and the bank works on it. Same parameters as RLIntegral.
    """

    def __init__(self, nu, h, horizon, n_signals=1, tol=1e-9, window=None, exact=False):
        nu = float(nu)
        if not (0.0 < nu < 2.0) or nu == 1.0:
            raise ValueError(f"Caputo order nu={nu!r} must lie in (0, 1) or (1, 2)")
        self.nu = nu
        self.n_signals = int(n_signals)
        inner = nu - 1.0 if nu > 1.0 else nu
        self.bank = caputo_bank(inner, h, horizon, n_signals, tol, window, exact)
        super().__init__(h, horizon)

    def step(self, x, dx=None) -> np.ndarray:
        """Take the next sample x (and, for nu > 1, its derivative dx); return D^nu x."""
        if self.nu > 1.0:
            if dx is None:
                raise ValueError(f"CaputoDerivative of order {self.nu} needs the first derivative dx")
            return self._push(_as_samples(dx, self.n_signals, "CaputoDerivative.step dx"))
        return self._push(_as_samples(x, self.n_signals, "CaputoDerivative.step"))

"""Tracking and chattering metrics of a logged run (docs/notes.md §1, "metrics").

Tracking, per axis: RMSE, IAE = integral |e| dt, ITAE = integral t |e| dt, max |e|, and the
settling time: the first t after which |e| stays within `band` (None if it never does).
Inputs, per input: total variation TV(u) = sum |u[k+1] - u[k]| (it scales with 1/dt for a
switching law: compare at the same dt), energy = integral u^2 dt, and hf_share: the share of
the power of u - mean(u) above 5 Hz (periodogram).
"""
from __future__ import annotations

import numpy as np

__all__ = ["AXES", "INPUTS", "Scratch", "tracking_metrics", "input_metrics", "settling_time"]

AXES = ("x", "y", "z", "phi", "theta", "psi")
INPUTS = ("u_mu", "u_phi", "u_theta", "u_psi")


def _series(t, x, name: str):
    """t and x as contiguous float arrays of one shape (at least 2 samples) and the step of t.

    Contiguous: a log's column is a strided view, and every pass over 600k strided samples
    costs several times a pass over a copy."""
    t = np.ascontiguousarray(t, dtype=float)
    x = np.ascontiguousarray(x, dtype=float)
    if t.size < 2 or t.shape != x.shape:
        raise ValueError(f"need matching t and {name} with at least 2 samples, got {t.shape}, "
                         f"{x.shape}")
    return t, x, float(t[1] - t[0])


def settling_time(t: np.ndarray, err: np.ndarray, band: float) -> float | None:
    """First time after which |err| <= band until the end (None if the last sample is out)."""
    return _settled_at(np.asarray(t, dtype=float), np.abs(np.asarray(err, dtype=float)) > band)


class Scratch:
    """Work arrays for the metrics of n-sample signals, reused from one signal to the next.

    A fresh 600k-sample temporary costs more in page faults than the arithmetic on it (on a
    virtual machine several times more), and one run's metrics need ten signals' worth."""

    def __init__(self, n: int):
        self.n = int(n)
        self.a = np.empty(self.n)
        self.tmp = np.empty(self.n)
        self.mask = np.empty(self.n, dtype=bool)
        self.cspec = np.empty(self.n // 2 + 1, dtype=complex)
        self.spec = np.empty(self.n // 2 + 1)


def _scratch(scratch, n) -> Scratch:
    if scratch is None:
        return Scratch(n)
    if scratch.n != n:
        raise ValueError(f"scratch for {scratch.n} samples given for a signal of {n}")
    return scratch


def tracking_metrics(t, err, band=0.01, scratch: Scratch | None = None) -> dict:
    """Metrics of one error signal err(t) (same units as err; t in s, uniform steps).
    scratch: work arrays of err's length to reuse (Scratch), or None."""
    t, e, dt = _series(t, err, "err")
    w = _scratch(scratch, e.size)
    a = np.abs(e, out=w.a)
    tmp = np.multiply(e, e, out=w.tmp)
    rmse = float(np.sqrt(np.mean(tmp)))
    np.multiply(t, a, out=tmp)
    out = np.greater(a, band, out=w.mask)
    return {
        "rmse": rmse,
        "iae": float(np.sum(a) * dt),
        "itae": float(np.sum(tmp) * dt),
        "max_error": float(np.max(a)),
        "settling_time": _settled_at(t, out),
    }


def _settled_at(t, out):
    """The settling time from out = |err| > band (see settling_time)."""
    if out[-1]:
        return None
    idx = np.flatnonzero(out)
    return float(t[0]) if idx.size == 0 else float(t[idx[-1] + 1])


def _first_above(n: int, dt: float, f_cut: float) -> int:
    """Index of the first bin of np.fft.rfftfreq(n, dt) above f_cut (the searchsorted of
    f_cut, side "right", in it) without building the n // 2 + 1 frequencies: rfftfreq's
    k-th is float(k) * (1 / (n dt)), so the same products decide."""
    val = 1.0 / (n * dt)
    size = n // 2 + 1
    if not f_cut >= 0.0:  # negative: every bin is above; NaN sorts after every bin
        return 0 if f_cut < 0.0 else size
    k = min(size, int(f_cut / val) + 1)
    while k > 0 and float(k - 1) * val > f_cut:
        k -= 1
    while k < size and float(k) * val <= f_cut:
        k += 1
    return k


def input_metrics(t, u, f_cut=5.0, scratch: Scratch | None = None) -> dict:
    """TV, energy and share of power above f_cut (Hz) of one input u(t).
    scratch: work arrays of u's length to reuse (Scratch), or None."""
    t, u, dt = _series(t, u, "u")
    w = _scratch(scratch, u.size)
    tmp = np.subtract(u, np.mean(u), out=w.tmp)
    spec = np.abs(np.fft.rfft(tmp, out=w.cspec), out=w.spec)
    np.multiply(spec, spec, out=spec)
    total = float(np.sum(spec))
    # the bins above f_cut are the tail from the first one (frequencies rise with the index)
    hf = float(np.sum(spec[_first_above(u.size, dt, f_cut):])) / total \
        if total > 0 else 0.0
    np.subtract(u[1:], u[:-1], out=tmp[:-1])
    np.abs(tmp[:-1], out=tmp[:-1])
    tv = float(np.sum(tmp[:-1]))
    np.multiply(u, u, out=tmp)
    return {"tv": tv, "energy": float(np.sum(tmp) * dt), "hf_share": hf}

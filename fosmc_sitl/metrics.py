"""Tracking and chattering metrics of a logged run (docs/notes.md §1, "metrics").

Tracking, per axis: RMSE, IAE = integral |e| dt, ITAE = integral t |e| dt, max |e|, and the
settling time: the first t after which |e| stays within `band` (None if it never does).
Inputs, per input: total variation TV(u) = sum |u[k+1] - u[k]| (it scales with 1/dt for a
switching law: compare at the same dt), energy = integral u^2 dt, and hf_share: the share of
the power of u - mean(u) above 5 Hz (periodogram).
"""
from __future__ import annotations

import numpy as np

__all__ = ["AXES", "INPUTS", "tracking_metrics", "input_metrics", "settling_time"]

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
    return _settling(np.asarray(t, dtype=float), np.abs(np.asarray(err, dtype=float)), band)


def _settling(t, a, band):
    out = a > band
    if out[-1]:
        return None
    idx = np.flatnonzero(out)
    return float(t[0]) if idx.size == 0 else float(t[idx[-1] + 1])


# The metrics reuse one scratch array where they can: a fresh 600k-sample temporary costs
# more in page faults than the arithmetic on it.


def tracking_metrics(t, err, band=0.01) -> dict:
    """Metrics of one error signal err(t) (same units as err; t in s, uniform steps)."""
    t, e, dt = _series(t, err, "err")
    a = np.abs(e)
    tmp = np.multiply(e, e)
    rmse = float(np.sqrt(np.mean(tmp)))
    np.multiply(t, a, out=tmp)
    return {
        "rmse": rmse,
        "iae": float(np.sum(a) * dt),
        "itae": float(np.sum(tmp) * dt),
        "max_error": float(np.max(a)),
        "settling_time": _settling(t, a, band),
    }


def input_metrics(t, u, f_cut=5.0) -> dict:
    """TV, energy and share of power above f_cut (Hz) of one input u(t)."""
    t, u, dt = _series(t, u, "u")
    tmp = np.subtract(u, np.mean(u))
    spec = np.abs(np.fft.rfft(tmp))
    np.multiply(spec, spec, out=spec)
    freq = np.fft.rfftfreq(u.size, dt)
    total = float(np.sum(spec))
    # freq rises with the index: the bins above f_cut are the tail from the first one
    hf = float(np.sum(spec[np.searchsorted(freq, f_cut, side="right"):])) / total \
        if total > 0 else 0.0
    np.subtract(u[1:], u[:-1], out=tmp[:-1])
    np.abs(tmp[:-1], out=tmp[:-1])
    tv = float(np.sum(tmp[:-1]))
    np.multiply(u, u, out=tmp)
    return {"tv": tv, "energy": float(np.sum(tmp) * dt), "hf_share": hf}

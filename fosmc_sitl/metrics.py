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
    """t and x as float arrays of one shape (at least 2 samples) and the step of t."""
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    if t.size < 2 or t.shape != x.shape:
        raise ValueError(f"need matching t and {name} with at least 2 samples, got {t.shape}, "
                         f"{x.shape}")
    return t, x, float(t[1] - t[0])


def settling_time(t: np.ndarray, err: np.ndarray, band: float) -> float | None:
    """First time after which |err| <= band until the end (None if the last sample is out)."""
    out = np.abs(err) > band
    if out[-1]:
        return None
    idx = np.nonzero(out)[0]
    return float(t[0]) if idx.size == 0 else float(t[idx[-1] + 1])


def tracking_metrics(t, err, band=0.01) -> dict:
    """Metrics of one error signal err(t) (same units as err; t in s, uniform steps)."""
    t, e, dt = _series(t, err, "err")
    a = np.abs(e)
    return {
        "rmse": float(np.sqrt(np.mean(e * e))),
        "iae": float(np.sum(a) * dt),
        "itae": float(np.sum(t * a) * dt),
        "max_error": float(np.max(a)),
        "settling_time": settling_time(t, e, band),
    }


def input_metrics(t, u, f_cut=5.0) -> dict:
    """TV, energy and share of power above f_cut (Hz) of one input u(t)."""
    t, u, dt = _series(t, u, "u")
    ac = u - np.mean(u)
    spec = np.abs(np.fft.rfft(ac)) ** 2
    freq = np.fft.rfftfreq(u.size, dt)
    total = float(np.sum(spec))
    hf = float(np.sum(spec[freq > f_cut])) / total if total > 0 else 0.0
    return {
        "tv": float(np.sum(np.abs(np.diff(u)))),
        "energy": float(np.sum(u * u) * dt),
        "hf_share": hf,
    }

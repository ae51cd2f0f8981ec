"""Scripted references q_d(t) = offset + slope t + amplitude sin(omega t + phase) per axis.

For these the loop needs q_d, D^a q_d and D^a D^a q_d. They come from the exact classical
derivatives (never from differentiating a sampled signal):

    D^a q_d     = I^(1-a) q_d'                                   (Caputo's definition)
    D^a D^a q_d = I^(2-2a) q_d'' + q_d'(0) t^(1-2a) / Gamma(2-2a)

(the second from D^a applied to the first; the last term is why sequential D^a D^a differs
from D^(2a) when q_d'(0) != 0). The compiled loop evaluates the integrals with product-
integration banks, exact for the piecewise-linear interpolant of q_d', q_d''. Time t is
measured from the controller's lower terminal (arming, or the last reset).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

__all__ = ["Axis", "Trajectory", "hover_trajectory", "spiral_trajectory"]


@dataclass(frozen=True)
class Axis:
    """offset + slope t + amplitude sin(omega t + phase) (m or rad; omega in rad/s)."""

    offset: float = 0.0
    slope: float = 0.0
    amplitude: float = 0.0
    omega: float = 0.0
    phase: float = 0.0

    def __post_init__(self):
        for name in ("offset", "slope", "amplitude", "omega", "phase"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ValueError(f"trajectory axis {name}={v!r} must be a finite number")

    def __call__(self, t):
        t = np.asarray(t, dtype=float)
        return self.offset + self.slope * t + self.amplitude * np.sin(self.omega * t + self.phase)


@dataclass(frozen=True)
class Trajectory:
    """Scripted position (x, y, z, m) and yaw (rad) references in the paper frame."""

    x: Axis = Axis()
    y: Axis = Axis()
    z: Axis = Axis()
    psi: Axis = Axis()

    def packed(self) -> np.ndarray:
        return np.array([[a.offset, a.slope, a.amplitude, a.omega, a.phase]
                         for a in (self.x, self.y, self.z, self.psi)])

    def position(self, t) -> np.ndarray:
        """Reference positions at times t, shape t.shape + (3,)."""
        return np.stack([self.x(t), self.y(t), self.z(t)], axis=-1)


def hover_trajectory(height: float = 1.25) -> Trajectory:
    """§7.1: take off to `height` (a step at t = 0, as in the paper) and hover."""
    return Trajectory(z=Axis(offset=height))


def spiral_trajectory() -> Trajectory:
    """§7.2 as flown: x = sin(0.15 t), y = 2 cos(0.2 t), z = 1.5 + 0.1 t.

    The text prints z_d = 1.5 t (90 m in 60 s, 27 N on a 1 kg vehicle) and x_d = "01" sin; we
    fly z = 1.5 + 0.1 t and x = sin (docs/notes.md §1).
    """
    return Trajectory(x=Axis(amplitude=1.0, omega=0.15),
                      y=Axis(amplitude=2.0, omega=0.2, phase=math.pi / 2),
                      z=Axis(offset=1.5, slope=0.1))


@numba.njit(cache=True)
def scripted_at(TR, t, q, dq, ddq):
    """q_d, q_d', q_d'' at t for the packed trajectory TR (4, 5) into (4,) arrays."""
    for i in range(4):
        off, slope, amp, w, ph = TR[i, 0], TR[i, 1], TR[i, 2], TR[i, 3], TR[i, 4]
        arg = w * t + ph
        q[i] = off + slope * t + amp * math.sin(arg)
        dq[i] = slope + amp * w * math.cos(arg)
        ddq[i] = -amp * w * w * math.sin(arg)

"""FO-SMC (surfaces "printed" and "corrected") and the twisting baseline, six channels at once.

Channels in the order x, y, z, phi, theta, psi. For each, with e1 = q1 - q1_d, e2 = q2 - D^a q1_d
and sig(v) = (|v| + |v|^beta) sign(v):

    corrected (docs/notes.md §1):  g = k1 sig(e1) + k2 sig(D^(1-a) e2)   (alpha < 1)
                                  g = k1 sig(e1) + k2 sig(e2)           (alpha = 1)
    printed (eq. 14 literally):   g = [k1(|e1|+|e1|^b) + k2(|e2|+|e2|^b) + sign(e1) D^(1-a) e2] sign(e2)

    s = I^(1-a) e2 + I^(2-a) g                                            (14)
    v = -k3 s - k4 |s|^gamma sw(s) - (delta1 + delta2) sw(s) + D^a D^a q1_d - I^(1-a) g   (21)

with sw(s) = sat(s / eps) (boundary layer eps; eps = 0 gives sign(s)). v is the virtual input
(u_x1, u_y1, u_z1 in m/s^2 for positions, turned into thrust and attitude references by eqs.
(4)-(5)); attitude torques are J (v - coupling) with the gyroscopic coupling cancelled.

Twisting (Levant 2007; Shtessel et al. 2014 ch. 4), same structure, written with the model's
rates e2 (= D^a e1; the ordinary velocity error at alpha = 1):

    v = D^a D^a q1_d - r1 sign(e1) - r2 sign(e2),   r1 > r2 > 0.

The compiled closed loop (sim.py) evaluates these on arrays; this module holds the parameter
sets and the per-channel arithmetic.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numba
import numpy as np

from .model import CHANNELS

__all__ = ["Gains", "Limits", "Shaping", "CONTROLLERS", "SURFACES"]

CONTROLLERS = ("fosmc", "twisting")
SURFACES = ("corrected", "printed")

# Rows of the packed gain matrix G, shape (N_GAIN_ROWS, 6).
G_K1, G_K2, G_K3, G_K4, G_BETA, G_GAMMA, G_DELTA, G_EPS, G_R1, G_R2 = range(10)
N_GAIN_ROWS = 10


def _six(name, value, lo, hi, lo_open=False):
    """Broadcast a scalar to 6 channels and check lo (<) <= v <= hi."""
    if isinstance(value, (int, float)):
        value = (float(value),) * 6
    try:
        arr = tuple(float(v) for v in value)
    except TypeError:
        raise ValueError(f"{name}={value!r} must be a number or 6 numbers "
                         f"(channels {', '.join(CHANNELS)})") from None
    if len(arr) != 6:
        raise ValueError(f"{name}={value!r} has {len(arr)} entries; 6 are needed "
                         f"(channels {', '.join(CHANNELS)})")
    for ch, v in zip(CHANNELS, arr):
        bad = not math.isfinite(v) or v > hi or (v <= lo if lo_open else v < lo)
        if bad:
            rng = f"{'(' if lo_open else '['}{lo}, {hi}]"
            raise ValueError(f"{name}[{ch}]={v!r} is outside the accepted range {rng}")
    return arr


@dataclass(frozen=True)
class Gains:
    """Every controller gain, per channel (x, y, z, phi, theta, psi); a scalar means all six.

    From the paper (§7): k1 = k2 = 2 (positions), 1.2 (phi, theta), 1.4 (psi); beta = 0.7.
    Ours (the paper gives none; values that flew, docs/notes.md §1): gamma = 0.5,
    delta1 + delta2 = 0.3, k3 = 5 / 10 and k4 = 2 / 5 (positions / attitude); boundary layer
    eps = 0.01 when alpha < 1 and 0.1 at alpha = 1 (None picks by alpha; 0 = pure sign).
    Twisting: r1 = 0.6, r2 = 0.3 (positions, m/s^2: r2 > 0.2 and r1 - r2 > 0.2, the bound of
    the paper's 0.2 sin t disturbance), r1 = 15, r2 = 7.5 (attitude, rad/s^2). Larger position
    gains (1.5..3 in docs/notes.md §1) tracked 1.5-3 times worse at alpha = 1 and no better at 0.6.
    """

    k1: tuple = (2.0, 2.0, 2.0, 1.2, 1.2, 1.4)
    k2: tuple = (2.0, 2.0, 2.0, 1.2, 1.2, 1.4)
    k3: tuple = (5.0, 5.0, 5.0, 10.0, 10.0, 10.0)
    k4: tuple = (2.0, 2.0, 2.0, 5.0, 5.0, 5.0)
    beta: tuple = 0.7
    gamma: tuple = 0.5
    delta1: tuple = 0.15
    delta2: tuple = 0.15
    boundary: tuple | None = None
    r1: tuple = (0.6, 0.6, 0.6, 15.0, 15.0, 15.0)
    r2: tuple = (0.3, 0.3, 0.3, 7.5, 7.5, 7.5)

    def __post_init__(self):
        checks = {"k1": (0, 1e4, True), "k2": (0, 1e4, True), "k3": (0, 1e4, False),
                  "k4": (0, 1e4, False), "beta": (0, 1, True), "gamma": (0, 1, True),
                  "delta1": (0, 1e3, False), "delta2": (0, 1e3, False),
                  "r1": (0, 1e4, True), "r2": (0, 1e4, True)}
        for name, (lo, hi, op) in checks.items():
            object.__setattr__(self, name, _six(name, getattr(self, name), lo, hi, op))
        if self.boundary is not None:
            object.__setattr__(self, "boundary", _six("boundary", self.boundary, 0, 1e3))
        for ch, a, b in zip(CHANNELS, self.r1, self.r2):
            if not a > b:
                raise ValueError(f"twisting gains r1[{ch}]={a} and r2[{ch}]={b}: r1 > r2 is "
                                 "required for convergence")

    def boundary_in_force(self, alpha: float) -> tuple[float, ...]:
        """The six boundary layers the loop flies with at order `alpha` (None picks by alpha)."""
        if self.boundary is not None:
            return tuple(float(v) for v in self.boundary)
        return ((0.01 if alpha < 1 else 0.1),) * 6

    def packed(self, alpha: float) -> np.ndarray:
        eps = self.boundary_in_force(alpha)
        G = np.zeros((N_GAIN_ROWS, 6))
        G[G_K1], G[G_K2], G[G_K3], G[G_K4] = self.k1, self.k2, self.k3, self.k4
        G[G_BETA], G[G_GAMMA] = self.beta, self.gamma
        G[G_DELTA] = np.add(self.delta1, self.delta2)
        G[G_EPS] = eps
        G[G_R1], G[G_R2] = self.r1, self.r2
        return G


L_TILT, L_FLOOR, L_TMAX, L_VXY, L_VZ, L_YAWRATE, L_DIVERGE = range(7)


@dataclass(frozen=True)
class Limits:
    """Safety limits of the onboard loop.

    max_tilt (rad) bounds the attitude references (the vehicle's tilt exceeds it only by the
    attitude filter's overshoot and tracking error: 16.0 deg at a 15 deg limit in a hard
    transient at alpha = 1); while a limit is active the surface's I^(2-a) g term of that
    channel is held (anti-windup). min_lift (m/s^2) is the floor on u_z1 + g
    (keeps the extraction (4)-(5) defined and the vehicle upright); max_thrust (N, None = all
    motors at full) caps u_mu; max_speed_xy / max_speed_z (m/s) and max_yaw_rate (rad/s) limit
    how fast a setpoint is approached; divergence (m or rad) ends a run as DIVERGED.
    """

    max_tilt: float = math.radians(35.0)
    min_lift: float = 0.1 * 9.81
    max_thrust: float | None = None
    max_speed_xy: float = 2.0
    max_speed_z: float = 1.0
    max_yaw_rate: float = math.radians(90.0)
    divergence: float = 1e4

    def __post_init__(self):
        def need(name, lo, hi):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo < v <= hi):
                raise ValueError(f"limits.{name}={v!r} is outside the accepted range ({lo}, {hi}]")
        need("max_tilt", 0.0, math.radians(80.0))
        need("min_lift", 0.0, 100.0)
        need("max_speed_xy", 0.0, 100.0)
        need("max_speed_z", 0.0, 100.0)
        need("max_yaw_rate", 0.0, 100.0)
        need("divergence", 0.0, 1e9)
        if self.max_thrust is not None:
            need("max_thrust", 0.0, 1e4)

    def packed(self, max_total_thrust: float) -> np.ndarray:
        tmax = max_total_thrust if self.max_thrust is None else min(self.max_thrust,
                                                                    max_total_thrust)
        return np.array([self.max_tilt, self.min_lift, tmax, self.max_speed_xy,
                         self.max_speed_z, self.max_yaw_rate, self.divergence])


S_POS_W, S_POS_Z, S_ATT_W, S_ATT_Z = range(4)


@dataclass(frozen=True)
class Shaping:
    """Command filters that give references and their (fractional) derivatives exactly.

    position_omega (rad/s), position_zeta: the setpoint filter xi'' = w^2 (c - xi) - 2 z w xi'
    (classical; c the speed-limited setpoint). Attitude: the fractional filter
    D^a xi1 = xi2, D^a xi2 = w^2 (r - xi1) - 2 z w xi2 (docs/notes.md §1) on the references
    from eqs. (4)-(5); attitude_omega (rad/s^alpha; None = 50 for FO-SMC at alpha = 1, else 20:
    the values that flew; 100 breaks the explicit integrator at alpha = 0.6; the twisting
    law's switching attitude references through w = 50 saturated the mixer at alpha = 1 and
    lost the vehicle), attitude_zeta.
    """

    position_omega: float = 3.0
    position_zeta: float = 1.0
    attitude_omega: float | None = None
    attitude_zeta: float = 0.8

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if v is None:
                continue
            hi = 80.0 if f.name.endswith("omega") else 5.0
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0 < v <= hi):
                raise ValueError(f"shaping.{f.name}={v!r} is outside the accepted range (0, {hi}]")

    def attitude_omega_in_force(self, alpha: float, controller: str = "fosmc") -> float:
        """The attitude filter's omega the loop flies with (None picks by alpha, controller)."""
        if self.attitude_omega is not None:
            return float(self.attitude_omega)
        return 50.0 if (alpha == 1 and controller == "fosmc") else 20.0

    def packed(self, alpha: float, controller: str = "fosmc") -> np.ndarray:
        wa = self.attitude_omega_in_force(alpha, controller)
        return np.array([self.position_omega, self.position_zeta, wa, self.attitude_zeta])


@numba.njit(cache=True)
def sig(v, beta):
    """(|v| + |v|^beta) sign(v), the surface's power term."""
    a = abs(v)
    return (a + a**beta) * (1.0 if v > 0 else (-1.0 if v < 0 else 0.0))


@numba.njit(cache=True)
def sgn(v):
    return 1.0 if v > 0 else (-1.0 if v < 0 else 0.0)


@numba.njit(cache=True)
def switch(s, eps):
    """sat(s / eps), or sign(s) when eps = 0."""
    if eps > 0.0:
        return min(1.0, max(-1.0, s / eps))
    return sgn(s)


@numba.njit(cache=True)
def surface_term(printed, alpha_one, e1, e2, dv, k1, k2, beta):
    """g of the sliding surface; dv = D^(1-alpha) e2 (equals e2 at alpha = 1)."""
    if printed:
        a1, a2 = abs(e1), abs(e2)
        return (k1 * (a1 + a1**beta) + k2 * (a2 + a2**beta) + sgn(e1) * dv) * sgn(e2)
    if alpha_one:
        return k1 * sig(e1, beta) + k2 * sig(e2, beta)
    return k1 * sig(e1, beta) + k2 * sig(dv, beta)


@numba.njit(cache=True)
def reaching_law(s, k3, k4, gamma, delta, eps):
    """-k3 s - k4 |s|^gamma sw(s) - (delta1 + delta2) sw(s)            (21)"""
    w = switch(s, eps)
    return -k3 * s - k4 * abs(s) ** gamma * w - delta * w


@numba.njit(cache=True)
def extract_attitude(ux, uy, uz, psi_d, m, g, L, out):
    """Eqs. (4)-(5) with limits: out = (u_mu N, phi_d, theta_d, limited ux, uy, uz).

    u_z1 + g is kept >= min_lift, the horizontal demand is scaled to the tilt limit and the
    thrust to max_thrust; theta_d by atan2 (exact for the model, docs/notes.md §1).
    """
    lift = max(uz + g, L[L_FLOOR])
    horiz = math.sqrt(ux * ux + uy * uy)
    hmax = lift * math.tan(L[L_TILT])
    if horiz > hmax:
        ux *= hmax / horiz
        uy *= hmax / horiz
    U = m * math.sqrt(ux * ux + uy * uy + lift * lift)
    if U > L[L_TMAX]:
        k = L[L_TMAX] / U
        ux, uy, lift, U = ux * k, uy * k, lift * k, L[L_TMAX]
    cps, sps = math.cos(psi_d), math.sin(psi_d)
    sphi = min(1.0, max(-1.0, m * (ux * sps - uy * cps) / U))
    out[0] = U
    out[1] = math.asin(sphi)
    out[2] = math.atan2(ux * cps + uy * sps, lift)
    out[3], out[4], out[5] = ux, uy, lift - g

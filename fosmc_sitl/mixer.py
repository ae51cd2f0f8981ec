"""Quad-X mixer in ArduPilot motor order, motor limits and lag, and the thrust-to-PWM map.

Motors (docs/notes.md §3): M1 front-right CCW, M2 back-left CCW, M3 front-left CW, M4 back-right
CW, body axes forward-left-up, l_xy = arm / sqrt(2), c = k_m / k_f (m). A CCW rotor pushes the
body clockwise (negative yaw torque about z up):

    u_mu    = f1 + f2 + f3 + f4
    u_phi   = l_xy (-f1 + f2 + f3 - f4)
    u_theta = l_xy (-f1 + f2 - f3 + f4)
    u_psi   = c    (-f1 - f2 + f3 + f4)

Beyond the limits 0 <= f <= f_max the yaw share is given up first (scaled down until the motors
fit, as ArduPilot's mixer does), then each motor is clipped; `unmix` of the result is what the
airframe really receives.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from .model import V_CYAW, V_EXPO, V_FMAX, V_LXY, V_PWMMAX, V_PWMMIN, V_SPINMAX, V_SPINMIN, \
    VehicleParams

__all__ = ["mix", "unmix", "thrust_to_pwm", "mix_jit", "unmix_jit", "pwm_jit"]

@numba.njit(cache=True)
def mix_jit(U, V, f):
    """Rotor forces f (4,) for the wrench U (4,) = (u_mu, u_phi, u_theta, u_psi), saturated."""
    lxy, c, fmax = V[V_LXY], V[V_CYAW], V[V_FMAX]
    base0 = U[0] / 4.0
    r = U[1] / (4.0 * lxy)
    p = U[2] / (4.0 * lxy)
    yw = U[3] / (4.0 * c)
    rp = (base0 - r - p, base0 + r + p, base0 + r - p, base0 - r + p)
    ysign = (-1.0, -1.0, 1.0, 1.0)
    # Largest yaw share k in [0, 1] keeping every motor in range (if roll/pitch/thrust fit).
    k = 1.0
    for i in range(4):
        dy = ysign[i] * yw
        v = rp[i] + dy
        if v > fmax and dy > 0.0:
            k = min(k, max(0.0, (fmax - rp[i]) / dy))
        elif v < 0.0 and dy < 0.0:
            k = min(k, max(0.0, -rp[i] / dy))
    for i in range(4):
        f[i] = min(fmax, max(0.0, rp[i] + k * ysign[i] * yw))


@numba.njit(cache=True)
def unmix_jit(f, V, U):
    """The wrench U (4,) that rotor forces f (4,) produce."""
    lxy, c = V[V_LXY], V[V_CYAW]
    U[0] = f[0] + f[1] + f[2] + f[3]
    U[1] = lxy * (-f[0] + f[1] + f[2] - f[3])
    U[2] = lxy * (-f[0] + f[1] - f[2] + f[3])
    U[3] = c * (-f[0] - f[1] + f[2] + f[3])


@numba.njit(cache=True)
def pwm_jit(f, V, armed, pwm):
    """ArduPilot thrust-to-PWM (MOT_THST_EXPO, MOT_SPIN_MIN/MAX); PWM_min when disarmed."""
    e, fmax = V[V_EXPO], V[V_FMAX]
    lo, hi = V[V_PWMMIN], V[V_PWMMAX]
    for i in range(4):
        if not armed:
            pwm[i] = lo
            continue
        x = min(1.0, max(0.0, f[i] / fmax))
        if e > 0.0:
            a = ((e - 1.0) + math.sqrt((1.0 - e) ** 2 + 4.0 * e * x)) / (2.0 * e)
        else:
            a = x
        act = V[V_SPINMIN] + (V[V_SPINMAX] - V[V_SPINMIN]) * a
        pwm[i] = lo + (hi - lo) * act


def mix(wrench, vehicle: VehicleParams = VehicleParams()) -> np.ndarray:
    """Rotor forces (N, shape (4,), ArduPilot order) for (u_mu N, u_phi, u_theta, u_psi N m)."""
    U = np.asarray(wrench, dtype=float).reshape(4)
    f = np.empty(4)
    mix_jit(U, vehicle.packed(), f)
    return f


def unmix(forces, vehicle: VehicleParams = VehicleParams()) -> np.ndarray:
    """(u_mu, u_phi, u_theta, u_psi) produced by rotor forces (N, shape (4,))."""
    f = np.asarray(forces, dtype=float).reshape(4)
    U = np.empty(4)
    unmix_jit(f, vehicle.packed(), U)
    return U


def thrust_to_pwm(forces, vehicle: VehicleParams = VehicleParams(), armed: bool = True):
    """PWM (us, shape (4,)) for rotor forces (N, shape (4,))."""
    f = np.asarray(forces, dtype=float).reshape(4)
    pwm = np.empty(4)
    pwm_jit(f, vehicle.packed(), armed, pwm)
    return pwm

"""The fractional quadrotor of eq. (3) and the disturbances acting on it (plant side only).

Frame: the paper's, x east, y north, z up (ENU, right-handed); ZYX Euler angles phi, theta,
psi with psi measured from the x axis counter-clockwise; body axes forward-left-up.

State y, shape (12,): q1 = (x, y, z, phi, theta, psi) in m and rad, then q2 = D^alpha q1 (the
model's "rates"; at alpha = 1 the ordinary velocities and Euler rates). Applied input U, shape
(4,): total thrust u_mu (N) and body torques u_phi, u_theta, u_psi (N m).

    D^alpha q1 = q2
    D^alpha q2 = a(q1, q2, U) + d(t)                                           (3)

with the gyroscopic coupling written with both rates (theta2 psi2 etc.; the paper prints
theta-dot psi, docs/notes.md §1). Model uncertainty and external disturbances enter d(t) per
channel; a plant whose VehicleParams differ from the controller's is the parametric uncertainty.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

__all__ = ["VehicleParams", "Disturbance", "Disturbances", "CHANNELS", "plant_rhs",
           "disturbance_at", "thrust_accel"]

CHANNELS = ("x", "y", "z", "phi", "theta", "psi")
MAX_TERMS = 4  # disturbance terms summed per channel

# Packed vehicle vector (see VehicleParams.packed): indices used by the compiled loop.
V_M, V_JX, V_JY, V_JZ, V_G, V_LXY, V_CYAW, V_FMAX, V_TAU, V_PWMMIN, V_PWMMAX, V_EXPO, \
    V_SPINMIN, V_SPINMAX = range(14)


def _positive(name, value, unit=""):
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name}={value!r} must be a positive finite number{unit}")


@dataclass(frozen=True)
class VehicleParams:
    """Airframe, rotors and PWM map. Defaults: the paper's m and J (Table in §7), REFERENCE §3
    for the rest (ArduPilot Quad X, 0.225 m arm, 7 N per motor, MOT_THST_EXPO 0.65)."""

    mass: float = 1.0  # kg
    Jx: float = 1.676e-2  # kg m^2
    Jy: float = 1.676e-2
    Jz: float = 2.314e-2
    gravity: float = 9.81  # m/s^2
    arm_length: float = 0.225  # m, centre to rotor; l_xy = l / sqrt(2) for Quad X
    yaw_coefficient: float = 0.016  # m, k_m / k_f: yaw torque per newton of rotor thrust
    max_motor_thrust: float = 7.0  # N per motor
    motor_time_constant: float = 0.0  # s, first-order motor lag; 0 = instantaneous
    pwm_min: float = 1000.0  # us
    pwm_max: float = 2000.0  # us
    thrust_expo: float = 0.65  # MOT_THST_EXPO, 0 <= e <= 1
    spin_min: float = 0.15
    spin_max: float = 0.95

    def __post_init__(self):
        for name in ("mass", "Jx", "Jy", "Jz", "gravity", "arm_length", "yaw_coefficient",
                     "max_motor_thrust"):
            _positive(name, getattr(self, name))
        if not (math.isfinite(self.motor_time_constant) and self.motor_time_constant >= 0):
            raise ValueError(f"motor_time_constant={self.motor_time_constant!r} s must be >= 0")
        if not (0.0 <= self.thrust_expo <= 1.0):
            raise ValueError(f"thrust_expo={self.thrust_expo!r} must lie in [0, 1]")
        if not (0.0 <= self.spin_min < self.spin_max <= 1.0):
            raise ValueError(f"spin_min={self.spin_min!r}, spin_max={self.spin_max!r} must "
                             "satisfy 0 <= spin_min < spin_max <= 1")
        if not (self.pwm_min < self.pwm_max):
            raise ValueError(f"pwm_min={self.pwm_min!r} must be below pwm_max={self.pwm_max!r}")

    @property
    def weight(self) -> float:
        return self.mass * self.gravity

    def packed(self) -> np.ndarray:
        return np.array([self.mass, self.Jx, self.Jy, self.Jz, self.gravity,
                         self.arm_length / math.sqrt(2.0), self.yaw_coefficient,
                         self.max_motor_thrust, self.motor_time_constant, self.pwm_min,
                         self.pwm_max, self.thrust_expo, self.spin_min, self.spin_max])


_KINDS = {"none": 0, "constant": 1, "sinusoid": 2, "random": 3}
# Packed disturbance term: kind, amplitude, omega, phase, start, stop, seed, hold
D_KIND, D_AMP, D_OMEGA, D_PHASE, D_START, D_STOP, D_SEED, D_HOLD = range(8)


@dataclass(frozen=True)
class Disturbance:
    """One additive term of d(t) in one channel (m/s^2 or rad/s^2, the units of D^alpha q2).

    kind: "constant" (amplitude), "sinusoid" (amplitude * sin(omega t + phase), omega in rad/s),
    "random" (amplitude * N(0, 1), a new seeded draw every `hold` seconds). Active for
    start <= t < stop (s).
    """

    kind: str = "sinusoid"
    amplitude: float = 0.2
    omega: float = 1.0
    phase: float = 0.0
    start: float = 0.0
    stop: float = math.inf
    seed: int = 0
    hold: float = 0.05

    def __post_init__(self):
        if self.kind not in _KINDS:
            raise ValueError(f"disturbance kind={self.kind!r} is not one of {sorted(_KINDS)}")
        for name in ("amplitude", "omega", "phase", "start"):
            v = getattr(self, name)
            if not math.isfinite(v):
                raise ValueError(f"disturbance {name}={v!r} must be finite")
        if not (self.stop > self.start):
            raise ValueError(f"disturbance stop={self.stop!r} must be after start={self.start!r}")
        if not (self.hold > 0 and math.isfinite(self.hold)):
            raise ValueError(f"disturbance hold={self.hold!r} s must be positive")
        if not (isinstance(self.seed, int) and 0 <= self.seed < 2**63):
            raise ValueError(f"disturbance seed={self.seed!r} must be an int in [0, 2^63)")

    def packed(self) -> np.ndarray:
        return np.array([_KINDS[self.kind], self.amplitude, self.omega, self.phase, self.start,
                         self.stop, float(self.seed), self.hold])


@dataclass(frozen=True)
class Disturbances:
    """Terms of d(t) per channel: each field a tuple of up to 4 Disturbance (summed)."""

    x: tuple = ()
    y: tuple = ()
    z: tuple = ()
    phi: tuple = ()
    theta: tuple = ()
    psi: tuple = ()

    def __post_init__(self):
        for name in CHANNELS:
            terms = getattr(self, name)
            if isinstance(terms, Disturbance):
                object.__setattr__(self, name, (terms,))
                terms = (terms,)
            if not (isinstance(terms, tuple) and all(isinstance(d, Disturbance) for d in terms)):
                raise ValueError(f"disturbances.{name}={terms!r} must be a tuple of Disturbance")
            if len(terms) > MAX_TERMS:
                raise ValueError(f"disturbances.{name} has {len(terms)} terms; at most "
                                 f"{MAX_TERMS} are accepted")

    def packed(self) -> np.ndarray:
        out = np.zeros((6, MAX_TERMS, 8))
        for i, name in enumerate(CHANNELS):
            for j, d in enumerate(getattr(self, name)):
                out[i, j] = d.packed()
        return out


@numba.njit(cache=True)
def _splitmix(x):
    z = np.uint64(x) + np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@numba.njit(cache=True)
def _gauss(seed, k):
    """Standard normal draw number k of stream `seed` (counter-based: pure, reproducible)."""
    a = _splitmix(np.uint64(seed) * np.uint64(2654435761) + np.uint64(2 * k))
    b = _splitmix(a + np.uint64(2 * k + 1))
    u1 = (float(a >> np.uint64(11)) + 0.5) / 9007199254740992.0
    u2 = (float(b >> np.uint64(11)) + 0.5) / 9007199254740992.0
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


@numba.njit(cache=True)
def disturbance_at(D, t, out):
    """d(t) per channel into out (6,); D: packed Disturbances, shape (6, MAX_TERMS, 8)."""
    for i in range(6):
        acc = 0.0
        for j in range(D.shape[1]):
            kind = int(D[i, j, D_KIND])
            if kind == 0 or t < D[i, j, D_START] or t >= D[i, j, D_STOP]:
                continue
            amp = D[i, j, D_AMP]
            if kind == 1:
                acc += amp
            elif kind == 2:
                acc += amp * math.sin(D[i, j, D_OMEGA] * t + D[i, j, D_PHASE])
            else:
                k = int(math.floor((t - D[i, j, D_START]) / D[i, j, D_HOLD]))
                acc += amp * _gauss(int(D[i, j, D_SEED]), k)
        out[i] = acc


@numba.njit(cache=True)
def thrust_accel(T, phi, theta, psi):
    """The thrust's x, y, z terms of eq. (3): T (thrust per mass, m/s^2) along the body's up
    axis at the attitude (phi, theta, psi). The one place they are computed: plant_rhs adds
    -g and d(t) to them, the simulated accelerometer (ClosedLoop.specific_force) d(t)."""
    cph, sph = math.cos(phi), math.sin(phi)
    cth, sth = math.cos(theta), math.sin(theta)
    cps, sps = math.cos(psi), math.sin(psi)
    return (T * (cph * sth * cps + sph * sps),
            T * (cph * sth * sps - sph * cps),
            T * cph * cth)


@numba.njit(cache=True)
def plant_rhs(y, U, d, V, out):
    """Right-hand side of eq. (3): out (12,) = (q2, a(q1, q2, U) + d). V: packed VehicleParams."""
    m, Jx, Jy, Jz, g = V[V_M], V[V_JX], V[V_JY], V[V_JZ], V[V_G]
    p2, t2, s2 = y[9], y[10], y[11]
    T = U[0] / m
    for i in range(6):
        out[i] = y[6 + i]
    ax, ay, az = thrust_accel(T, y[3], y[4], y[5])
    out[6] = ax + d[0]
    out[7] = ay + d[1]
    out[8] = az - g + d[2]
    out[9] = t2 * s2 * (Jy - Jz) / Jx + U[1] / Jx + d[3]
    out[10] = p2 * s2 * (Jz - Jx) / Jy + U[2] / Jy + d[4]
    out[11] = p2 * t2 * (Jx - Jy) / Jz + U[3] / Jz + d[5]

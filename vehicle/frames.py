"""The one place where the paper's frame meets MAVLink's.

Inside the science (fosmc_sitl) everything is the paper's frame: world ENU (x east, y north,
z up), body FLU, ZYX Euler angles (phi, theta, psi) with psi measured from east, counter-clockwise.
At the link everything is MAVLink's: LOCAL_NED (x north, y east, z down), body FRD, yaw from
north, clockwise, and WGS-84 lat/lon/alt through a local tangent plane at the origin.

    ENU -> NED:   x_n = y_e,  y_n = x_e,  z_n = -z_e        (an involution: the same map back)
    FLU -> FRD:   roll = phi,  pitch = -theta,  yaw = pi/2 - psi;  p = p,  q = -q,  r = -r

Everything here is plain math on numbers or arrays of shape (3,); nothing here knows about
sockets, clocks or the plant.
"""
from __future__ import annotations

import math

import numpy as np

from .limits import is_lat_lon

__all__ = [
    "enu_to_ned", "ned_to_enu", "euler_enu_to_ned", "euler_ned_to_enu", "rates_flu_to_frd",
    "euler_rates_to_body", "quaternion_from_euler", "euler_from_rotation", "rotation_from_euler",
    "wrap_pi", "LocalTangentPlane", "EARTH_RADIUS",
]

EARTH_RADIUS = 6371000.0  # m; PX4's lib/geo CONSTANTS_RADIUS_OF_EARTH


def wrap_pi(angle: float) -> float:
    """Angle wrapped into [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def enu_to_ned(v) -> np.ndarray:
    """A world vector (position, velocity, acceleration), shape (3,), from ENU to NED."""
    return np.array([v[1], v[0], -v[2]], dtype=float)


def ned_to_enu(v) -> np.ndarray:
    """A world vector, shape (3,), from NED to ENU (the same swap: the map is its own inverse)."""
    return np.array([v[1], v[0], -v[2]], dtype=float)


def euler_enu_to_ned(phi: float, theta: float, psi: float) -> tuple[float, float, float]:
    """Paper ZYX Euler angles (world ENU, body FLU) to MAVLink roll, pitch, yaw (NED, FRD)."""
    return phi, -theta, wrap_pi(0.5 * math.pi - psi)


def euler_ned_to_enu(roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    """MAVLink roll, pitch, yaw (NED, FRD) to the paper's phi, theta, psi (ENU, FLU)."""
    return roll, -pitch, wrap_pi(0.5 * math.pi - yaw)


def yaw_ned_to_enu(yaw: float) -> float:
    """MAVLink yaw (from north, clockwise) to the paper's psi (from east, counter-clockwise)."""
    return wrap_pi(0.5 * math.pi - yaw)


def yaw_enu_to_ned(psi: float) -> float:
    """The paper's psi to MAVLink yaw."""
    return wrap_pi(0.5 * math.pi - psi)


def yaw_rate_ned_to_enu(yaw_rate: float) -> float:
    """A MAVLink yaw rate (clockwise from above) to the paper's psi rate (counter-clockwise)."""
    return -yaw_rate


def rates_flu_to_frd(p: float, q: float, r: float) -> tuple[float, float, float]:
    """Body angular rates about FLU axes to rates about FRD axes (rad/s)."""
    return p, -q, -r


def euler_rates_to_body(phi: float, theta: float, dphi: float, dtheta: float,
                        dpsi: float) -> tuple[float, float, float]:
    """ZYX Euler angle rates to body rates (p, q, r) in the same body frame (W(phi, theta))."""
    sphi, cphi = math.sin(phi), math.cos(phi)
    sth, cth = math.sin(theta), math.cos(theta)
    p = dphi - sth * dpsi
    q = cphi * dtheta + sphi * cth * dpsi
    r = -sphi * dtheta + cphi * cth * dpsi
    return p, q, r


def rotation_from_euler(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Body-to-world rotation R = Rz(yaw) Ry(pitch) Rx(roll), shape (3, 3)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def euler_from_rotation(R: np.ndarray) -> tuple[float, float, float]:
    """ZYX Euler angles (roll, pitch, yaw) of a body-to-world rotation."""
    pitch = -math.asin(max(-1.0, min(1.0, R[2, 0])))
    roll = math.atan2(R[2, 1], R[2, 2])
    yaw = math.atan2(R[1, 0], R[0, 0])
    return roll, pitch, yaw


def quaternion_from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """Hamilton quaternion (w, x, y, z) of Rz(yaw) Ry(pitch) Rx(roll), as MAVLink sends it."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy)


class LocalTangentPlane:
    """LOCAL_NED <-> WGS-84 about an origin, as PX4's map projection (azimuthal equidistant).

    Altitudes are AMSL metres: alt = origin_alt - z_ned.
    """

    def __init__(self, lat_deg: float, lon_deg: float, alt_m: float):
        if not (is_lat_lon(lat_deg, lon_deg) and math.isfinite(alt_m)):
            raise ValueError(f"origin ({lat_deg}, {lon_deg}, {alt_m}) is not a valid lat, lon (deg), "
                             "alt (m): lat in [-90, 90], lon in [-180, 180], alt finite")
        self.lat, self.lon, self.alt = lat_deg, lon_deg, alt_m
        self._lat0 = math.radians(lat_deg)
        self._lon0 = math.radians(lon_deg)
        self._sin0 = math.sin(self._lat0)
        self._cos0 = math.cos(self._lat0)

    def to_global(self, north: float, east: float, down: float) -> tuple[float, float, float]:
        """LOCAL_NED position (m) to (lat deg, lon deg, alt m AMSL)."""
        xr, yr = north / EARTH_RADIUS, east / EARTH_RADIUS
        c = math.hypot(xr, yr)
        if c < 1e-15:
            return self.lat, self.lon, self.alt - down
        sc, cc = math.sin(c), math.cos(c)
        lat = math.asin(cc * self._sin0 + xr * sc * self._cos0 / c)
        lon = self._lon0 + math.atan2(yr * sc, c * self._cos0 * cc - xr * self._sin0 * sc)
        return math.degrees(lat), math.degrees(lon), self.alt - down

    def to_local(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        """(lat deg, lon deg, alt m AMSL) to LOCAL_NED (m)."""
        lat, lon = math.radians(lat_deg), math.radians(lon_deg)
        sl, cl = math.sin(lat), math.cos(lat)
        cdl = math.cos(lon - self._lon0)
        arg = max(-1.0, min(1.0, self._sin0 * sl + self._cos0 * cl * cdl))
        c = math.acos(arg)
        k = 1.0 if abs(c) < 1e-15 else c / math.sin(c)
        north = k * (self._cos0 * sl - self._sin0 * cl * cdl) * EARTH_RADIUS
        east = k * cl * math.sin(lon - self._lon0) * EARTH_RADIUS
        return north, east, self.alt - alt_m

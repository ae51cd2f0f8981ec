"""Limits and magic numbers the vehicle and the ground tools share: each written once here.

Plain Python (no pymavlink, no science) so that anything may import it.
"""
from __future__ import annotations

import math

__all__ = ["MAX_HORIZONTAL", "MAX_ALTITUDE", "FORCE_ARM_MAGIC", "is_lat_lon", "out_of_range"]

MAX_HORIZONTAL = 10_000.0   # m from the local origin: any target, setpoint or home
MAX_ALTITUDE = 1_000.0      # m above the origin's ground plane
# MAV_CMD_COMPONENT_ARM_DISARM param2 that skips the arming checks and allows disarming in
# flight (PX4 and ArduPilot: commander.cpp, "21196").
FORCE_ARM_MAGIC = 21196


def is_lat_lon(lat: float, lon: float) -> bool:
    """Whether (lat, lon) in degrees is a point on the Earth (NaN is not)."""
    return -90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0


def out_of_range(x: float, y: float, z: float) -> str | None:
    """Why a LOCAL_NED target (m) cannot be flown (within MAX_HORIZONTAL of the origin, between
    the ground and MAX_ALTITUDE), or None."""
    if not (math.hypot(x, y) <= MAX_HORIZONTAL and -MAX_ALTITUDE <= z <= 0.0):
        return f"target ({x:.0f}, {y:.0f}, {z:.0f}) m NED out of range"
    return None

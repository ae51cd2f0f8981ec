"""Limits and magic numbers the vehicle and the ground tools share: each written once here.

Plain Python (no pymavlink, no science) so that anything may import it.
"""
from __future__ import annotations

import math
from collections.abc import MutableSequence, Sequence

__all__ = ["MAX_HORIZONTAL", "MAX_ALTITUDE", "FORCE_ARM_MAGIC", "is_lat_lon", "out_of_range",
           "hold_in_range"]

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


def hold_in_range(p: MutableSequence[float],
                  moved: Sequence[bool] = (True, True, True)) -> list[int]:
    """Hold a moving LOCAL_NED point p (m, changed in place) at the range's edge: no higher than
    MAX_ALTITUDE, no farther than MAX_HORIZONTAL from the origin. Only the axes `moved` (those a
    velocity, an acceleration or a stick moves) are held; of x and y, one moved alone is put
    where the circle is at the other's value. The axes held, z first: POSCTL's held point and
    an offboard velocity's carrot stop here, alike."""
    held = []
    if moved[2] and p[2] < -MAX_ALTITUDE:
        p[2] = -MAX_ALTITUDE
        held.append(2)
    far = math.hypot(p[0], p[1])
    if (moved[0] or moved[1]) and far > MAX_HORIZONTAL:
        if moved[0] and moved[1]:
            p[0], p[1] = p[0] * MAX_HORIZONTAL / far, p[1] * MAX_HORIZONTAL / far
        else:                          # the other axis is a position or held: keep it
            k = 0 if moved[0] else 1
            p[k] = math.copysign(math.sqrt(max(0.0, MAX_HORIZONTAL ** 2 - p[1 - k] ** 2)), p[k])
        held += [k for k in (0, 1) if moved[k]]
    return held

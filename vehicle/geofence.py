"""The geofence: the fence list (MAV_MISSION_TYPE_FENCE) and PX4's distance limits from home.

Fence items (MAVLink MAV_CMD_NAV_FENCE_*, as PX4 stores them): POLYGON_VERTEX_INCLUSION 5001
and _EXCLUSION 5002, param1 the polygon's vertex count, its vertices consecutive items;
CIRCLE_INCLUSION 5003 and _EXCLUSION 5004, param1 the radius (m). As PX4's geofence, with any
inclusion fence the vehicle must be inside one of them, and it must be inside no exclusion fence.
FENCE_RETURN_POINT 5000 (MAVProxy's `fence load` and QGC's breach return point) is taken,
stored and downloaded, and bounds nothing: PX4's geofence skips it ("do we need to store
this?") and ArduCopter's fence actions (RTL, LAND, brake) do not fly to it (ArduPlane's do),
so a breach here does what GF_ACTION / FENCE_ACTION says.
GF_MAX_HOR_DIST and GF_MAX_VER_DIST (m, 0: off) limit the horizontal distance from home and the
height above it. What a breach does is failsafe.py's (GF_ACTION). With the ArduPilot
personality FENCE_TYPE's bits choose which apply, as AC_Fence's: 1 the ceiling
(FENCE_ALT_MAX: GF_MAX_VER_DIST), 2 the circle (FENCE_RADIUS: GF_MAX_HOR_DIST), 4 the fence
list; without FENCE_TYPE (PX4) all do.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

from .frames import LocalTangentPlane
from .limits import is_lat_lon
from .link import mavlink

__all__ = ["Geofence", "fence_item_refusal", "POLYGON_IN", "POLYGON_EX", "CIRCLE_IN",
           "CIRCLE_EX", "RETURN_POINT", "TYPE_ALT_MAX", "TYPE_CIRCLE", "TYPE_POLYGON"]

POLYGON_IN = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION    # 5001
POLYGON_EX = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION    # 5002
CIRCLE_IN = mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION             # 5003
CIRCLE_EX = mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION             # 5004
RETURN_POINT = mavlink.MAV_CMD_NAV_FENCE_RETURN_POINT              # 5000
_POLYGONS, _CIRCLES = (POLYGON_IN, POLYGON_EX), (CIRCLE_IN, CIRCLE_EX)
TYPE_ALT_MAX, TYPE_CIRCLE, TYPE_POLYGON = 1, 2, 4      # AC_Fence's FENCE_TYPE bits
_ALL_TYPES = TYPE_ALT_MAX | TYPE_CIRCLE | TYPE_POLYGON
_FRAMES = {mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT,
           mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}


def _open_polygon(earlier: Sequence) -> tuple[int, int] | None:
    """(command, vertex count) of a polygon the items so far leave unfinished, or None."""
    k = 0
    while k < len(earlier):
        it = earlier[k]
        n = int(it.param1) if it.command in _POLYGONS else 1
        if k + n > len(earlier):
            return it.command, n
        k += n
    return None


def fence_item_refusal(item, earlier: Sequence, count: int) -> tuple[int, str | None]:
    """(MAV_MISSION_RESULT, reason) for fence item `item` after `earlier` in a list of `count`."""
    ok = mavlink.MAV_MISSION_ACCEPTED
    if item.command not in _POLYGONS + _CIRCLES + (RETURN_POINT,):
        return mavlink.MAV_MISSION_UNSUPPORTED, f"fence item {item.seq}: command {item.command}"
    if item.frame not in _FRAMES:
        return mavlink.MAV_MISSION_UNSUPPORTED_FRAME, None
    if not is_lat_lon(item.x / 1e7, item.y / 1e7):
        return mavlink.MAV_MISSION_INVALID_PARAM5_X, f"fence item {item.seq}: not a lat, lon"
    p1 = item.param1
    open_polygon = _open_polygon(earlier)
    if open_polygon is not None:            # a further vertex of the polygon being listed
        command, n = open_polygon
        if item.command != command or p1 != n:      # (a return point among them too)
            return (mavlink.MAV_MISSION_INVALID_PARAM1,
                    f"fence item {item.seq}: polygon of {n} vertices unfinished")
        return ok, None
    if item.command == RETURN_POINT:
        return ok, None
    if item.command in _POLYGONS:
        if not (math.isfinite(p1) and p1 == int(p1) and 3 <= p1 <= count - item.seq):
            return (mavlink.MAV_MISSION_INVALID_PARAM1,
                    f"fence item {item.seq}: {p1:g} vertices (3.., within the list)")
        return ok, None
    if not (math.isfinite(p1) and p1 > 0.0):
        return mavlink.MAV_MISSION_INVALID_PARAM1, f"fence item {item.seq}: radius {p1:g} m"
    return ok, None


@dataclass(frozen=True)
class _Polygon:
    inclusion: bool
    vertices: tuple[tuple[float, float], ...]     # (north, east) m

    def contains(self, n: float, e: float) -> bool:
        inside, v = False, self.vertices
        for (n1, e1), (n2, e2) in zip(v, v[1:] + v[:1]):
            if (e1 > e) != (e2 > e) and n < n1 + (e - e1) * (n2 - n1) / (e2 - e1):
                inside = not inside
        return inside


@dataclass(frozen=True)
class _Circle:
    inclusion: bool
    centre: tuple[float, float]
    radius: float

    def contains(self, n: float, e: float) -> bool:
        return math.hypot(n - self.centre[0], e - self.centre[1]) <= self.radius


class Geofence:
    """The stored fence in the local frame; `breach()` says how the vehicle is outside it."""

    def __init__(self, ltp: LocalTangentPlane):
        self.ltp = ltp
        self.zones: list[_Polygon | _Circle] = []
        # (table, its version, hor, ver, FENCE_TYPE): see breach
        self._limits_of = (None, None, 0.0, 0.0, _ALL_TYPES)

    def load(self, items: Sequence) -> None:
        """Build the zones from a fence list that fence_item_refusal() accepted."""
        zones: list[_Polygon | _Circle] = []
        k = 0
        while k < len(items):
            it = items[k]
            if it.command in _POLYGONS:
                n = int(it.param1)
                zones.append(_Polygon(it.command == POLYGON_IN, tuple(
                    self._local(v) for v in items[k:k + n])))
                k += n
            else:
                if it.command != RETURN_POINT:      # stored, bounds nothing
                    zones.append(_Circle(it.command == CIRCLE_IN, self._local(it),
                                         float(it.param1)))
                k += 1
        self.zones = zones

    def _local(self, it) -> tuple[float, float]:
        n, e, _ = self.ltp.to_local(it.x / 1e7, it.y / 1e7, self.ltp.alt)
        return float(n), float(e)

    def limits(self, params: Mapping[str, float]) -> tuple:
        """(params, version, GF_MAX_HOR_DIST, GF_MAX_VER_DIST, FENCE_TYPE or all types),
        read again only after a parameter changed."""
        limits = self._limits_of
        version = getattr(params, "version", None)
        if version is None or limits[1] != version or limits[0] is not params:
            limits = self._limits_of = (
                params, version, params["GF_MAX_HOR_DIST"], params["GF_MAX_VER_DIST"],
                int(params["FENCE_TYPE"]) if "FENCE_TYPE" in params else _ALL_TYPES)
        return limits

    def present(self, params: Mapping[str, float]) -> bool:
        """A fence is configured (AC_Fence::present): the ceiling's bit, the circle's with a
        radius, or the polygons' with a fence list stored."""
        _, _, hor, _, types = self.limits(params)
        return bool(types & TYPE_ALT_MAX or (types & TYPE_CIRCLE and hor > 0)
                    or (types & TYPE_POLYGON and self.zones))

    def breach(self, position, home, params: Mapping[str, float]) -> str | None:
        """Why `position` (LOCAL_NED, m) is outside the fence, or None. Reasons fit a
        STATUSTEXT after "Geofence breached: "."""
        # GF_MAX_HOR_DIST, GF_MAX_VER_DIST (and FENCE_TYPE) are read again only after a
        # parameter changed (the table's `version`; a plain mapping has none): the commander
        # asks every tick.
        limits = self.limits(params)
        hor, ver, types = limits[2], limits[3], limits[4]
        if not types & TYPE_CIRCLE:
            hor = 0.0
        if not types & TYPE_ALT_MAX:
            ver = 0.0
        if hor > 0:
            distance = math.hypot(position[0] - home[0], position[1] - home[1])
            if distance > hor:
                return f"{distance:.0f} m from home (max {hor:g})"
        if ver > 0 and home[2] - position[2] > ver:
            return f"{home[2] - position[2]:.0f} m above home (max {ver:g})"
        if not self.zones or not types & TYPE_POLYGON:
            return None
        n, e = position[0], position[1]
        inclusions = [z for z in self.zones if z.inclusion]
        if inclusions and not any(z.contains(n, e) for z in inclusions):
            return "outside the inclusion fence"
        if any(z.contains(n, e) for z in self.zones if not z.inclusion):
            return "inside an exclusion fence"
        return None

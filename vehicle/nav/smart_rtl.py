"""ArduCopter's SmartRTL path (AP_SmartRTL): the points flown since arming, kept to SRTL_POINTS
by simplification, and the way back along them that RTL flies for SMART_RTL (rtl.Rtl.follow).

As AP_SmartRTL: at arming the first point is where the vehicle stands (home); while armed, at
3 Hz, a point is added once the vehicle is SRTL_ACCURACY m (3D) from the last one. A full
buffer is simplified (Ramer-Douglas-Peucker, within SRTL_ACCURACY / 2 of the path flown, as
SMARTRTL_SIMPLIFY_EPSILON); still full, SmartRTL is deactivated ("SmartRTL deactivated: buffer
full") until the next arming, and so it is with SRTL_POINTS 0. The way back is the simplified
path reversed, its last point (home) raised 2 m, as ModeSmartRTL's pre-land position; there it
lands (or holds at RTL_ALT_FINAL). ArduCopter's loop pruning (a path that crosses itself cut
short) is not done here: a crossing is flown back as flown.
"""
from __future__ import annotations

import math
from typing import Callable, Mapping

from ..link import mavlink

__all__ = ["SmartPath", "simplify", "SAVE_PERIOD", "PRELAND_CLIMB"]

SAVE_PERIOD = 1.0 / 3.0     # s: Copter's scheduler runs ModeSmartRTL::save_position at 3 Hz
PRELAND_CLIMB = 2.0         # m above home the way back ends (ModeSmartRTL's path_follow_run)

Point = tuple[float, float, float]


def _off_segment(p: Point, a: Point, b: Point) -> float:
    """m from p to the segment a-b (3D)."""
    ab = [b[k] - a[k] for k in range(3)]
    ap = [p[k] - a[k] for k in range(3)]
    length2 = sum(v * v for v in ab)
    u = 0.0 if length2 == 0.0 else min(max(sum(x * y for x, y in zip(ap, ab)) / length2, 0.0),
                                       1.0)
    return math.dist(p, [a[k] + u * ab[k] for k in range(3)])


def simplify(points: list[Point], epsilon: float) -> list[Point]:
    """`points` with every point dropped that lies within `epsilon` m of the simplified path
    (Ramer-Douglas-Peucker, iterative); the first and last are kept."""
    if len(points) < 3:
        return list(points)
    keep = [False] * len(points)
    keep[0] = keep[-1] = True
    stack = [(0, len(points) - 1)]
    while stack:
        first, last = stack.pop()
        far, at = 0.0, None
        for k in range(first + 1, last):
            d = _off_segment(points[k], points[first], points[last])
            if d > far:
                far, at = d, k
        if at is not None and far > epsilon:
            keep[at] = True
            stack += [(first, at), (at, last)]
    return [p for p, k in zip(points, keep) if k]


class SmartPath:
    """The recorded path; `params` the vehicle's table (SRTL_POINTS, SRTL_ACCURACY), `report`
    the STATUSTEXT sender (MAV_SEVERITY, text)."""

    def __init__(self, params: Mapping[str, float], report: Callable[[int, str], None]):
        self.params = params
        self._report = report
        self.points: list[Point] = []
        self.active = False
        self._limit = 0
        self._next = 0.0

    def start(self, t: float, position) -> None:
        """At arming: the path begins where the vehicle stands (AP_SmartRTL::set_home), and
        SRTL_POINTS is taken (AP_SmartRTL sizes its buffer once; a change waits for the next
        arming)."""
        self.points = [tuple(float(v) for v in position)]
        self._limit = int(self.params["SRTL_POINTS"])
        self.active = self._limit > 0
        self._next = t

    def record(self, t: float, position) -> None:
        """Called each tick while armed and not flying SMART_RTL; adds a point at 3 Hz."""
        if not self.active or t < self._next:
            return
        self._next = t + SAVE_PERIOD
        p = (float(position[0]), float(position[1]), float(position[2]))
        accuracy = self.params["SRTL_ACCURACY"]
        if math.dist(p, self.points[-1]) < accuracy:
            return
        if len(self.points) >= self._limit:
            self.points = simplify(self.points, accuracy * 0.5)
            if len(self.points) >= self._limit:
                self.active = False
                self.points = []
                self._report(mavlink.MAV_SEVERITY_WARNING, "SmartRTL deactivated: buffer full")
                return
        self.points.append(p)

    def way_back(self) -> list[Point] | None:
        """The points to fly back through, home (raised PRELAND_CLIMB) last; None: SmartRTL
        is not available (SRTL_POINTS 0, deactivated, or never armed)."""
        if not self.active or not self.points:
            return None
        back = simplify(self.points, self.params["SRTL_ACCURACY"] * 0.5)[::-1]
        hx, hy, hz = back[-1]
        back[-1] = (hx, hy, hz - PRELAND_CLIMB)
        return back

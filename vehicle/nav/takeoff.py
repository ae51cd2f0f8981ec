"""AUTO.TAKEOFF: climb to the takeoff altitude above the current point, then AUTO.LOITER."""
from __future__ import annotations

from ..state import NedState, Reference
from .base import Mode, NavState, Situation

__all__ = ["Takeoff", "TAKEOFF_DONE_WITHIN"]

TAKEOFF_DONE_WITHIN = 0.15  # fraction of the climb (and at most 0.3 m) left when takeoff ends


class Takeoff(Mode):
    nav = NavState.AUTO_TAKEOFF

    def __init__(self):
        super().__init__()
        self.altitude = 0.0      # m above the ground plane

    @property
    def taking_off(self) -> bool:
        return True

    def start(self, state: NedState, altitude: float, yaw: float) -> Reference:
        """The entry reference for a climb to `altitude` m with `yaw` (rad) over here."""
        self.altitude = altitude
        x, y, _ = state.position
        return Reference((float(x), float(y), -altitude), yaw)

    def reference(self, s: Situation) -> Reference:
        x, y, _ = s.prev.position
        if s.armed and s.state.altitude >= self.altitude - min(
                0.3, TAKEOFF_DONE_WITHIN * self.altitude):
            self.finished = True       # the commander holds here in AUTO.LOITER
        return Reference((x, y, -self.altitude), s.prev.yaw)

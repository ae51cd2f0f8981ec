"""AUTO.LOITER and POSCTL: hold a point, set on entry (moved by DO_REPOSITION)."""
from __future__ import annotations

from .base import Mode, NavState, Situation

__all__ = ["Loiter"]


class Loiter(Mode):
    """Holds the reference it was entered with (or where the vehicle was). POSCTL flies the
    same: without sticks there is nothing to change the point."""

    def __init__(self, nav: NavState = NavState.AUTO_LOITER):
        super().__init__()
        self.nav = nav

    def reference(self, s: Situation):
        return s.prev

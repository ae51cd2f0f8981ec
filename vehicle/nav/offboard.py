"""OFFBOARD: follow the setpoint stream (offboard.py turns it into references)."""
from __future__ import annotations

from ..offboard import Offboard
from ..state import NedState, Reference
from .base import Mode, NavState, Situation

__all__ = ["OffboardMode"]


class OffboardMode(Mode):
    """Axes without a setpoint hold where the vehicle was on entry. Setpoint loss is the
    failsafe's business (failsafe.py), not this mode's."""

    nav = NavState.OFFBOARD

    def __init__(self, offboard: Offboard):
        super().__init__()
        self.offboard = offboard

    def enter(self, state: NedState, at: Reference | None) -> Reference | None:
        self.finished = False
        self.offboard.begin(state)
        return at

    def reference(self, s: Situation) -> Reference:
        return self.offboard.reference(s.state, s.dt)

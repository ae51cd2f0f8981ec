"""AUTO.LAND: descend from where the mode was entered (or the land point) at MPC_LAND_SPEED, or
as ArduCopter's LAND with that personality (base.ArduCopterDescent)."""
from __future__ import annotations

from typing import Mapping

from .base import Descent, Mode, NavState, Situation, descend

__all__ = ["Land"]


class Land(Mode):
    """Never finishes by itself: the land detector ends the flight (and the commander disarms
    after COM_DISARM_LAND)."""

    nav = NavState.AUTO_LAND

    def __init__(self, params: Mapping[str, float], descent: Descent | None = None):
        super().__init__()
        self.params = params
        self.descent = Descent(params) if descent is None else descent

    @property
    def landing(self) -> bool:
        return True

    def reference(self, s: Situation):
        prev = s.prev
        return descend(prev, s.dt, self.descent.speed(-prev.position[2]))

"""AUTO.LAND: descend at MPC_LAND_SPEED from where the mode was entered (or the land point)."""
from __future__ import annotations

from typing import Mapping

from .base import Mode, NavState, Situation, descend

__all__ = ["Land"]


class Land(Mode):
    """Never finishes by itself: the land detector ends the flight (and the commander disarms
    after COM_DISARM_LAND)."""

    nav = NavState.AUTO_LAND

    def __init__(self, params: Mapping[str, float]):
        super().__init__()
        self.params = params

    @property
    def landing(self) -> bool:
        return True

    def reference(self, s: Situation):
        return descend(s.prev, s.dt, self.params["MPC_LAND_SPEED"])

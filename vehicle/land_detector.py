"""The land detector: whether an armed vehicle is flying or on the ground (PX4: land_detector/).

In the air once above IN_AIR_ABOVE; landed again when below LANDED_BELOW, slower than
LANDED_SPEED and commanded to the ground, for LANDED_FOR simulated seconds. The ground is the
plane z = 0 of the local frame.
"""
from __future__ import annotations

from enum import Enum

from .state import NedState

__all__ = ["LandDetector", "LandEvent", "IN_AIR_ABOVE", "LANDED_BELOW", "LANDED_SPEED",
           "LANDED_FOR"]

IN_AIR_ABOVE = 0.2         # m: an armed vehicle higher than this is flying
LANDED_BELOW = 0.1         # m
LANDED_SPEED = 0.25        # m/s
LANDED_FOR = 0.5           # s


class LandEvent(Enum):
    TOOK_OFF = "took off"
    LANDED = "landed"


class LandDetector:
    """`landed`, `took_off` (since arming) and `landed_at` (simulated s) of one vehicle."""

    def __init__(self):
        self.landed = True
        self.took_off = False
        self.landed_at = 0.0
        self._low_since: float | None = None

    def reset(self) -> None:
        """On the ground, not yet flown (on arming and disarming)."""
        self.landed = True
        self.took_off = False
        self._low_since = None

    def update(self, state: NedState, t: float, commanded_height: float) -> LandEvent | None:
        """Advance to simulated time `t`; `commanded_height` (m) is the reference's height."""
        height = state.altitude
        if self.landed:
            if height > IN_AIR_ABOVE:
                self.landed = False
                self.took_off = True
                self._low_since = None
                return LandEvent.TOOK_OFF
            return None
        if height < LANDED_BELOW and state.speed < LANDED_SPEED \
                and commanded_height < LANDED_BELOW:
            if self._low_since is None:
                self._low_since = t
            elif t - self._low_since >= LANDED_FOR:
                self.landed = True
                self.landed_at = t
                return LandEvent.LANDED
        else:
            self._low_since = None
        return None

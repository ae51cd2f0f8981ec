"""The navigator: one class per flight mode, each turning the vehicle's situation into a Reference.

As PX4's navigator/ (takeoff, loiter, mission, land, rtl) plus the two modes PX4 flies outside
it (POSCTL holds like LOITER, moved by MANUAL_CONTROL sticks; OFFBOARD follows offboard.py;
ORBIT circles a point, PX4's FlightTaskOrbit). Every mode has

    enter(state, at) -> Reference | None   the reference in force on entry (None: keep the last)
    reference(situation) -> Reference      the reference for the next tick
    finished                               the mode is done; the commander switches to `then`

and the properties `taking_off` / `landing` for EXTENDED_SYS_STATE. Modes never change the
mode themselves: the commander's one switch does (commander.Commander._switch).
"""
from .base import NavState, Mode, Situation, custom_mode_of, descend, hold, nav_state_of
from .land import Land
from .loiter import Loiter
from .mission import MissionMode
from .offboard import OffboardMode
from .orbit import Orbit
from .posctl import Posctl
from .rtl import Rtl
from .takeoff import Takeoff

__all__ = ["NavState", "Mode", "Situation", "custom_mode_of", "nav_state_of", "hold", "descend",
           "Loiter", "Posctl", "Orbit", "Takeoff", "Land", "Rtl", "MissionMode", "OffboardMode"]

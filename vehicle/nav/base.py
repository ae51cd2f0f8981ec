"""What every navigation mode shares: PX4's navigation states, the per-tick situation, and the
two references several modes fly (hold here, descend from there)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

from ..state import NedState, Reference

__all__ = ["NavState", "Situation", "Mode", "custom_mode_of", "nav_state_of", "hold", "descend",
           "approach", "Descent", "ArduCopterDescent"]


class NavState(Enum):
    """PX4 navigation states this vehicle flies, valued (main mode, sub mode)."""

    POSCTL = (3, 0)
    ORBIT = (3, 1)          # PX4_CUSTOM_SUB_MODE_POSCTL_ORBIT (px4_custom_mode.h)
    OFFBOARD = (6, 0)
    AUTO_TAKEOFF = (4, 2)
    AUTO_LOITER = (4, 3)
    AUTO_MISSION = (4, 4)
    AUTO_RTL = (4, 5)
    AUTO_LAND = (4, 6)


def custom_mode_of(state: NavState) -> int:
    """HEARTBEAT custom_mode of a navigation state (PX4: main << 16 | sub << 24)."""
    main, sub = state.value
    return (main << 16) | (sub << 24)


def nav_state_of(custom_mode: int) -> tuple[int, int]:
    """(main, sub) of a PX4 custom_mode."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


@dataclass(slots=True)      # not frozen: the commander refreshes one in place every tick
class Situation:
    """What a mode sees each tick (modes only read it, while called: keep nothing of it).

    state: the vehicle now; dt: s of simulated time the reference is for; prev: the reference
    in force (the one the last tick returned); t: simulated s; home: LOCAL_NED (m)."""

    state: NedState
    dt: float
    prev: Reference
    t: float
    armed: bool
    landed: bool
    home: tuple[float, float, float]


class Mode:
    """A navigation mode (see the package docstring)."""

    nav: NavState
    then: NavState = NavState.AUTO_LOITER

    def __init__(self) -> None:
        self.finished = False

    @property
    def taking_off(self) -> bool:
        return False

    @property
    def landing(self) -> bool:
        return False

    def enter(self, state: NedState, at: Reference | None) -> Reference | None:
        """Start the mode; `at`, when given, is where the caller wants it to start from."""
        self.finished = False
        return at if at is not None else hold(state)

    def reference(self, s: Situation) -> Reference:
        raise NotImplementedError


def hold(state: NedState) -> Reference:
    """Hold where the vehicle is, never below the ground."""
    x, y, z = (float(v) for v in state.position)
    return Reference((x, y, min(z, 0.0)), state.yaw)


def descend(ref: Reference, dt: float, speed: float) -> Reference:
    """`ref` moved down at `speed` (m/s, MPC_LAND_SPEED) for dt, with that velocity fed
    forward, stopping at the ground plane z = 0."""
    x, y, z = ref.position
    z = min(0.0, z + speed * dt)
    return Reference((x, y, z), ref.yaw, (0.0, 0.0, speed if z < 0.0 else 0.0))


class Descent:
    """How LAND, RTL's last phase and a mission's LAND and RTL items come down: PX4's, at
    MPC_LAND_SPEED all the way, with no pause over home at the return altitude; RTL stops at
    RTL_DESCEND_ALT for RTL_LAND_DELAY when that is not 0 (PX4 >= 1.14's rtl_direct)."""

    def __init__(self, params):
        self.params = params

    def speed(self, altitude: float) -> float:
        """m/s of descent at `altitude` (m above the ground plane, the reference's)."""
        return self.params["MPC_LAND_SPEED"]

    def loiter_time(self) -> float:
        """s RTL holds over home at its return altitude before it descends."""
        return 0.0

    # said once RTL holds at hold_altitude for ever (land_delay -1): PX4's words
    loiter_text: str | None = "RTL: completed, loitering"

    def land_delay(self) -> float:
        """s RTL holds at hold_altitude before it lands (RTL_LAND_DELAY; -1: for ever, 0: it
        lands at once, the descent not stopped)."""
        return self.params["RTL_LAND_DELAY"]

    def hold_altitude(self, return_altitude: float) -> float:
        """m above home RTL comes down to and holds at for land_delay(): RTL_DESCEND_ALT, never
        above the return altitude (PX4's loiter altitude, min of the two)."""
        return min(self.params["RTL_DESCEND_ALT"], return_altitude)


class ArduCopterDescent(Descent):
    """ArduCopter's (Mode::land_run_vertical_control, ModeRTL's LoiterAtHome): RTL holds over
    home for RTL_LOIT_TIME (ms), then lands, or with RTL_ALT_FINAL (cm) above 0 comes down
    to that altitude over home and holds there (FINAL_DESCENT); the descent is at
    LAND_SPEED_HIGH (cm/s; 0: WPNAV_SPEED_DN), never slower than LAND_SPEED, down to
    LAND_ALT_LOW (cm), then at LAND_SPEED (MPC_LAND_SPEED here). ArduCopter's square-root controller slows the fast descent smoothly into the slow
    one; here the speed steps at LAND_ALT_LOW."""

    def speed(self, altitude: float) -> float:
        p = self.params
        slow = p["MPC_LAND_SPEED"]
        if altitude * 100.0 <= p["LAND_ALT_LOW"]:
            return slow
        fast = p["LAND_SPEED_HIGH"] or p["WPNAV_SPEED_DN"]
        return max(fast / 100.0, slow)

    def loiter_time(self) -> float:
        return self.params["RTL_LOIT_TIME"] / 1000.0

    loiter_text = None

    def land_delay(self) -> float:
        """ModeRTL's FINAL_DESCENT: with RTL_ALT_FINAL above 0 RTL comes down to it and holds
        there (the mode stays RTL, nothing lands); 0 lands."""
        return -1.0 if self.params["RTL_ALT_FINAL"] > 0 else 0.0

    def hold_altitude(self, return_altitude: float) -> float:
        """RTL_ALT_FINAL (cm), never above the return altitude."""
        return min(self.params["RTL_ALT_FINAL"] / 100.0, return_altitude)


def approach(ref: Reference, target, yaw: float, speed: float | None, dt: float,
             max_speed: float) -> Reference:
    """The target, approached horizontally at `speed` (m/s, DO_CHANGE_SPEED) when that is below
    `max_speed` (MPC_XY_VEL_MAX): the reference moves along the line from `ref` for dt, with its
    velocity as feed-forward, and the target's altitude at once; otherwise the target itself
    (the science's shaping approaches it at MPC_XY_VEL_MAX)."""
    if speed is None or speed >= max_speed:
        return Reference(tuple(target), yaw)
    cx, cy, _ = ref.position
    dx, dy = target[0] - cx, target[1] - cy
    dist, step = math.hypot(dx, dy), speed * dt
    if dist <= step:
        return Reference(tuple(target), yaw)
    ux, uy = dx / dist, dy / dist
    return Reference((cx + ux * step, cy + uy * step, target[2]), yaw,
                     (ux * speed, uy * speed, 0.0))

"""MANUAL_CONTROL in: a joystick over MAVLink (QGC's virtual joystick, MAVSDK's ManualControl),
read as PX4 reads it with COM_RC_IN_MODE 1-3 (MAVLink sticks; 0 and 4 take none here, as there
is no RC).

x pitch (-1000..1000, + forward), y roll (+ right), z throttle (0..1000, 500 centre), r yaw
(+ clockwise); an axis sent as INT16_MAX is not given and reads centred. Taken only when its
`target` is this vehicle (PX4's handle_message_manual_control takes no broadcast) and not
from the vehicle itself. Sticks older than COM_RC_LOSS_T (simulated time, and wall time when
paced: Sticks.fresh) read as centred (the POSCTL navigator holds and says "Manual control
lost").
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

from .clock import SimClock
from .link import Connection, Link
from .params import ParamTable

__all__ = ["Sticks", "StickInput", "MAVLINK_STICK_MODES"]

MAVLINK_STICK_MODES = (1, 2, 3)     # COM_RC_IN_MODE values that take MAVLink sticks
_NOT_GIVEN = 0x7FFF                  # INT16_MAX: the axis is not given


@dataclass(frozen=True)
class StickInput:
    """Sticks scaled to -1..1: pitch + forward, roll + right, throttle + up (centred 0),
    yaw + clockwise."""

    pitch: float
    roll: float
    throttle: float
    yaw: float


CENTRED = StickInput(0.0, 0.0, 0.0, 0.0)


def _axis(v: int, scale: float = 1000.0) -> float:
    return 0.0 if v == _NOT_GIVEN else max(-1.0, min(1.0, v / scale))


class Sticks:
    """The latest MANUAL_CONTROL for this vehicle and its simulated arrival time."""

    def __init__(self, conn: Connection, clock: SimClock, params: ParamTable):
        self.conn, self.clock, self.params = conn, clock, params
        self.input: StickInput | None = None      # None: no MANUAL_CONTROL ever taken
        self.last_time = -math.inf                 # s, simulated
        self.last_wall = -math.inf                 # s, time.monotonic()
        self.received = 0
        conn.subscribe("MANUAL_CONTROL", self._on_manual_control)

    def _on_manual_control(self, msg, link: Link) -> None:
        if msg.target != self.conn.sysid or msg.get_srcSystem() == self.conn.sysid:
            return
        if int(self.params["COM_RC_IN_MODE"]) not in MAVLINK_STICK_MODES:
            return
        self.received += 1
        z = 0.0 if msg.z == _NOT_GIVEN else 2.0 * max(0.0, min(1.0, msg.z / 1000.0)) - 1.0
        self.input = StickInput(_axis(msg.x), _axis(msg.y), z, _axis(msg.r))
        self.last_time = self.clock.t
        self.last_wall = time.monotonic()

    def fresh(self) -> bool:
        """Sticks arrived within COM_RC_LOSS_T simulated seconds, or, paced, within as many
        wall seconds: a joystick sends at a rate of wall time (MAVSDK's example 10-20 Hz), so
        at --speedup 10 its messages are 0.5-1 simulated s apart, and the sticks would be lost
        and found again between every two (peers are kept the same way, link.WALL_HOLD).
        Unpaced (no speedup: a bench ticking by hand) simulated time alone counts."""
        loss = self.params["COM_RC_LOSS_T"]
        if self.clock.t - self.last_time <= loss:
            return True
        return self.clock.speedup is not None and time.monotonic() - self.last_wall <= loss

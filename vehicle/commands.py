"""The command microservice: COMMAND_LONG and COMMAND_INT in, exactly one COMMAND_ACK out.

Other modules register a handler per MAV_CMD id; a handler gets a decoded `Command` and returns
a `Result` (MAV_RESULT plus an optional reason, which goes out as a STATUSTEXT just before the
ACK, as PX4 does). Commands nobody registered are answered UNSUPPORTED, commands with an
infinite parameter DENIED (NaN is MAVLink's "not set"); a handler that raises is answered FAILED.
Commands addressed to another system or component get no answer at all, and so do broadcast
commands (target_system 0) other than the two PX4 takes that way (link.is_for_us). The ACK and
everything a handler sends go to the peer that asked (link.Connection.send).
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Callable

from .link import Connection, Link, mavlink

__all__ = ["Command", "Result", "CommandService", "accepted", "denied", "rejected"]

log = logging.getLogger("vehicle.commands")


@dataclass(frozen=True)
class Command:
    """One decoded command. For COMMAND_INT, x/y arrive as degE7 and are given here in degrees.

    p5, p6: latitude, longitude in degrees (or the raw numbers for non-positional commands);
    p7: altitude (m) or whatever the command defines.
    """

    id: int
    p1: float
    p2: float
    p3: float
    p4: float
    p5: float
    p6: float
    p7: float
    frame: int | None        # MAV_FRAME for COMMAND_INT, None for COMMAND_LONG
    source: tuple[int, int]  # (sysid, compid) of the sender
    link: Link


@dataclass(frozen=True)
class Result:
    code: int                # MAV_RESULT
    reason: str = ""         # STATUSTEXT sent with the ACK when not empty
    after: Callable[[], None] | None = None   # sent after the ACK (e.g. the requested message)
    severity: int | None = None   # the reason's MAV_SEVERITY (None: INFO accepted, else WARNING)


def accepted(after: Callable[[], None] | None = None) -> Result:
    return Result(mavlink.MAV_RESULT_ACCEPTED, "", after)


def denied(reason: str) -> Result:
    return Result(mavlink.MAV_RESULT_DENIED, reason)


def rejected(reason: str) -> Result:
    return Result(mavlink.MAV_RESULT_TEMPORARILY_REJECTED, reason)


def unsupported(reason: str = "") -> Result:
    return Result(mavlink.MAV_RESULT_UNSUPPORTED, reason)


# COMMAND_INT carries x, y as integers; for these commands they are degE7 lat/lon.
LATLON_FRAMES = {
    mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_INT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
}


class CommandService:
    """Routes commands to handlers by MAV_CMD id and acknowledges each one exactly once."""

    def __init__(self, conn: Connection):
        self.conn = conn
        self._handlers: dict[int, Callable[[Command], Result]] = {}
        self.acks_sent = 0
        # While the vehicle boots, commands outside `_held_allow` are answered
        # TEMPORARILY_REJECTED with this reason (see hold()).
        self._held: str | None = None
        self._held_allow: frozenset[int] = frozenset()
        conn.subscribe("COMMAND_LONG", self._on_long)
        conn.subscribe("COMMAND_INT", self._on_int)

    def register(self, cmd_id: int, handler: Callable[[Command], Result]) -> None:
        if cmd_id in self._handlers:
            raise ValueError(f"MAV_CMD {cmd_id} has two handlers")
        self._handlers[cmd_id] = handler

    def hold(self, reason: str, allow=()) -> None:
        """Answer every command but those in `allow` TEMPORARILY_REJECTED, saying `reason`
        (as PX4 refuses commands while it boots); release() ends it."""
        self._held, self._held_allow = reason, frozenset(allow)

    def release(self) -> None:
        self._held, self._held_allow = None, frozenset()

    def _on_long(self, msg, link: Link) -> None:
        if not self.conn.is_for_us(msg):
            return
        self._run(Command(msg.command, msg.param1, msg.param2, msg.param3, msg.param4,
                          msg.param5, msg.param6, msg.param7, None,
                          (msg.get_srcSystem(), msg.get_srcComponent()), link))

    def _on_int(self, msg, link: Link) -> None:
        if not self.conn.is_for_us(msg):
            return
        if msg.frame in LATLON_FRAMES:
            # INT32_MAX is the COMMAND_INT way of saying "not set" (NaN in COMMAND_LONG).
            x = math.nan if msg.x == 0x7FFFFFFF else msg.x * 1e-7
            y = math.nan if msg.y == 0x7FFFFFFF else msg.y * 1e-7
        else:
            x, y = float(msg.x), float(msg.y)
        self._run(Command(msg.command, msg.param1, msg.param2, msg.param3, msg.param4,
                          x, y, msg.z, msg.frame,
                          (msg.get_srcSystem(), msg.get_srcComponent()), link))

    def _run(self, cmd: Command) -> None:
        handler = self._handlers.get(cmd.id)
        params = (cmd.p1, cmd.p2, cmd.p3, cmd.p4, cmd.p5, cmd.p6, cmd.p7)
        infinite = [i + 1 for i, v in enumerate(params) if math.isinf(v)]
        if self._held is not None and cmd.id not in self._held_allow:
            result = rejected(self._held)
        elif handler is None:
            result = unsupported()
        elif infinite:
            # NaN means "not set" in MAVLink commands; an infinity is never a valid value.
            result = denied(f"Command {cmd.id}: param{infinite[0]} is infinite")
        else:
            try:
                result = handler(cmd)
            except Exception as exc:
                log.exception("command %d failed", cmd.id)
                result = Result(mavlink.MAV_RESULT_FAILED, f"Command {cmd.id} failed: {exc}")
        if log.isEnabledFor(logging.DEBUG):
            entry = mavlink.enums["MAV_CMD"].get(cmd.id)
            log.debug("command %d (%s) %s from %d/%d -> result %d %s", cmd.id,
                      entry.name if entry else "unknown",
                      " ".join(f"{v:.7g}" for v in params), cmd.source[0], cmd.source[1],
                      result.code, result.reason)
        if result.reason:
            severity = result.severity
            if severity is None:
                severity = (mavlink.MAV_SEVERITY_INFO if result.code == mavlink.MAV_RESULT_ACCEPTED
                            else mavlink.MAV_SEVERITY_WARNING)
            self.conn.statustext(severity, result.reason, cmd.link)
        self.conn.send(self.conn.packer.command_ack_encode(
            cmd.id, result.code, 0, 0, cmd.source[0], cmd.source[1]), cmd.link)
        self.acks_sent += 1
        if result.after is not None:
            result.after()

"""The mission microservice: the MAVLink mission protocol (INT messages) and AUTO.MISSION.

Protocol (https://mavlink.io/en/services/mission.html), vehicle side:
- upload: MISSION_COUNT -> we ask MISSION_REQUEST_INT for each seq -> MISSION_ITEM_INT ->
  MISSION_ACK. An item that does not answer our request within `item_timeout` wall seconds is
  asked again, up to `retries` times, then the transfer is cancelled (MISSION_ACK
  OPERATION_CANCELLED). The stored mission is replaced only when every item arrived and was valid.
  A repeat of the item just received is a retransmission and is ignored (as PX4 does); any other
  out-of-sequence item ends the transfer with INVALID_SEQUENCE.
- download: MISSION_REQUEST_LIST -> MISSION_COUNT; MISSION_REQUEST_INT (or legacy
  MISSION_REQUEST) -> MISSION_ITEM_INT.
- MISSION_CLEAR_ALL and MISSION_SET_CURRENT (MAV_CMD_DO_SET_MISSION_CURRENT: commander.py).
- Fence and rally lists: downloads answer an empty list, clears are accepted, uploads of a
  non-empty list are refused with MAV_MISSION_UNSUPPORTED (we have no geofence or rally points).
Protocol timeouts are wall seconds (they are about the ground station's replies); everything the
mission does in flight (hold times) is simulated seconds.

Execution: `MissionRunner` turns the stored items into one action at a time for the commander
(`Goto`, `Takeoff`, `Land`, `ReturnToLaunch`, `Done`) and reports progress with MISSION_CURRENT
and MISSION_ITEM_REACHED.
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import Callable

from .frames import LocalTangentPlane
from .link import Connection, Link, mavlink

__all__ = ["Item", "MissionService", "MissionRunner", "Goto", "Takeoff", "Land",
           "ReturnToLaunch", "Done", "SUPPORTED_COMMANDS"]

log = logging.getLogger("vehicle.missions")

MISSION = mavlink.MAV_MISSION_TYPE_MISSION
MAX_ITEMS = 1000

SUPPORTED_COMMANDS = {
    mavlink.MAV_CMD_NAV_WAYPOINT: "NAV_WAYPOINT",
    mavlink.MAV_CMD_NAV_LOITER_TIME: "NAV_LOITER_TIME",
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: "NAV_RETURN_TO_LAUNCH",
    mavlink.MAV_CMD_NAV_LAND: "NAV_LAND",
    mavlink.MAV_CMD_NAV_TAKEOFF: "NAV_TAKEOFF",
    mavlink.MAV_CMD_DO_CHANGE_SPEED: "DO_CHANGE_SPEED",
}
_GLOBAL_FRAMES = {mavlink.MAV_FRAME_GLOBAL_INT: False, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: True,
                  mavlink.MAV_FRAME_GLOBAL: False, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT: True}
_INT_FRAMES = {mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
_NO_POSITION = {mavlink.MAV_CMD_DO_CHANGE_SPEED, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH}


@dataclass(frozen=True)
class Item:
    """One stored mission item, exactly as MISSION_ITEM_INT carries it (x, y in degE7)."""

    seq: int
    frame: int
    command: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float

    @classmethod
    def from_msg(cls, m) -> "Item":
        return cls(m.seq, m.frame, m.command, m.autocontinue, m.param1, m.param2, m.param3,
                   m.param4, m.x, m.y, m.z)

    def check(self) -> int:
        """MAV_MISSION_ACCEPTED, or the MAV_MISSION_RESULT saying what is wrong."""
        if self.command not in SUPPORTED_COMMANDS:
            return mavlink.MAV_MISSION_UNSUPPORTED
        if self.command in _NO_POSITION:
            if self.command == mavlink.MAV_CMD_DO_CHANGE_SPEED and not (
                    math.isfinite(self.param2) and self.param2 > 0.0 or self.param2 == -1.0):
                return mavlink.MAV_MISSION_INVALID_PARAM2
            return mavlink.MAV_MISSION_ACCEPTED
        if self.frame not in _GLOBAL_FRAMES:
            return mavlink.MAV_MISSION_UNSUPPORTED_FRAME
        if not math.isfinite(self.z):
            return mavlink.MAV_MISSION_INVALID_PARAM7
        if not (-900_000_000 <= self.x <= 900_000_000):
            return mavlink.MAV_MISSION_INVALID_PARAM5_X
        if not (-1_800_000_000 <= self.y <= 1_800_000_000):
            return mavlink.MAV_MISSION_INVALID_PARAM6_Y
        return mavlink.MAV_MISSION_ACCEPTED

    def local(self, ltp: LocalTangentPlane, home_down: float = 0.0) -> tuple[float, float, float]:
        """LOCAL_NED target (m); a zero lat/lon means "here" and gives NaN north/east.
        Relative altitudes are above home (`home_down`, m NED), absolute ones AMSL."""
        if self.x == 0 and self.y == 0:
            north = east = math.nan
        else:
            north, east, _ = ltp.to_local(self.x / 1e7, self.y / 1e7, ltp.alt)
        relative = _GLOBAL_FRAMES.get(self.frame, True)
        down = home_down - self.z if relative else ltp.alt - self.z
        return north, east, down


def _result_name(code: int) -> str:
    return mavlink.enums["MAV_MISSION_RESULT"][code].name


class MissionService:
    """Mission protocol handlers over the vehicle's connection; `items` is the stored mission.

    update() must be called from the vehicle loop (it re-requests overdue items). on_change is
    called with the new item list after a successful upload or clear.
    """

    def __init__(self, conn: Connection, item_timeout: float = 1.5, retries: int = 5,
                 wall: Callable[[], float] = time.monotonic,
                 on_change: Callable[[list[Item]], None] | None = None):
        self.conn, self.item_timeout, self.retries, self.wall = conn, item_timeout, retries, wall
        self.on_change = on_change
        self.items: list[Item] = []
        self.current = 0
        self.state = mavlink.MISSION_STATE_NOT_STARTED    # MISSION_CURRENT.mission_state
        self.in_mission_mode = False
        self._rx: list[Item] | None = None   # upload in progress
        self._rx_count = 0
        self._rx_link: Link | None = None
        self._rx_peer: tuple[int, int] = (0, 0)
        self._rx_deadline = 0.0
        self._rx_tries = 0
        for name, handler in (("MISSION_COUNT", self._on_count),
                              ("MISSION_ITEM_INT", self._on_item_int),
                              ("MISSION_ITEM", self._on_item_legacy),
                              ("MISSION_REQUEST_LIST", self._on_request_list),
                              ("MISSION_REQUEST_INT", self._on_request),
                              ("MISSION_REQUEST", self._on_request),
                              ("MISSION_CLEAR_ALL", self._on_clear),
                              ("MISSION_SET_CURRENT", self._on_set_current),
                              ("MISSION_ACK", self._on_ack)):
            conn.subscribe(name, handler)

    # -- helpers -------------------------------------------------------------------------------
    def _for_us(self, m) -> bool:
        return m.target_system == self.conn.sysid and m.target_component in (0, self.conn.compid)

    def _ack(self, m, link: Link, result: int, mission_type: int) -> None:
        self.conn.send(self.conn.packer.mission_ack_encode(
            m.get_srcSystem(), m.get_srcComponent(), result, mission_type), link)
        if result != mavlink.MAV_MISSION_ACCEPTED:
            self.conn.statustext(mavlink.MAV_SEVERITY_WARNING,
                                 f"Mission refused: {_result_name(result)}", link)

    def _request(self) -> None:
        seq = len(self._rx)
        self.conn.send(self.conn.packer.mission_request_int_encode(
            *self._rx_peer, seq, MISSION), self._rx_link)
        self._rx_deadline = self.wall() + self.item_timeout

    def _end_upload(self) -> None:
        self._rx, self._rx_link = None, None

    def current_message(self):
        """MISSION_CURRENT now: streamed at 1 Hz by telemetry and sent on every change."""
        total = len(self.items)
        state = self.state if total else mavlink.MISSION_STATE_NO_MISSION
        return self.conn.packer.mission_current_encode(
            min(self.current, max(total - 1, 0)), total, state, int(self.in_mission_mode))

    def send_current(self, link: Link | None = None) -> None:
        self.conn.send(self.current_message(), link)

    def set_state(self, state: int, in_mission_mode: bool) -> None:
        """The commander's view of the mission (MISSION_STATE_*); sent at once when it changes."""
        if (state, in_mission_mode) != (self.state, self.in_mission_mode):
            self.state, self.in_mission_mode = state, in_mission_mode
            self.send_current()

    def set_current(self, seq: int) -> bool:
        if not (0 <= seq < max(len(self.items), 1)):
            return False
        self.current = seq
        self.send_current()
        return True

    # -- upload --------------------------------------------------------------------------------
    def _on_count(self, m, link: Link) -> None:
        if not self._for_us(m):
            return
        mtype = getattr(m, "mission_type", MISSION)
        if mtype != MISSION:
            result = mavlink.MAV_MISSION_ACCEPTED if m.count == 0 else mavlink.MAV_MISSION_UNSUPPORTED
            self._ack(m, link, result, mtype)
            return
        if m.count > MAX_ITEMS:
            self._ack(m, link, mavlink.MAV_MISSION_NO_SPACE, mtype)
            return
        if m.count == 0:
            self._store([])
            self._ack(m, link, mavlink.MAV_MISSION_ACCEPTED, mtype)
            return
        self._rx, self._rx_count, self._rx_link = [], m.count, link
        self._rx_peer = (m.get_srcSystem(), m.get_srcComponent())
        self._rx_tries = 0
        self._request()

    def _on_item_legacy(self, m, link: Link) -> None:
        # We ask with MISSION_REQUEST_INT; a float item is refused rather than guessed at.
        if self._for_us(m) and self._rx is not None:
            self._ack(m, link, mavlink.MAV_MISSION_UNSUPPORTED_FRAME, MISSION)
            self._end_upload()

    def _on_item_int(self, m, link: Link) -> None:
        if not self._for_us(m) or getattr(m, "mission_type", MISSION) != MISSION:
            return
        if self._rx is None:
            return  # late retransmission after the transfer ended
        expected = len(self._rx)
        if m.seq == expected - 1:
            return  # the item we already have, sent again
        if m.seq != expected:
            self._ack(m, link, mavlink.MAV_MISSION_INVALID_SEQUENCE, MISSION)
            self._end_upload()
            return
        item = Item.from_msg(m)
        result = item.check()
        if result != mavlink.MAV_MISSION_ACCEPTED:
            log.warning("mission item %d (command %d, frame %d) refused: %s", m.seq,
                        m.command, m.frame, _result_name(result))
            self._ack(m, link, result, MISSION)
            self._end_upload()
            return
        self._rx.append(item)
        self._rx_tries = 0
        if len(self._rx) == self._rx_count:
            items = self._rx
            self._end_upload()
            self._store(items)
            self._ack(m, link, mavlink.MAV_MISSION_ACCEPTED, MISSION)
        else:
            self._request()

    def _store(self, items: list[Item]) -> None:
        self.items = list(items)
        self.current = 0
        log.info("mission of %d items stored", len(items))
        if self.on_change is not None:
            self.on_change(self.items)
        self.send_current()

    def update(self) -> None:
        """Re-request an overdue upload item, or cancel after the last retry."""
        if self._rx is None or self.wall() < self._rx_deadline:
            return
        if self._rx_tries >= self.retries:
            log.warning("mission upload cancelled: item %d never came", len(self._rx))
            self.conn.send(self.conn.packer.mission_ack_encode(
                *self._rx_peer, mavlink.MAV_MISSION_OPERATION_CANCELLED, MISSION), self._rx_link)
            self.conn.statustext(mavlink.MAV_SEVERITY_WARNING,
                                 f"Mission upload timed out at item {len(self._rx)}", self._rx_link)
            self._end_upload()
            return
        self._rx_tries += 1
        self._request()

    # -- download, clear, current --------------------------------------------------------------
    def _on_request_list(self, m, link: Link) -> None:
        if not self._for_us(m):
            return
        mtype = getattr(m, "mission_type", MISSION)
        count = len(self.items) if mtype == MISSION else 0
        self.conn.send(self.conn.packer.mission_count_encode(
            m.get_srcSystem(), m.get_srcComponent(), count, mtype), link)

    def _on_request(self, m, link: Link) -> None:
        if not self._for_us(m):
            return
        mtype = getattr(m, "mission_type", MISSION)
        if mtype != MISSION or not (0 <= m.seq < len(self.items)):
            self._ack(m, link, mavlink.MAV_MISSION_INVALID_SEQUENCE, mtype)
            return
        it = self.items[m.seq]
        self.conn.send(self.conn.packer.mission_item_int_encode(
            m.get_srcSystem(), m.get_srcComponent(), it.seq, it.frame, it.command,
            int(it.seq == self.current), it.autocontinue, it.param1, it.param2, it.param3,
            it.param4, it.x, it.y, it.z, MISSION), link)

    def _on_clear(self, m, link: Link) -> None:
        if not self._for_us(m):
            return
        mtype = getattr(m, "mission_type", MISSION)
        if mtype in (MISSION, mavlink.MAV_MISSION_TYPE_ALL):
            self._store([])
        self._ack(m, link, mavlink.MAV_MISSION_ACCEPTED, mtype)

    def _on_set_current(self, m, link: Link) -> None:
        if self._for_us(m) and not self.set_current(m.seq):
            self.conn.statustext(mavlink.MAV_SEVERITY_WARNING,
                                 f"Mission has no item {m.seq} ({len(self.items)} items)", link)

    def _on_ack(self, m, link: Link) -> None:
        pass  # the end of a download; nothing to release


# --- execution ----------------------------------------------------------------------------

@dataclass(frozen=True)
class Goto:
    """Fly to `position` (LOCAL_NED, m) with `yaw` (rad, NaN keeps the current one)."""
    position: tuple[float, float, float]
    yaw: float
    speed: float | None


@dataclass(frozen=True)
class Takeoff:
    altitude: float  # m above home


@dataclass(frozen=True)
class Land:
    north: float  # NaN: land where the vehicle is
    east: float


@dataclass(frozen=True)
class ReturnToLaunch:
    pass


@dataclass(frozen=True)
class Done:
    pass


class MissionRunner:
    """Steps through the stored items for AUTO.MISSION; the commander performs each action.

    update(position_ned, t, landed, home_down) returns the action for the current item and
    advances when it is complete: a waypoint when the vehicle is within its acceptance radius
    (param2, or `acceptance` when 0: the commander keeps it at NAV_ACC_RAD) and its hold time
    (param1, simulated s) has passed; a takeoff when within `acceptance` of its altitude;
    LOITER_TIME after param1 seconds there; LAND and RETURN_TO_LAUNCH once landed.
    Every reached item is announced with MISSION_ITEM_REACHED.
    """

    def __init__(self, service: MissionService, ltp: LocalTangentPlane, acceptance: float = 0.25):
        self.service, self.ltp, self.acceptance = service, ltp, acceptance
        self.speed: float | None = None
        self._arrived_at: float | None = None
        self._seq_seen = -1

    @property
    def seq(self) -> int:
        return self.service.current

    @property
    def finished(self) -> bool:
        return bool(self.service.items) and self.seq >= len(self.service.items)

    def start(self) -> bool:
        """Begin (or resume) at the current item; False when there is no mission."""
        self._arrived_at = None
        return bool(self.service.items)

    def _reached(self, seq: int) -> None:
        self.service.conn.send(self.service.conn.packer.mission_item_reached_encode(seq))
        self._arrived_at = None
        if seq + 1 < len(self.service.items):
            self.service.set_current(seq + 1)
        else:
            self.service.current = len(self.service.items)
            self.service.send_current()

    def update(self, position, t: float, landed: bool, home_down: float = 0.0):
        items = self.service.items
        while self.seq < len(items):
            if self.seq != self._seq_seen:      # advanced, or moved by MISSION_SET_CURRENT
                self._seq_seen, self._arrived_at = self.seq, None
            it = items[self.seq]
            if it.command == mavlink.MAV_CMD_DO_CHANGE_SPEED:
                self.speed = None if it.param2 == -1.0 else float(it.param2)
                self._reached(self.seq)
                continue
            if it.command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
                if landed:
                    self._reached(self.seq)
                    continue
                return ReturnToLaunch()
            north, east, down = it.local(self.ltp, home_down)
            if it.command == mavlink.MAV_CMD_NAV_TAKEOFF:
                if abs(-position[2] - (-down)) <= self.acceptance:
                    self._reached(self.seq)
                    continue
                return Takeoff(-down)
            if it.command == mavlink.MAV_CMD_NAV_LAND:
                if landed:
                    self._reached(self.seq)
                    continue
                return Land(north, east)
            north = position[0] if math.isnan(north) else north
            east = position[1] if math.isnan(east) else east
            radius = it.param2 if it.command == mavlink.MAV_CMD_NAV_WAYPOINT and it.param2 > 0 \
                else self.acceptance
            dist = math.dist(position, (north, east, down))
            if self._arrived_at is None and dist <= radius:
                self._arrived_at = t
            hold = it.param1 if math.isfinite(it.param1) and it.param1 > 0.0 else 0.0
            if self._arrived_at is not None and t - self._arrived_at >= hold:
                self._reached(self.seq)
                continue
            return Goto((north, east, down), it.param4 if math.isfinite(it.param4) else math.nan,
                        self.speed)
        return Done()

    def restart(self) -> None:
        """From the first item again (a new upload or a mission restart)."""
        self._arrived_at = None
        self.speed = None
        self.service.current = 0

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

Items: NAV_TAKEOFF, NAV_WAYPOINT (hold, acceptance radius, yaw), NAV_LOITER_TIME, NAV_LAND,
NAV_RETURN_TO_LAUNCH, DO_CHANGE_SPEED and DO_JUMP. A DO_JUMP is checked as it arrives in an
upload, by PX4's rules (docs, flight_modes_mc/mission.md): param1 an earlier item, from which the
mission meets a position item before any DO_JUMP (a jump never lands on a jump, a loop has
somewhere to fly), else MAV_MISSION_INVALID_PARAM1; param2 a repeat count 0..65535, else
INVALID_PARAM2. PX4 applies them as mission feasibility checks and will not start such a
mission; refusing the upload tells the ground station at once, with the reason in a STATUSTEXT.

Execution: `MissionRunner` turns the stored items into one action at a time for the commander
(`Goto`, `Takeoff`, `Land`, `ReturnToLaunch`, `Done`) and reports progress with MISSION_CURRENT
and MISSION_ITEM_REACHED. Heading: a waypoint's or land item's param4 (degrees, as MAVLink and
PX4 give it) when finite; otherwise MPC_YAW_MODE: 0 (PX4's default) faces the item's horizontal
target until within its acceptance radius (and at least YAW_HOLD_WITHIN), then holds, so the
vehicle does not spin over the point; 5 keeps the heading it has. DO_JUMP sends the mission back
to its target param2 times, then on to the next item; like PX4, a jump is never the current item
(MISSION_CURRENT goes straight to where it leads) and is never announced as reached. Jump counts
start over when the mission does (a new upload, or flying it again after it finished); moving
the current item does not reset them (PX4).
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
           "ReturnToLaunch", "Done", "SUPPORTED_COMMANDS", "YAW_TOWARDS_WAYPOINT", "YAW_FIXED"]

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
    mavlink.MAV_CMD_DO_JUMP: "DO_JUMP",
}
_GLOBAL_FRAMES = {mavlink.MAV_FRAME_GLOBAL_INT: False, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: True,
                  mavlink.MAV_FRAME_GLOBAL: False, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT: True}
_INT_FRAMES = {mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
_NO_POSITION = {mavlink.MAV_CMD_DO_CHANGE_SPEED, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH,
                mavlink.MAV_CMD_DO_JUMP}
DO_JUMP = mavlink.MAV_CMD_DO_JUMP
MAX_JUMP_REPEAT = 65535       # PX4 keeps the count in a uint16

# MPC_YAW_MODE values this vehicle flies, in PX4's numbering (multicopter_autonomous_params.c).
YAW_TOWARDS_WAYPOINT = 0
YAW_FIXED = 5
# PX4 stops turning towards a waypoint once inside its acceptance radius. Ours defaults to 0.5 m
# (NAV_ACC_RAD), where centimetres of cross-track error swing the bearing by tens of degrees, so
# the heading is held from this horizontal distance on whatever the radius.
YAW_HOLD_WITHIN = 1.0         # m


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


def _jump_refusal(it: Item, earlier: list[Item], count: int) -> tuple[int, str] | None:
    """Why the DO_JUMP `it` cannot be stored, as (MAV_MISSION_RESULT, reason), or None.

    `earlier` are the items before it (seq 0..it.seq-1), `count` the size of the mission. The
    rules are PX4's, so that a plan PX4 flies flies here and one it refuses is refused: the
    target is an earlier item, and from it the mission meets a position item before any
    DO_JUMP, which rules out a jump onto a jump and a loop that never moves (it would spend all
    its repeats at once). Reasons fit one STATUSTEXT after "Mission refused: "."""
    seq, target, repeat = it.seq, it.param1, it.param2
    if not (math.isfinite(repeat) and repeat == int(repeat) and 0 <= repeat <= MAX_JUMP_REPEAT):
        return (mavlink.MAV_MISSION_INVALID_PARAM2,
                f"DO_JUMP {seq} repeat {repeat:g}: 0..{MAX_JUMP_REPEAT}")
    if not (math.isfinite(target) and target == int(target) and target >= 0):
        return mavlink.MAV_MISSION_INVALID_PARAM1, f"DO_JUMP {seq} to {target:g}: no such item"
    target = int(target)
    if target >= count:
        return mavlink.MAV_MISSION_INVALID_PARAM1, f"DO_JUMP {seq}->{target}: only {count} items"
    if target >= seq:
        return mavlink.MAV_MISSION_INVALID_PARAM1, f"DO_JUMP {seq}->{target}: not an earlier item"
    for k in range(target, seq):
        if earlier[k].command < mavlink.MAV_CMD_NAV_LAST:    # a NAV_* item: somewhere to fly
            return None
        if earlier[k].command == DO_JUMP:
            what = "lands on a DO_JUMP" if k == target else f"no waypoint before {k}"
            return mavlink.MAV_MISSION_INVALID_PARAM1, f"DO_JUMP {seq}->{target}: {what}"
    return mavlink.MAV_MISSION_INVALID_PARAM1, f"DO_JUMP {seq}->{target}: no waypoint in loop"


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
        return self.conn.is_for_us(m)

    def _ack(self, m, link: Link, result: int, mission_type: int,
             reason: str | None = None) -> None:
        self.conn.send(self.conn.packer.mission_ack_encode(
            m.get_srcSystem(), m.get_srcComponent(), result, mission_type), link)
        if result != mavlink.MAV_MISSION_ACCEPTED:
            self.conn.statustext(mavlink.MAV_SEVERITY_WARNING,
                                 f"Mission refused: {reason or _result_name(result)}", link)

    def _request(self) -> None:
        seq = len(self._rx)
        self.conn.send(self.conn.packer.mission_request_int_encode(
            *self._rx_peer, seq, MISSION), self._rx_link)
        self._rx_deadline = self.wall() + self.item_timeout

    def _from_uploader(self, link: Link) -> bool:
        return self.conn.reply_route(link) == self._rx_link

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
        # Retries and the timeout go later to the peer that started the upload.
        self._rx, self._rx_count, self._rx_link = [], m.count, self.conn.reply_route(link)
        self._rx_peer = (m.get_srcSystem(), m.get_srcComponent())
        self._rx_tries = 0
        self._request()

    def _on_item_legacy(self, m, link: Link) -> None:
        # We ask with MISSION_REQUEST_INT; a float item is refused rather than guessed at.
        if self._for_us(m) and self._rx is not None and self._from_uploader(link):
            self._ack(m, link, mavlink.MAV_MISSION_UNSUPPORTED_FRAME, MISSION)
            self._end_upload()

    def _on_item_int(self, m, link: Link) -> None:
        if not self._for_us(m) or getattr(m, "mission_type", MISSION) != MISSION:
            return
        if self._rx is None:
            return  # late retransmission after the transfer ended
        if not self._from_uploader(link):
            return  # another peer's item must not break this upload
        expected = len(self._rx)
        if m.seq == expected - 1:
            return  # the item we already have, sent again
        if m.seq != expected:
            self._ack(m, link, mavlink.MAV_MISSION_INVALID_SEQUENCE, MISSION)
            self._end_upload()
            return
        item = Item.from_msg(m)
        result, reason = item.check(), None
        if result == mavlink.MAV_MISSION_ACCEPTED and item.command == DO_JUMP:
            result, reason = _jump_refusal(item, self._rx, self._rx_count) or (result, None)
        if result != mavlink.MAV_MISSION_ACCEPTED:
            log.warning("mission item %d (command %d, frame %d) refused: %s%s", m.seq,
                        m.command, m.frame, _result_name(result), f" ({reason})" if reason else "")
            self._ack(m, link, result, MISSION, reason)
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
    yaw: float = math.nan  # rad; NaN keeps the current one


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
    Every reached item is announced with MISSION_ITEM_REACHED; a DO_JUMP is taken on the way
    from one item to the next and never announced.

    Yaw of Goto and Land (rad from north, NaN keeps the one in force): param4 (deg) of a
    waypoint or land item when finite; else with `yaw_mode` (MPC_YAW_MODE, kept by the
    commander) YAW_TOWARDS_WAYPOINT the bearing to the item's horizontal target while farther
    than max(radius, YAW_HOLD_WITHIN), NaN closer in (the last bearing is held), and with
    YAW_FIXED always NaN. LOITER_TIME's param4 is not a heading (MAVLink: loiter exit).
    """

    def __init__(self, service: MissionService, ltp: LocalTangentPlane, acceptance: float = 0.25):
        self.service, self.ltp, self.acceptance = service, ltp, acceptance
        self.yaw_mode = YAW_TOWARDS_WAYPOINT
        self.speed: float | None = None
        self._arrived_at: float | None = None
        self._seq_seen = -1
        self._jumps: dict[int, int] = {}     # DO_JUMP seq -> jumps taken since the start

    @property
    def seq(self) -> int:
        return self.service.current

    @property
    def finished(self) -> bool:
        return bool(self.service.items) and self.seq >= len(self.service.items)

    def jumps_taken(self, seq: int) -> int:
        """How often the DO_JUMP at `seq` has jumped since the mission started."""
        return self._jumps.get(seq, 0)

    def start(self) -> bool:
        """Begin (or resume) at the current item; False when there is no mission."""
        self._arrived_at = None
        return bool(self.service.items)

    def _reached(self, seq: int) -> bool:
        """Announce `seq` reached and move on; True when a DO_JUMP was taken on the way."""
        self.service.conn.send(self.service.conn.packer.mission_item_reached_encode(seq))
        return self._advance(seq + 1)

    def _advance(self, seq: int) -> bool:
        """Make the first item from `seq` on that is not a DO_JUMP current, taking each jump
        that has repeats left; True when one was taken. Upload checks make every target a
        non-jump item, so this takes at most one jump."""
        items = self.service.items
        jumped = False
        while seq < len(items) and items[seq].command == DO_JUMP:
            it = items[seq]
            taken = self._jumps.get(seq, 0)
            if taken < it.param2:
                self._jumps[seq] = taken + 1
                log.info("DO_JUMP at item %d to item %d (%d of %d)", seq, int(it.param1),
                         taken + 1, int(it.param2))
                seq, jumped = int(it.param1), True
            else:
                seq += 1
        self._arrived_at = None
        if seq < len(items):
            self.service.set_current(seq)
        else:
            self.service.current = len(items)
            self.service.send_current()
        return jumped

    def update(self, position, t: float, landed: bool, home_down: float = 0.0):
        items = self.service.items
        # An item reached through a jump completes on a later call at the earliest: a loop over
        # points where the vehicle already is then goes round once per tick, not all its
        # repeats (up to 65535) in one call.
        jumped = False
        while self.seq < len(items):
            if self.seq != self._seq_seen:      # advanced, or moved by MISSION_SET_CURRENT
                self._seq_seen, self._arrived_at = self.seq, None
            it = items[self.seq]
            if it.command == DO_JUMP:           # current by MISSION_SET_CURRENT, or item 0
                jumped |= self._advance(self.seq)
                continue
            if it.command == mavlink.MAV_CMD_DO_CHANGE_SPEED:
                self.speed = None if it.param2 == -1.0 else float(it.param2)
                jumped |= self._reached(self.seq)
                continue
            if not jumped and self._complete(it, position, t, landed, home_down):
                jumped |= self._reached(self.seq)
                continue
            return self._action(it, position, home_down)
        return Done()

    def _radius(self, it: Item) -> float:
        return it.param2 if it.command == mavlink.MAV_CMD_NAV_WAYPOINT and it.param2 > 0 \
            else self.acceptance

    def _complete(self, it: Item, position, t: float, landed: bool, home_down: float) -> bool:
        """Whether the position item `it` is done; starts a waypoint's hold on arrival."""
        if it.command in (mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mavlink.MAV_CMD_NAV_LAND):
            return landed
        north, east, down = it.local(self.ltp, home_down)
        if it.command == mavlink.MAV_CMD_NAV_TAKEOFF:
            return abs(position[2] - down) <= self.acceptance
        north = position[0] if math.isnan(north) else north
        east = position[1] if math.isnan(east) else east
        if self._arrived_at is None and math.dist(position, (north, east, down)) <= \
                self._radius(it):
            self._arrived_at = t
        hold = it.param1 if math.isfinite(it.param1) and it.param1 > 0.0 else 0.0
        return self._arrived_at is not None and t - self._arrived_at >= hold

    def _action(self, it: Item, position, home_down: float):
        if it.command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return ReturnToLaunch()
        north, east, down = it.local(self.ltp, home_down)
        if it.command == mavlink.MAV_CMD_NAV_TAKEOFF:
            return Takeoff(-down)
        if it.command == mavlink.MAV_CMD_NAV_LAND:
            return Land(north, east, self._heading(it, position, north, east))
        north = position[0] if math.isnan(north) else north
        east = position[1] if math.isnan(east) else east
        return Goto((north, east, down), self._heading(it, position, north, east), self.speed)

    def _heading(self, it: Item, position, north: float, east: float) -> float:
        """The yaw to fly item `it` with (rad from north, NaN: keep the current one)."""
        if it.command in (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_LAND) \
                and math.isfinite(it.param4):
            return math.radians(it.param4)
        if self.yaw_mode != YAW_TOWARDS_WAYPOINT or math.isnan(north):
            return math.nan
        d_north, d_east = north - position[0], east - position[1]
        if math.hypot(d_north, d_east) <= max(self._radius(it), YAW_HOLD_WITHIN):
            return math.nan
        return math.atan2(d_east, d_north)

    def restart(self) -> None:
        """From the first item again (a new upload or a mission restart), jump counts cleared."""
        self._arrived_at = None
        self.speed = None
        self._jumps.clear()
        self.service.current = 0

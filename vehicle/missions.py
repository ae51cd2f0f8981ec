"""The mission microservice: the MAVLink mission protocol (INT messages) and AUTO.MISSION.

Protocol (https://mavlink.io/en/services/mission.html), vehicle side:
- upload: MISSION_COUNT -> we ask MISSION_REQUEST_INT for each seq -> MISSION_ITEM_INT ->
  MISSION_ACK. An item that does not answer our request within `item_timeout` wall seconds is
  asked again, up to `retries` times, then the transfer is cancelled (MISSION_ACK
  OPERATION_CANCELLED). The stored mission is replaced only when every item arrived and was valid.
  As PX4's handle_mission_item_both: an item out of sequence (a repeat included) is ignored and
  the overdue request asks again; an item of another mission_type is answered MAV_MISSION_ERROR
  and the upload goes on; the last item of a finished upload sent again (the ground station
  lost our ACK) is ACKed again. The float MISSION_ITEM is taken in reply as well (PX4 switches
  to float mode, ArduPilot warns once "got MISSION_ITEM; GCS should send MISSION_ITEM_INT";
  DroneKit uploads this way). A MISSION_COUNT from another client while an upload is in
  progress is refused with MAV_MISSION_ERROR (PX4's "IGN MISSION_COUNT: Busy") and the upload
  goes on; one from the uploader restarts it.
- ArduPilot only: MISSION_WRITE_PARTIAL_LIST asks for items start..end and each replaces its
  item in place as it arrives (MAVProxy `wp changealt`, `wp move`; PX4 ignores the message, as
  the PX4 personality does), and MISSION_CLEAR_ALL is refused with MAV_MISSION_ERROR while AUTO
  flies the mission (AP_Mission::clear()).
- download: MISSION_REQUEST_LIST -> MISSION_COUNT; MISSION_REQUEST_INT -> MISSION_ITEM_INT,
  the legacy MISSION_REQUEST -> MISSION_ITEM (lat/lon in degrees, the INT frames named by
  their float ones), in kind as PX4's mavlink_mission.cpp answers (its `_int_mode`).
- mission_type: 0 mission, 1 fence, 2 rally (255 in MISSION_CLEAR_ALL only). Any other type
  is refused with MISSION_ACK MAV_MISSION_UNSUPPORTED and a STATUSTEXT (a download, an upload,
  an item request, a clear), where PX4 answers a download MISSION_COUNT 0 from an
  out-of-bounds guard it logs as an error: a client that asked for a list we do not have is
  told so rather than shown an empty one.
- MISSION_CLEAR_ALL and MISSION_SET_CURRENT (MAV_CMD_DO_SET_MISSION_CURRENT: commander.py).
- Fence list (MAV_MISSION_TYPE_FENCE): uploaded, stored and downloaded by the same protocol;
  its items are checked by geofence.py (inclusion/exclusion polygons and circles, 5001-5004)
  and the geofence reads `fence`; a FENCE_RETURN_POINT (5000) is stored and bounds nothing.
  Rally list: downloads answer an empty list, clears are accepted, uploads of a non-empty list
  are refused with MAV_MISSION_UNSUPPORTED and "rally points not supported here".
- ArduPilot's convention (the `home` callable given: the ArduPilot personality): item 0 is
  home. An uploaded item 0 is stored but never flown (missions start at item 1), and a download
  answers item 0 with the vehicle's home (NAV_WAYPOINT, frame GLOBAL, AMSL), as ArduPilot does.
Protocol timeouts are wall seconds (they are about the ground station's replies); everything the
mission does in flight (hold times) is simulated seconds.

Items: NAV_TAKEOFF, NAV_WAYPOINT (hold, acceptance radius, yaw), NAV_LOITER_TIME,
NAV_LOITER_UNLIM (holds there until the mode or the current item changes), NAV_DELAY (waits
param1 simulated seconds where it is; MAVSDK's loiter_time_s), NAV_LAND, NAV_RETURN_TO_LAUNCH,
DO_CHANGE_SPEED and DO_JUMP; the camera, gimbal, servo and ROI items PX4 takes (`_PASSED_OVER`)
are stored and passed over in flight. A DO_JUMP is checked as it arrives in an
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

from . import jumps
from .geofence import fence_item_refusal
from .frames import LocalTangentPlane
from .limits import MAX_HORIZONTAL, out_of_range
from .link import Connection, Link, mavlink

__all__ = ["Item", "MissionService", "MissionRunner", "Goto", "Takeoff", "Land",
           "ReturnToLaunch", "Done", "SUPPORTED_COMMANDS", "YAW_TOWARDS_WAYPOINT", "YAW_FIXED"]

log = logging.getLogger("vehicle.missions")

MISSION = mavlink.MAV_MISSION_TYPE_MISSION
FENCE = mavlink.MAV_MISSION_TYPE_FENCE
RALLY = mavlink.MAV_MISSION_TYPE_RALLY
KNOWN_TYPES = (MISSION, FENCE, RALLY)
MAX_ITEMS = 1000

# Items that act on a camera, a gimbal, a servo or a region of interest. PX4's upload takes them
# (mavlink_mission.cpp) and MAVSDK's mission plugin writes them (camera_action, gimbal_pitch_deg);
# this vehicle carries no camera or gimbal and does not point its nose at an ROI, so they are
# stored, downloaded as sent and passed over in flight (reached at once, like DO_CHANGE_SPEED).
_PASSED_OVER = {
    mavlink.MAV_CMD_DO_SET_SERVO: "DO_SET_SERVO",
    mavlink.MAV_CMD_DO_LAND_START: "DO_LAND_START",
    mavlink.MAV_CMD_DO_CONTROL_VIDEO: "DO_CONTROL_VIDEO",
    mavlink.MAV_CMD_DO_DIGICAM_CONTROL: "DO_DIGICAM_CONTROL",
    mavlink.MAV_CMD_DO_MOUNT_CONFIGURE: "DO_MOUNT_CONFIGURE",
    mavlink.MAV_CMD_DO_MOUNT_CONTROL: "DO_MOUNT_CONTROL",
    mavlink.MAV_CMD_DO_SET_CAM_TRIGG_DIST: "DO_SET_CAM_TRIGG_DIST",
    mavlink.MAV_CMD_DO_SET_CAM_TRIGG_INTERVAL: "DO_SET_CAM_TRIGG_INTERVAL",
    mavlink.MAV_CMD_OBLIQUE_SURVEY: "OBLIQUE_SURVEY",
    mavlink.MAV_CMD_DO_TRIGGER_CONTROL: "DO_TRIGGER_CONTROL",
    mavlink.MAV_CMD_DO_SET_ROI: "DO_SET_ROI",
    mavlink.MAV_CMD_DO_SET_ROI_LOCATION: "DO_SET_ROI_LOCATION",
    mavlink.MAV_CMD_DO_SET_ROI_WPNEXT_OFFSET: "DO_SET_ROI_WPNEXT_OFFSET",
    mavlink.MAV_CMD_DO_SET_ROI_NONE: "DO_SET_ROI_NONE",
    mavlink.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW: "DO_GIMBAL_MANAGER_PITCHYAW",
    mavlink.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE: "DO_GIMBAL_MANAGER_CONFIGURE",
    mavlink.MAV_CMD_IMAGE_START_CAPTURE: "IMAGE_START_CAPTURE",
    mavlink.MAV_CMD_IMAGE_STOP_CAPTURE: "IMAGE_STOP_CAPTURE",
    mavlink.MAV_CMD_VIDEO_START_CAPTURE: "VIDEO_START_CAPTURE",
    mavlink.MAV_CMD_VIDEO_STOP_CAPTURE: "VIDEO_STOP_CAPTURE",
    mavlink.MAV_CMD_SET_CAMERA_MODE: "SET_CAMERA_MODE",
    mavlink.MAV_CMD_SET_CAMERA_ZOOM: "SET_CAMERA_ZOOM",
    mavlink.MAV_CMD_SET_CAMERA_FOCUS: "SET_CAMERA_FOCUS",
}
NAV_DELAY = mavlink.MAV_CMD_NAV_DELAY
LOITER_UNLIM = mavlink.MAV_CMD_NAV_LOITER_UNLIM
SUPPORTED_COMMANDS = {
    mavlink.MAV_CMD_NAV_WAYPOINT: "NAV_WAYPOINT",
    LOITER_UNLIM: "NAV_LOITER_UNLIM",
    mavlink.MAV_CMD_NAV_LOITER_TIME: "NAV_LOITER_TIME",
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: "NAV_RETURN_TO_LAUNCH",
    mavlink.MAV_CMD_NAV_LAND: "NAV_LAND",
    mavlink.MAV_CMD_NAV_TAKEOFF: "NAV_TAKEOFF",
    NAV_DELAY: "NAV_DELAY",
    mavlink.MAV_CMD_DO_CHANGE_SPEED: "DO_CHANGE_SPEED",
    mavlink.MAV_CMD_DO_JUMP: "DO_JUMP",
    **_PASSED_OVER,
}
_GLOBAL_FRAMES = {mavlink.MAV_FRAME_GLOBAL_INT: False, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: True,
                  mavlink.MAV_FRAME_GLOBAL: False, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT: True}
_INT_FRAMES = {mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
# MISSION_ITEM (float) names a global frame by its float name (PX4 does, outside int mode).
_FLOAT_FRAME = {mavlink.MAV_FRAME_GLOBAL_INT: mavlink.MAV_FRAME_GLOBAL,
                mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT}
_NO_POSITION = {mavlink.MAV_CMD_DO_CHANGE_SPEED, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH,
                mavlink.MAV_CMD_DO_JUMP, NAV_DELAY, *_PASSED_OVER}
DO_JUMP = jumps.DO_JUMP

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

    @property
    def has_target(self) -> bool:
        """Whether the item flies to a point of its own (not RTL, NAV_DELAY, DO_JUMP,
        DO_CHANGE_SPEED nor an item passed over)."""
        return self.command not in _NO_POSITION

    def check(self) -> int:
        """MAV_MISSION_ACCEPTED, or the MAV_MISSION_RESULT saying what is wrong."""
        if self.command not in SUPPORTED_COMMANDS:
            return mavlink.MAV_MISSION_UNSUPPORTED
        if not self.has_target:
            if self.command == mavlink.MAV_CMD_DO_CHANGE_SPEED and not (
                    math.isfinite(self.param2) and self.param2 > 0.0 or self.param2 == -1.0):
                return mavlink.MAV_MISSION_INVALID_PARAM2
            if self.command == NAV_DELAY and not (math.isfinite(self.param1)
                                                  and self.param1 >= 0.0):
                return mavlink.MAV_MISSION_INVALID_PARAM1   # -1: a time of day, not flown here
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


_JUMP_RESULT = {1: mavlink.MAV_MISSION_INVALID_PARAM1, 2: mavlink.MAV_MISSION_INVALID_PARAM2}


def _triple(it: "Item") -> jumps.Triple:
    return it.command, it.param1, it.param2


def _e7(v: float, global_frame: bool) -> int:
    """A float MISSION_ITEM's x or y as the Item stores it: degE7 in a global frame (a
    non-finite one out of range, so that check() refuses it), else the param as an integer."""
    if not math.isfinite(v):
        return 2_000_000_000 if global_frame else 0
    return int(round(v * 1e7)) if global_frame else int(round(v))


def _item_from_float(m) -> "Item":
    """The Item a float MISSION_ITEM carries (lat/lon in degrees in a global frame)."""
    g = m.frame in _GLOBAL_FRAMES
    return Item(m.seq, m.frame, m.command, m.autocontinue, m.param1, m.param2, m.param3,
                m.param4, _e7(m.x, g), _e7(m.y, g), m.z)


def _list_refusal(items: list["Item"], mtype: int) -> tuple[int, str] | None:
    """The first refusal (MAV_MISSION_RESULT, reason) a whole upload of `items` would meet in
    what depends on the other items (a fence's shapes, a DO_JUMP's loop), or None: a partial
    write's result is checked as a full list, so it cannot store what an upload would refuse."""
    if mtype == FENCE:
        for k, it in enumerate(items):
            result, reason = fence_item_refusal(it, items[:k], len(items))
            if result != mavlink.MAV_MISSION_ACCEPTED:
                return result, reason or _item_refusal(k, it, result)
        return None
    triples = [_triple(it) for it in items]
    for k, it in enumerate(items):
        if it.command == DO_JUMP:
            bad = jumps.refusal(k, triples, len(items))
            if bad:
                return _JUMP_RESULT[bad[0]], bad[1]
    return None


def _item_refusal(seq: int, item: "Item", result: int) -> str:
    """Which item and what of it was refused, to follow "Mission refused: " in one STATUSTEXT
    (50 characters)."""
    if result == mavlink.MAV_MISSION_UNSUPPORTED:
        return f"item {seq} cmd {item.command} unsupported"
    if result == mavlink.MAV_MISSION_UNSUPPORTED_FRAME:
        return f"item {seq} frame {item.frame} unsupported"
    return f"item {seq} {_result_name(result).removeprefix('MAV_MISSION_')}"


def _action_point(action) -> tuple[float, float, float] | None:
    """The LOCAL_NED point (m) a mission action flies to, as the range rule judges it (a
    takeoff straight up, a land here at 0), or None for an action without one."""
    if isinstance(action, Goto):
        return action.position
    if isinstance(action, Takeoff):
        return 0.0, 0.0, -action.altitude
    if isinstance(action, Land):
        return (0.0 if math.isnan(action.north) else action.north,
                0.0 if math.isnan(action.east) else action.east, 0.0)
    return None


def action_out_of_range(action) -> str | None:
    """Why a mission action cannot be flown (a reason), or None: the same bounds as
    DO_REPOSITION (limits.py)."""
    point = _action_point(action)
    return None if point is None else out_of_range(*point)


def item_out_of_range(item: "Item", ltp: LocalTangentPlane,
                      home_down: float = 0.0) -> tuple[int, str] | None:
    """The refusal at upload (MAV_MISSION_RESULT, reason for a STATUSTEXT) of an item whose
    target is out of range, or None: the rule AUTO.MISSION applies when the item becomes
    current (action_out_of_range on the runner's action), from the vehicle's local tangent
    plane and home (`home_down`, m NED); a "here" item (lat/lon 0) is taken at the origin."""
    if not item.has_target:
        return None
    action = MissionRunner(ltp)._action(item, (0.0, 0.0, 0.0), home_down, 0.0, YAW_FIXED)
    point = _action_point(action)
    if point is None or out_of_range(*point) is None:
        return None
    north, east, down = point
    off = math.hypot(north, east)
    if off > MAX_HORIZONTAL:
        code = mavlink.MAV_MISSION_INVALID_PARAM5_X if abs(north) >= abs(east) \
            else mavlink.MAV_MISSION_INVALID_PARAM6_Y
        return code, f"item {item.seq} {off / 1000:.0f} km off: out of range"
    return mavlink.MAV_MISSION_INVALID_PARAM7, f"item {item.seq} alt {-down:.0f} m: out of range"


def _result_name(code: int) -> str:
    return mavlink.enums["MAV_MISSION_RESULT"][code].name


class MissionService:
    """Mission protocol handlers over the vehicle's connection; `items` is the stored mission.

    It only stores and transfers: the navigator (nav/mission.py) flies the items and reports
    its progress back through move_to() and item_reached(). update() must be called from the
    vehicle loop (it re-requests overdue items). `generation` counts the stored missions: it
    changes with every successful upload or clear, so a reader sees that a new one arrived.
    """

    def __init__(self, conn: Connection, item_timeout: float = 1.5, retries: int = 5,
                 wall: Callable[[], float] = time.monotonic,
                 home: Callable[[], tuple[float, float, float]] | None = None,
                 reach: Callable[["Item"], tuple[int, str] | None] | None = None,
                 ardupilot: bool = False):
        """home: (lat, lon, alt AMSL) of home now, for ArduPilot's item 0 (None: PX4's
        convention, item 0 is the first flown). reach: the refusal (MAV_MISSION_RESULT,
        reason) of an item whose target the vehicle would not fly (item_out_of_range), or
        None; checked as each mission item arrives. ardupilot: ArduPilot's
        MissionItemProtocol rather than PX4's mavlink_mission.cpp where they differ
        (MISSION_WRITE_PARTIAL_LIST, a clear while AUTO flies the mission, the warning on a
        float MISSION_ITEM)."""
        self.conn, self.item_timeout, self.retries, self.wall = conn, item_timeout, retries, wall
        self._home = home
        self._reach = reach
        self._ardupilot = ardupilot
        self._float_warned = False
        self.generation = 0
        self.items: list[Item] = []
        self.fence: list[Item] = []           # MAV_MISSION_TYPE_FENCE (geofence.py reads it)
        self.fence_generation = 0
        self._rx_type = MISSION
        self.current = 0
        self.state = mavlink.MISSION_STATE_NOT_STARTED    # MISSION_CURRENT.mission_state
        self.in_mission_mode = False
        self._rx: list[Item] | None = None   # upload in progress
        self._rx_count = 0
        self._rx_link: Link | None = None
        self._rx_peer: tuple[int, int] = (0, 0)
        self._rx_deadline = 0.0
        self._rx_tries = 0
        # MISSION_WRITE_PARTIAL_LIST (ArduPilot): each item replaces a stored one at once
        self._rx_partial = False
        # the last upload that completed: (reply route, peer, last seq, mission_type), so that
        # its last item sent again (the ground station lost our ACK) is ACKed again (PX4)
        self._done: tuple | None = None
        # ArduPilot's guided "fly to here": a MISSION_ITEM(_INT) with current 2 outside an
        # upload goes to this (the commander's), which returns (MAV_MISSION_RESULT, reason)
        self.guided_item: Callable[[Item], tuple[int, str]] | None = None
        for name, handler in (("MISSION_COUNT", self._on_count),
                              ("MISSION_ITEM_INT", self._on_item_int),
                              ("MISSION_ITEM", self._on_item_legacy),
                              ("MISSION_REQUEST_LIST", self._on_request_list),
                              ("MISSION_REQUEST_INT", self._on_request_int),
                              ("MISSION_REQUEST", self._on_request_float),
                              ("MISSION_CLEAR_ALL", self._on_clear),
                              ("MISSION_SET_CURRENT", self._on_set_current),
                              ("MISSION_ACK", self._on_ack),
                              ("MISSION_WRITE_PARTIAL_LIST", self._on_write_partial)):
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

    def _unknown_type(self, m, link: Link) -> bool:
        """Refuse (MISSION_ACK UNSUPPORTED) a message of a mission_type we do not know."""
        mtype = getattr(m, "mission_type", MISSION)
        if mtype in KNOWN_TYPES:
            return False
        log.warning("%s of mission_type %d refused: the types are 0 mission, 1 fence, "
                    "2 rally", m.get_type(), mtype)
        self._ack(m, link, mavlink.MAV_MISSION_UNSUPPORTED, mtype,      # one STATUSTEXT
                  f"mission_type {mtype} unknown")
        return True

    def _request(self) -> None:
        seq = len(self._rx)
        self.conn.send(self.conn.packer.mission_request_int_encode(
            *self._rx_peer, seq, self._rx_type), self._rx_link)
        self._rx_deadline = self.wall() + self.item_timeout

    def _from_uploader(self, link: Link) -> bool:
        return self.conn.reply_route(link) == self._rx_link

    def _end_upload(self) -> None:
        self._rx, self._rx_link, self._rx_partial = None, None, False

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
        if state != self.state or in_mission_mode != self.in_mission_mode:    # every tick
            self.state, self.in_mission_mode = state, in_mission_mode
            self.send_current()

    @property
    def first(self) -> int:
        """The first item flown: 1 where item 0 is home (ArduPilot), else 0."""
        return 1 if self._home is not None and self.items else 0

    def set_current(self, seq: int) -> bool:
        """A client moves the current item; False (unchanged) when there is no such item."""
        if not (0 <= seq < max(len(self.items), 1)):
            return False
        self.current = max(seq, self.first)      # ArduPilot: home (0) is never flown
        self.send_current()
        return True

    def move_to(self, seq: int) -> None:
        """The navigator's progress: `seq` is current now (len(items): the mission is done)."""
        self.current = min(seq, len(self.items))
        self.send_current()

    def rewind(self) -> None:
        """Back to the first item (the mission starts over), announced with the next change."""
        self.current = self.first

    def item_reached(self, seq: int) -> None:
        self.conn.send(self.conn.packer.mission_item_reached_encode(seq))

    # -- upload --------------------------------------------------------------------------------
    def _on_count(self, m, link: Link) -> None:
        if not self._for_us(m):
            return
        if self._unknown_type(m, link):
            return
        mtype = getattr(m, "mission_type", MISSION)
        if self._rx is not None and not self._is_uploader(m, link):
            # PX4: "IGN MISSION_COUNT: Busy" and MAV_MISSION_ERROR; the upload in progress
            # goes on (told to the client refused, not to the one uploading)
            log.warning("MISSION_COUNT from %d/%d refused: busy with an upload from %d/%d",
                        m.get_srcSystem(), m.get_srcComponent(), *self._rx_peer)
            self._ack(m, link, mavlink.MAV_MISSION_ERROR, mtype,
                      "busy with another client's upload")
            return
        if mtype == RALLY:           # no rally points here: an empty list is all there is
            if m.count == 0:
                self._ack(m, link, mavlink.MAV_MISSION_ACCEPTED, mtype)
            else:
                self._ack(m, link, mavlink.MAV_MISSION_UNSUPPORTED, mtype,
                          "rally points not supported here")
            return
        if m.count > MAX_ITEMS:
            self._ack(m, link, mavlink.MAV_MISSION_NO_SPACE, mtype)
            return
        if m.count == 0:
            self._end_upload()
            self._store([], mtype)
            self._ack(m, link, mavlink.MAV_MISSION_ACCEPTED, mtype)
            return
        self._begin_upload(m, link, [], m.count, mtype)

    def _begin_upload(self, m, link: Link, rx: list, count: int, mtype: int,
                      partial: bool = False) -> None:
        # Retries and the timeout go later to the peer that started the upload.
        self._rx, self._rx_count, self._rx_type = rx, count, mtype
        self._rx_partial = partial
        self._rx_link = self.conn.reply_route(link)
        self._rx_peer = (m.get_srcSystem(), m.get_srcComponent())
        self._rx_tries = 0
        self._done = None
        self._request()

    def _on_write_partial(self, m, link: Link) -> None:
        """ArduPilot's MISSION_WRITE_PARTIAL_LIST (MAVProxy's `wp changealt`, `wp move`):
        items start..end (inclusive, as ArduPilot reads it) are asked for, and each replaces
        the stored one as it arrives (one past the end is appended), the rest and the current
        item kept, as ArduPilot's replace_cmd. MAVProxy sends end one past its last item, so
        at the list's end the last request goes unanswered and the transfer times out with
        the item already changed, as with ArduPilot. PX4 does not implement the message and
        ignores it, as the PX4 personality does."""
        if not self._for_us(m) or not self._ardupilot or self._unknown_type(m, link):
            return
        mtype = getattr(m, "mission_type", MISSION)
        stored = self._list(mtype)
        if mtype == RALLY or not (0 <= m.start_index <= m.end_index <= len(stored)):
            # ArduPilot's words, then MAV_MISSION_ERROR
            self.conn.statustext(mavlink.MAV_SEVERITY_WARNING, "Flight plan update rejected",
                                 link)
            self.conn.send(self.conn.packer.mission_ack_encode(
                m.get_srcSystem(), m.get_srcComponent(), mavlink.MAV_MISSION_ERROR, mtype), link)
            return
        if self._rx is not None and not self._is_uploader(m, link):
            self._ack(m, link, mavlink.MAV_MISSION_ERROR, mtype,
                      "busy with another client's upload")
            return
        self._begin_upload(m, link, list(stored[:m.start_index]), m.end_index + 1, mtype,
                           partial=True)

    def _guided(self, m, link: Link, item: Callable[[], Item]) -> bool:
        """A MISSION_ITEM(_INT) with current 2 outside an upload, with a guided_item taker:
        flown or refused, answered MISSION_ACK (ArduPilot's handle_mission_item) and, when
        refused, a STATUSTEXT with the reason. False: not such an item."""
        if m.current != 2 or self._rx is not None or self.guided_item is None \
                or not self._for_us(m):
            return False
        try:
            result, reason = self.guided_item(item())
        except (ValueError, OverflowError):    # a float item's NaN or infinite lat/lon
            result, reason = mavlink.MAV_MISSION_ERROR, "Guided waypoint: lat, lon not finite"
        if reason:                   # first: a client that stops at the ACK has read it
            self.conn.statustext(mavlink.MAV_SEVERITY_WARNING, reason, link)
        self.conn.send(self.conn.packer.mission_ack_encode(
            m.get_srcSystem(), m.get_srcComponent(), result, MISSION), link)
        return True

    def _on_item_legacy(self, m, link: Link) -> None:
        if self._guided(m, link, lambda: Item(
                m.seq, m.frame, m.command, m.autocontinue, m.param1, m.param2, m.param3,
                m.param4, int(round(m.x * 1e7)), int(round(m.y * 1e7)), m.z)):
            return
        # The float MISSION_ITEM answers our MISSION_REQUEST_INT as well: PX4 switches to
        # float mode for it, ArduPilot takes it and warns once (DroneKit uploads this way).
        if self._ardupilot and self._rx is not None and self._for_us(m) \
                and not self._float_warned:
            self._float_warned = True
            self.conn.statustext(mavlink.MAV_SEVERITY_WARNING,
                                 "got MISSION_ITEM; GCS should send MISSION_ITEM_INT", link)
        self._on_item(m, link, lambda: _item_from_float(m))

    def _on_item_int(self, m, link: Link) -> None:
        if self._guided(m, link, lambda: Item.from_msg(m)):
            return
        self._on_item(m, link, lambda: Item.from_msg(m))

    def _is_uploader(self, m, link: Link) -> bool:
        return self._from_uploader(link) and \
            (m.get_srcSystem(), m.get_srcComponent()) == self._rx_peer

    def _on_item(self, m, link: Link, make: Callable[[], Item]) -> None:
        """An upload item (MISSION_ITEM_INT or MISSION_ITEM), handled as PX4's
        handle_mission_item_both: an item of another mission_type is answered
        MAV_MISSION_ERROR and the upload goes on; one out of sequence is ignored (the overdue
        request is sent again); the last item of a finished upload sent again is ACKed again
        (the ground station lost the ACK)."""
        if not self._for_us(m):
            return
        mtype = getattr(m, "mission_type", MISSION)
        if self._rx is None:
            done = self._done
            if done is not None and (self.conn.reply_route(link), (
                    m.get_srcSystem(), m.get_srcComponent()), m.seq, mtype) == done:
                self._ack(m, link, mavlink.MAV_MISSION_ACCEPTED, mtype)
            return  # (or a late retransmission after the transfer ended)
        if not self._is_uploader(m, link):
            return  # another peer's item must not break this upload
        if mtype != self._rx_type:
            log.warning("mission item of mission_type %d ignored: the upload is of type %d",
                        mtype, self._rx_type)
            self.conn.send(self.conn.packer.mission_ack_encode(
                m.get_srcSystem(), m.get_srcComponent(), mavlink.MAV_MISSION_ERROR,
                self._rx_type), link)
            return
        mtype = self._rx_type
        if m.seq != len(self._rx):
            return  # a repeat, or out of sequence: the overdue request asks again
        item = make()
        if mtype == FENCE:
            result, reason = fence_item_refusal(item, self._rx, self._rx_count)
        else:
            result, reason = item.check(), None
            # ArduPilot's item 0 is home, never flown
            if result == mavlink.MAV_MISSION_ACCEPTED and mtype == MISSION \
                    and self._reach is not None and not (self._home is not None and m.seq == 0):
                result, reason = self._reach(item) or (result, None)
        if result == mavlink.MAV_MISSION_ACCEPTED and item.command == DO_JUMP and \
                mtype == MISSION:
            bad = jumps.refusal(m.seq, [_triple(it) for it in self._rx] + [_triple(item)],
                                self._rx_count)
            if bad:
                result, reason = _JUMP_RESULT[bad[0]], bad[1]
        if result != mavlink.MAV_MISSION_ACCEPTED:
            reason = reason or _item_refusal(m.seq, item, result)
            log.warning("mission item %d (command %d, frame %d) refused: %s (%s)", m.seq,
                        m.command, m.frame, _result_name(result), reason)
            self._ack(m, link, result, mtype, reason)
            self._end_upload()
            return
        if self._rx_partial:               # a partial write: in force as it arrives
            stored = list(self._list(mtype))
            stored[m.seq:m.seq + 1] = [item]      # replaced, or appended one past the end
            bad = _list_refusal(stored, mtype)
            if bad is not None:
                # the list it would make is one a full upload would refuse (a polygon cut
                # short, a DO_JUMP loop left without a waypoint): the stored list stays
                result, reason = bad
                log.warning("partial write of item %d refused: %s", m.seq, reason)
                self._ack(m, link, result, mtype, reason)
                self._end_upload()
                return
            self._replace(stored, mtype)
        self._rx.append(item)
        self._rx_tries = 0
        if len(self._rx) == self._rx_count:
            items, partial = self._rx, self._rx_partial
            done = (self._rx_link, self._rx_peer, m.seq, mtype)
            self._end_upload()
            if not partial:
                self._store(items, mtype)
            self._done = done
            self._ack(m, link, mavlink.MAV_MISSION_ACCEPTED, mtype)
        else:
            self._request()

    def _replace(self, items: list[Item], mtype: int) -> None:
        """A partial write's result: stored with the current item kept (ArduPilot's
        replace_cmd), no new mission for the commander to restart."""
        if mtype == FENCE:
            self._store(items, FENCE)
            return
        self.items = list(items)
        self.current = min(max(self.current, self.first), len(self.items))
        log.info("mission items replaced: %d items", len(items))
        self.send_current()

    def _store(self, items: list[Item], mtype: int = MISSION) -> None:
        if mtype == FENCE:
            self.fence = list(items)
            self.fence_generation += 1
            log.info("fence of %d items stored", len(items))
            return
        self.items = list(items)
        self.current = self.first
        self.generation += 1
        log.info("mission of %d items stored", len(items))
        self.send_current()

    def update(self) -> None:
        """Re-request an overdue upload item, or cancel after the last retry."""
        if self._rx is None or self.wall() < self._rx_deadline:
            return
        if self._rx_tries >= self.retries:
            log.warning("mission upload cancelled: item %d never came", len(self._rx))
            self.conn.send(self.conn.packer.mission_ack_encode(
                *self._rx_peer, mavlink.MAV_MISSION_OPERATION_CANCELLED, self._rx_type),
                self._rx_link)
            self.conn.statustext(mavlink.MAV_SEVERITY_WARNING,
                                 f"Mission upload timed out at item {len(self._rx)}", self._rx_link)
            self._end_upload()
            return
        self._rx_tries += 1
        self._request()

    # -- download, clear, current --------------------------------------------------------------
    def _on_request_list(self, m, link: Link) -> None:
        if not self._for_us(m) or self._unknown_type(m, link):
            return
        mtype = getattr(m, "mission_type", MISSION)
        count = len(self._list(mtype))
        self.conn.send(self.conn.packer.mission_count_encode(
            m.get_srcSystem(), m.get_srcComponent(), count, mtype), link)

    def _on_request_int(self, m, link: Link) -> None:
        self._on_request(m, link, True)

    def _on_request_float(self, m, link: Link) -> None:
        self._on_request(m, link, False)

    def _on_request(self, m, link: Link, int_mode: bool) -> None:
        """An item asked for: answered in kind (MISSION_ITEM_INT or MISSION_ITEM)."""
        if not self._for_us(m) or self._unknown_type(m, link):
            return
        mtype = getattr(m, "mission_type", MISSION)
        items = self._list(mtype)
        if not (0 <= m.seq < len(items)):
            self._ack(m, link, mavlink.MAV_MISSION_INVALID_SEQUENCE, mtype)
            return
        it = items[m.seq]
        if self._home is not None and mtype == MISSION and m.seq == 0:
            lat, lon, alt = self._home()
            it = Item(0, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_NAV_WAYPOINT, 1, 0.0, 0.0,
                      0.0, 0.0, round(lat * 1e7), round(lon * 1e7), alt)
        current = int(mtype == MISSION and it.seq == self.current)
        if int_mode:
            msg = self.conn.packer.mission_item_int_encode(
                m.get_srcSystem(), m.get_srcComponent(), it.seq, it.frame, it.command, current,
                it.autocontinue, it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z,
                mtype)
        else:
            # x, y are degE7 in a global frame; otherwise the item's params 5, 6 as they are
            scale = 1e-7 if it.frame in _GLOBAL_FRAMES else 1.0
            msg = self.conn.packer.mission_item_encode(
                m.get_srcSystem(), m.get_srcComponent(), it.seq,
                _FLOAT_FRAME.get(it.frame, it.frame), it.command, current, it.autocontinue,
                it.param1, it.param2, it.param3, it.param4, it.x * scale, it.y * scale, it.z,
                mtype)
        self.conn.send(msg, link)

    def _on_clear(self, m, link: Link) -> None:
        if not self._for_us(m):
            return
        mtype = getattr(m, "mission_type", MISSION)
        if mtype != mavlink.MAV_MISSION_TYPE_ALL and self._unknown_type(m, link):
            return
        if self._ardupilot and mtype in (MISSION, mavlink.MAV_MISSION_TYPE_ALL) \
                and self.state == mavlink.MISSION_STATE_ACTIVE:
            # ArduPilot's AP_Mission::clear(): "do not allow clearing the mission while it is
            # running"; the GCS gets MAV_MISSION_ERROR and AUTO flies on
            self._ack(m, link, mavlink.MAV_MISSION_ERROR, mtype,
                      "mission running in AUTO")
            return
        if mtype in (MISSION, mavlink.MAV_MISSION_TYPE_ALL):
            self._store([])
        if mtype in (FENCE, mavlink.MAV_MISSION_TYPE_ALL):
            self._store([], FENCE)
        self._ack(m, link, mavlink.MAV_MISSION_ACCEPTED, mtype)

    def _list(self, mtype: int) -> list[Item]:
        return {MISSION: self.items, FENCE: self.fence}.get(mtype, [])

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


@dataclass(frozen=True)
class Reached:
    """Event: item `seq` was reached (MISSION_ITEM_REACHED)."""
    seq: int


@dataclass(frozen=True)
class Current:
    """Event: item `seq` is current now (len(items): the mission is done)."""
    seq: int


@dataclass(frozen=True)
class Step:
    """What MissionRunner.update says: the action to fly and the progress made, in order."""
    action: object
    events: tuple


class MissionRunner:
    """Steps through mission items for AUTO.MISSION; the navigator performs each action.

    update(items, current, position_ned, t, landed, home_down, acceptance, yaw_mode) returns a
    Step: the action for the current item, and the events (Reached, Current) of advancing when
    items complete: a waypoint when the vehicle is within its acceptance radius (param2, or
    `acceptance`, NAV_ACC_RAD, when 0) and its hold time (param1, simulated s) has passed; a
    takeoff when within `acceptance` of its altitude; LOITER_TIME after param1 seconds there;
    LAND and RETURN_TO_LAUNCH once landed. A DO_JUMP is taken on the way from one item to the
    next and never reported as reached. The runner holds no mission and sends nothing: the
    caller gives it the items and the current item, and applies the events.

    Yaw of Goto and Land (rad from north, NaN keeps the one in force): param4 (deg) of a
    waypoint or land item when finite; else with `yaw_mode` (MPC_YAW_MODE)
    YAW_TOWARDS_WAYPOINT the bearing to the item's horizontal target while farther than
    max(radius, YAW_HOLD_WITHIN), NaN closer in (the last bearing is held), and with YAW_FIXED
    always NaN. LOITER_TIME's param4 is not a heading (MAVLink: loiter exit).
    """

    def __init__(self, ltp: LocalTangentPlane):
        self.ltp = ltp
        self.speed: float | None = None
        self._arrived_at: float | None = None
        self._seq_seen = -1
        self._held_at: tuple = (0.0, 0.0, 0.0)
        self._jumps: dict[int, int] = {}     # DO_JUMP seq -> jumps taken since the start

    def jumps_taken(self, seq: int) -> int:
        """How often the DO_JUMP at `seq` has jumped since the mission started."""
        return self._jumps.get(seq, 0)

    def start(self) -> None:
        """Begin (or resume) at the current item."""
        self._arrived_at = None

    def _advance(self, items: list[Item], seq: int, events: list) -> tuple[int, bool]:
        """Make the next item to fly from `seq` on current (jumps.advance)."""
        start = seq
        seq, jumped = jumps.advance([_triple(it) for it in items], seq, self._jumps)
        if jumped:
            log.info("DO_JUMP from item %d to item %d", start, seq)
        self._arrived_at = None
        events.append(Current(seq))
        return seq, jumped

    def update(self, items: list[Item], current: int, position, t: float, landed: bool,
               home_down: float = 0.0, acceptance: float = 0.25,
               yaw_mode: int = YAW_TOWARDS_WAYPOINT) -> Step:
        events: list = []
        seq = current
        # An item reached through a jump completes on a later call at the earliest: a loop over
        # points where the vehicle already is then goes round once per tick, not all its
        # repeats (up to 65535) in one call.
        jumped = False
        while seq < len(items):
            if seq != self._seq_seen:           # advanced, or moved by MISSION_SET_CURRENT
                self._seq_seen, self._arrived_at = seq, None
                self._held_at = tuple(position)    # where a NAV_DELAY waits
            it = items[seq]
            if it.command == DO_JUMP:           # current by MISSION_SET_CURRENT, or item 0
                seq, j = self._advance(items, seq, events)
                jumped |= j
                continue
            if it.command == mavlink.MAV_CMD_DO_CHANGE_SPEED or it.command in _PASSED_OVER:
                if it.command == mavlink.MAV_CMD_DO_CHANGE_SPEED:
                    self.speed = None if it.param2 == -1.0 else float(it.param2)
                events.append(Reached(seq))
                seq, j = self._advance(items, seq + 1, events)
                jumped |= j
                continue
            if not jumped and self._complete(it, position, t, landed, home_down, acceptance):
                events.append(Reached(seq))
                seq, j = self._advance(items, seq + 1, events)
                jumped |= j
                continue
            return Step(self._action(it, position, home_down, acceptance, yaw_mode),
                        tuple(events))
        return Step(Done(), tuple(events))

    @staticmethod
    def _radius(it: Item, acceptance: float) -> float:
        return it.param2 if it.command == mavlink.MAV_CMD_NAV_WAYPOINT and it.param2 > 0 \
            else acceptance

    def _complete(self, it: Item, position, t: float, landed: bool, home_down: float,
                  acceptance: float) -> bool:
        """Whether the position item `it` is done; starts a waypoint's hold on arrival."""
        if it.command in (mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mavlink.MAV_CMD_NAV_LAND):
            return landed
        if it.command == NAV_DELAY:          # param1 simulated seconds from becoming current
            if self._arrived_at is None:
                self._arrived_at = t
            return t - self._arrived_at >= it.param1
        if it.command == LOITER_UNLIM:       # until the mode or the current item changes
            return False
        north, east, down = it.local(self.ltp, home_down)
        if it.command == mavlink.MAV_CMD_NAV_TAKEOFF:
            return abs(position[2] - down) <= acceptance
        north = position[0] if math.isnan(north) else north
        east = position[1] if math.isnan(east) else east
        if self._arrived_at is None and math.dist(position, (north, east, down)) <= \
                self._radius(it, acceptance):
            self._arrived_at = t
        hold = it.param1 if math.isfinite(it.param1) and it.param1 > 0.0 else 0.0
        return self._arrived_at is not None and t - self._arrived_at >= hold

    def _action(self, it: Item, position, home_down: float, acceptance: float, yaw_mode: int):
        if it.command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return ReturnToLaunch()
        if it.command == NAV_DELAY:          # wait where the delay began, heading kept
            return Goto(self._held_at, math.nan, self.speed)
        north, east, down = it.local(self.ltp, home_down)
        if it.command == mavlink.MAV_CMD_NAV_TAKEOFF:
            return Takeoff(home_down - down)      # above home, as Takeoff is flown
        heading = self._heading(it, position, north, east, acceptance, yaw_mode)
        if it.command == mavlink.MAV_CMD_NAV_LAND:
            return Land(north, east, heading)
        # no lat/lon: here; an unlimited loiter holds where it began, not wherever it drifts
        here = self._held_at if it.command == LOITER_UNLIM else position
        north = here[0] if math.isnan(north) else north
        east = here[1] if math.isnan(east) else east
        return Goto((north, east, down), heading, self.speed)

    def _heading(self, it: Item, position, north: float, east: float, acceptance: float,
                 yaw_mode: int) -> float:
        """The yaw to fly item `it` with (rad from north, NaN: keep the current one)."""
        if it.command in (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_LAND) \
                and math.isfinite(it.param4):
            return math.radians(it.param4)
        if yaw_mode != YAW_TOWARDS_WAYPOINT or math.isnan(north):
            return math.nan
        d_north, d_east = north - position[0], east - position[1]
        if math.hypot(d_north, d_east) <= max(self._radius(it, acceptance), YAW_HOLD_WITHIN):
            return math.nan
        return math.atan2(d_east, d_north)

    def restart(self) -> None:
        """From the first item again (a new upload or a mission restart), jump counts cleared;
        the caller rewinds the store."""
        self._arrived_at = None
        self.speed = None
        self._jumps.clear()

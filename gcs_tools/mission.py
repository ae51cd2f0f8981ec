"""Missions on the ground side: load them from files and move them over MAVLink.

Files:
- a QGroundControl `.plan` (JSON, fileType "Plan"; SimpleItems only: survey and other complex
  items are refused with their type). Items pass through as written but for DO_JUMP (177),
  whose param1 in a .plan is the target's "doJumpId": it becomes the target's sequence number,
  as QGroundControl does when it loads the file and uploads to PX4 (no home item), or
- our small YAML/JSON mission, metres from home, z up (a mapping with these keys, or just the
  list of waypoints; any other key is refused with the keys accepted):

      takeoff: 5               # optional altitude (m), first item
      speed: 2.0               # optional DO_CHANGE_SPEED (m/s, > 0)
      waypoints:
        - [0, 5, 5]            # north, east, up (m)
        - {north: 5, east: 5, up: 5, hold: 1.0, acceptance: 0.3, yaw: 90}  # yaw: deg from north
                               # hold (s) and acceptance (m) >= 0; 0: none, NAV_ACC_RAD
        - {lat: 47.3978, lon: 8.5456, alt: 5}     # alt above home
      end: land                # land | rtl | loiter (default land)

Protocol (MAVLink mission microservice, INT messages): upload answers the vehicle's
MISSION_REQUEST_INT until its MISSION_ACK; download sends MISSION_REQUEST_LIST and requests each
item. Timeouts and retries as the devguide suggests (1.5 s per message, 5 retries).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink import mavutil

from vehicle import jumps
from vehicle.frames import LocalTangentPlane
from vehicle.limits import MAX_ALTITUDE, MAX_HORIZONTAL, is_lat_lon, out_of_range

from .link import GroundError, GroundLink

mavlink = mavutil.mavlink

__all__ = ["MissionItem", "load_mission", "visit_order", "upload", "download", "clear",
           "local_to_global"]

@dataclass
class MissionItem:
    """One MISSION_ITEM_INT; x, y in degrees (global frames) and z in metres."""

    command: int
    frame: int = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    params: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    autocontinue: int = 1
    meta: dict = field(default_factory=dict)

    @property
    def is_nav(self) -> bool:
        return self.command < mavlink.MAV_CMD_NAV_LAST


def local_to_global(home: tuple[float, float, float], north: float, east: float):
    """Latitude/longitude of a point `north`, `east` metres from home, in the projection the
    vehicle uses (PX4's azimuthal equidistant, vehicle.frames.LocalTangentPlane)."""
    lat, lon, _ = LocalTangentPlane(*home).to_global(north, east, 0.0)
    return lat, lon


def _plan_items(doc: dict) -> tuple[list[MissionItem], tuple | None]:
    mission = doc.get("mission", {})
    home = mission.get("plannedHomePosition")
    items = []
    seq_of_jump_id = {}
    for k, it in enumerate(mission.get("items", [])):
        if it.get("type") != "SimpleItem":
            raise GroundError(f".plan item {k}: {it.get('type')!r} items (e.g. surveys) are not "
                              "supported; only SimpleItem")
        if "doJumpId" in it:
            seq_of_jump_id[it["doJumpId"]] = k
        p = [math.nan if v is None else float(v) for v in it.get("params", [0] * 7)]
        p += [0.0] * (7 - len(p))
        items.append(MissionItem(int(it["command"]), int(it.get("frame", 3)), tuple(p[:4]),
                                 p[4], p[5], p[6], int(bool(it.get("autoContinue", True)))))
    for k, it in enumerate(items):
        if it.command == mavlink.MAV_CMD_DO_JUMP:
            target = it.params[0]
            if target not in seq_of_jump_id:
                raise GroundError(f".plan item {k}: DO_JUMP to doJumpId {target:g}, which no "
                                  "item has")
            it.params = (float(seq_of_jump_id[target]),) + it.params[1:]
    return items, tuple(home) if home else None


MISSION_KEYS = ("takeoff", "speed", "waypoints", "end")
WAYPOINT_KEYS = ("north", "east", "up", "lat", "lon", "alt", "hold", "acceptance", "yaw")


def _unknown(where: str, keys, accepted) -> None:
    """A typo (`waypoint:`) would otherwise fly a mission without what it meant."""
    bad = [str(k) for k in keys if k not in accepted]
    if bad:
        raise GroundError(f"{where}: unknown key {', '.join(repr(k) for k in bad)}; "
                          f"accepted: {', '.join(accepted)}")


def _num(value, where: str) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise GroundError(f"{where}: {value!r} is not a number") from None
    if not math.isfinite(out):
        raise GroundError(f"{where}: {value!r}: use a finite number")
    return out


def _at_least(value: float, low: float, where: str, use: str) -> float:
    """`value`, unless it is below `low` (or equal to it and `low` is excluded: use starts
    with "> ")."""
    if value < low or (use.startswith("> ") and value == low):
        raise GroundError(f"{where}: {value:g}: use {use}")
    return value


def _check_reach(where: str, north: float, east: float, up: float) -> None:
    """Refuse a point the vehicle will not fly (vehicle.limits.out_of_range, the rule it
    applies at upload and in flight), metres from home."""
    if out_of_range(north, east, -up):
        raise GroundError(f"{where}: {north:g} m north, {east:g} m east, {up:g} m up is out of "
                          f"the vehicle's range (within {MAX_HORIZONTAL:g} m of home, "
                          f"0..{MAX_ALTITUDE:g} m up)")


_POSITION_COMMANDS = (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_LOITER_UNLIM,
                      mavlink.MAV_CMD_NAV_LOITER_TIME, mavlink.MAV_CMD_NAV_LAND,
                      mavlink.MAV_CMD_NAV_TAKEOFF)
_AMSL_FRAMES = (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT)


# Items without a position whose params the vehicle checks at upload (vehicle.missions
# Item.check): what it refuses, refused here before anything is sent.
_PARAM_CHECKED = {mavlink.MAV_CMD_DO_CHANGE_SPEED: "DO_CHANGE_SPEED speed (param2) {p[1]:g} m/s: "
                  "use > 0, or -1 for the default",
                  mavlink.MAV_CMD_NAV_DELAY: "NAV_DELAY delay (param1) {p[0]:g} s: use >= 0"}


def _check_params(k: int, it: MissionItem) -> None:
    from vehicle.missions import Item      # the vehicle's upload check (imported when needed)

    vehicle_item = Item(k, it.frame, it.command, it.autocontinue, *it.params, 0, 0, 0.0)
    if vehicle_item.check() != mavlink.MAV_MISSION_ACCEPTED:
        raise GroundError(f"item {k}: {_PARAM_CHECKED[it.command].format(p=it.params)}")


def _check_items(items: list[MissionItem], home) -> None:
    """Every position item's lat/lon on the Earth, a takeoff above home and, once home is
    known, every point within the vehicle's range of it (as the vehicle computes it: its
    local tangent plane; a land point on the ground); a speed or a delay the vehicle
    refuses (_PARAM_CHECKED)."""
    ltp = LocalTangentPlane(*home) if home is not None else None
    for k, it in enumerate(items):
        if it.command in _PARAM_CHECKED:
            _check_params(k, it)
        if it.command not in _POSITION_COMMANDS:
            continue
        where = f"item {k}"
        here = (it.x == 0 and it.y == 0) or math.isnan(it.x) or math.isnan(it.y)
        if not here and not is_lat_lon(it.x, it.y):
            raise GroundError(f"{where}: lat {it.x:g}, lon {it.y:g} is not a point on the Earth "
                              "(lat -90..90, lon -180..180)")
        if ltp is None and it.frame in _AMSL_FRAMES:
            continue                            # its height above home needs home
        up = it.z - home[2] if it.frame in _AMSL_FRAMES else it.z
        if it.command == mavlink.MAV_CMD_NAV_TAKEOFF and not up > 0.0:
            raise GroundError(f"{where}: takeoff to {up:g} m above home: use an altitude > 0")
        if ltp is None:
            continue
        north, east, _ = (0.0, 0.0, 0.0) if here or it.command == mavlink.MAV_CMD_NAV_TAKEOFF \
            else ltp.to_local(it.x, it.y, ltp.alt)
        _check_reach(where, north, east, 0.0 if it.command == mavlink.MAV_CMD_NAV_LAND else up)


def _list_items(doc: dict, home: tuple[float, float, float]) -> list[MissionItem]:
    _unknown("mission", doc, MISSION_KEYS)
    items: list[MissionItem] = []
    frame = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    if "takeoff" in doc:
        up = _num(doc["takeoff"], "takeoff")
        if not 0.0 < up <= MAX_ALTITUDE:
            raise GroundError(f"takeoff: {up:g} m: use an altitude above home, "
                              f"0 < takeoff <= {MAX_ALTITUDE:g} m")
        items.append(MissionItem(mavlink.MAV_CMD_NAV_TAKEOFF, frame, (0, 0, 0, math.nan),
                                 home[0], home[1], up))
    if "speed" in doc:
        items.append(MissionItem(mavlink.MAV_CMD_DO_CHANGE_SPEED, frame,
                                 (1.0, _at_least(_num(doc["speed"], "speed"), 0.0, "speed",
                                                 "> 0 m/s"), -1.0, 0.0)))
    waypoints = doc.get("waypoints", [])
    if not isinstance(waypoints, list):
        raise GroundError(f"waypoints: expected a list, got {waypoints!r}")
    for k, wp in enumerate(waypoints):
        where = f"waypoint {k}"
        if isinstance(wp, (list, tuple)):
            if len(wp) != 3:
                raise GroundError(f"{where}: expected [north, east, up], got {wp!r}")
            wp = {"north": wp[0], "east": wp[1], "up": wp[2]}
        if not isinstance(wp, dict):
            raise GroundError(f"{where}: expected [north, east, up] or a mapping, got {wp!r}")
        _unknown(where, wp, WAYPOINT_KEYS)
        if set(wp) & {"lat", "lon", "alt"} and set(wp) & {"north", "east", "up"}:
            raise GroundError(f"{where}: give north/east/up (m) or lat/lon/alt, not both: {wp!r}")
        if {"lat", "lon", "alt"} <= set(wp):
            lat, lon, alt = (_num(wp[c], f"{where} {c}") for c in ("lat", "lon", "alt"))
            if not is_lat_lon(lat, lon):
                raise GroundError(f"{where}: lat {lat:g}, lon {lon:g} is not a point on the "
                                  "Earth (lat -90..90, lon -180..180)")
            _check_reach(where, 0.0, 0.0, alt)
        elif {"north", "east", "up"} <= set(wp):
            north, east = (_num(wp[c], f"{where} {c}") for c in ("north", "east"))
            alt = _num(wp["up"], f"{where} up")
            _check_reach(where, north, east, alt)
            lat, lon = local_to_global(home, north, east)
        else:
            raise GroundError(f"{where}: give north/east/up (m) or lat/lon/alt, got {wp!r}")
        yaw = _num(wp["yaw"], f"{where} yaw") if "yaw" in wp else math.nan
        items.append(MissionItem(mavlink.MAV_CMD_NAV_WAYPOINT, frame,
                                 (_at_least(_num(wp.get("hold", 0.0), f"{where} hold"), 0.0,
                                            f"{where} hold", ">= 0 s (0: no hold)"),
                                  _at_least(_num(wp.get("acceptance", 0.0),
                                                 f"{where} acceptance"), 0.0,
                                            f"{where} acceptance", ">= 0 m (0: the vehicle's "
                                            "NAV_ACC_RAD)"),
                                  0.0, yaw), lat, lon, alt))
    end = doc.get("end", "land")
    if not isinstance(end, str):
        raise GroundError(f"end: {end!r} is not one of land, rtl, loiter")
    ends = {"land": mavlink.MAV_CMD_NAV_LAND, "rtl": mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH}
    if end in ends:
        last = items[-1] if items else None
        x, y = (last.x, last.y) if last is not None and last.is_nav else home[:2]
        items.append(MissionItem(ends[end], frame, (0, 0, 0, math.nan),
                                 x if end == "land" else 0.0, y if end == "land" else 0.0, 0.0))
    elif end != "loiter":
        raise GroundError(f"end: {end!r} is not one of land, rtl, loiter")
    return items


def load_mission(path: str | Path, home: tuple[float, float, float] | None) -> list[MissionItem]:
    """Read a .plan, .yaml/.yml or .json mission file into mission items (home: lat, lon, alt).
    GroundError, in one line, for a file that does not parse or holds what is not accepted,
    or a point the vehicle will not fly (vehicle.limits). home None: the file alone is checked
    (a stand-in home places the items; a .plan's points are checked against home only when
    it is given)."""
    path = Path(path)
    given, home = home, home if home is not None else (0.0, 0.0, 0.0)
    text = path.read_text()
    if path.suffix in (".yaml", ".yml"):
        import yaml

        try:
            doc = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            mark = getattr(exc, "problem_mark", None)
            at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
            what = getattr(exc, "problem", None) or str(exc).splitlines()[0]
            raise GroundError(f"{path}: not valid YAML{at}: {what}") from None
    else:
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as exc:
            raise GroundError(f"{path}: not valid JSON: {exc}") from None
    if doc is None:
        raise GroundError(f"{path}: the file holds no mission (empty)")
    if isinstance(doc, list):       # just the waypoints (README: "a YAML/JSON list")
        doc = {"waypoints": doc}
    if not isinstance(doc, dict):
        raise GroundError(f"{path}: expected a mapping (takeoff, speed, waypoints, end) or a "
                          f"list of waypoints at the top level, got {type(doc).__name__}")
    if doc.get("fileType") == "Plan":
        try:
            items, _ = _plan_items(doc)
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            # a hand-edited .plan: a missing "command", "params" that are not numbers...
            raise GroundError(f"{path}: not a .plan QGroundControl can write: "
                              f"{type(exc).__name__} {exc}") from None
    else:
        try:
            items = _list_items(doc, home)
        except GroundError as exc:
            raise GroundError(f"{path}: {exc}") from None
    if not items:
        raise GroundError(f"{path}: the mission has no items")
    try:
        _check_items(items, given)
    except GroundError as exc:
        raise GroundError(f"{path}: {exc}") from None
    return items


def visit_order(items: list[MissionItem], most: int = 10000) -> list[int]:
    """Sequence numbers of the items in the order the vehicle flies them (vehicle.jumps: the
    one DO_JUMP implementation). GroundError for a jump the vehicle would refuse, or an order
    longer than `most` items (65535 repeats of a loop)."""
    try:
        return jumps.visit_order([(it.command, it.params[0], it.params[1]) for it in items],
                                 most)
    except ValueError as exc:
        raise GroundError(f"mission: {exc}") from None


def _item_int(gl: GroundLink, seq: int, it: MissionItem, mission_type: int):
    scale = 1e7 if it.frame in (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                mavlink.MAV_FRAME_GLOBAL_INT,
                                mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
                                mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT) else 1e4
    frame = {mavlink.MAV_FRAME_GLOBAL: mavlink.MAV_FRAME_GLOBAL_INT,
             mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT: mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
             mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT: mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT
             }.get(it.frame, it.frame)
    x = 0 if math.isnan(it.x) else int(round(it.x * scale))
    y = 0 if math.isnan(it.y) else int(round(it.y * scale))
    return gl.conn.mav.mission_item_int_encode(
        *gl.target, seq, frame, it.command, 0, it.autocontinue, *it.params, x, y, it.z,
        mission_type)


def upload(gl: GroundLink, items: list[MissionItem], timeout: float = 1.5, retries: int = 5,
           mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION) -> None:
    """Upload `items`; raise GroundError with the vehicle's MISSION_ACK result if refused."""
    for attempt in range(retries + 1):
        gl.drain()      # the first MISSION_REQUEST must not be dropped behind stale telemetry
        gl.conn.mav.mission_count_send(*gl.target, len(items), mission_type)
        sent = set()
        while True:
            try:
                m = gl.wait_message(("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"),
                                    timeout)
            except GroundError:
                break  # retry from MISSION_COUNT
            if m.get_type() == "MISSION_ACK":
                if m.mission_type != mission_type:
                    continue
                if m.type == mavlink.MAV_MISSION_ACCEPTED and len(sent) == len(items):
                    return
                name = mavlink.enums["MAV_MISSION_RESULT"][m.type].name
                raise GroundError(f"mission upload refused: {name}")
            if not 0 <= m.seq < len(items):
                raise GroundError(f"vehicle asked for item {m.seq} of {len(items)}")
            gl.conn.mav.send(_item_int(gl, m.seq, items[m.seq], mission_type))
            sent.add(m.seq)
    raise GroundError(f"mission upload: no answer after {retries + 1} tries")


def download(gl: GroundLink, timeout: float = 1.5, retries: int = 5,
             mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION) -> list[MissionItem]:
    """Download the vehicle's mission (or fence/rally list with `mission_type`)."""
    for _ in range(retries + 1):
        gl.drain()
        gl.conn.mav.mission_request_list_send(*gl.target, mission_type)
        try:
            count = gl.wait_message("MISSION_COUNT", timeout)
        except GroundError:
            continue
        items: list[MissionItem] = []
        while len(items) < count.count:
            seq = len(items)
            for _ in range(retries + 1):
                gl.conn.mav.mission_request_int_send(*gl.target, seq, mission_type)
                try:
                    m = gl.wait_message("MISSION_ITEM_INT", timeout)
                except GroundError:
                    continue
                if m.seq == seq:
                    break
            else:
                raise GroundError(f"mission download: item {seq} never came")
            global_frame = m.frame in (mavlink.MAV_FRAME_GLOBAL_INT,
                                       mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
            s = 1e7 if global_frame else 1e4
            items.append(MissionItem(m.command, m.frame, (m.param1, m.param2, m.param3, m.param4),
                                     m.x / s, m.y / s, m.z, m.autocontinue))
        gl.conn.mav.mission_ack_send(*gl.target, mavlink.MAV_MISSION_ACCEPTED, mission_type)
        return items
    raise GroundError("mission download: no MISSION_COUNT")


def clear(gl: GroundLink, timeout: float = 1.5) -> None:
    """Clear the vehicle's mission; raise GroundError unless it acknowledges."""
    gl.drain()
    gl.conn.mav.mission_clear_all_send(*gl.target, mavlink.MAV_MISSION_TYPE_MISSION)
    ack = gl.wait_message("MISSION_ACK", timeout)
    if ack.type != mavlink.MAV_MISSION_ACCEPTED:
        raise GroundError(f"mission clear refused: {ack.type}")

"""Mission files as fosmc-gcs reads them: QGroundControl .plan and our YAML/JSON lists."""
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import free_instance
from pymavlink import mavutil

from gcs_tools.fly import global_to_ned
from gcs_tools.link import GroundError
from gcs_tools.mission import MissionItem, load_mission, local_to_global, visit_order

mavlink = mavutil.mavlink
HOME = (47.397742, 8.545594, 488.0)
DATA = Path(__file__).parent / "data"


def test_qgc_plan_items_keep_command_frame_and_coordinates():
    items = load_mission(DATA / "square.plan", HOME)
    assert [it.command for it in items] == [22, 16, 16, 21]
    assert {it.frame for it in items} == {mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT}
    assert items[2].x == pytest.approx(47.39778696) and items[2].y == pytest.approx(8.54566031)
    assert math.isnan(items[1].params[3])  # yaw left to the vehicle, as QGC writes null
    # The square's second corner is 5 m north of home, the third 5 m east of that.
    n, e, d = global_to_ned(HOME, items[1].x, items[1].y, items[1].z)
    assert (n, e, d) == pytest.approx((5.0, 0.0, -5.0), abs=0.01)
    n, e, _ = global_to_ned(HOME, items[2].x, items[2].y, items[2].z)
    assert (n, e) == pytest.approx((5.0, 5.0), abs=0.01)


def test_yaml_list_becomes_takeoff_speed_waypoints_and_land(tmp_path):
    f = tmp_path / "m.yaml"
    f.write_text("takeoff: 4\nspeed: 2\nwaypoints:\n  - [3, 4, 5]\n"
                 "  - {north: 0, east: 0, up: 2, hold: 1.5, acceptance: 0.2}\nend: land\n")
    items = load_mission(f, HOME)
    assert [it.command for it in items] == [22, 178, 16, 16, 21]
    assert items[0].z == 4.0 and items[1].params[1] == 2.0
    assert items[3].params[:2] == (1.5, 0.2)
    n, e, d = global_to_ned(HOME, items[2].x, items[2].y, items[2].z)
    assert (n, e, d) == pytest.approx((3.0, 4.0, -5.0), abs=1e-6)
    assert (items[4].x, items[4].y) == (items[3].x, items[3].y)  # lands where it ends


def test_local_to_global_round_trip_is_millimetre_exact_over_a_kilometre():
    lat, lon = local_to_global(HOME, 800.0, -600.0)
    assert global_to_ned(HOME, lat, lon, 10.0) == pytest.approx((800.0, -600.0, -10.0), abs=1e-3)


@pytest.mark.parametrize("doc, match", [
    ({"waypoints": [[1, 2]]}, "north, east, up"),
    ({"waypoints": [{"x": 1}]}, "waypoint 0: unknown key 'x'"),
    ({"waypoints": [{"north": 1, "east": 2}]}, "north/east/up"),
    ({"waypoints": [[1, 2, 3]], "end": "crash"}, "land, rtl, loiter"),
    ({"fileType": "Plan", "mission": {"items": [{"type": "ComplexItem"}]}}, "not supported"),
    ({"fileType": "Plan", "mission": {"items": []}}, "no items"),
    ({"foo": 1}, r"unknown key 'foo'; accepted: takeoff, speed, waypoints, end"),
    ({"waypoint": [[1, 2, 3]]}, r"unknown key 'waypoint'; accepted: takeoff"),
    ({"waypoints": [{"north": 1, "east": 2, "up": 3, "hight": 4}]}, r"waypoint 0: unknown key "
     r"'hight'; accepted: north, east, up, lat, lon, alt, hold, acceptance, yaw"),
    ({"waypoints": [{"lat": 47.4}]}, "lat/lon/alt"),
    ({"waypoints": [{"lat": 47.4, "lon": 8.5, "alt": 5, "up": 3}]}, "not both"),
    ({"waypoints": [[1, "two", 3]]}, "waypoint 0 east: 'two' is not a number"),
    ({"takeoff": "high"}, "takeoff: 'high' is not a number"),
    ({"waypoints": 5}, "waypoints: expected a list"),
    ({"waypoints": [[1, 2, 3]], "end": ["land"]}, "land, rtl, loiter"),
    (7, "expected a mapping"),
    ({"fileType": "Plan", "mission": {"items": [{"type": "SimpleItem"}]}}, "KeyError 'command'"),
    ({"fileType": "Plan", "mission": []}, "not a .plan"),
])
def test_bad_mission_files_say_what_is_wrong(tmp_path, doc, match):
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(doc))
    with pytest.raises(GroundError, match=match):
        load_mission(f, HOME)


def _jump(target, repeat):
    return MissionItem(mavlink.MAV_CMD_DO_JUMP, mavlink.MAV_FRAME_MISSION,
                       (float(target), float(repeat), 0.0, 0.0))


def test_visit_order_unrolls_a_qgc_jump_as_px4_flies_it():
    # jump.plan: takeoff, two waypoints, DO_JUMP to the first waypoint twice, land
    items = load_mission(DATA / "jump.plan", HOME)
    assert visit_order(items) == [0, 1, 2, 1, 2, 1, 2, 4]


def test_visit_order_with_nested_jumps_repeats_the_inner_loop_each_time_round():
    wp = MissionItem(mavlink.MAV_CMD_NAV_WAYPOINT)
    items = [wp, wp, _jump(1, 1), wp, _jump(0, 1)]
    # the inner jump's count is not reset by the outer loop (PX4 counts per jump item)
    assert visit_order(items) == [0, 1, 1, 3, 0, 1, 3]


@pytest.mark.parametrize("items, match", [
    ([MissionItem(mavlink.MAV_CMD_NAV_WAYPOINT), _jump(1, 1)], "not an earlier item"),
    ([MissionItem(mavlink.MAV_CMD_NAV_WAYPOINT), _jump(0, 65535)], "longer than"),
    # the vehicle's upload rules (vehicle/jumps.py, one implementation): refused alike
    ([MissionItem(mavlink.MAV_CMD_NAV_WAYPOINT), _jump(0, 1), _jump(1, 1)], "lands on a DO_JUMP"),
    ([MissionItem(mavlink.MAV_CMD_NAV_WAYPOINT), _jump(0, 1.5)], "repeat 1.5"),
])
def test_visit_order_refuses_jumps_it_cannot_fly(items, match):
    with pytest.raises(GroundError, match=match):
        visit_order(items)


def test_a_top_level_list_is_the_waypoints(tmp_path):
    # README: "a YAML/JSON list": the waypoints alone, flown as `waypoints:` (then land)
    f = tmp_path / "m.yaml"
    f.write_text("- [3, 4, 5]\n- {north: 0, east: 0, up: 2}\n")
    items = load_mission(f, HOME)
    assert [it.command for it in items] == [16, 16, 21]
    n, e, d = global_to_ned(HOME, items[0].x, items[0].y, items[0].z)
    assert (n, e, d) == pytest.approx((3.0, 4.0, -5.0), abs=1e-6)


@pytest.mark.parametrize("name, text, match", [
    ("bad.yaml", "takeoff: 5\nwaypoints: [[1, 2, 3]\n", r"bad.yaml: not valid YAML at line \d+"),
    ("bad.json", '{"takeoff": 5,', "bad.json: not valid JSON"),
])
def test_a_file_that_does_not_parse_is_one_ground_error(tmp_path, name, text, match):
    f = tmp_path / name
    f.write_text(text)
    with pytest.raises(GroundError, match=match) as info:
        load_mission(f, HOME)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("text", ["waypoint:\n  - [1, 2, 3]\n", "takeoff: [5\n"])
def test_fly_refuses_a_bad_mission_in_one_line_before_it_looks_for_a_vehicle(tmp_path, text):
    f = tmp_path / "m.yaml"
    f.write_text(text)
    out = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "fly", str(f), "--instance",
                          str(free_instance()), "--wait", "30"], capture_output=True, text=True, timeout=25)
    assert out.returncode == 2, out.stderr
    line, = out.stderr.strip().splitlines()
    assert line.startswith("fosmc-gcs fly: "), line
    assert "unknown key 'waypoint'" in line or "not valid YAML" in line, line


def _plan(*items) -> dict:
    """A .plan of a takeoff, `items` (command, params) and a land."""
    simple = [(22, [0, 0, 0, None, HOME[0], HOME[1], 5]), *items,
              (21, [0, 0, 0, None, HOME[0], HOME[1], 0])]
    return {"fileType": "Plan", "mission": {"items": [
        {"type": "SimpleItem", "command": c, "frame": 3, "params": p, "autoContinue": True}
        for c, p in simple]}}


@pytest.mark.parametrize("doc, why", [
    # was: uploaded, then "mission upload refused: MAV_MISSION_INVALID_PARAM2", exit 1
    ({"speed": -7, "waypoints": [[1, 1, 1]]}, "speed: -7: use > 0 m/s"),
    ({"speed": 0, "waypoints": [[1, 1, 1]]}, "speed: 0: use > 0 m/s"),
    # flown as no hold and as NAV_ACC_RAD: a sign typo that would fly without a word
    ({"waypoints": [{"north": 1, "east": 1, "up": 1, "hold": -2}]},
     "waypoint 0 hold: -2: use >= 0 s (0: no hold)"),
    ({"waypoints": [{"north": 1, "east": 1, "up": 1, "acceptance": -0.5}]},
     "waypoint 0 acceptance: -0.5: use >= 0 m (0: the vehicle's NAV_ACC_RAD)"),
    # a .plan's items as the vehicle checks them at upload (vehicle.missions Item.check)
    (_plan((178, [1, -7, -1, 0, 0, 0, 0])),
     "item 1: DO_CHANGE_SPEED speed (param2) -7 m/s: use > 0, or -1 for the default"),
    (_plan((178, [1, None, -1, 0, 0, 0, 0])), "item 1: DO_CHANGE_SPEED speed (param2) nan m/s"),
    (_plan((93, [-3, -1, -1, -1, 0, 0, 0])), "item 1: NAV_DELAY delay (param1) -3 s: use >= 0"),
])
def test_a_speed_hold_radius_or_delay_the_vehicle_refuses_is_refused_in_the_file(tmp_path, doc,
                                                                                 why):
    f = tmp_path / "m.json"
    f.write_text(json.dumps(doc))
    with pytest.raises(GroundError) as info:
        load_mission(f, None)           # the file check, before any vehicle is contacted
    assert str(info.value).startswith(f"{f}: {why}"), str(info.value)


def test_the_speeds_and_delays_the_vehicle_takes_still_load(tmp_path):
    f = tmp_path / "m.json"
    f.write_text(json.dumps(_plan((178, [1, -1, -1, 0, 0, 0, 0]), (178, [1, 3.5, -1, 0, 0, 0, 0]),
                                  (93, [0, -1, -1, -1, 0, 0, 0]))))
    assert [it.command for it in load_mission(f, None)] == [22, 178, 178, 93, 21]

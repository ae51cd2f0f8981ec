"""The mission protocol over a real loopback UDP socket: vehicle-side MissionService against
the ground-side client in gcs_tools (and raw pymavlink for the error cases)."""
import math

import pytest
from pymavlink import mavutil

from gcs_tools import mission as gm
from gcs_tools.link import GroundError
from vehicle.missions import Done, Goto, Land, MissionService, Takeoff
from served import Served, ground

mavlink = mavutil.mavlink
HOME = (47.397742, 8.545594, 488.0)


class Endpoint(Served):
    """A MissionService served alone (served.Served): the vehicle's side of the mission
    protocol, not a ground client, so that its timeouts and retries can be set short and
    driven by GroundLink or raw pymavlink frames."""

    def __init__(self, item_timeout=0.2, retries=2):
        super().__init__(lambda conn: MissionService(conn, item_timeout=item_timeout,
                                                     retries=retries))


@pytest.fixture
def vehicle_and_gcs():
    ep = Endpoint()
    gl = ground(ep)
    yield ep, gl
    gl.close()
    ep.close()


def square(alt=5.0):
    items = [gm.MissionItem(mavlink.MAV_CMD_NAV_TAKEOFF, 6, (0, 0, 0, math.nan), *HOME[:2], alt)]
    for n, e in [(5, 0), (5, 5), (0, 5)]:
        lat, lon = gm.local_to_global(HOME, n, e)
        items.append(gm.MissionItem(mavlink.MAV_CMD_NAV_WAYPOINT, 6, (1.0, 0.3, 0, math.nan),
                                    lat, lon, alt))
    items.append(gm.MissionItem(mavlink.MAV_CMD_NAV_LAND, 6, (0, 0, 0, math.nan), 0, 0, 0))
    return items


def test_upload_then_download_returns_the_same_items(vehicle_and_gcs):
    ep, gl = vehicle_and_gcs
    gm.upload(gl, square())
    assert len(ep.service.items) == 5
    back = gm.download(gl)
    assert [it.command for it in back] == [22, 16, 16, 16, 21]
    for a, b in zip(square(), back):
        assert (b.x, b.y, b.z) == pytest.approx((a.x, a.y, a.z), abs=1e-7)
        assert b.params[:2] == pytest.approx(a.params[:2])


def test_clear_empties_the_mission_and_download_says_zero(vehicle_and_gcs):
    ep, gl = vehicle_and_gcs
    gm.upload(gl, square())
    gm.clear(gl)
    assert ep.service.items == []
    assert gm.download(gl) == []


def test_rally_answers_an_empty_list_and_refuses_uploads(vehicle_and_gcs):
    rally = mavlink.MAV_MISSION_TYPE_RALLY
    _, gl = vehicle_and_gcs
    assert gm.download(gl, mission_type=rally) == []
    with pytest.raises(GroundError, match="MAV_MISSION_UNSUPPORTED"):
        gm.upload(gl, square(), mission_type=rally)


FENCE = mavlink.MAV_MISSION_TYPE_FENCE


def fence_item(command, p1, north, east):
    lat, lon = gm.local_to_global(HOME, north, east)
    return gm.MissionItem(command, mavlink.MAV_FRAME_GLOBAL, (float(p1), 0.0, 0.0, 0.0), lat,
                          lon, 0.0)


def a_fence():
    """An inclusion square of 20 m, an exclusion triangle and circle inside it, an inclusion
    circle of 5 m about a point 30 m north."""
    pin, pex = (mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION)
    return ([fence_item(pin, 4, n, e) for n, e in ((-10, -10), (10, -10), (10, 10), (-10, 10))]
            + [fence_item(pex, 3, n, e) for n, e in ((2, 2), (6, 2), (2, 6))]
            + [fence_item(mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, 1.5, -5, -5),
               fence_item(mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, 5.0, 30, 0)])


def test_a_fence_is_stored_apart_from_the_mission_and_downloads_as_uploaded(vehicle_and_gcs):
    ep, gl = vehicle_and_gcs
    gm.upload(gl, square())
    fence = a_fence()
    gm.upload(gl, fence, mission_type=FENCE)
    assert len(ep.service.fence) == 9 and len(ep.service.items) == 5
    back = gm.download(gl, mission_type=FENCE)
    assert [(b.command, b.params[0]) for b in back] == [(f.command, f.params[0]) for f in fence]
    for b, f in zip(back, fence):
        assert (b.x, b.y) == pytest.approx((f.x, f.y), abs=1.5e-7)
    assert len(gm.download(gl)) == 5                     # the mission is still the mission
    gl.conn.mav.mission_clear_all_send(*gl.target, FENCE)
    assert gl.wait_message("MISSION_ACK", 2.0).type == mavlink.MAV_MISSION_ACCEPTED
    assert ep.service.fence == [] and len(ep.service.items) == 5


@pytest.mark.parametrize("change, why", [
    (lambda f: f.__setitem__(0, fence_item(f[0].command, 2, -10, -10)), "INVALID_PARAM1"),
    (lambda f: f.pop(3), "INVALID_PARAM1"),                    # the square cut to 3 of 4
    (lambda f: f.__setitem__(7, fence_item(f[7].command, 0.0, -5, -5)), "INVALID_PARAM1"),
    (lambda f: f.__setitem__(8, square()[1]), "MAV_MISSION_UNSUPPORTED"),   # a waypoint
])
def test_a_fence_that_is_not_polygons_and_circles_is_refused_and_the_old_kept(
        vehicle_and_gcs, change, why):
    ep, gl = vehicle_and_gcs
    gm.upload(gl, a_fence(), mission_type=FENCE)
    bad = a_fence()
    change(bad)
    with pytest.raises(GroundError, match=why):
        gm.upload(gl, bad, mission_type=FENCE)
    assert len(ep.service.fence) == 9


def test_unsupported_command_is_refused_and_the_old_mission_kept(vehicle_and_gcs):
    ep, gl = vehicle_and_gcs
    gm.upload(gl, square())
    bad = square()
    bad[2] = gm.MissionItem(mavlink.MAV_CMD_DO_SET_RELAY, 6, (1, 1, 0, 0), 0, 0, 0)   # not PX4's either
    with pytest.raises(GroundError, match="MAV_MISSION_UNSUPPORTED"):
        gm.upload(gl, bad)
    assert len(ep.service.items) == 5 and ep.service.items[2].command == 16
    text = gl.wait_message("STATUSTEXT", 2.0).text
    assert text == "Mission refused: item 2 cmd 181 unsupported"   # which item, which command


def test_unsupported_frame_is_refused(vehicle_and_gcs):
    _, gl = vehicle_and_gcs
    bad = square()
    bad[1] = gm.MissionItem(mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_FRAME_BODY_FRD,
                            (0, 0, 0, 0), 0.001, 0.001, 5)
    with pytest.raises(GroundError, match="UNSUPPORTED_FRAME"):
        gm.upload(gl, bad)


def _raw_upload_start(gl, count):
    gl.conn.mav.mission_count_send(*gl.target, count, 0)
    return gl.wait_message("MISSION_REQUEST_INT", 2.0)


def _item(gl, seq, lat=47.3978, lon=8.5456):
    gl.conn.mav.mission_item_int_send(*gl.target, seq, 6, 16, 0, 1, 0, 0, 0, math.nan,
                                      int(lat * 1e7), int(lon * 1e7), 5.0, 0)


def test_a_repeated_item_is_a_retransmission_and_the_upload_completes(vehicle_and_gcs):
    ep, gl = vehicle_and_gcs
    _raw_upload_start(gl, 2)
    _item(gl, 0)
    assert gl.wait_message("MISSION_REQUEST_INT", 2.0).seq == 1
    _item(gl, 0)  # duplicate of the item just sent
    _item(gl, 1)
    ack = gl.wait_message("MISSION_ACK", 2.0)
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED and len(ep.service.items) == 2


def test_a_silent_ground_station_is_asked_again_then_cancelled(vehicle_and_gcs):
    ep, gl = vehicle_and_gcs
    _raw_upload_start(gl, 2)
    asks = 1
    while True:
        m = gl.wait_message(("MISSION_REQUEST_INT", "MISSION_ACK"), 3.0)
        if m.get_type() == "MISSION_ACK":
            break
        asks += 1
    assert asks == 1 + ep.service.retries  # the first request and every retry, each for seq 0
    assert m.type == mavlink.MAV_MISSION_OPERATION_CANCELLED
    assert ep.service.items == []


def test_too_many_items_are_refused_with_no_space(vehicle_and_gcs):
    _, gl = vehicle_and_gcs
    gl.conn.mav.mission_count_send(*gl.target, 60_000, 0)
    assert gl.wait_message("MISSION_ACK", 2.0).type == mavlink.MAV_MISSION_NO_SPACE


# --- The runner, stepped by hand ----------------------------------------------------------

def test_runner_walks_takeoff_waypoints_with_hold_and_land():
    from test_missions_flight import RunnerOnItems
    from vehicle.missions import Item

    gl_items = square(alt=5.0)
    run = RunnerOnItems([Item(k, 6, it.command, 1, *it.params, int(round(it.x * 1e7)),
                              int(round(it.y * 1e7)), it.z) for k, it in enumerate(gl_items)],
                        acceptance=0.25)
    assert run.start()
    assert run.update((0.0, 0.0, 0.0), 0.0, landed=True) == Takeoff(5.0)
    a = run.update((0.0, 0.0, -4.9), 1.0, landed=False)
    # degE7 coordinates resolve 1.1 cm of latitude: that is the tolerance.
    assert isinstance(a, Goto) and a.position == pytest.approx((5.0, 0.0, -5.0), abs=0.012)
    # Inside the 0.3 m radius: the 1 s hold starts, the item is not yet reached.
    assert isinstance(run.update((4.8, 0.0, -5.0), 2.0, landed=False), Goto)
    assert run.seq == 1
    b = run.update((4.8, 0.0, -5.0), 3.0, landed=False)
    assert run.seq == 2 and b.position == pytest.approx((5.0, 5.0, -5.0), abs=0.012)
    run.update((5.0, 5.0, -5.0), 4.0, landed=False)
    run.update((5.0, 5.0, -5.0), 5.0, landed=False)
    run.update((0.0, 5.0, -5.0), 6.0, landed=False)
    land = run.update((0.0, 5.0, -5.0), 7.0, landed=False)
    assert isinstance(land, Land) and math.isnan(land.north)
    assert run.update((0.0, 5.0, 0.0), 9.0, landed=True) == Done()
    assert run.reached == [0, 1, 2, 3, 4]


def test_mission_request_is_answered_with_mission_item_and_request_int_with_item_int(
        vehicle_and_gcs):
    """PX4 answers in kind (mavlink_mission.cpp, `_int_mode`): the float request gets the
    float item, lat/lon in degrees and the frame by its float name."""
    _, gl = vehicle_and_gcs
    gm.upload(gl, square())
    lat, lon = gm.local_to_global(HOME, 5, 0)
    gl.conn.mav.mission_request_send(*gl.target, 1, 0)
    m = gl.wait_message(("MISSION_ITEM", "MISSION_ITEM_INT"), 2.0)
    assert m.get_type() == "MISSION_ITEM"
    assert (m.seq, m.command, m.frame) == (1, 16, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT)
    assert (m.x, m.y, m.z) == pytest.approx((lat, lon, 5.0), abs=1e-5)
    gl.conn.mav.mission_request_int_send(*gl.target, 1, 0)
    m = gl.wait_message(("MISSION_ITEM", "MISSION_ITEM_INT"), 2.0)
    assert m.get_type() == "MISSION_ITEM_INT"
    assert (m.seq, m.frame) == (1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
    assert (m.x, m.y) == (round(lat * 1e7), round(lon * 1e7))


@pytest.mark.parametrize("send", [
    lambda gl: gl.conn.mav.mission_request_list_send(*gl.target, 77),
    lambda gl: gl.conn.mav.mission_count_send(*gl.target, 0, 77),
    lambda gl: gl.conn.mav.mission_count_send(*gl.target, 3, 77),
    lambda gl: gl.conn.mav.mission_request_int_send(*gl.target, 0, 77),
    lambda gl: gl.conn.mav.mission_clear_all_send(*gl.target, 77),
], ids=["request_list", "count_0", "count_3", "request_int", "clear_all"])
def test_an_unknown_mission_type_is_refused_unsupported(vehicle_and_gcs, send):
    ep, gl = vehicle_and_gcs
    gm.upload(gl, square())
    send(gl)
    m = gl.wait_message(("MISSION_ACK", "MISSION_COUNT", "MISSION_REQUEST_INT"), 2.0)
    assert m.get_type() == "MISSION_ACK"
    assert (m.type, m.mission_type) == (mavlink.MAV_MISSION_UNSUPPORTED, 77)
    text = gl.wait_message("STATUSTEXT", 2.0).text
    assert text == "Mission refused: mission_type 77 unknown"      # one STATUSTEXT
    assert len(ep.service.items) == 5                 # the mission is untouched

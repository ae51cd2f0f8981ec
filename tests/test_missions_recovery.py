"""What real ground stations do to the mission protocol beyond the happy path, over real UDP
(qa46): float MISSION_ITEMs (DroneKit), a fence with its return point (MAVProxy `fence load`),
ArduPilot's MISSION_WRITE_PARTIAL_LIST (MAVProxy `wp changealt`), a lost final ACK, items out
of sequence or of another type, a second client's upload, a clear while AUTO flies, rally
uploads."""
import math
import time

import numpy as np
import pytest
from pymavlink import mavutil

from gcs_tools import mission as gm
from served import Served, ground
from test_missions_protocol import HOME, FENCE, fence_item, square
from vehicle.geofence import Geofence
from vehicle.frames import LocalTangentPlane
from vehicle.missions import MissionService

mavlink = mavutil.mavlink


@pytest.fixture(params=["px4", "ardupilot"])
def personality(request):
    return request.param


@pytest.fixture
def served(personality):
    """(endpoint, ground link) of a MissionService as the personality's vehicle builds it."""
    ap = personality == "ardupilot"
    ep = Served(lambda conn: MissionService(
        conn, item_timeout=0.2, retries=2, ardupilot=ap,
        home=(lambda: HOME) if ap else None))
    gl = ground(ep)
    yield ep, gl
    gl.close()
    ep.close()


def _messages(gl, types, wall):
    """Every message of `types` within `wall` seconds."""
    out, deadline = [], time.monotonic() + wall
    while time.monotonic() < deadline:
        m = gl.conn.recv_match(type=list(types), blocking=True, timeout=0.05)
        if m is not None:
            out.append(m)
    return out


def _item_int(gl, seq, alt=5.0, mission_type=0, north=5.0):
    lat, lon = gm.local_to_global(HOME, north, 0.0)
    gl.conn.mav.mission_item_int_send(*gl.target, seq, 6, 16, 0, 1, 0, 0, 0, math.nan,
                                      round(lat * 1e7), round(lon * 1e7), alt, mission_type)


# -- 1. a float MISSION_ITEM answering our MISSION_REQUEST_INT ---------------------------------

def test_a_float_mission_item_answering_a_request_is_taken(served, personality):
    """PX4 switches to float mode for it, ArduPilot takes it and warns once (DroneKit's
    cmds.upload() sends only MISSION_ITEM)."""
    ep, gl = served
    texts = []

    def wait(name):
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            m = gl.conn.recv_match(type=[name, "STATUSTEXT"], blocking=True, timeout=0.1)
            if m is not None and m.get_type() == "STATUSTEXT":
                texts.append(m.text)
            elif m is not None:
                return m
        raise AssertionError(f"no {name}")
    gl.conn.mav.mission_count_send(*gl.target, 2, 0)
    for seq in (0, 1):
        assert wait("MISSION_REQUEST_INT").seq == seq
        gl.conn.mav.mission_item_send(*gl.target, seq, 3, 16, 0, 1, 0, 0, 0, 0,
                                      47.397742, 8.545594, 5.0 + seq, 0)
    ack = wait("MISSION_ACK")
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED
    # degE7 of the float32 degrees that travelled (float32 resolves 0.4 m of latitude here)
    x, y = round(float(np.float32(47.397742)) * 1e7), round(float(np.float32(8.545594)) * 1e7)
    assert (x, y) == (473977432, 85455942)
    assert [(it.frame, it.x, it.y, it.z) for it in ep.service.items] == [
        (3, x, y, 5.0), (3, x, y, 6.0)]
    texts += [m.text for m in _messages(gl, ["STATUSTEXT"], 0.5)]
    want = ["got MISSION_ITEM; GCS should send MISSION_ITEM_INT"] if personality == "ardupilot" \
        else []
    assert texts == want                  # ArduPilot warns once, not per item


# -- 2. the fence return point ------------------------------------------------------------------

def _fence_with_return_point():
    pin = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
    return ([fence_item(mavlink.MAV_CMD_NAV_FENCE_RETURN_POINT, 0, 1, 2)]
            + [fence_item(pin, 4, n, e) for n, e in ((-10, -10), (10, -10), (10, 10), (-10, 10))])


def test_a_fence_return_point_is_stored_downloaded_and_bounds_nothing(served):
    ep, gl = served
    gm.upload(gl, _fence_with_return_point(), mission_type=FENCE)
    back = gm.download(gl, mission_type=FENCE)
    assert [it.command for it in back] == [5000, 5001, 5001, 5001, 5001]
    lat, lon = gm.local_to_global(HOME, 1, 2)
    assert (back[0].x, back[0].y) == pytest.approx((lat, lon), abs=1e-7)
    fence = Geofence(LocalTangentPlane(*HOME))
    fence.load(ep.service.fence)
    assert len(fence.zones) == 1 and len(fence.zones[0].vertices) == 4   # the polygon alone


# -- 3. MISSION_WRITE_PARTIAL_LIST ---------------------------------------------------------------

def test_ardupilot_write_partial_list_replaces_the_items_asked_for(personality):
    ap = personality == "ardupilot"
    ep = Served(lambda conn: MissionService(conn, item_timeout=0.2, retries=2, ardupilot=ap))
    gl = ground(ep)
    try:
        gm.upload(gl, square(alt=5.0))
        gl.conn.mav.mission_write_partial_list_send(*gl.target, 2, 2, 0)
        got = _messages(gl, ["MISSION_REQUEST_INT", "MISSION_ACK"], 0.5)
        if not ap:          # PX4 does not implement it and ignores it
            assert got == [] and [it.z for it in ep.service.items] == [5.0] * 4 + [0.0]
            return
        assert got and {(m.get_type(), m.seq) for m in got} == {("MISSION_REQUEST_INT", 2)}
        _item_int(gl, 2, alt=8.0)
        assert gl.wait_message("MISSION_ACK", 2.0).type == mavlink.MAV_MISSION_ACCEPTED
        assert [it.z for it in ep.service.items] == [5.0, 5.0, 8.0, 5.0, 0.0]
        assert ep.service.generation == 1           # replaced in place: no new mission
        # MAVProxy's end is one past its last item: ArduPilot asks for item 5 too, which never
        # comes, and item 4 is in force from its arrival
        gl.conn.mav.mission_write_partial_list_send(*gl.target, 4, 5, 0)
        assert gl.wait_message("MISSION_REQUEST_INT", 2.0).seq == 4
        _item_int(gl, 4, alt=3.0)
        assert gl.wait_message("MISSION_REQUEST_INT", 2.0).seq == 5
        assert [it.z for it in ep.service.items] == [5.0, 5.0, 8.0, 5.0, 3.0]
        ack = gl.wait_message("MISSION_ACK", 3.0)                   # then timed out
        assert ack.type == mavlink.MAV_MISSION_OPERATION_CANCELLED
        assert [it.z for it in ep.service.items] == [5.0, 5.0, 8.0, 5.0, 3.0]
        assert gl.wait_message("STATUSTEXT", 2.0).text == "Mission upload timed out at item 5"
        gl.conn.mav.mission_write_partial_list_send(*gl.target, 3, 7, 0)   # past the end
        got = _messages(gl, ["MISSION_ACK", "STATUSTEXT"], 0.5)
        assert [m.text if m.get_type() == "STATUSTEXT" else m.type for m in got] == [
            "Flight plan update rejected", mavlink.MAV_MISSION_ERROR]      # ArduPilot's words
    finally:
        gl.close()
        ep.close()


def _partial_write(gl, seq, command, mission_type, params, north=0.0, east=0.0, alt=0.0):
    """One item rewritten by MISSION_WRITE_PARTIAL_LIST; the MISSION_ACK and texts that follow."""
    gl.conn.mav.mission_write_partial_list_send(*gl.target, seq, seq, mission_type)
    assert gl.wait_message("MISSION_REQUEST_INT", 2.0).seq == seq
    lat, lon = gm.local_to_global(HOME, north, east)
    frame = mavlink.MAV_FRAME_GLOBAL if mission_type == FENCE else 6
    gl.conn.mav.mission_item_int_send(*gl.target, seq, frame, command, 0, 1, *params,
                                      round(lat * 1e7), round(lon * 1e7), alt, mission_type)
    return _messages(gl, ["MISSION_ACK", "STATUSTEXT"], 0.5)


def test_ardupilot_partial_write_refuses_a_fence_a_full_upload_would_refuse():
    """Review: item 0 of a 3-vertex inclusion polygon rewritten as a circle was stored, leaving
    a circle and a 2-vertex "polygon" that Geofence.load took; the whole list is checked now."""
    pin = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
    ep = Served(lambda conn: MissionService(conn, item_timeout=0.2, retries=2, ardupilot=True))
    gl = ground(ep)
    try:
        gm.upload(gl, [fence_item(pin, 3, n, e) for n, e in ((0, 0), (10, 0), (0, 10))],
                  mission_type=FENCE)
        before = list(ep.service.fence)
        got = _partial_write(gl, 0, mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, FENCE,
                             (20.0, 0.0, 0.0, 0.0))
        acks = [m.type for m in got if m.get_type() == "MISSION_ACK"]
        texts = [m.text for m in got if m.get_type() == "STATUSTEXT"]
        assert acks == [mavlink.MAV_MISSION_INVALID_PARAM1], (acks, texts)
        # the vertices after it no longer make a polygon (the text in two chunks)
        assert "".join(texts) == ("Mission refused: fence item 1: 3 vertices (3.., within "
                                  "the list)"), texts
        assert ep.service.fence == before                           # the fence stays
        # a rewrite that keeps the fence whole is taken: a vertex moved
        got = _partial_write(gl, 2, pin, FENCE, (3.0, 0.0, 0.0, 0.0), north=0, east=12)
        assert [m.type for m in got if m.get_type() == "MISSION_ACK"] == [
            mavlink.MAV_MISSION_ACCEPTED]
        assert ep.service.fence[2].y != before[2].y
    finally:
        gl.close()
        ep.close()


def test_ardupilot_partial_write_refuses_a_do_jump_loop_left_without_a_waypoint():
    """Review: the only waypoint inside a DO_JUMP loop rewritten as a DO_* command was stored;
    the DO_JUMP after it is checked again now, as a full upload checks it."""
    items = square(alt=5.0)                              # takeoff, 3 waypoints, land
    items.insert(3, gm.MissionItem(mavlink.MAV_CMD_DO_JUMP, 6, (2.0, 1.0, 0, 0), 0, 0, 0))
    ep = Served(lambda conn: MissionService(conn, item_timeout=0.2, retries=2, ardupilot=True))
    gl = ground(ep)
    try:
        gm.upload(gl, items)                             # DO_JUMP 3 -> 2: waypoint 2 the loop
        before = [(it.command, it.z) for it in ep.service.items]
        got = _partial_write(gl, 2, mavlink.MAV_CMD_DO_CHANGE_SPEED, 0, (1.0, 3.0, -1.0, 0.0))
        acks = [m.type for m in got if m.get_type() == "MISSION_ACK"]
        texts = [m.text for m in got if m.get_type() == "STATUSTEXT"]
        assert acks == [mavlink.MAV_MISSION_INVALID_PARAM1], (acks, texts)
        assert texts == ["Mission refused: DO_JUMP 3->2: no waypoint in loop"], texts
        assert [(it.command, it.z) for it in ep.service.items] == before
    finally:
        gl.close()
        ep.close()


# -- 4. a lost final ACK, items out of sequence or of another type ---------------------------

def test_the_last_item_sent_again_after_the_ack_is_acked_again(served):
    """PX4: "the GCS did not receive the last ack and sent the same item again"."""
    ep, gl = served
    gl.conn.mav.mission_count_send(*gl.target, 2, 0)
    for seq in (0, 1):
        assert gl.wait_message("MISSION_REQUEST_INT", 2.0).seq == seq
        _item_int(gl, seq)
    assert gl.wait_message("MISSION_ACK", 2.0).type == mavlink.MAV_MISSION_ACCEPTED
    _item_int(gl, 1)
    got = _messages(gl, ["MISSION_ACK", "MISSION_REQUEST_INT"], 0.5)
    assert [(m.get_type(), m.type) for m in got] == [("MISSION_ACK", mavlink.MAV_MISSION_ACCEPTED)]
    assert len(ep.service.items) == 2 and ep.service.generation == 1


def test_an_item_out_of_sequence_is_ignored_and_the_request_sent_again(served):
    ep, gl = served
    gl.conn.mav.mission_count_send(*gl.target, 2, 0)
    assert gl.wait_message("MISSION_REQUEST_INT", 2.0).seq == 0
    _item_int(gl, 1)                           # not the one asked for
    m = gl.wait_message(("MISSION_REQUEST_INT", "MISSION_ACK"), 2.0)
    assert (m.get_type(), m.seq) == ("MISSION_REQUEST_INT", 0)      # asked again
    _item_int(gl, 0)
    assert gl.wait_message("MISSION_REQUEST_INT", 2.0).seq == 1
    _item_int(gl, 1)
    assert gl.wait_message("MISSION_ACK", 2.0).type == mavlink.MAV_MISSION_ACCEPTED
    assert len(ep.service.items) == 2


def test_an_item_of_another_mission_type_gets_mission_error_and_the_upload_goes_on(served):
    ep, gl = served
    gl.conn.mav.mission_count_send(*gl.target, 1, 0)
    assert gl.wait_message("MISSION_REQUEST_INT", 2.0).seq == 0
    _item_int(gl, 0, mission_type=FENCE)
    ack = gl.wait_message("MISSION_ACK", 2.0)
    assert (ack.type, ack.mission_type) == (mavlink.MAV_MISSION_ERROR, 0)     # PX4's answer
    _item_int(gl, 0)
    assert gl.wait_message("MISSION_ACK", 2.0).type == mavlink.MAV_MISSION_ACCEPTED
    assert len(ep.service.items) == 1 and ep.service.fence == []


# -- 5. a second client's MISSION_COUNT ----------------------------------------------------------

def test_a_second_clients_count_is_refused_busy_and_the_first_upload_goes_on(served):
    ep, a = served
    b = ground(ep, source_system=246)
    try:
        a.conn.mav.mission_count_send(*a.target, 2, 0)
        assert a.wait_message("MISSION_REQUEST_INT", 2.0).seq == 0
        b.conn.mav.mission_count_send(*b.target, 3, 0)
        ack = b.wait_message("MISSION_ACK", 2.0)
        assert ack.type == mavlink.MAV_MISSION_ERROR and ack.target_system == 246
        assert b.wait_message("STATUSTEXT", 2.0).text == \
            "Mission refused: busy with another client's upload"
        _item_int(a, 0)
        assert a.wait_message("MISSION_REQUEST_INT", 2.0).seq == 1
        _item_int(a, 1)
        assert a.wait_message("MISSION_ACK", 2.0).type == mavlink.MAV_MISSION_ACCEPTED
        assert len(ep.service.items) == 2
    finally:
        b.close()


# -- 7. a clear while AUTO flies the mission ---------------------------------------------------

def test_ardupilot_refuses_a_clear_while_the_mission_runs_px4_clears(served, personality):
    ep, gl = served
    gm.upload(gl, square())
    ep.service.set_state(mavlink.MISSION_STATE_ACTIVE, True)      # as the commander says in AUTO
    gl.conn.mav.mission_clear_all_send(*gl.target, 0)
    ack = gl.wait_message("MISSION_ACK", 2.0)
    if personality == "ardupilot":            # AP_Mission::clear() while MISSION_RUNNING
        assert ack.type == mavlink.MAV_MISSION_ERROR and len(ep.service.items) == 5
        assert gl.wait_message("STATUSTEXT", 2.0).text == \
            "Mission refused: mission running in AUTO"
        ep.service.set_state(mavlink.MISSION_STATE_PAUSED, False)    # out of AUTO: cleared
        gl.conn.mav.mission_clear_all_send(*gl.target, 0)
        ack = gl.wait_message("MISSION_ACK", 2.0)
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED and ep.service.items == []


# -- 8. rally points -----------------------------------------------------------------------------

def test_a_rally_upload_is_refused_saying_rally_points_are_not_supported(served):
    _, gl = served
    gl.conn.mav.mission_count_send(*gl.target, 1, mavlink.MAV_MISSION_TYPE_RALLY)
    assert gl.wait_message("MISSION_ACK", 2.0).type == mavlink.MAV_MISSION_UNSUPPORTED
    assert gl.wait_message("STATUSTEXT", 2.0).text == \
        "Mission refused: rally points not supported here"

"""GroundLink (gcs_tools/link.py) on a link left unread, as a test that sleeps leaves it: its
socket's receive buffer fills within half a second at speedup 5 (about 660 frames) and the
kernel drops what the vehicle sends next. Real vehicle processes over loopback UDP."""
from __future__ import annotations

import time

import pytest
from pymavlink import mavutil

from gcs_tools.link import GroundLink
from gcs_tools.fly import home_of
from gcs_tools.mission import MissionItem, download, local_to_global, upload

pytestmark = pytest.mark.serial   # dev.py test runs it alone (see pyproject.toml)

mavlink = mavutil.mavlink

IDLE_S = 1.0        # wall s unread: twice what fills the buffer at speedup 5


def _connected(v) -> GroundLink:
    """A GroundLink of the test's own on the vehicle's API link."""
    gl = GroundLink.connect(v.pymavlink_url)
    gl.wait_heartbeat()
    gl.wait_health()
    return gl


def test_state_after_the_link_sat_unread_is_the_vehicle_state_now(sitl):
    v = sitl(speedup=5)
    with _connected(v) as gl:
        assert abs(gl.position_ned()[2]) < 0.1
        gl.arm()
        gl.takeoff()
        time.sleep(4.0)     # 20 simulated s: the climb to MIS_TAKEOFF_ALT 2.5 m is over
        north, east, down = gl.position_ned()
        assert abs(-down - 2.5) < 0.1           # not the buffer's frames from the takeoff
        assert abs(gl.msg("LOCAL_POSITION_NED").vz) < 0.1
        assert gl.mode == "LOITER" and gl.armed
        assert gl.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR
        time.sleep(IDLE_S)
        assert gl.param_get("MIS_TAKEOFF_ALT") == 2.5


def test_requests_after_the_link_sat_unread_are_answered_at_the_first_try(sitl):
    v = sitl(speedup=5)
    with _connected(v) as gl:
        lat, lon = local_to_global(home_of(gl), 5.0, 0.0)
        items = [MissionItem(mavlink.MAV_CMD_NAV_WAYPOINT, x=lat, y=lon, z=3.0)]
        for _ in range(2):      # each answer could slip through a gap: not all eight
            time.sleep(IDLE_S)
            assert gl.command(mavlink.MAV_CMD_REQUEST_MESSAGE,
                              mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, retries=0).accepted
            time.sleep(IDLE_S)
            assert gl.param_get("MIS_TAKEOFF_ALT", retries=0) == 2.5
            time.sleep(IDLE_S)
            upload(gl, items, retries=0)
            time.sleep(IDLE_S)
            got = download(gl, retries=0)
            assert [(round(it.x * 1e7), round(it.y * 1e7), it.z) for it in got] == \
                [(round(lat * 1e7), round(lon * 1e7), 3.0)]


def test_a_state_read_keeps_the_messages_it_takes_in_for_poll(sitl):
    v = sitl(speedup=5)
    with _connected(v) as gl:
        seqs = []
        t_end = time.monotonic() + 2.0
        while time.monotonic() < t_end:
            gl.armed, gl.position_ned()         # each takes in what is queued
            m = gl.poll()
            if m is not None and m.get_srcComponent() == 1:
                seqs.append(m.get_seq())
        assert len(seqs) > 1000                 # 2 s at speedup 5: about 1500 frames
        assert all((b - a) % 256 == 1 for a, b in zip(seqs, seqs[1:]))   # none skipped


def test_a_state_read_that_waits_after_a_loss_keeps_the_stream_ticking(sitl):
    v = sitl(speedup=5)
    with _connected(v) as gl:
        gl.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        gl.wait_message("AUTOPILOT_VERSION")
        ticks = []
        gl.streaming(lambda: ticks.append(time.monotonic()))
        time.sleep(IDLE_S)      # frames lost: a read waits for a newer message of its type
        t0 = time.monotonic()
        assert gl.msg("AUTOPILOT_VERSION") is not None      # sent once: waits it out
        waited = time.monotonic() - t0
        assert 0.1 < waited < 1.0       # REFRESH_SIM 1 simulated s: 0.2 wall s
        assert len(ticks) > 10          # offboard setpoints go on meanwhile
        assert t0 <= ticks[0] and ticks[-1] - ticks[0] > 0.1


# MAVLink 2 carries a text longer than 50 characters in STATUSTEXT chunks (id != 0, chunk_seq;
# a chunk shorter than 50 ends it): last_text() gave the last chunk, ' setpoints only)'.
def test_a_chunked_statustext_is_kept_as_one_line(sitl):
    v = sitl(speedup=5)
    gl = v.link
    before = len(gl.statustexts)
    gl.conn.mav.set_attitude_target_send(0, *gl.target, 0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                         0.5)
    whole = ("Offboard setpoint refused: SET_ATTITUDE_TARGET unsupported (position, velocity, "
             "acceleration and yaw setpoints only)")
    chunks = []
    t_end = time.monotonic() + 10.0
    while whole not in gl.statustexts and time.monotonic() < t_end:
        m = gl.poll()
        if m is not None and m.get_type() == "STATUSTEXT" and m.id != 0:
            chunks.append((m.id, m.chunk_seq, m.text))
    assert [seq for _, seq, _ in chunks] == [0, 1, 2]       # it did come in three chunks
    assert "".join(text for _, _, text in chunks) == whole
    assert gl.last_text() == whole
    assert gl.statustexts[before:] == [whole]

"""PX4 SITL's ports and identities: GCS link 18570+N -> 14550-style remote, API link 14580+N ->
14540+N, sysid 1+N, and each link answering whoever sends to it."""
import socket
import time

from pymavlink.dialects.v20 import common as mavlink

from vehicle.ports import DISTINCT_SYSIDS, LAYOUT, gcs_remote, instance_ports


def _listen(port=0):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", port))
    s.settimeout(0.5)
    return s


def _messages(sock, wall=15.0, want="HEARTBEAT", also=(), ready=False):
    """The first `want` (and each type in `also`) received on sock: (msg, addr) [, dict]."""
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    found = {}
    end = time.monotonic() + wall
    while time.monotonic() < end:
        try:
            data, addr = sock.recvfrom(65535)
        except socket.timeout:
            continue
        for m in parser.parse_buffer(data) or []:
            if ready and m.get_type() == "HEARTBEAT" and \
                    m.system_status == mavlink.MAV_STATE_BOOT:
                continue
            if m.get_type() in (want, *also) and m.get_type() not in found:
                found[m.get_type()] = (m, addr)
        if all(t in found for t in (want, *also)):
            return (found[want], found) if also else found[want]
    raise AssertionError(f"no {want} {also} within {wall} s (got {sorted(found)})")


def test_gcs_and_api_links_use_px4_ports_and_answer_whoever_sends(start_vehicle):
    gcs = _listen()                       # stands in for QGC's 14550
    gcs_port = gcs.getsockname()[1]
    v = start_vehicle("--gcs-remote", f"127.0.0.1:{gcs_port}", client=False)
    ports = instance_ports(v.instance)
    api = _listen(ports.api_remote)       # MAVSDK's udpin://:14540+N (the layout's from 10 on)
    hb, addr = _messages(gcs)
    assert addr == ("127.0.0.1", 18570 + v.instance)
    assert hb.get_srcSystem() == 1 + v.instance and hb.get_srcComponent() == 1
    hb, addr = _messages(api, ready=True)
    assert addr == ("127.0.0.1", ports.api_bind)
    assert hb.get_srcSystem() == 1 + v.instance

    # A client nobody configured talks to the GCS port and is answered there.
    other = _listen()
    packer = mavlink.MAVLink(None, srcSystem=200, srcComponent=190)
    other.sendto(packer.command_long_encode(v.sysid, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                            mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                            0, 0, 0, 0, 0, 0).pack(packer),
                 ("127.0.0.1", 18570 + v.instance))
    (ack, addr), found = _messages(other, want="COMMAND_ACK", also=("AUTOPILOT_VERSION",))
    assert ack.command == mavlink.MAV_CMD_REQUEST_MESSAGE and ack.target_system == 200
    assert addr == ("127.0.0.1", 18570 + v.instance)
    av, _ = found["AUTOPILOT_VERSION"]
    assert av.get_srcSystem() == v.sysid
    for sock in (gcs, api, other):
        sock.close()


def test_two_instances_fly_side_by_side_with_their_own_sysid(start_vehicle):
    a = start_vehicle()
    b = start_vehicle()
    assert a.instance != b.instance
    for v in (a, b):
        hb = v.wait_ready()
        assert hb.get_srcSystem() == 1 + v.instance


def test_message_intervals_are_per_link(start_vehicle):
    """MAVSDK slowing a stream on the API link leaves QGC's GCS link at the default rate."""
    gcs = _listen()
    v = start_vehicle("--gcs-remote", f"127.0.0.1:{gcs.getsockname()[1]}")
    v.mav.mav.command_long_send(v.sysid, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                mavlink.MAVLINK_MSG_ID_ATTITUDE, -1, 0, 0, 0, 0, 0)
    ack = v.mav.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
    assert ack is not None and (ack.command, ack.result) == (
        mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_RESULT_ACCEPTED)
    time.sleep(0.3)                                  # 3 s of simulated time
    while v.mav.recv_match(blocking=False) is not None:
        pass                                         # drop what was queued before the change
    api_types = set()
    end = time.monotonic() + 0.5
    while time.monotonic() < end:
        m = v.mav.recv_match(blocking=True, timeout=0.1)
        if m is not None:
            api_types.add(m.get_type())
    assert "LOCAL_POSITION_NED" in api_types and "ATTITUDE" not in api_types
    (att, _), _ = _messages(gcs, want="ATTITUDE", also=("LOCAL_POSITION_NED",))
    assert att.get_srcSystem() == v.sysid
    gcs.close()


def test_the_gcs_remote_rule_is_14550_for_distinct_sysids_and_a_given_remote_always():
    assert gcs_remote(0) == gcs_remote(DISTINCT_SYSIDS - 1) == ("127.0.0.1", 14550)
    assert gcs_remote(DISTINCT_SYSIDS) is None and gcs_remote(700, LAYOUT) is None
    assert gcs_remote(700, ("127.0.0.1", 14750)) == ("127.0.0.1", 14750)
    assert gcs_remote(3, None) is None

"""Issue 8 §2 as regression tests: the link answers its peers, not whoever spoke last.

Each test runs an in-process vehicle at --speedup 10 on real loopback sockets and talks to its
API link from several UDP source ports. The default remote is off, so a socket receives only
what the vehicle chose to send to it.
"""
import math

import pytest

from conftest import LOITER
from inproc import InProcVehicle, Peer, of_type
from vehicle.limits import FORCE_ARM_MAGIC as FORCE_MAGIC
from vehicle.link import MAX_PEERS, mavlink
from vehicle.ports import instance_ports


@pytest.fixture
def vehicle():
    v = InProcVehicle()
    yield v
    v.stop()


def peers(v):
    return set(v.link.peers)


def stranger_frames(stranger: Peer) -> dict:
    """Frames a stranger might send: each parsed as valid MAVLink by the old link."""
    hb = stranger.mav.heartbeat_encode(6, 8, 0, 0, 0)
    v1 = mavlink.MAVLink(None, srcSystem=77, srcComponent=1)
    mav1 = hb.pack(v1, force_mavlink1=True)
    keyed = mavlink.MAVLink(None, srcSystem=77, srcComponent=1)
    keyed.signing.secret_key, keyed.signing.sign_outgoing = bytes(range(32)), True
    signed = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(keyed)
    # msgid 60000 is in no dialect: pymavlink returns UNKNOWN_60000 without a CRC check.
    unknown = bytes([0xFD, 1, 0, 0, 0, 77, 1]) + (60000).to_bytes(3, "little") + b"\x00\x00\x00"
    return {"heartbeat": stranger.frame(hb), "mavlink1": mav1, "random key": signed,
            "unknown id": unknown}


def test_no_strangers_frame_takes_the_stream(vehicle):
    client = Peer(vehicle)
    client.heartbeat()
    client.wait(lambda m: m.get_type() == "HEARTBEAT", what="first heartbeat")
    stranger = Peer(vehicle, sysid=77)
    for name, frame in stranger_frames(stranger).items():
        stranger.send_raw(frame)
        client.drain()
        # the client keeps its stream: at least 3 more heartbeats (3 simulated seconds)
        beats = 0
        while beats < 3:
            client.wait(lambda m: m.get_type() == "HEARTBEAT", what=f"heartbeat after {name}")
            beats += 1
    assert client.addr in peers(vehicle)
    stranger.close()
    client.close()


def test_unknown_id_frame_with_zero_crc_makes_no_peer(vehicle):
    stranger = Peer(vehicle, sysid=77)
    bad0 = vehicle.link.rx_bad
    for _ in range(20):
        stranger.send_raw(stranger_frames(stranger)["unknown id"])
    stranger.pump(1.0)
    assert stranger.datagrams == 0
    assert stranger.addr not in peers(vehicle)
    assert vehicle.link.rx_bad - bad0 == 20
    stranger.close()


def test_the_ack_goes_to_the_asker_when_a_stranger_speaks_right_after(vehicle):
    client, stranger = Peer(vehicle), Peer(vehicle, sysid=77)
    client.heartbeat()
    client.wait(lambda m: m.get_type() == "HEARTBEAT")
    for k in range(20):
        client.command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE)
        stranger.heartbeat()            # lands in the same receive batch
    got = client.pump(1.5) + client.got
    stranger.pump(0.2)
    acks = of_type(client.got, "COMMAND_ACK")
    assert len(acks) == 20
    assert of_type(client.got, "MESSAGE_INTERVAL")[:1] and \
        len(of_type(client.got, "MESSAGE_INTERVAL")) == 20
    assert of_type(stranger.got, "COMMAND_ACK") == []
    assert of_type(stranger.got, "MESSAGE_INTERVAL") == []
    assert got
    # the stranger spoke valid MAVLink, so it is a peer too and gets the streams
    assert of_type(stranger.got, "ATTITUDE")
    client.close()
    stranger.close()


def test_a_ninth_address_is_answered_but_gets_no_stream(vehicle):
    socks = [Peer(vehicle, sysid=100 + i) for i in range(MAX_PEERS + 1)]
    for p in socks[:MAX_PEERS]:
        p.heartbeat()
    socks[0].wait(lambda m: m.get_type() == "HEARTBEAT")
    late = socks[-1]
    late.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    late.pump(1.0)
    for p in socks[:MAX_PEERS]:
        p.pump(0.1)
        assert of_type(p.got, "ATTITUDE"), p.addr
    assert [m.result for m in of_type(late.got, "COMMAND_ACK")] == [mavlink.MAV_RESULT_ACCEPTED]
    assert len(of_type(late.got, "AUTOPILOT_VERSION")) == 1
    assert of_type(late.got, "ATTITUDE") == []
    assert vehicle.link.peers_refused >= 1
    for p in socks:
        p.close()


def test_a_silent_peer_expires_after_COM_DL_LOSS_T_and_the_talker_keeps_its_stream():
    v = InProcVehicle(params={"COM_DL_LOSS_T": 1.0})
    try:
        silent, talker = Peer(v), Peer(v, sysid=246)
        silent.heartbeat()
        talker.heartbeat()
        silent.wait(lambda m: m.get_type() == "ATTITUDE")
        # WALL_HOLD (3 s of wall time) and COM_DL_LOSS_T (1 s simulated) both pass
        for _ in range(8):
            talker.heartbeat()
            talker.pump(0.5)
        silent.drain()
        talker.drain()
        silent.pump(0.5)
        talker.pump(0.5)
        assert silent.addr not in peers(v)
        assert of_type(silent.got, "ATTITUDE") == []
        assert of_type(talker.got, "ATTITUDE")
    finally:
        v.stop()


def test_a_spoofed_param_request_list_stays_within_the_budget():
    budget = 5000.0
    v = InProcVehicle(params={"MAV_1_RATE": budget})
    try:
        client = Peer(v)
        client.heartbeat()
        client.wait(lambda m: m.get_type() == "HEARTBEAT")
        spoofers = [Peer(v, sysid=90 + i) for i in range(5)]
        b0, t0 = v.link.tx_bytes, v.t
        for _ in range(40):
            for s in spoofers:
                s.send(s.mav.param_request_list_encode(v.sysid, 1))
        client.pump(2.0)
        spent, dt = v.link.tx_bytes - b0, v.t - t0
        table = len(v.v.table)
        received = sum(s.bytes for s in [*spoofers]) + sum(1 for _ in spoofers)
        # 200 requests of 14 bytes would buy 200 x table x ~37 B if answered at once
        assert dt > 5.0
        assert spent <= budget * dt + budget * 0.5, (spent, dt)
        assert received < 200 * table * 37 / 4
        # the client still fetches every parameter, paced
        for s in spoofers:
            s.close()
        client.drain()
        client.send(client.mav.param_request_list_encode(v.sysid, 1))
        names = set()
        for _ in range(600):                  # 60 s of wall time at most
            names |= {m.param_id for m in of_type(client.pump(0.1), "PARAM_VALUE")}
            if len(names) == table:
                break
        assert len(names) == table
        client.close()
    finally:
        v.stop()


def test_a_request_answered_while_a_parameter_list_drains_is_not_dropped():
    """QGC asks for every parameter and for the mission at connect. The long list drains the
    reply credit as it is sent; a MISSION_REQUEST_LIST handled meanwhile had its
    MISSION_COUNT dropped as over budget, and a client that asks once waited for it in vain
    (the CI failure of test_mavsdk_and_a_qgc_style_client_share_the_api_link on a loaded
    machine, where the two requests fall in different ticks)."""
    v = InProcVehicle(params={"MAV_1_RATE": 5000.0})     # the list takes about 4 s
    try:
        qgc = Peer(v, sysid=255, compid=190)
        qgc.heartbeat()
        qgc.wait(lambda m: m.get_type() == "HEARTBEAT")
        qgc.send(qgc.mav.param_request_list_encode(v.sysid, 1))
        qgc.wait(lambda m: m.get_type() == "PARAM_VALUE", what="the list draining")
        qgc.pump(0.1)
        dropped = v.link.tx_over_budget
        t0 = v.t
        qgc.send(qgc.mav.mission_request_list_encode(v.sysid, 1, 0))
        got = qgc.pump(1.0)                                  # 10 simulated s at 10x
        counts = [m.count for m in of_type(got, "MISSION_COUNT")]
        assert counts == [0], (counts, v.t - t0)
        assert v.link.tx_over_budget == dropped
        assert len(of_type(got, "PARAM_VALUE")) > 0          # and the list went on
    finally:
        v.stop()


def test_a_rate_bomb_stays_within_the_budget_and_the_interval_is_answered_honestly():
    budget = 20000.0
    v = InProcVehicle(params={"MAV_1_RATE": budget})
    try:
        client = Peer(v)
        client.heartbeat()
        client.wait(lambda m: m.get_type() == "HEARTBEAT")
        ids = [s.msg_id for s in v.v.telemetry.streams]
        for msg_id in ids[:-1]:
            client.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1)
        # The bomb's replies take the link's credit (what does not fit is dropped and
        # counted, by design); when it is back the last SET is answered once, with what is in
        # force after it. Sent with the bomb, its answer was dropped in 1 run of 6.
        client.pump(1.0)
        client.drain()
        last = ids[-1]
        client.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, last, 1)
        client.wait(lambda m: m.get_type() == "MESSAGE_INTERVAL" and m.message_id == last,
                    what="the last SET_MESSAGE_INTERVAL's MESSAGE_INTERVAL")
        client.pump(0.5)
        answered = [m.interval_us for m in of_type(client.got, "MESSAGE_INTERVAL")
                    if m.message_id == last]
        assert len(answered) == 1
        att = mavlink.MAVLINK_MSG_ID_ATTITUDE
        in_force = {}
        for msg_id in (last, att):
            client.drain()
            client.command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, msg_id)
            in_force[msg_id] = client.wait(lambda m: m.get_type() == "MESSAGE_INTERVAL"
                                           and m.message_id == msg_id).interval_us
        assert in_force[last] == answered[0]
        assert in_force[att] > 10_000      # 1 us asked, 100 Hz possible: scaled down
        b0, t0 = v.link.tx_bytes, v.t
        client.drain()
        window = client.pump(3.0)
        spent, dt = v.link.tx_bytes - b0, v.t - t0
        assert dt > 10.0
        assert spent / dt <= budget
        # ATTITUDE arrives at the interval in force (within 20 %), not 100 Hz
        times = [m.time_boot_ms for m in of_type(window, "ATTITUDE")]
        measured = (times[-1] - times[0]) * 1000 / (len(times) - 1)
        assert abs(measured / in_force[att] - 1) < 0.2
        client.close()
    finally:
        v.stop()


def test_broadcast_mode_change_and_force_disarm_are_ignored_but_520_is_answered(vehicle):
    client, stranger = Peer(vehicle), Peer(vehicle, sysid=77)
    client.heartbeat()
    client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    nan = math.nan
    client.command(mavlink.MAV_CMD_NAV_TAKEOFF, nan, nan, nan, nan, nan, nan, nan)
    client.wait(lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == LOITER, wall=30)
    stranger.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, target=0)          # OFFBOARD
    stranger.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE_MAGIC, target=0)
    stranger.send(stranger.mav.set_mode_encode(0, 1, 6 << 16))
    stranger.command(mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1, target=0)
    stranger.wait(lambda m: m.get_type() == "AUTOPILOT_VERSION")
    stranger.pump(0.5)
    acks = [(m.command, m.result) for m in of_type(stranger.got, "COMMAND_ACK")]
    assert acks == [(mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, mavlink.MAV_RESULT_ACCEPTED)]
    client.drain()
    hb = client.wait(lambda m: m.get_type() == "HEARTBEAT")
    assert hb.custom_mode == LOITER
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    client.close()
    stranger.close()


def test_mission_retries_go_to_the_uploader_and_a_strangers_item_does_not_break_it(vehicle):
    client, stranger = Peer(vehicle), Peer(vehicle, sysid=77)
    client.heartbeat()
    client.wait(lambda m: m.get_type() == "HEARTBEAT")
    client.send(client.mav.mission_count_encode(vehicle.sysid, 1, 2, 0))
    first = client.wait(lambda m: m.get_type() == "MISSION_REQUEST_INT")
    assert first.seq == 0
    stranger.heartbeat()
    # a stranger's item with the wrong sequence number would have cancelled the upload
    stranger.send(stranger.mav.mission_item_int_encode(vehicle.sysid, 1, 1, 3, 16, 0, 1, 0, 0,
                                                       0, 0, 473977690, 85455940, 3.0, 0))
    # no answer: the item request is repeated after item_timeout (1.5 wall s), to the client
    retry = client.wait(lambda m: m.get_type() == "MISSION_REQUEST_INT", wall=5.0)
    assert retry.seq == 0
    for seq in range(2):
        client.send(client.mav.mission_item_int_encode(
            vehicle.sysid, 1, seq, 3, 16, 0, 1, 0, 0, 0, 0, 473977690 + seq, 85455940, 3.0, 0))
        if seq == 0:
            client.wait(lambda m: m.get_type() == "MISSION_REQUEST_INT" and m.seq == 1)
    ack = client.wait(lambda m: m.get_type() == "MISSION_ACK")
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED
    assert len(vehicle.v.missions.items) == 2
    stranger.pump(0.2)
    assert [m for m in stranger.got if m.get_type().startswith("MISSION_")
            and m.get_type() != "MISSION_CURRENT"] == []
    client.close()
    stranger.close()


@pytest.mark.slow
def test_mavsdk_and_a_qgc_style_client_share_the_api_link():
    """MAVSDK (udpin on the default remote, the API client port) arms and takes off while a QGC-style
    pymavlink client on another port downloads every parameter and the mission."""
    pytest.importorskip("mavsdk")
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.telemetry import Telemetry

    from conftest import poll

    v = InProcVehicle(api_remote_off=False, params={"COM_DL_LOSS_T": 60.0})
    m = None
    qgc = Peer(v, sysid=255, compid=190)
    try:
        m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        m.add_any_connection(f"udpin://127.0.0.1:{instance_ports(v.instance).api_remote}")
        system = m.first_autopilot(20.0)
        assert system is not None
        tel, action = Telemetry(system), Action(system)
        poll(tel.health_all_ok, 60, "health_all_ok")
        qgc.heartbeat()
        qgc.send(qgc.mav.param_request_list_encode(v.sysid, 1))
        qgc.send(qgc.mav.mission_request_list_encode(v.sysid, 1, 0))
        action.arm()
        action.takeoff()
        names = set()
        count = None
        for _ in range(300):
            got = qgc.pump(0.1)
            names |= {p.param_id for p in of_type(got, "PARAM_VALUE")}
            count = count or next((c.count for c in of_type(got, "MISSION_COUNT")), None)
            if len(names) == len(v.v.table) and count is not None:
                break
        assert len(names) == len(v.v.table)
        assert count == 0
        poll(lambda: tel.in_air() and -tel.position_velocity_ned().position.down_m > 2.0,
             60, "MAVSDK's takeoff")
        assert len(v.link.peers) == 2
    finally:
        if m is not None:
            m.destroy()
        qgc.close()
        v.stop()


def test_broadcast_param_set_is_ignored_but_a_broadcast_param_read_is_answered(vehicle):
    stranger = Peer(vehicle, sysid=77)
    before = vehicle.v.table["MIS_TAKEOFF_ALT"]
    stranger.send(stranger.mav.param_set_encode(0, 0, b"MIS_TAKEOFF_ALT", before + 1.0,
                                                mavlink.MAV_PARAM_TYPE_REAL32))
    stranger.send(stranger.mav.param_request_read_encode(0, 0, b"MIS_TAKEOFF_ALT", -1))
    got = stranger.wait(lambda m: m.get_type() == "PARAM_VALUE")
    assert got.param_value == pytest.approx(before)
    stranger.pump(0.3)
    assert len(of_type(stranger.got, "PARAM_VALUE")) == 1      # one answer only: the read
    assert vehicle.v.table["MIS_TAKEOFF_ALT"] == before
    stranger.close()

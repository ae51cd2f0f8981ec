"""`--personality ardupilot` over TCP, as ArduPilot SITL's SERIAL0..2 (5760/5762/5763+10i), and
the SRn_* stream rates. Raw TCP clients against an in-process vehicle test the framing and the
connection handling (bytes split anyhow, garbage, resets, a client that never reads, a
reconnect); pymavlink's and MAVProxy's own `tcp:` connections test what users type."""
from __future__ import annotations

import math
import socket
import struct
import time

import pytest
from pymavlink import mavutil

from inproc import InProcVehicle, Receiver
from vehicle.ports import MAX_SERIAL_INSTANCE, instance_ports, sysid_of
from vehicle.link import mavlink as mavlink2
from vehicle.personality import ARDUPILOT
from vehicle.tcp_link import TcpLink

mavlink = mavutil.mavlink


# -- the layout ------------------------------------------------------------------------------

def test_serial_ports_are_ardupilot_sitls_and_never_shared_between_instances():
    assert instance_ports(0).serial == (5760, 5762, 5763)
    assert instance_ports(13).serial == (5890, 5892, 5893)
    every = [p for n in range(MAX_SERIAL_INSTANCE + 1) for p in instance_ports(n).serial]
    assert MAX_SERIAL_INSTANCE == 5977
    assert len(every) == len(set(every)) == 3 * 5978
    assert max(every) == 5763 + 10 * 5977 == 65533
    assert instance_ports(MAX_SERIAL_INSTANCE + 1).serial == ()   # past 16 bits: none


# -- raw TCP clients against an in-process vehicle -------------------------------------------

class TcpClient(Receiver):
    """One TCP connection speaking MAVLink 2 with its own packer and robust parser; receives
    and waits as inproc's UDP Peer does (inproc.Receiver)."""

    def __init__(self, port: int, rcvbuf: int | None = None, sysid: int = 245):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        if rcvbuf is not None:          # before connect: the window is fixed small
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock.connect(("127.0.0.1", port))
        self.addr = self.sock.getsockname()
        self.mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=190)   # MAVLink 2
        self.parser = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True
        self.got: list = []
        self.datagrams = 0
        self.bytes = 0
        self.bad = 0

    def frame(self, msg) -> bytes:
        data = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return data

    def _recv(self) -> bytes:
        data = self.sock.recv(65536)
        if not data:
            raise ConnectionResetError("the vehicle closed the connection")
        return data


def _read_request(sysid: int, name: str, c: TcpClient) -> bytes:
    return c.frame(c.mav.param_request_read_encode(sysid, 1, name.encode(), -1))


def _param_value(name: str):
    return lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name


@pytest.fixture
def ardu():
    v = InProcVehicle(personality="ardupilot")
    yield v
    v.stop()


def _serial(v: InProcVehicle, k: int) -> TcpLink:
    lk = next(lk for lk in v.v.conn.links if lk.name == f"serial{k}")
    assert lk.port == instance_ports(v.instance).serial[k]
    return lk


def test_a_client_gets_streams_at_once_and_frames_are_taken_however_the_bytes_arrive(ardu):
    v = ardu
    serial0 = _serial(v, 0)
    c = TcpClient(serial0.port)
    try:
        # streams from the connect on, before the client says anything (pymavlink's
        # wait_heartbeat), as ArduPilot's TCP ports
        hb = c.wait(lambda m: m.get_type() == "HEARTBEAT", what="HEARTBEAT")
        assert hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        # one frame a byte at a time: it spans many reads of the vehicle
        for b in _read_request(v.sysid, "SR0_POSITION", c):
            c.sock.sendall(bytes([b]))
            time.sleep(0.002)
        assert c.wait(_param_value("SR0_POSITION")).param_value == 50
        # garbage (no magic byte in it), then two frames and a third split over two sends
        bad_before = serial0.rx_bad
        garbage = bytes(range(0x10, 0xF0)) * 2
        f1, f2, f3 = (_read_request(v.sysid, n, c)
                      for n in ("SR0_EXTRA1", "SR0_EXTRA2", "SR0_EXTRA3"))
        c.sock.sendall(garbage + f1 + garbage[:7] + f2 + f3[:5])
        time.sleep(0.05)
        c.sock.sendall(f3[5:])
        got = {}
        end = time.monotonic() + 20
        while len(got) < 3 and time.monotonic() < end:
            for m in c.pump(0.05):
                if m.get_type() == "PARAM_VALUE" and m.param_id.startswith("SR0_EXTRA"):
                    got[m.param_id] = m.param_value
        assert got == {"SR0_EXTRA1": 50, "SR0_EXTRA2": 10, "SR0_EXTRA3": 1}
        assert serial0.rx_bad > bad_before            # the garbage was counted, not taken
        # a stray magic byte claiming a 255-byte payload swallows what follows it up to that
        # length (as MAVLink's own parsers do); the parser then finds the next frame
        names = [f"SR{k}_{g.name}" for k in (0, 1, 2) for g in ARDUPILOT.stream_groups]
        frames = [_read_request(v.sysid, n, c) for n in names]
        c.sock.sendall(b"\xfd\xff\x00\x00" + b"".join(frames))
        swallowed = 255 + 12 + 2 - 4               # header and CRC of the bogus frame
        after = []
        at = 0
        for n, f in zip(names, frames):
            if at >= swallowed:
                after.append(n)
            at += len(f)
        assert len(after) >= 3                     # the test sends enough to see resync
        got = set()
        end = time.monotonic() + 20
        while not set(after) <= got and time.monotonic() < end:
            got |= {m.param_id for m in c.pump(0.05) if m.get_type() == "PARAM_VALUE"}
        assert set(after) <= got
    finally:
        c.close()


def _rst(sock: socket.socket) -> None:
    """Close with a reset (SO_LINGER 0), as a crashed client's kernel does."""
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    sock.close()


def test_a_client_reset_mid_frame_or_gone_is_dropped_and_a_new_one_is_served(ardu):
    v = ardu
    serial0 = _serial(v, 0)
    a = TcpClient(serial0.port)
    b = TcpClient(serial0.port)
    try:
        a.wait(lambda m: m.get_type() == "HEARTBEAT", what="HEARTBEAT on a")
        b.wait(lambda m: m.get_type() == "HEARTBEAT", what="HEARTBEAT on b")
        assert len(serial0.clients) == 2
        half = _read_request(v.sysid, "SR0_POSITION", b)
        b.sock.sendall(half[:9])                      # half a frame, then a reset
        _rst(b.sock)
        a.close()                                     # and one that just leaves
        end = time.monotonic() + 20
        while serial0.clients and time.monotonic() < end:
            time.sleep(0.05)
        assert serial0.clients == [] and serial0.dropped_clients == 2
        # a new client after both: served as the first was
        c = TcpClient(serial0.port)
        try:
            c.sock.sendall(_read_request(v.sysid, "SR0_POSITION", c))
            assert c.wait(_param_value("SR0_POSITION")).param_value == 50
            assert serial0.clients == [c.sock.getsockname()]
        finally:
            c.close()
        assert v.v.telemetry.build_errors == 0 and v.v.conn.handler_errors == 0
    finally:
        a.close()
        b.close()


def test_a_client_that_never_reads_never_holds_up_the_loop_and_is_dropped(ardu):
    v = ardu
    serial0 = _serial(v, 0)
    stalled = TcpClient(serial0.port, rcvbuf=4096)
    healthy = TcpClient(serial0.port)
    try:
        healthy.wait(lambda m: m.get_type() == "HEARTBEAT", what="HEARTBEAT")
        # the streams ArduCopter sends only on request too, at PX4's rates: the stalled
        # client's buffers fill sooner (SET_MESSAGE_INTERVAL is per link: both get them)
        for name, hz in (("ATTITUDE_QUATERNION", 50), ("ACTUATOR_OUTPUT_STATUS", 10),
                         ("TIMESYNC", 10), ("EXTENDED_SYS_STATE", 5)):
            healthy.sock.sendall(healthy.frame(healthy.mav.command_long_encode(
                v.sysid, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                getattr(mavlink2, f"MAVLINK_MSG_ID_{name}"), 1e6 / hz, 0, 0, 0, 0, 0)))
        # until the vehicle drops frames for the stalled client: its buffers are full
        seen = []
        end = time.monotonic() + 60
        while serial0.tx_dropped == 0 and time.monotonic() < end:
            seen += [m.time_boot_ms for m in healthy.pump(0.05) if m.get_type() == "ATTITUDE"]
        assert serial0.tx_dropped > 0
        # from then on the healthy client keeps getting every stream in simulated time
        start = seen[-1] if seen else 0
        while stalled.sock.getsockname() in serial0.clients and time.monotonic() < end:
            seen += [m.time_boot_ms for m in healthy.pump(0.05) if m.get_type() == "ATTITUDE"]
        assert stalled.sock.getsockname() not in serial0.clients     # dropped as stalled
        after = [t for t in seen if t > start]
        assert after[-1] - after[0] >= 2000     # ms of flying while one client was full
        gaps = [b - a for a, b in zip(after, after[1:])]
        assert max(gaps) <= 40                          # 50 Hz (20 ms), none lost on this one
        assert healthy.sock.getsockname() in serial0.clients
        # the stalled client, reading at last, finds its connection closed by the vehicle
        stalled.sock.settimeout(5.0)      # a socket.timeout here: the vehicle kept it open
        try:
            while stalled.sock.recv(65536):
                pass                        # what was buffered, then the end of the stream
        except ConnectionResetError:
            pass                            # or the reset of a close with unread data
    finally:
        stalled.close()
        healthy.close()


def test_tcp_frames_meet_udps_trust_rules_signing_and_the_target(tmp_path):
    key = bytes(range(1, 33))
    keyfile = tmp_path / "key"
    keyfile.write_text(key.hex() + "\n")
    v = InProcVehicle(personality="ardupilot", signing_key=keyfile)
    unsigned = TcpClient(_serial(v, 0).port)
    signed = TcpClient(_serial(v, 0).port, sysid=244)
    from vehicle.signing import wall_timestamp
    signed.mav.signing.secret_key = key
    signed.mav.signing.sign_outgoing = True
    signed.mav.signing.timestamp = wall_timestamp()
    signed.parser.signing = signed.mav.signing

    def set_alt(c: TcpClient, value: float, target: int) -> None:
        c.sock.sendall(c.frame(c.mav.param_set_encode(
            target, 1, b"MIS_TAKEOFF_ALT", value, mavlink.MAV_PARAM_TYPE_REAL32)))

    try:
        unsigned.wait(lambda m: m.get_type() == "HEARTBEAT", what="HEARTBEAT")
        set_alt(unsigned, 7.0, v.sysid)                 # unsigned: refused by signing
        set_alt(signed, 8.0, v.sysid + 1)               # signed, for another vehicle: ignored
        set_alt(signed, 9.0, v.sysid)                   # signed, for us: taken
        seen = []       # every set taken is announced on every link
        signed.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "MIS_TAKEOFF_ALT"
                    and seen.append(m.param_value) is None and m.param_value == 9.0,
                    what="PARAM_VALUE 9")
        assert seen == [9.0]
        assert v.v.table["MIS_TAKEOFF_ALT"] == 9.0
        assert v.v.signing.refused >= 1
    finally:
        unsigned.close()
        signed.close()
        v.stop()


def test_px4_personality_opens_no_tcp_port():
    v = InProcVehicle(run=False)
    try:
        assert not any(isinstance(lk, TcpLink) for lk in v.v.conn.links)
        s = socket.socket()
        try:
            with pytest.raises(ConnectionRefusedError):
                s.connect(("127.0.0.1", instance_ports(v.instance).serial[0]))
        finally:
            s.close()
        assert "SR0_POSITION" not in v.v.table
    finally:
        v.stop()


# -- SRn_* and REQUEST_DATA_STREAM --------------------------------------------------------

def _tcp(v, k: int = 0) -> mavutil.mavfile:
    m = mavutil.mavlink_connection(f"tcp:127.0.0.1:{instance_ports(v.instance).serial[k]}",
                                   source_system=247 + k)
    m.wait_heartbeat(timeout=20)
    m.target_system, m.target_component = v.sysid, 1
    return m


def _set(m, name: str, value: float, wall: float = 10.0):
    """PARAM_SET as MAVProxy sends it for an integer (C-cast) and the answer, with the
    STATUSTEXTs on the way and the newest time_boot_ms seen before the answer."""
    m.param_set_send(name, value, mavlink.MAV_PARAM_TYPE_INT32)
    texts, last = [], 0
    end = time.monotonic() + wall
    while time.monotonic() < end:
        r = m.recv_match(blocking=True, timeout=0.5)
        if r is None:
            continue
        last = max(last, getattr(r, "time_boot_ms", 0))
        if r.get_type() == "STATUSTEXT":
            texts.append(r.text)
        if r.get_type() == "PARAM_VALUE" and r.param_id == name:
            return r.param_value, texts, last
    raise AssertionError(f"no PARAM_VALUE {name}")


def _gpi_times(m, n: int) -> list[int]:
    out = []
    while len(out) < n:
        g = m.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=10)
        assert g is not None, "GLOBAL_POSITION_INT stopped"
        out.append(g.time_boot_ms)
    return out


def _fetch(m, name: str) -> float:
    m.param_fetch_one(name)
    p = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=10,
                     condition=f"PARAM_VALUE.param_id=='{name}'")
    assert p is not None, f"no PARAM_VALUE {name}"
    return p.param_value


def test_pymavlink_over_tcp_sets_guided_and_srn_rates_as_arducopter(sitl):
    v = sitl(personality="ardupilot")
    m = _tcp(v, 0)
    m1 = _tcp(v, 1)
    try:
        mapping = m.mode_mapping()
        assert (mapping["GUIDED"], mapping["RTL"], mapping["SMART_RTL"]) == (4, 6, 21)
        m.set_mode("GUIDED")
        hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=10,
                          condition="HEARTBEAT.custom_mode==4")
        assert hb is not None and m.flightmode == "GUIDED"

        # SR0_POSITION 2: the position stream on SERIAL0 at 2 Hz (simulated) at once
        value, _, before = _set(m, "SR0_POSITION", 2)
        assert value == 2
        times = _gpi_times(m, 5)
        assert times[0] - before <= 1000
        assert all(abs((b - a) - 500) <= 20 for a, b in zip(times, times[1:]))
        # SERIAL1 keeps its own rate (SR1_POSITION 50: 20 ms)
        t1 = _gpi_times(m1, 6)
        assert all(abs((b - a) - 20) <= 10 for a, b in zip(t1[1:], t1[2:]))

        # REQUEST_DATA_STREAM on SERIAL1 writes SR1_POSITION, as ArduPilot
        m1.mav.request_data_stream_send(v.sysid, 1, mavlink.MAV_DATA_STREAM_POSITION, 4, 1)
        assert _fetch(m1, "SR1_POSITION") == 4
        t1 = _gpi_times(m1, 4)
        assert all(abs((b - a) - 250) <= 20 for a, b in zip(t1[1:], t1[2:]))
        assert _fetch(m, "SR0_POSITION") == 2                 # SR0 untouched

        # refused: above ArduPilot's 50 Hz, negative, NaN; the old value answers
        for bad in (51, -1, math.nan):
            value, texts, _ = _set(m, "SR0_POSITION", bad)
            assert value == 2, bad
            assert any("SR0_POSITION" in t for t in texts), (bad, texts)
        # a fraction is cut as ArduPilot's AP_Param::set_float cuts it, without a refusal
        value, texts, _ = _set(m, "SR0_POSITION", 3.7)
        assert value == 3 and not any("SR0_POSITION" in t for t in texts), (value, texts)
    finally:
        m.close()
        m1.close()


def test_request_data_stream_on_udp_sets_sr0_for_serial0_too(sitl):
    """The UDP links take SR0: in ArduPilot SITL they are MAVProxy's forward of SERIAL0."""
    v = sitl(personality="ardupilot")
    udp = mavutil.mavlink_connection(v.pymavlink_url, source_system=246)
    udp.wait_heartbeat(timeout=10)
    m = _tcp(v, 0)
    try:
        udp.mav.request_data_stream_send(v.sysid, 1, mavlink.MAV_DATA_STREAM_ALL, 5, 1)
        assert _fetch(m, "SR0_POSITION") == 5 and _fetch(m, "SR0_EXTRA1") == 5
        assert _fetch(m, "SR0_PARAMS") == 0          # ALL leaves PARAMS, as ArduPilot
        assert _fetch(m, "SR1_POSITION") == 50       # another serial port: its own
        times = _gpi_times(m, 5)
        assert all(abs((b - a) - 200) <= 20 for a, b in zip(times[1:], times[2:]))
    finally:
        udp.close()
        m.close()


@pytest.mark.slow
def test_count_n_gives_each_ardupilot_vehicle_its_own_serial0(tmp_path):
    from test_swarm import Swarm
    s = Swarm(tmp_path, 3, "--personality", "ardupilot")
    conns = []
    try:
        for n in s.instances():
            m = mavutil.mavlink_connection(f"tcp:127.0.0.1:{instance_ports(n).serial[0]}",
                                           source_system=250, retries=20)
            conns.append(m)
            hb = m.wait_heartbeat(timeout=120)
            assert hb is not None and hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
            assert m.target_system == sysid_of(n)
    finally:
        for m in conns:
            m.close()
        s.stop()


def test_set_message_interval_over_serial0_sets_one_message_as_arducopter(sitl):
    """MAV_CMD_SET_MESSAGE_INTERVAL under the ardupilot personality: accepted, and that one
    message follows the interval on that link in simulated time (ArduPilot overrides the SRn
    group's rate for it); the same group's other message keeps the group's rate."""
    v = sitl(personality="ardupilot")
    m = _tcp(v, 0)
    try:
        m.mav.command_long_send(v.sysid, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 100_000, 0, 0, 0,
                                0, 0)
        ack = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=10,
                           condition="COMMAND_ACK.command==511")
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
        times = _gpi_times(m, 6)
        assert all(abs((b - a) - 100) <= 10 for a, b in zip(times[1:], times[2:])), times
        lp = []
        while len(lp) < 6:
            g = m.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=10)
            assert g is not None, "LOCAL_POSITION_NED stopped"
            lp.append(g.time_boot_ms)
        assert all(abs((b - a) - 20) <= 10 for a, b in zip(lp[1:], lp[2:])), lp
    finally:
        m.close()


def test_connections_past_max_peers_are_closed_at_once_not_left_silent(ardu):
    """QA: clients 9 and 10 on one port sat in the kernel's backlog and got 0 bytes forever.
    The ninth and later connections get one STATUSTEXT saying why and are closed at once
    (pymavlink's tcp: reads a close as silence); the eight live clients keep their streams."""
    from vehicle.link import MAX_PEERS
    v = ardu
    serial0 = _serial(v, 0)
    live = [TcpClient(serial0.port) for _ in range(MAX_PEERS)]
    extra = []
    try:
        for c in live:
            c.wait(lambda m: m.get_type() == "HEARTBEAT", what="HEARTBEAT")
        refused_before = serial0.peers_refused
        extra = [TcpClient(serial0.port) for _ in range(2)]
        for c in extra:
            c.sock.settimeout(5.0)        # a socket.timeout here: left open and silent
            data = b""
            while chunk := c.sock.recv(65536):         # then the end: closed by the vehicle
                data += chunk
            texts = [m.text for m in c.parser.parse_buffer(data) or []
                     if m.get_type() == "STATUSTEXT"]
            assert texts == [f"serial0: {MAX_PEERS} clients connected, refused"]
        assert serial0.peers_refused == refused_before + 2
        assert len(serial0.clients) == MAX_PEERS
        for c in live:                    # the live ones still stream
            c.wait(lambda m: m.get_type() == "HEARTBEAT", what="HEARTBEAT")
    finally:
        for c in live + extra:
            c.close()


def test_request_data_stream_all_0_leaves_only_heartbeat_as_arducopter(ardu):
    """QA: after REQUEST_DATA_STREAM(ALL, 0, stop) over TCP, ATTITUDE_QUATERNION (50 Hz),
    TIMESYNC, ACTUATOR_OUTPUT_STATUS, EXTENDED_SYS_STATE and HOME_POSITION kept streaming.
    ArduCopter streams none of them in a group: here they are sent only on request, so ALL 0
    silences everything but HEARTBEAT; they stay requestable."""
    v = ardu
    c = TcpClient(_serial(v, 0).port)
    try:
        c.wait(lambda m: m.get_type() == "HEARTBEAT", what="HEARTBEAT")
        c.sock.sendall(c.frame(c.mav.request_data_stream_encode(
            v.sysid, 1, mavlink.MAV_DATA_STREAM_ALL, 0, 0)))
        c.pump(0.5)                                   # what was on its way
        t0 = v.t
        got = {m.get_type() for m in c.pump(3.0)}
        assert v.t - t0 > 5.0                         # simulated seconds (--speedup 10)
        assert got == {"HEARTBEAT"}
        # still there on request, and at a rate set by SET_MESSAGE_INTERVAL
        c.sock.sendall(c.frame(c.mav.command_long_encode(
            v.sysid, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
            mavlink.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0)))
        c.wait(lambda m: m.get_type() == "HOME_POSITION", what="HOME_POSITION")
        c.sock.sendall(c.frame(c.mav.command_long_encode(
            v.sysid, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
            mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 100_000, 0, 0, 0, 0, 0)))
        c.wait(lambda m: m.get_type() == "ATTITUDE_QUATERNION", what="ATTITUDE_QUATERNION")
    finally:
        c.close()

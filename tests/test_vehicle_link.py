"""link.py: one datagram's bad bytes never cost the next datagram its frames, and garbage never
makes a peer."""
import socket
import time

import pytest

from vehicle.framing import encode
from vehicle.link import Connection, LinkConfig, mavlink


def make():
    conn = Connection([LinkConfig("test", ("127.0.0.1", 0), ("127.0.0.1", 9))], sysid=1)
    port = conn.links[0].sock.getsockname()[1]
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    return conn, ("127.0.0.1", port), peer


def receive(conn, wall=1.0):
    end = time.monotonic() + wall
    got = []
    while time.monotonic() < end and not got:
        conn.wait(0.05)
        got = [m for m, _ in conn.links[0].receive()]
    return got


def test_a_truncated_frame_does_not_swallow_the_next_datagram():
    conn, addr, peer = make()
    packer = mavlink.MAVLink(None, srcSystem=9, srcComponent=9)
    frame = packer.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(packer)
    peer.sendto(frame[:12], addr)                # header claims 30+ payload bytes
    time.sleep(0.05)
    assert receive(conn, 0.2) == []
    peer.sendto(frame, addr)
    got = receive(conn)
    assert [m.get_type() for m in got] == ["COMMAND_LONG"]
    assert conn.links[0].rx_bad >= 1
    conn.close()
    peer.close()


def test_garbage_does_not_become_a_peer_but_a_valid_sender_does():
    conn, addr, peer = make()
    link = conn.links[0]
    peer.sendto(b"\xfd\x00garbage" * 10, addr)
    time.sleep(0.05)
    receive(conn, 0.2)
    assert link.destinations() == [("127.0.0.1", 9)]
    packer = mavlink.MAVLink(None, srcSystem=9, srcComponent=9)
    peer.sendto(packer.heartbeat_encode(6, 8, 0, 0, 0).pack(packer), addr)
    receive(conn)
    assert link.destinations() == [peer.getsockname()]
    conn.close()
    peer.close()


def test_each_link_numbers_its_frames_without_gaps():
    conn = Connection([LinkConfig("a", ("127.0.0.1", 0), None),
                       LinkConfig("b", ("127.0.0.1", 0), None)], sysid=1)
    peers = []
    for link in conn.links:
        peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        peer.bind(("127.0.0.1", 0))
        peer.settimeout(1.0)
        link.remote = peer.getsockname()
        peers.append(peer)
    p = conn.packer
    for k in range(300):
        conn.send(p.heartbeat_encode(2, 12, 1, 0, 3))          # both links
        if k % 3 == 0:
            conn.send(p.system_time_encode(k, k), conn.links[0])   # link a only
    conn.flush()
    for peer, expected in zip(peers, (400, 300)):
        parser = mavlink.MAVLink(None)
        seqs = []
        while len(seqs) < expected:
            data = peer.recv(65535)
            seqs += [m.get_seq() for m in parser.parse_buffer(data) or []]
        assert seqs == [k % 256 for k in range(expected)]
        peer.close()
    conn.close()


def _datagrams(sock, wall=0.3):
    """Every datagram `sock` receives within `wall` s."""
    sock.settimeout(0.02)
    end, got = time.monotonic() + wall, []
    while time.monotonic() < end:
        try:
            got.append(sock.recv(65535))
        except socket.timeout:
            pass
    return got


def _types(datagram):
    return [m.get_type() for m in mavlink.MAVLink(None).parse_buffer(datagram) or []]


@pytest.fixture
def streamed():
    """A Connection whose one link streams to a bound loopback `peer`: (conn, link, peer)."""
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    conn = Connection([LinkConfig("test", ("127.0.0.1", 0), peer.getsockname())], sysid=1)
    yield conn, conn.links[0], peer
    conn.close()
    peer.close()


def test_held_streams_wait_but_a_statustext_takes_them_along_at_once(streamed):
    """flush(hold) lets stream frames wait (at most `hold` wall s) for company; anything else
    queued (a STATUSTEXT, a reply) goes at the next flush and takes the streams with it."""
    conn, link, peer = streamed
    conn.stream([encode.attitude(10, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)], link, link.destinations())
    conn.flush(hold=5.0)
    assert _datagrams(peer) == []                       # the stream waits
    conn.statustext(mavlink.MAV_SEVERITY_INFO, "Armed")
    conn.flush(hold=5.0)
    got = _datagrams(peer)
    assert [_types(d) for d in got] == [["ATTITUDE", "STATUSTEXT"]]
    conn.stream([encode.attitude(20, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)], link, link.destinations())
    conn.flush()                                        # no hold: sent now
    assert [_types(d) for d in _datagrams(peer)] == [["ATTITUDE"]]


def test_held_streams_never_wait_longer_than_hold_nor_past_a_full_datagram(streamed):
    conn, link, peer = streamed
    conn.stream([encode.attitude(10, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)], link, link.destinations())
    conn.flush(hold=0.05)
    assert _datagrams(peer, 0.1) == []
    conn.flush(hold=0.05)                               # the oldest waited 0.1 s > 0.05
    assert [_types(d) for d in _datagrams(peer)] == [["ATTITUDE"]]
    for k in range(60):                                 # 60 x 39 bytes: over one datagram
        conn.stream([encode.attitude(k, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6)], link,
                    link.destinations())
    got = _datagrams(peer)                              # no flush called at all
    assert len(got) == 1 and len(got[0]) <= 1400 and _types(got[0]) == ["ATTITUDE"] * 35


def test_a_frame_that_would_overflow_a_datagram_waits_for_the_next_one(streamed):
    """Whole frames up to 1400 bytes per datagram: the frame that would overflow one goes in
    the next, not alone in a short datagram of its own (each send wakes the client)."""
    conn, link, peer = streamed
    conn.stream([encode.heartbeat(2, 12, 1, 0, 3)], link, link.destinations())   # 21 bytes
    for k in range(35):                                  # 35 x 40 bytes: 1421 in all
        conn.stream([encode.attitude(k + 1, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6)], link,
                    link.destinations())
    got = _datagrams(peer)                               # no flush called: the full one only
    assert [len(d) for d in got] == [21 + 34 * 40]
    assert _types(got[0]) == ["HEARTBEAT"] + ["ATTITUDE"] * 34
    conn.flush()
    assert [_types(d) for d in _datagrams(peer)] == [["ATTITUDE"]]


def test_a_silent_peer_still_expires_after_the_clock_restarted_lower():
    """Peers are scanned for expiry only when the oldest could be due; a clock that starts
    again from 0 (boot to flying) must not hide a peer from the scan."""
    conn, addr, peer = make()
    link = conn.links[0]
    packer = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    beat = packer.heartbeat_encode(mavlink.MAV_TYPE_GCS, 0, 0, 0, 0).pack(packer)
    me = peer.getsockname()
    try:
        for now in (5000.0, 0.5):             # heard on the boot clock, then on the new one
            peer.sendto(beat, addr)
            conn.wait(1.0)
            assert [m.get_type() for m, _ in link.receive(now=now, loss=10.0)] == ["HEARTBEAT"]
        wall = time.monotonic() + 60.0        # WALL_HOLD long past
        link.expire(10.4, wall, 10.0)
        assert me in link.peers               # 9.9 s silent: kept
        link.expire(20.0, wall, 10.0)
        assert me not in link.peers           # 19.5 s silent: dropped
    finally:
        conn.close()
        peer.close()


def test_a_frame_dropped_for_its_budget_gives_its_sequence_number_back(streamed):
    """MAVLink receivers count lost frames from gaps in the sequence: a reply the link's credit
    refused was never sent, so the next frame takes its number."""
    conn, link, peer = streamed
    first = link.put(encode.attitude(10, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0), link.destinations())
    link.credit = 0.0
    refused = link.put(encode.ping(1, 2, 0, 0), link.destinations(), paid=True)
    assert link.tx_over_budget == 1
    link.put(encode.attitude(20, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0), link.destinations(), stream=True)
    conn.flush()
    got = [m for d in _datagrams(peer) for m in mavlink.MAVLink(None).parse_buffer(d) or []]
    assert [(m.get_type(), m.get_seq()) for m in got] == \
        [("ATTITUDE", first[4]), ("ATTITUDE", refused[4])]


def test_a_ticks_stream_batch_is_pymavlinks_frames_in_order_on_each_link_logged_once():
    """Telemetry streams a tick's due messages of a link in one Connection.stream call: each
    link gets pymavlink's own frames of them, in order, numbered on from that link's sequence;
    a message streamed on both links is logged (the tap) once, with the first link's frame."""
    peers = []
    for _ in range(2):
        peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        peer.bind(("127.0.0.1", 0))
        peers.append(peer)
    conn = Connection([LinkConfig(name, ("127.0.0.1", 0), peer.getsockname())
                       for name, peer in zip("ab", peers)], sysid=7, compid=1)
    tapped = []
    conn.tap = tapped.append
    a, b = conn.links
    b.packer.seq = 254                           # b wraps within the batch
    conn.send(encode.heartbeat(2, 12, 1, 0, 3), a)   # a starts at 1
    conn.flush()
    ref = mavlink.MAVLink(None, srcSystem=7, srcComponent=1)
    args = [("attitude", (1230, 0.1, -0.2, 3.14159, -0.0, 1e-40, 2.5)),
            ("global_position_int", (1230, 473977420, 85455940, 488123, 12345, -3, 0, 17,
                                     35999)),
            ("mission_current", (2, 5, 3, 1)),  # a pymavlink message among Packed ones
            ("local_position_ned", (1230, 1.5, -2.25, -10.0, 0.0, 0.0, 0.0))]
    msgs = [conn.packer.mission_current_encode(*a_) if name == "mission_current"
            else getattr(encode, name)(*a_) for name, a_ in args]
    conn.stream(msgs, a, a.destinations())
    conn.stream(msgs, b, b.destinations())
    conn.flush()
    for link, peer, first_seq in ((a, peers[0], 1), (b, peers[1], 254)):
        expected = []
        ref.seq = first_seq
        for name, a_ in args:
            expected.append(getattr(ref, f"{name}_encode")(*a_).pack(ref))
            ref.seq = (ref.seq + 1) % 256           # pymavlink's send() numbers on, pack not
        got = _datagrams(peer)
        if link is a:
            got = got[1:]                         # the heartbeat sent before
            assert tapped[1:] == expected          # logged once, as link a framed them
        assert got == [b"".join(expected)]
        assert link.packer.seq == (first_seq + len(args)) % 256
    assert len(tapped) == 1 + len(args)
    conn.close()
    for peer in peers:
        peer.close()


def test_a_stream_batch_fills_each_datagram_with_whole_frames_frame_by_frame(streamed):
    """The datagram rule holds inside one batch: the frame that would overflow 1400 bytes
    sends the full datagram before it and waits for the next one."""
    conn, link, peer = streamed
    conn.stream([encode.heartbeat(2, 12, 1, 0, 3)]                    # 21 bytes
                + [encode.attitude(k + 1, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6) for k in range(35)],
                link, link.destinations())                            # 35 x 40 bytes
    got = _datagrams(peer)                               # no flush called: the full one only
    assert [len(d) for d in got] == [21 + 34 * 40]
    conn.flush()
    assert [_types(d) for d in _datagrams(peer)] == [["ATTITUDE"]]
    conn.close()
    peer.close()


def test_setpoints_are_taken_at_target_0_as_px4_takes_them_but_param_set_must_name_us():
    from vehicle.link import is_for_us
    mav = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    local = mav.set_position_target_local_ned_encode(0, 0, 0, 1, 3576, 1, 2, -3, 0, 0, 0,
                                                     0, 0, 0, 0, 0)
    glob = mav.set_position_target_global_int_encode(0, 0, 0, 6, 3576, 473977420, 85455940,
                                                     3, 0, 0, 0, 0, 0, 0, 0, 0)
    assert is_for_us(local, 1, 1) and is_for_us(glob, 1, 1)         # PX4's receiver: 0 or us
    local.target_system = 2
    assert not is_for_us(local, 1, 1)                                # another vehicle's
    param = mav.param_set_encode(0, 0, b"MIS_TAKEOFF_ALT", 3.0, mavlink.MAV_PARAM_TYPE_REAL32)
    assert not is_for_us(param, 1, 1)              # PX4's parameter manager: our sysid only
    param.target_system = 1
    assert is_for_us(param, 1, 1)


def test_the_peers_loss_timeout_follows_com_dl_loss_t_set_at_run_time():
    """Connection reads COM_DL_LOSS_T again only when the table changed (expire_peers asks
    every tick): a PARAM_SET must be seen at once, each time."""
    from vehicle.params import Param, ParamTable
    table = ParamTable()
    table.add(Param("COM_DL_LOSS_T", 10.0, 1.0, 300.0, "link loss timeout", "s"))
    conn = Connection([LinkConfig("test", ("127.0.0.1", 0), None)], sysid=1)
    conn.use_params(table, lambda: 0.0)
    assert conn.loss_timeout() == 10.0
    table.set("COM_DL_LOSS_T", 2.5)
    assert conn.loss_timeout() == 2.5
    assert conn.loss_timeout() == 2.5
    table.set("COM_DL_LOSS_T", 40.0)
    assert conn.loss_timeout() == 40.0
    conn.close()


@pytest.mark.parametrize("length", [51, 100, 150])
def test_a_chunked_statustext_ends_with_a_short_chunk(length):
    """MAVLink 2's STATUSTEXT: a chunk shorter than 50 characters (a NUL in text) is the last
    of its id. A text of exactly 100 characters was two full chunks, so a receiver could not
    tell it had ended until the next text came: it now ends with an empty chunk."""
    from vehicle.link import Connection
    conn = Connection([], sysid=1)
    frames = []
    conn.tap = frames.append
    text = "".join(chr(ord("a") + k % 26) for k in range(length))
    conn.statustext(mavlink.MAV_SEVERITY_INFO, text)
    parser = mavlink.MAVLink(None)
    chunks = [parser.decode(bytearray(f)) for f in frames]
    assert len({c.id for c in chunks}) == 1 and chunks[0].id != 0
    assert [c.chunk_seq for c in chunks] == list(range(len(chunks)))
    assert all(len(c.text) == 50 for c in chunks[:-1]) and len(chunks[-1].text) < 50
    assert "".join(c.text for c in chunks) == text

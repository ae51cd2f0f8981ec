"""link.py: one datagram's bad bytes never cost the next datagram its frames, and garbage never
makes a peer."""
import socket
import time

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

"""Issue 8 §3: MAVLink 2 signing over loopback with pymavlink peers, the CLI and MAVProxy.

Keys are 32 bytes; pymavlink's own signing (MAVLink.signing, as mavutil's setup_signing sets
it) signs the peers' frames and checks the vehicle's.
"""
import hashlib
import subprocess
import sys
import time

import pytest

from conftest import ROOT, free_instance
from inproc import InProcVehicle, Listener, Peer, of_type
from vehicle.link import mavlink
from vehicle.ports import instance_ports
from vehicle.signing import EPOCH_2015, UNITS, load_key, wall_timestamp

KEY = bytes(range(1, 33))
OTHER = bytes(range(101, 133))


def timestamp_of(m) -> int:
    buf = bytes(m.get_msgbuf())
    return int.from_bytes(buf[-12:-6], "little")


@pytest.fixture
def keyfile(tmp_path):
    path = tmp_path / "key"
    path.write_text(KEY.hex() + "\n")
    return path


@pytest.fixture
def signed(keyfile):
    v = InProcVehicle(signing_key=keyfile)
    yield v
    v.stop()


def param_set(peer: Peer, v, value: float) -> bytes:
    return peer.send(peer.mav.param_set_encode(v.sysid, 1, b"MIS_TAKEOFF_ALT", value,
                                               mavlink.MAV_PARAM_TYPE_REAL32))


def takeoff_alt(v) -> float:
    return v.v.table["MIS_TAKEOFF_ALT"]


def test_a_signed_client_is_served_and_every_frame_it_gets_is_signed(signed):
    client = Peer(signed, key=KEY)
    client.heartbeat()
    client.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    client.wait(lambda m: m.get_type() == "AUTOPILOT_VERSION")
    client.pump(1.0)
    got = client.got                                        # in arrival order
    assert client.bad == 0                                  # nothing unsigned, no other key
    assert len(got) > 100 and all(m.get_signed() for m in got)
    assert [a.result for a in of_type(client.got, "COMMAND_ACK")] == [mavlink.MAV_RESULT_ACCEPTED]
    stamps = [timestamp_of(m) for m in got]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
    # 10 us units since 2015 that follow the wall clock at --speedup 10
    assert abs(stamps[-1] / UNITS + EPOCH_2015 - time.time()) < 5.0
    assert client.addr in signed.link.peers
    client.close()


def test_unsigned_and_other_key_frames_make_no_peer_and_move_nothing(signed):
    unsigned, other = Peer(signed, sysid=77), Peer(signed, sysid=78, key=OTHER)
    before = takeoff_alt(signed)
    for p in (unsigned, other):
        p.heartbeat()                         # an unsigned HEARTBEAT is let in ...
        p.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196)
        param_set(p, signed, 7.0)
    for p in (unsigned, other):
        p.pump(1.0)
        assert p.datagrams == 0                 # ... but makes no peer
        assert p.addr not in signed.link.peers
    assert takeoff_alt(signed) == before
    assert not signed.v.plant.armed
    assert signed.link.rx_unsigned >= 2
    assert signed.link.rx_refused >= 4
    unsigned.close()
    other.close()


def test_a_replayed_frame_is_refused_from_any_port(signed):
    client = Peer(signed, key=KEY)
    client.heartbeat()
    first = param_set(client, signed, 4.0)
    client.wait(lambda m: m.get_type() == "PARAM_VALUE" and abs(m.param_value - 4.0) < 1e-6)
    param_set(client, signed, 3.0)
    client.wait(lambda m: m.get_type() == "PARAM_VALUE" and abs(m.param_value - 3.0) < 1e-6)
    refused = signed.link.rx_refused
    replayer = Peer(signed, sysid=77)
    replayer.send_raw(first)                  # the same bytes, another UDP port
    client.send_raw(first)                    # and the same port
    client.pump(0.5)
    assert takeoff_alt(signed) == 3.0
    assert signed.link.rx_refused == refused + 2
    replayer.close()
    client.close()


def test_a_refused_frame_does_not_advance_the_streams_timestamp(signed):
    client = Peer(signed, key=KEY)
    client.heartbeat()
    client.wait(lambda m: m.get_type() == "HEARTBEAT")
    # Same (link id, sysid, compid) as the client, a far-future timestamp, another key:
    # stock pymavlink stores that timestamp before it checks the signature.
    forger = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    forger.signing.secret_key, forger.signing.sign_outgoing = OTHER, True
    forger.signing.timestamp = wall_timestamp() + 100 * 24 * 3600 * UNITS
    client.send_raw(forger.param_set_encode(signed.sysid, 1, b"MIS_TAKEOFF_ALT", 9.0,
                                            mavlink.MAV_PARAM_TYPE_REAL32).pack(forger))
    param_set(client, signed, 5.0)
    client.wait(lambda m: m.get_type() == "PARAM_VALUE" and abs(m.param_value - 5.0) < 1e-6)
    assert takeoff_alt(signed) == 5.0
    client.close()


def test_refusals_are_reported_at_most_once_per_10_simulated_seconds(signed):
    client = Peer(signed, key=KEY)
    client.heartbeat()
    client.wait(lambda m: m.get_type() == "HEARTBEAT")
    stranger = Peer(signed, sysid=77)
    t0 = signed.t
    while signed.t < t0 + 25.0:
        for _ in range(20):
            stranger.send(stranger.mav.param_request_list_encode(signed.sysid, 1))
        client.heartbeat()
        client.pump(0.1)
    texts = [m.text for m in of_type(client.got, "STATUSTEXT") if "Signing: refused" in m.text]
    assert 2 <= len(texts) <= 3, texts
    assert signed.link.rx_refused > 100
    assert stranger.datagrams == 0
    client.close()
    stranger.close()


def test_setup_signing_first_unsigned_then_only_signed_and_never_armed(tmp_path):
    path = tmp_path / "key"
    path.write_bytes(b"")                              # no key yet
    v = InProcVehicle(signing_key=path)
    try:
        anyone = Peer(v, sysid=200)
        anyone.send(anyone.mav.setup_signing_encode(v.sysid, 1, list(KEY), wall_timestamp()))
        client = Peer(v, key=KEY)
        client.heartbeat()
        client.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_signed())
        assert load_key(path) == KEY
        assert (path.stat().st_mode & 0o777) == 0o600
        # unsigned now: dropped before it reaches SETUP_SIGNING
        anyone.send(anyone.mav.setup_signing_encode(v.sysid, 1, list(OTHER), wall_timestamp()))
        client.pump(0.5)
        assert load_key(path) == KEY
        # signed with the current key, armed: refused with a reason
        client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        client.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.result == 0)
        client.send(client.mav.setup_signing_encode(v.sysid, 1, list(OTHER), wall_timestamp()))
        client.wait(lambda m: m.get_type() == "STATUSTEXT" and "armed" in m.text)
        assert load_key(path) == KEY
        client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)
        client.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == 400
                    and not v.v.plant.armed, what="disarmed")
        # signed and disarmed: taken, and kept in the file
        client.send(client.mav.setup_signing_encode(v.sysid, 1, list(OTHER), wall_timestamp()))
        new = Peer(v, key=OTHER, sysid=246)
        new.heartbeat()
        new.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_signed())
        assert load_key(path) == OTHER
        anyone.close()
        client.close()
        new.close()
    finally:
        v.stop()


def test_an_armed_vehicle_takes_no_key_from_a_shared_file_and_keeps_serving_unsigned(tmp_path):
    """Review: a vehicle without a key read the shared key file again on any SETUP_SIGNING and
    took the key another vehicle wrote there before it refused the change as armed, so anyone
    could cut an unsigned ground station off a flying vehicle. Armed, nothing is taken."""
    path = tmp_path / "key"
    path.write_bytes(b"")
    v = InProcVehicle(signing_key=path)
    try:
        gcs = Peer(v, sysid=200)                       # unsigned: the vehicle has no key
        gcs.heartbeat()
        gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        gcs.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == 400 and m.result == 0)
        path.write_text(KEY.hex() + "\n")             # another vehicle sharing it took KEY
        gcs.send(gcs.mav.setup_signing_encode(v.sysid, 1, list(OTHER), wall_timestamp()))
        gcs.wait(lambda m: m.get_type() == "STATUSTEXT" and "armed" in m.text)
        assert v.v.signing.key is None
        gcs.drain()
        gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        gcs.wait(lambda m: m.get_type() == "AUTOPILOT_VERSION")   # still served unsigned
        assert load_key(path) == KEY
        gcs.close()
    finally:
        v.stop()


def test_the_key_is_written_through_a_temporary_file_of_its_own(tmp_path):
    """Review: the key was written through a fixed KEYFILE.tmp, opened without O_EXCL, so
    vehicles sharing the file wrote into each other's, and a symlink left at that name sent
    the key into whatever it pointed at. The temporary file is now new (mkstemp)."""
    path = tmp_path / "key"
    path.write_bytes(b"")
    victim = tmp_path / "victim"
    victim.write_text("not a key\n")
    (tmp_path / "key.tmp").symlink_to(victim)
    v = InProcVehicle(signing_key=path)
    try:
        anyone = Peer(v, sysid=200)
        anyone.send(anyone.mav.setup_signing_encode(v.sysid, 1, list(KEY), wall_timestamp()))
        anyone.wait(lambda m: m.get_type() == "STATUSTEXT" and m.text == "Signing key set")
        assert load_key(path) == KEY and (path.stat().st_mode & 0o777) == 0o600
        assert victim.read_text() == "not a key\n"
        assert sorted(p.name for p in tmp_path.iterdir()) == ["key", "key.timestamp", "key.tmp",
                                                              "victim"]   # none left behind
        anyone.close()
    finally:
        v.stop()


def test_the_timestamp_never_goes_back_across_a_restart(keyfile):
    v = InProcVehicle(signing_key=keyfile)
    client = Peer(v, key=KEY)
    client.heartbeat()
    client.wait(lambda m: m.get_type() == "HEARTBEAT")
    # a peer ahead of the wall clock pushes the vehicle's timestamp ahead too
    client.mav.signing.timestamp = wall_timestamp() + 3600 * UNITS
    client.heartbeat()
    last = max(timestamp_of(m) for m in client.pump(0.5))
    v.stop()
    client.close()
    saved = int((keyfile.parent / (keyfile.name + ".timestamp")).read_text())
    assert saved >= last > wall_timestamp() + 3000 * UNITS
    sock = Listener()
    listener = None
    v2 = InProcVehicle(signing_key=keyfile, api_remote=sock.addr)
    try:
        # listens on the default remote and never speaks: nothing pushes the timestamp
        listener = Peer(v2, key=KEY, port=sock)
        first = listener.wait(lambda m: m.get_type() == "HEARTBEAT")
        assert timestamp_of(first) > saved
    finally:
        v2.stop()
        if listener is not None:
            listener.close()


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "vehicle", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)


def test_new_signing_key_writes_a_private_key_and_exits(tmp_path):
    path = tmp_path / "fresh.key"
    r = run_cli("--new-signing-key", str(path))
    assert r.returncode == 0, r.stderr
    assert len(load_key(path)) == 32 and (path.stat().st_mode & 0o777) == 0o600
    again = run_cli("--new-signing-key", str(path))
    assert again.returncode == 2 and "exists" in again.stderr


def test_a_malformed_key_file_is_refused_with_exit_2(tmp_path):
    path = tmp_path / "bad.key"
    path.write_bytes(b"0123456789")
    r = run_cli("--instance", str(free_instance()), "--gcs-remote", "off", "--signing-key",
                str(path))
    assert r.returncode == 2
    assert "10 bytes" in r.stderr and "64 hex characters" in r.stderr


def test_groundlink_signs_with_signing_key(tmp_path):
    from gcs_tools.link import GroundLink

    keyfile = tmp_path / "k"
    keyfile.write_bytes(KEY)                          # the raw 32-byte form
    gl = GroundLink.connect("udpin:127.0.0.1:0", signing_key=KEY)     # any free port
    v = InProcVehicle(signing_key=keyfile, api_remote=gl.conn.port.getsockname())
    try:
        with gl:
            gl.wait_heartbeat(timeout=20)
            r = gl.command(mavlink.MAV_CMD_REQUEST_MESSAGE,
                           mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            assert r.accepted
        assert v.link.rx_refused == 0 and v.link.rx_messages > 0
    finally:
        v.stop()





@pytest.mark.slow
@pytest.mark.serial     # MAVProxy at 10x: dev.py test runs it alone
def test_mavproxy_signing_setup_sets_the_key_and_then_flies_signed(start_vehicle, tmp_path):
    from test_interop_mavproxy import MAVPROXY, MAVPROXY_RATE, MavProxy, wait_flying_loop

    if MAVPROXY is None:
        pytest.skip("MAVProxy not installed")
    path = tmp_path / "key"
    path.write_bytes(b"")
    v = start_vehicle("--signing-key", str(path), *MAVPROXY_RATE, client=False)
    wait_flying_loop(v)                    # an arm while booting would be rejected
    mp = MavProxy(f"udpin:127.0.0.1:{v.client_port}", tmp_path)
    try:
        mp.expect(rf"Detected vehicle {v.sysid}:1", wall=60)
        mp.send("signing setup correct-horse")
        mp.expect(r"Sent secret_key")
        expected = hashlib.sha256(b"correct-horse").digest()
        for _ in range(50):
            if path.stat().st_size and load_key(path) == expected:
                break
            time.sleep(0.1)
        assert load_key(path) == expected
        mp.send("arm throttle")                # MAVProxy signs; the ACK comes back signed
        mp.expect(r"^(\w+> )?ARMED", wall=30)
        mp.send("disarm")
        mp.expect(r"^(\w+> )?DISARMED", wall=30)
        # an unsigned pymavlink client is ignored now
        stranger = subprocess.run(
            [sys.executable, "-c", _UNSIGNED_ARM.format(port=instance_ports(v.instance).api_bind,
                                                        sysid=v.sysid)],
            capture_output=True, text=True, timeout=60)
        assert stranger.stdout.strip() == "no answer", stranger.stdout + stranger.stderr
    finally:
        mp.stop()
        print("\n".join(mp.lines[-40:]))


_UNSIGNED_ARM = """
from pymavlink import mavutil
m = mavutil.mavlink_connection("udpout:127.0.0.1:{port}", source_system=250)
m.mav.command_long_send({sysid}, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
ack = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=3)
print("no answer" if ack is None else "answered")
"""




def test_outgoing_timestamps_catch_up_with_the_wall_clock(keyfile):
    """pymavlink only adds one per frame: a quiet link would fall behind the wall clock until
    receivers refuse it as a stale new stream (60 s). Every flush (each tick) raises it to the
    clock."""
    sock = Listener()
    v = InProcVehicle(signing_key=keyfile, run=False, api_remote=sock.addr)
    try:
        listener = Peer(v, key=KEY, port=sock)
        v.link.packer.signing.timestamp = wall_timestamp() - 3600 * UNITS   # an hour behind
        v.v.conn.flush()                     # the loop flushes every tick, sending or not
        v.v.conn.send(v.v.conn.packer.heartbeat_encode(6, 8, 0, 0, 0), v.link)
        v.v.conn.flush()
        hb = listener.wait(lambda m: m.get_type() == "HEARTBEAT")
        assert timestamp_of(hb) >= wall_timestamp() - 5 * UNITS
        listener.close()
    finally:
        v.stop()

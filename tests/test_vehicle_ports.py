"""PX4 SITL's ports and identities: GCS link 18570+N -> 14550-style remote, API link 14580+N ->
14540+N, sysid 1+N, and each link answering whoever sends to it."""
import os
import shutil
import socket
import time
from pathlib import Path

import pytest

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


def _as_another_user(fn) -> str:
    """repr(fn()), or "ExcType: message", from a forked child running as user nobody (65534):
    a second user of this host (root forks one; the modules are already imported)."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:                       # the child: never back into pytest
        try:
            os.close(r)
            os.setgid(65534)
            os.setuid(65534)
            try:
                out = repr(fn())
            except Exception as exc:
                out = f"{type(exc).__name__}: {exc}"
            os.write(w, out.encode())
        finally:
            os._exit(0)
    os.close(w)
    data = b""
    while chunk := os.read(r, 65536):
        data += chunk
    os.close(r)
    os.waitpid(pid, 0)
    return data.decode()


needs_root = pytest.mark.skipif(not hasattr(os, "getuid") or os.getuid() != 0,
                                reason="a second user is made by root forking one")


@needs_root
def test_a_second_user_on_the_host_takes_port_locks_too():
    """QA 44: /tmp/fosmc-sitl-ports was made 0755 by its first user with 0644 lock files, so
    another user's _lock_port could open none and every instance counted as taken."""
    from gcs_tools.pytest_plugin import _lock_port
    mine = _lock_port("udp-62001")           # this user makes its directory first
    assert mine is not None
    try:
        assert _as_another_user(lambda: _lock_port("udp-62002") is not None) == "True"
        assert _as_another_user(lambda: _lock_port("udp-62001") is not None) == "True"
    finally:
        mine.close()


def test_a_lock_directory_this_user_cannot_write_is_said_to_be_so(monkeypatch):
    """Not "taken": a PermissionError says which directory, which user, and where the locks
    belong."""
    import tempfile
    from gcs_tools import pytest_plugin
    from gcs_tools.pytest_plugin import SitlError
    base = Path(tempfile.mkdtemp(prefix="sw-locks-"))
    try:
        base.chmod(0o755)
        locked = base / "locks"
        locked.mkdir(mode=0o755)
        monkeypatch.setattr(pytest_plugin, "_LOCK_DIR", locked)
        if os.getuid() == 0:             # root writes anywhere: ask as another user
            out = _as_another_user(lambda: pytest_plugin._lock_port("udp-62003"))
        else:
            locked.chmod(0o555)
            try:
                out = repr(pytest_plugin._lock_port("udp-62003"))
            except SitlError as exc:
                out = f"SitlError: {exc}"
        assert out.startswith(f"SitlError: cannot lock port udp-62003 in {locked}: "
                              "Permission denied (this process is uid "), out
        assert "each user locks in a directory of their own" in out
    finally:
        shutil.rmtree(base, ignore_errors=True)


def test_a_file_where_the_lock_directory_belongs_is_said_to_be_so(monkeypatch, tmp_path):
    """Review: the lock directory's name is predictable, and a file another user made there
    raised FileExistsError as a traceback instead of the one-line error (TMPDIR is the way out:
    the directory is under tempfile.gettempdir())."""
    import tempfile
    from vehicle.ports import lock_dir, lock_port
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    lock_dir().write_text("")
    with pytest.raises(PermissionError) as info:
        lock_port("udp-62004")
    assert str(info.value).startswith(f"cannot lock port udp-62004 in {lock_dir()}: "), info.value
    assert str(info.value).endswith("or set TMPDIR to a directory of yours")

"""MAVProxy (PyPI `MAVProxy`), headless with commands piped to its stdin, against a vehicle at
--speedup 10: it sees a PX4 quadrotor with PX4's mode names, loads every parameter, uploads a
QGC WPL 110 waypoint file with `wp load`, arms, switches modes and flies the mission.

MAVProxy 1.8.75's `mode NAME` cannot switch a PX4 vehicle (it hands pymavlink's (base, main,
sub) tuple to set_mode as one number: "required argument is not a float"), so modes are set with
its `long MAV_CMD_DO_SET_MODE` command, which is what a MAVProxy user does for PX4.
"""
import queue
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from gcs_tools.pytest_plugin import Sitl


mavlink = mavutil.mavlink
MAVPROXY = shutil.which("mavproxy.py", path=str(Path(sys.executable).parent))
pytestmark = [pytest.mark.serial,
              pytest.mark.skipif(MAVPROXY is None, reason="MAVProxy not installed")]

# PX4 convention: item 0 is the first item flown (not ArduPilot's home slot).
WAYPOINTS = """QGC WPL 110
0\t0\t3\t22\t0\t0\t0\t0\t47.397742\t8.545594\t3.0\t1
1\t0\t3\t16\t0\t0\t0\t0\t47.3977690\t8.545594\t3.0\t1
2\t0\t3\t21\t0\t0\t0\t0\t47.3977690\t8.545594\t0.0\t1
"""


class MavProxy:
    """A mavproxy.py process: lines in on stdin, output collected by a reader thread."""

    def __init__(self, master: str, cwd: Path):
        # Heartbeats at 5 Hz of wall time: at 10x the default 1 Hz is 10 simulated seconds
        # apart, which the vehicle's COM_DL_LOSS_T (10 s, simulated) reads as a lost link.
        self.proc = subprocess.Popen(
            [sys.executable, "-u", MAVPROXY, f"--master={master}", "--no-state",
             "--heartbeat-rate=5", "--source-system=255"],
            cwd=cwd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True, bufsize=1)
        self.lines: list[str] = []
        self._q: queue.Queue[str] = queue.Queue()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for line in self.proc.stdout:
            self._q.put(line.rstrip("\n"))

    def send(self, line: str) -> None:
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def expect(self, pattern: str, wall: float = 20.0) -> re.Match:
        """The first new output line matching `pattern` (regex)."""
        rx = re.compile(pattern)
        end = time.monotonic() + wall
        while time.monotonic() < end:
            try:
                line = self._q.get(timeout=0.1)
            except queue.Empty:
                continue
            self.lines.append(line)
            m = rx.search(line)
            if m:
                return m
        raise AssertionError(f"MAVProxy never printed /{pattern}/; last output:\n"
                             + "\n".join(self.lines[-30:]))

    def expect_since(self, mark: int, pattern: str, wall: float = 20.0) -> re.Match:
        """Like expect, but a line printed since self.lines[mark] also counts: MAVProxy may
        print what a test waits for before a line the test matched first."""
        rx = re.compile(pattern)
        for line in self.lines[mark:]:
            if m := rx.search(line):
                return m
        return self.expect(pattern, wall)

    def stop(self) -> None:
        """SIGINT, which MAVProxy 1.8 leaves on at once; it ignores `exit` and SIGTERM (both
        measured: still running 12 s later), which cost every test 10 s of teardown."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(3)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)


def wait_flying_loop(v, wall: float = 120.0) -> None:
    """Wait, on the vehicle's GCS link (the plugin's heartbeating `link`), until it is past
    MAV_STATE_BOOT. MAVProxy detects a booting vehicle at its first heartbeat, and a command
    sent while the loop still compiles (a loaded machine) is TEMPORARILY_REJECTED: a test that
    arms at once would wait in vain."""
    Sitl.wait_ready(v, v.link.poll, wall)


def _param_count(instance: int) -> int:
    """The vehicle's own param_count, asked on its GCS link (it answers whoever sends)."""
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{18570 + instance}",
                                     source_system=254, source_component=190)
    try:
        for _ in range(20):
            gcs.mav.param_request_read_send(1 + instance, 1, b"", 0)
            m = gcs.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
            if m is not None:
                return m.param_count
    finally:
        gcs.close()
    raise AssertionError("no PARAM_VALUE on the GCS link")


# MAVProxy parses every frame in Python: at 10x the API link's default data rate (100 kB per
# simulated s) is 1 MB per wall s, more than it keeps up with on a loaded machine. Its socket
# then overflowed (7,600-12,600 datagrams dropped by the kernel in a run with the cores busy),
# the PARAM_VALUE answering `param set` among them, all three of MAVProxy's tries. A tenth of
# the rate is what MAVProxy reads of a vehicle at 1x (PX4 scales its streams to the rate).
MAVPROXY_RATE = ("--param", "MAV_1_RATE=10000")


@pytest.fixture
def mavproxy(start_vehicle, tmp_path):
    v = start_vehicle(*MAVPROXY_RATE, client=False)
    wait_flying_loop(v)
    mp = MavProxy(f"udpin:127.0.0.1:{v.client_port}", tmp_path)
    yield v, mp
    mp.stop()
    print("\n".join(mp.lines[-40:]))


def test_mavproxy_connects_loads_params_uploads_waypoints_arms_and_flies(mavproxy, tmp_path):
    v, mp = mavproxy
    mp.expect(rf"Detected vehicle {v.sysid}:1", wall=60)
    mp.expect(r"Mode LOITER")                        # PX4 custom_mode 4/3 by its name
    received = int(mp.expect(r"Received (\d+) parameters", wall=30).group(1))
    connected = len(mp.lines)   # a link lost before MAVProxy's first heartbeat is no fault
    expected = _param_count(v.instance)
    print(f"MAVProxy received {received} parameters; the vehicle has {expected}")
    assert received == expected

    mp.send("param show MIS_TAKEOFF_ALT")
    assert float(mp.expect(r"MIS_TAKEOFF_ALT\s+([\d.]+)").group(1)) == pytest.approx(2.5)
    mp.send("param set NAV_ACC_RAD 0.4")
    for _ in range(10):           # `param show` reads MAVProxy's cache: until the PARAM_VALUE
        mp.send("param show NAV_ACC_RAD")
        if float(mp.expect(r"NAV_ACC_RAD\s+([\d.]+)").group(1)) == pytest.approx(0.4):
            break
        time.sleep(0.3)
    else:
        raise AssertionError("NAV_ACC_RAD set by MAVProxy never read back as 0.4")

    mp.send("mode")
    modes = mp.expect(r"Available modes:\s*(.*)").group(1)
    assert {"POSCTL", "LOITER", "MISSION", "RTL", "LAND", "OFFBOARD", "TAKEOFF"} <= \
        {m.strip() for m in modes.split(",")}

    wp = tmp_path / "square.txt"
    wp.write_text(WAYPOINTS)
    mp.send(f"wp load {wp}")
    mp.expect(r"Got MISSION_ACK: TYPE_MISSION: ACCEPTED")
    mp.send("wp list")
    listed = [mp.expect(r"^(16|21|22) 3 47\.39") for _ in range(3)]
    assert [m.group(1) for m in listed] == ["22", "16", "21"]

    mp.send("arm throttle")
    mp.expect(r"^(\w+> )?ARMED")
    mp.send("long MAV_CMD_DO_SET_MODE 129 4 4")     # custom | armed, AUTO, MISSION
    mp.expect(r"Mode MISSION")
    mp.expect(r"waypoint 1", wall=30)               # MISSION_CURRENT: the takeoff is done
    mark = len(mp.lines)
    mp.send("long MAV_CMD_DO_SET_MODE 129 4 3")     # pause: LOITER
    mp.expect(r"Mode LOITER|LOITER>")
    mp.send("long MAV_CMD_DO_SET_MODE 129 4 4")     # resume at item 1, then land (item 2)
    mp.expect(r"Mode MISSION|MISSION>")             # the prompt names the mode
    # Item 1 is 3 m, 0.3 wall s at 10x: on a loaded machine MAVProxy may pass the pause on
    # only once item 2 is current, and prints "waypoint 2" once, before the pause's lines.
    mp.expect_since(mark, r"waypoint 2", wall=30)
    mp.expect(r"^(\w+> )?DISARMED", wall=60)
    assert not any("Data link lost" in line for line in mp.lines[connected:])
    assert v.alive()


def test_mavproxy_sets_a_parameter_without_waiting_for_its_ftp_timeout(mavproxy):
    """MAVProxy asks `@PARAM/param.pck` over MAVLink FTP first; the vehicle's NAK (file not
    found) sends it to PARAM_REQUEST_LIST at once. Ignoring FTP made it retry until "FTP:
    request timed out" (5-10 s) and refuse `param set` ("Unable to find parameter") meanwhile."""
    v, mp = mavproxy
    mp.expect(rf"Detected vehicle {v.sysid}:1", wall=60)
    received = int(mp.expect(r"Received (\d+) parameters", wall=30).group(1))
    assert received == _param_count(v.instance)
    assert not any("FTP: request timed out" in line for line in mp.lines)
    assert not any("(ftp)" in line for line in mp.lines)       # the fallback, not a file
    mp.send("param set NAV_DLL_ACT 2")
    for _ in range(10):           # `param show` reads MAVProxy's cache: until the PARAM_VALUE
        mp.send("param show NAV_DLL_ACT")
        if float(mp.expect(r"NAV_DLL_ACT\s+([\d.]+)").group(1)) == 2:
            break
        time.sleep(0.3)
    else:
        raise AssertionError("NAV_DLL_ACT set by MAVProxy never read back as 2")
    assert not any("Unable to find parameter" in line for line in mp.lines)
    assert not any("FTP: request timed out" in line for line in mp.lines)

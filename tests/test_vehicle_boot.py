"""Boot as PX4 does it: MAV_STATE_BOOT until the loop flies, every command answered meanwhile.

These start the vehicle with an empty numba cache (a fresh clone's first run), so each pays
one cold compile of the flying loop: slow, and the only way to see what a newcomer sees.
"""
import os
import signal
import subprocess
import sys
import time

import pytest
from pymavlink import mavutil

from conftest import ROOT, free_instance
from gcs_tools.demo import stop_process
from gcs_tools.link import GroundLink, api_address

mavlink = mavutil.mavlink
pytestmark = [pytest.mark.serial, pytest.mark.slow]


def _spawn(instance: int, cache: str, log_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    out = open(log_path, "ab")
    proc = subprocess.Popen(
        [sys.executable, "-m", "vehicle", "--instance", str(instance), "--speedup", "10",
         "--gcs-remote", "off"], cwd=ROOT, env=env, stdout=out, stderr=subprocess.STDOUT)
    out.close()
    return proc


def _booting_when(gl: GroundLink, name: str, condition, wall: float = 10.0) -> tuple[object, bool]:
    """The next `name` message satisfying condition, and whether the vehicle's newest
    heartbeat still said MAV_STATE_BOOT when it arrived."""
    m = gl.wait_message(name, wall, condition=condition)
    return m, gl.booting


def test_a_booting_vehicle_answers_every_command_and_the_ground_waits_for_standby(tmp_path):
    n = free_instance()
    lines: list[str] = []
    gl = GroundLink.connect(api_address(n), progress=lines.append, boot_timeout=300.0)
    proc = _spawn(n, tmp_path / "numba-cache", tmp_path / "vehicle.log")
    try:
        gl.wait_heartbeat(timeout=30.0, ready=False)
        assert gl.booting, "the first heartbeat must say MAV_STATE_BOOT"
        sysid, compid = gl.target
        assert (sysid, compid) == (1 + n, 1)

        # A command that needs the flying loop: refused for now, and the vehicle says why.
        gl.conn.mav.command_long_send(sysid, compid, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                      1, 0, 0, 0, 0, 0, 0)
        ack, booting = _booting_when(gl, "COMMAND_ACK", lambda m: m.command == 400)
        assert ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        assert booting
        assert any("booting: compiling the flight loop" in t for t in gl.statustexts)

        # What can be answered is: the identity and the parameters.
        gl.conn.mav.command_long_send(sysid, compid, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                      mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
        version, booting = _booting_when(gl, "AUTOPILOT_VERSION", None)
        assert booting and version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        gl.conn.mav.param_request_read_send(sysid, compid, b"MIS_TAKEOFF_ALT", -1)
        value, booting = _booting_when(gl, "PARAM_VALUE", lambda m: m.param_id == "MIS_TAKEOFF_ALT")
        assert booting and value.param_value == pytest.approx(2.5)
        assert proc.poll() is None

        # The ground link waits for STANDBY before it commands, and says so.
        assert gl.arm().accepted
        assert not gl.booting
        assert gl.msg("HEARTBEAT").system_status == mavlink.MAV_STATE_STANDBY
        assert any("to boot" in line for line in lines) and any("ready" in line for line in lines)
    finally:
        gl.close()
        stop_process(proc)


def _first_boot_heartbeat(mav, sysid: int, wall: float = 30.0) -> None:
    end = time.monotonic() + wall
    while time.monotonic() < end:
        m = mav.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        if m is not None and m.get_srcSystem() == sysid:
            assert m.system_status == mavlink.MAV_STATE_BOOT
            return
    raise AssertionError("no heartbeat from the booting vehicle")


def test_a_vehicle_stopped_mid_compile_leaves_the_next_start_able_to_fly(tmp_path):
    """Stopped by SIGTERM, then by SIGKILL, each well into the cold compile on one cache
    (each leaves a partial cache behind, the second on top of the first's): the next start
    boots and flies. One compile to the end instead of one per signal (13 s of the suite)."""
    n = free_instance()
    cache = tmp_path / "numba-cache"
    mav = mavutil.mavlink_connection(api_address(n), source_system=245)
    try:
        for sig in (signal.SIGTERM, signal.SIGKILL):
            log = tmp_path / f"vehicle-{sig.name}.log"
            proc = _spawn(n, cache, log)
            try:
                _first_boot_heartbeat(mav, 1 + n)
                time.sleep(3.0)         # well into the compile (8-30 s cold on 2 cores)
                assert proc.poll() is None, "the loop compiled too fast to be interrupted"
                proc.send_signal(sig)
                rc = proc.wait(30)
            finally:
                stop_process(proc)
            # SIGTERM while booting: a prompt, clean stop with the shell's code for it.
            assert rc == (143 if sig == signal.SIGTERM else -9), sig.name
            if sig == signal.SIGTERM:
                assert "stopped by SIGTERM while booting" in log.read_text()
    finally:
        mav.close()

    # The next start, on the same cache, boots and flies.
    gl = GroundLink.connect(api_address(n), boot_timeout=300.0)
    proc = _spawn(n, cache, tmp_path / "vehicle.log")
    try:
        gl.wait_heartbeat(timeout=30.0)
        assert not gl.booting
        assert gl.arm().accepted
        assert gl.takeoff().accepted
        gl.wait(lambda: (gl.position_ned() or (0, 0, 0))[2] < -2.0, 120.0, "climb past 2 m")
    finally:
        gl.close()
        stop_process(proc)


_SWALLOWED_STOP = """
import ctypes, os, signal, sys, time
from vehicle.__main__ import boot

def make():
    @ctypes.CFUNCTYPE(None)
    def notify():  # as llvmlite's object-cache notification, called from C mid-compile
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.2)  # the handler runs here and raises Stopped, which ctypes swallows
    notify()
    raise RuntimeError("no compiled object yet")  # how numba's compile then fails

vehicle, rc = boot(make)
sys.exit(rc)
"""


def test_a_stop_swallowed_by_a_compiler_callback_still_exits_as_that_stop():
    """A SIGTERM that lands in a ctypes callback of numba's compiler surfaces as another error
    (seen once under load: rc 1 and a traceback); it is still the stop, with its line and
    code."""
    done = subprocess.run([sys.executable, "-c", _SWALLOWED_STOP], cwd=ROOT, timeout=60,
                          capture_output=True, text=True)
    assert "Exception ignored on calling ctypes callback" in done.stderr  # the real swallow
    assert done.returncode == 143, done.stderr
    assert done.stderr.strip().splitlines()[-1] == "fosmc-sitl: stopped by SIGTERM while booting"
    assert "RuntimeError" not in done.stderr.split("Stopped: SIGTERM")[-1]

"""The pytest plugin `fosmc` as a user's suite meets it: generated test files run by pytester in
a fresh pytest process (the plugin loaded from its pytest11 entry point, as after pip install),
plus the fixture and the port reservation used directly."""
from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import struct
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from gcs_tools.pytest_plugin import Reservation, SitlError, reserve_instance
from vehicle.ports import instance_ports

mavlink = mavutil.mavlink


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie is dead for our purpose
    stat = Path(f"/proc/{pid}/stat")
    return not (stat.exists() and stat.read_text().split(") ", 1)[1].startswith("Z"))


@pytest.mark.slow
def test_hovering_vehicle_holds_takeoff_altitude(pytester):
    pytester.makepyfile("""
        import json
        from pymavlink import mavutil

        def test_hover(sitl):
            v = sitl(params={"MIS_TAKEOFF_ALT": 3.0}, state="hovering")
            north, east, down = v.link.position_ned()
            pos = v.link.msg("LOCAL_POSITION_NED")
            # a user's own client on the advertised URL sees this vehicle
            mav = mavutil.mavlink_connection(v.pymavlink_url)
            hb = mav.recv_match(type="HEARTBEAT", blocking=True, timeout=10)
            mav.close()
            json.dump({"alt": -down, "vz": pos.vz, "armed": v.link.armed, "mode": v.link.mode,
                       "landed_state": v.link.landed_state, "sysid": v.sysid,
                       "hb_sysid": hb.get_srcSystem(), "url": v.pymavlink_url,
                       "mavsdk": v.mavsdk_url, "instance": v.instance}, open("out.json", "w"))
    """)
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider")
    result.assert_outcomes(passed=1)
    out = json.loads((pytester.path / "out.json").read_text())
    assert abs(out["alt"] - 3.0) < 0.1
    assert abs(out["vz"]) < 0.1
    assert out["armed"] and out["mode"] == "LOITER"
    assert out["landed_state"] == mavlink.MAV_LANDED_STATE_IN_AIR
    assert out["hb_sysid"] == out["sysid"] == 1 + out["instance"]
    client = instance_ports(out["instance"]).api_remote
    assert out["url"] == f"udpin:127.0.0.1:{client}"
    assert out["mavsdk"] == f"udpin://0.0.0.0:{client}"


@pytest.mark.slow
def test_failed_test_report_names_its_logs_and_the_vehicle_is_stopped(pytester):
    pytester.makepyfile("""
        def test_fails(sitl_vehicle):
            open("pid.txt", "w").write(str(sitl_vehicle.proc.pid))
            assert sitl_vehicle.link.armed, "the mission script forgot to arm"
    """)
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider")
    result.assert_outcomes(failed=1)
    text = result.stdout.str()
    assert "fosmc-sitl logs" in text
    tlog = Path(re.search(r"^\s+tlog\s+(\S+)", text, re.M).group(1))
    onboard = Path(re.search(r"^\s+onboard\s+(\S+)", text, re.M).group(1))
    assert tlog.suffix == ".tlog" and tlog.stat().st_size > 0
    # complete after the stop: the vehicle was stopped gracefully and packed its log
    assert len(np.load(onboard)["time_boot"]) > 0
    assert not _alive(int((pytester.path / "pid.txt").read_text()))


@pytest.mark.slow
def test_options_reach_the_vehicle_and_keep_logs(pytester, tmp_path):
    keep = tmp_path / "kept"
    pytester.makepyfile("""
        import json
        def test_options(sitl_vehicle):
            v = sitl_vehicle
            cmd = open(f"/proc/{v.proc.pid}/cmdline").read().split("\\0")
            json.dump({"alpha": v.link.param_get("FOS_ALPHA"),
                       "speedup": cmd[cmd.index("--speedup") + 1],
                       "log_dir": str(v.log_dir)}, open("out.json", "w"))
    """)
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider", "--sitl-speedup", "7",
                                           "--sitl-alpha", "0.8", "--sitl-keep-logs", str(keep))
    result.assert_outcomes(passed=1)
    out = json.loads((pytester.path / "out.json").read_text())
    assert out["alpha"] == pytest.approx(0.8, abs=1e-6)
    assert out["speedup"] == "7"
    assert Path(out["log_dir"]).is_relative_to(keep)
    assert len(list(keep.rglob("*.tlog"))) == 1 and len(list(keep.rglob("*.npz"))) == 1


def test_sitl_personality_option_starts_ardupilot_vehicles(pytester):
    pytester.makepyfile("""
        import json
        from pymavlink import mavutil

        def test_identity(sitl_vehicle):
            mav = mavutil.mavlink_connection(sitl_vehicle.pymavlink_url)
            hb = mav.recv_match(type="HEARTBEAT", blocking=True, timeout=10)
            mav.close()
            json.dump({"autopilot": hb.autopilot, "custom_mode": hb.custom_mode,
                       "personality": sitl_vehicle.personality}, open("out.json", "w"))
    """)
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider",
                                           "--sitl-personality", "ardupilot")
    result.assert_outcomes(passed=1)
    out = json.loads((pytester.path / "out.json").read_text())
    assert out == {"autopilot": mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, "custom_mode": 5,
                   "personality": "ardupilot"}          # ArduCopter's LOITER


def test_unknown_personality_is_refused_with_one_clear_error(pytester):
    pytester.makepyfile("def test_nothing(): pass")
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider",
                                           "--sitl-personality", "inav")
    assert result.ret == pytest.ExitCode.USAGE_ERROR
    result.stderr.fnmatch_lines(["*--sitl-personality: personality 'inav' unknown; "
                                 "available: px4, ardupilot*"])


@pytest.mark.parametrize("where", ["a-file", "a-file/below"])
def test_a_keep_logs_path_that_is_no_directory_is_one_usage_error(pytester, where):
    (pytester.path / "a-file").write_text("")
    pytester.makepyfile("def test_nothing(sitl_vehicle): pass")
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider", "--sitl-keep-logs",
                                           str(pytester.path / where))
    # was: every test that starts a vehicle errored with NotADirectoryError's traceback
    assert result.ret == pytest.ExitCode.USAGE_ERROR
    result.stderr.fnmatch_lines([f"*--sitl-keep-logs {pytester.path / where}: *: expected a "
                                 "directory*"])
    assert "Traceback" not in result.stderr.str() + result.stdout.str()


def test_ardupilot_personality_in_the_call_reaches_the_vehicle(sitl):
    v = sitl(personality="ardupilot")
    cmd = v.command_line()
    assert cmd[cmd.index("--personality") + 1] == "ardupilot"
    hb = v.link.msg("HEARTBEAT")
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    with pytest.raises(ValueError, match="'inav' unknown.*available: px4, ardupilot"):
        sitl(personality="inav")


@pytest.mark.slow
def test_two_vehicles_in_one_test_get_their_own_ports_and_sysids(sitl):
    a, b = sitl(), sitl()
    assert a.instance != b.instance
    for v in (a, b):
        mav = mavutil.mavlink_connection(v.pymavlink_url)
        try:
            hb = mav.recv_match(type="HEARTBEAT", blocking=True, timeout=10)
        finally:
            mav.close()
        assert hb is not None and hb.get_srcSystem() == v.sysid == 1 + v.instance


def _udp_api_bind(n: int) -> socket.socket:
    # a vehicle left running holds its API bind port
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", instance_ports(n).api_bind))
    return s


def _tcp_serial1(n: int) -> socket.socket:
    # an ArduPilot SITL (or our ardupilot personality) started with -I n listens on TCP
    # 5762+10n: the UDP ports alone would call n free
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.bind(("127.0.0.1", instance_ports(n).serial[1]))
    s.listen()
    return s


@pytest.mark.parametrize("hold", [_udp_api_bind, _tcp_serial1])
def test_an_instance_with_a_port_in_use_is_skipped(hold):
    held = reserve_instance()
    n = held.instance
    held.release()
    s = hold(n)
    try:
        with pytest.raises(SitlError, match="no free vehicle instance"):
            reserve_instance([n])
    finally:
        s.close()
    r = reserve_instance([n])
    assert r.instance == n
    r.release()


def test_a_reservation_is_seen_by_another_process():
    r: Reservation = reserve_instance()
    other = reserve_instance()
    other.release()     # free, and known to be bindable: the child may take it
    try:
        code = ("from gcs_tools.pytest_plugin import reserve_instance\n"
                f"print(reserve_instance([{r.instance}, {other.instance}]).instance)")
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                             timeout=60, check=True).stdout
        assert int(out) == other.instance
    finally:
        r.release()


@pytest.mark.slow
def test_xdist_workers_take_distinct_instances(pytester):
    pytester.makepyfile("""
        import os, pytest
        @pytest.mark.parametrize("k", [0, 1])
        def test_one(sitl_vehicle, k):
            open(f"inst-{k}.txt", "w").write(
                f"{sitl_vehicle.instance} {os.environ['PYTEST_XDIST_WORKER']}")
    """)
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider", "-n", "2")
    result.assert_outcomes(passed=2)
    (i0, w0), (i1, w1) = [(pytester.path / f"inst-{k}.txt").read_text().split() for k in (0, 1)]
    assert w0 != w1 and i0 != i1


@pytest.mark.slow
def test_ctrl_c_stops_the_vehicle_with_its_logs(pytester):
    pytester.makepyfile("""
        import time
        def test_waits(sitl_vehicle):
            open("pid.txt", "w").write(str(sitl_vehicle.proc.pid))
            time.sleep(120)
    """)
    proc = subprocess.Popen([sys.executable, "-m", "pytest", "-p", "no:cacheprovider",
                             f"--basetemp={pytester.path / 'tmp'}"], cwd=pytester.path,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    pid_file = pytester.path / "pid.txt"
    try:
        deadline = time.monotonic() + 180
        while not pid_file.exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.2)
        assert pid_file.exists(), proc.communicate(timeout=30)[0]
        time.sleep(0.3)     # the pid is written; let the test reach its sleep
        proc.send_signal(signal.SIGINT)
        out = proc.communicate(timeout=60)[0]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert "KeyboardInterrupt" in out
    assert not _alive(int(pid_file.read_text()))
    assert len(list((pytester.path / "tmp").rglob("*.npz"))) == 1, out


@pytest.mark.slow
def test_readme_ci_example_passes_as_written(pytester):
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = readme.split("## Test your mission script in CI", 1)[1]
    example = section.split("```python\n", 1)[1].split("```", 1)[0]
    pytester.makepyfile(test_my_mission=example)
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider")
    result.assert_outcomes(passed=2)


@pytest.mark.slow
def test_a_killed_test_process_leaves_no_vehicle_behind():
    code = ("import os, signal\n"
            "from gcs_tools.pytest_plugin import launch\n"
            "print(launch().proc.pid, flush=True)\n"
            "os.kill(os.getpid(), signal.SIGKILL)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=240).stdout
    pid = int(out)
    deadline = time.monotonic() + 30     # it was sent SIGTERM: let it pack its logs
    while _alive(pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    alive = _alive(pid)
    if alive:
        os.kill(pid, signal.SIGKILL)
    assert not alive


# A link left unread fills its socket's receive buffer (about 660 frames, 0.45 s of telemetry
# at speedup 5) and the kernel drops what comes next: the PARAM_VALUE answer was among it.
def test_link_param_get_after_the_link_sat_unread(sitl):
    v = sitl(speedup=5)
    for _ in range(3):      # each time the answer could slip through a gap: not all three
        time.sleep(1.5)
        assert v.link.param_get("MIS_TAKEOFF_ALT") == 2.5


def test_link_param_get_of_three_vehicles_started_one_after_the_other(sitl):
    # the first links sit unread while the others start
    vehicles = [sitl(speedup=20, params={"MIS_TAKEOFF_ALT": 2.0 + k}) for k in range(3)]
    assert [v.link.param_get("MIS_TAKEOFF_ALT") for v in vehicles] == [2.0, 3.0, 4.0]


# ArduPilot carries integer parameters C-cast (the float is the value), PX4 bytewise: the
# plugin's link read RTL_ALT 1500 as 1153138688 (1500.0's bits as an int32) and set nothing.
@pytest.mark.parametrize("personality", ["ardupilot", "px4"])
def test_link_reads_and_sets_integer_parameters_as_the_autopilot_encodes_them(sitl, personality):
    v = sitl(personality=personality, speedup=20)
    gl = v.link
    if personality == "ardupilot":
        assert gl.param_get("RTL_ALT") == 1500.0
        assert gl.param_set("RTL_ALT", 2000) == 2000.0
        assert gl.param_get("RTL_ALT") == 2000.0
        assert gl.param_get("RTL_RETURN_ALT") == 20.0        # the alias took it, in m
    assert gl.param_get("NAV_DLL_ACT") == 0.0
    assert gl.param_set("NAV_DLL_ACT", 2) == 2.0
    assert gl.param_get("NAV_DLL_ACT") == 2.0
    assert gl.param_set("MIS_TAKEOFF_ALT", 4.5) == 4.5
    # what went over the wire, as a plain pymavlink client reads it
    gl.drain()
    gl.conn.mav.param_request_read_send(*gl.target, b"NAV_DLL_ACT", -1)
    m = gl.wait_message("PARAM_VALUE", 5.0, condition=lambda m: m.param_id == "NAV_DLL_ACT")
    assert m.param_type == mavlink.MAV_PARAM_TYPE_INT32
    wire = 2.0 if personality == "ardupilot" else struct.unpack("<f", struct.pack("<i", 2))[0]
    assert m.param_value == wire


@pytest.mark.slow
def test_a_killed_vehicle_fails_the_link_at_once_and_the_report_names_its_raw_log(pytester):
    # Before, the wait ran its full 20 s on the dead vehicle and the report named an onboard
    # .npz that a killed vehicle never writes.
    pytester.makepyfile("""
        import os, signal, time

        def test_killed(sitl):
            v = sitl(speedup=20, params={"MIS_TAKEOFF_ALT": 3.0}, state="hovering")
            v.link.land()
            open("instance.txt", "w").write(str(v.instance))
            os.kill(v.proc.pid, signal.SIGKILL)
            t0 = time.monotonic()
            try:
                v.link.wait_landed_disarmed(timeout=20, sim_timeout=30)
            finally:
                open("took.txt", "w").write(str(time.monotonic() - t0))
    """)
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider")
    result.assert_outcomes(failed=1)
    text = result.stdout.str()
    n = int((pytester.path / "instance.txt").read_text())
    assert float((pytester.path / "took.txt").read_text()) < 2.0
    assert f"VehicleExited: vehicle instance {n} exited (signal 9); its last console lines:" in text
    assert "vehicle.commander INFO" in text.split(f"instance {n} exited (signal 9)")[1], text
    logs = text.split("fosmc-sitl logs")[1]
    assert f"vehicle instance {n} (sysid {n + 1}, udpin:127.0.0.1:{instance_ports(n).api_remote}" \
           ", exited (signal 9)):" in logs
    header = Path(re.search(r"^\s+onboard\s+(\S+)", logs, re.M).group(1))
    data = Path(re.search(r"^\s+onboard-data\s+(\S+)", logs, re.M).group(1))
    assert header.name.endswith(".onboard.json") and header.exists()
    assert data.name.endswith(".onboard.f64") and data.stat().st_size > 0
    assert f"(unpacked: `fosmc-gcs pack {header}` writes the .npz)" in logs
    assert ".npz" not in logs.replace("writes the .npz", "")

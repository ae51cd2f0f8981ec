"""`fosmc-gcs` when the flight or the vehicle goes wrong: one line, the exit code, at once.

Real vehicle processes over loopback; `fly` runs as a process (`python -m gcs_tools.cli`), and a
second ground link on the vehicle's GCS link (the plugin's `link`) acts on the vehicle meanwhile.
"""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from conftest import free_instance
from gcs_tools.fly import LOST_AFTER
from gcs_tools.link import instance_ports_free
from vehicle.limits import FORCE_ARM_MAGIC

pytestmark = pytest.mark.serial   # dev.py test runs it alone (see pyproject.toml)

ROOT = Path(__file__).resolve().parents[1]
SQUARE = ROOT / "tests" / "data" / "square.plan"
mavlink = mavutil.mavlink


def _gcs_popen(*argv):
    return subprocess.Popen([sys.executable, "-m", "gcs_tools.cli", *argv], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})


def _gcs(*argv, cwd=ROOT, timeout=60, env=()):
    return subprocess.run([sys.executable, "-m", "gcs_tools.cli", *argv], capture_output=True,
                          text=True, timeout=timeout, cwd=cwd,
                          env={**os.environ, "PYTHONPATH": str(ROOT), **dict(env)})


def _errors(stderr: str) -> list[str]:
    """stderr without the progress lines ('fosmc-gcs: ...')."""
    return [ln for ln in stderr.strip().splitlines() if not ln.startswith("fosmc-gcs: ")]


def _wait_flying_mission(v, fly, wall: float = 90.0, mode: str = "MISSION") -> None:
    """Until the vehicle's heartbeat says armed in `mode` (AUTO.MISSION), `fly` still running."""
    gl = v.link
    t_end = time.monotonic() + wall
    while time.monotonic() < t_end and fly.poll() is None:
        m = gl.poll()
        if m is not None and m.get_type() == "HEARTBEAT" and gl.armed and gl.mode == mode:
            return
    raise AssertionError(f"the vehicle never flew its mission: {fly.poll()} "
                         f"{fly.stderr.read() if fly.poll() is not None else ''} "
                         f"{v.log()[-2000:]}")


@pytest.mark.parametrize("offboard", [False, True], ids=["mission", "offboard"])
def test_fly_fails_within_seconds_once_the_vehicle_stops_heartbeating(start_vehicle, offboard):
    v = start_vehicle(client=False, wait=False, speedup="2")
    fly = _gcs_popen("fly", str(SQUARE), "--instance", str(v.instance), "--quiet",
                     "--wait", "120", *(["--offboard"] if offboard else []))
    try:
        gl = v.link
        t_end = time.monotonic() + 120
        while not (gl.armed and (gl.position_ned() or (0, 0, 0))[2] < -1.0):   # flying
            assert time.monotonic() < t_end and fly.poll() is None, v.log()
            gl.poll()
        os.killpg(v.proc.pid, signal.SIGKILL)      # the vehicle dies in flight
        t_kill = time.monotonic()
        out, err = fly.communicate(timeout=60)
        took = time.monotonic() - t_kill
    finally:
        if fly.poll() is None:
            fly.kill()
    assert fly.returncode == 1, err
    line, = _errors(err)
    assert line.startswith("fosmc-gcs fly: lost the vehicle: no HEARTBEAT for "), line
    # the last heartbeat came up to 1 s (its period) before the kill: was --timeout (600 s)
    assert LOST_AFTER - 1.0 <= took <= LOST_AFTER + 2.0, took
    assert "Traceback" not in err and out == ""


def _taken_over(v, takeover: str, *fly_args: str, mode: str = "MISSION"):
    """`fosmc-gcs fly SQUARE *fly_args` against `v`; once the vehicle flies armed in `mode`,
    another ground link takes over ("LOITER") or force-disarms it ("disarm"). The finished
    process's (returncode, stdout, its one error line, wall s from the takeover to its end)."""
    fly = _gcs_popen("fly", str(SQUARE), *fly_args, "--instance", str(v.instance), "--quiet",
                     "--wait", "120", "--timeout", "60")
    try:
        _wait_flying_mission(v, fly, mode=mode)
        if takeover == "LOITER":
            assert v.link.set_mode("LOITER").accepted      # someone else takes over
        else:
            v.link.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE_ARM_MAGIC)
        t0 = time.monotonic()
        out, err = fly.communicate(timeout=90)
        took = time.monotonic() - t0
    finally:
        if fly.poll() is None:
            fly.kill()
    errors = _errors(err)
    assert len(errors) == 1, err
    return fly.returncode, out, errors[0], took


def test_fly_fails_at_once_when_the_vehicle_leaves_the_mission(start_vehicle):
    rc, out, line, took = _taken_over(start_vehicle(client=False, wait=False), "LOITER")
    assert rc == 1, line
    assert "vehicle left the mission: mode LOITER before the mission finished" in line, line
    assert took < 5.0, took                 # was: LOITER taken for the end, 60 s --timeout


@pytest.mark.parametrize("takeover", ["LOITER", "disarm"])
def test_fly_offboard_fails_at_once_when_the_vehicle_leaves_offboard(start_vehicle, takeover):
    rc, out, line, took = _taken_over(start_vehicle(client=False, wait=False), takeover,
                                      "--offboard", mode="OFFBOARD")
    assert rc == 1, line
    what = "vehicle left offboard: mode LOITER" if takeover == "LOITER" else \
        "the vehicle disarmed"
    assert line.startswith(f"fosmc-gcs fly: {what} before the flight finished ("), line
    assert took < 5.0, took                 # was: the 60 s --timeout of the leg
    assert "flight: OK" not in out


def test_fly_fails_when_the_vehicle_disarms_before_the_mission_ends(start_vehicle):
    rc, out, line, _ = _taken_over(start_vehicle(client=False, wait=False), "disarm")
    # was: exit 0, "flight: OK (mission complete)" once it lay on the ground
    assert rc == 1, out + line
    assert "the vehicle disarmed before the mission finished" in line, line
    assert "flight: OK" not in out


def test_fly_refuses_a_vehicle_that_is_not_px4_before_sending_anything(start_vehicle):
    v = start_vehicle("--personality", "ardupilot", client=False, wait=False)
    out = _gcs("fly", str(SQUARE), "--instance", str(v.instance), "--wait", "120", timeout=150)
    assert out.returncode == 2, out.stderr
    line, = _errors(out.stderr)
    assert line == (f"fosmc-gcs fly: vehicle {v.sysid} is MAV_AUTOPILOT_ARDUPILOTMEGA (HEARTBEAT "
                    "autopilot 3): fly flies PX4 vehicles only (MAV_AUTOPILOT_PX4, 12); "
                    "nothing uploaded or commanded"), line
    time.sleep(0.5)
    log = v.log()
    assert "mission of" not in log and "rmed" not in log, log    # nothing uploaded or armed


def test_fly_refuses_a_plan_beyond_the_vehicles_range_of_its_home(start_vehicle, tmp_path):
    plan = tmp_path / "far.plan"     # item 1 moved 0.2 deg north: 22 km from home
    plan.write_text(SQUARE.read_text().replace("47.39778696, 8.545594", "47.59778696, 8.545594"))
    v = start_vehicle(client=False, wait=False)
    out = _gcs("fly", str(plan), "--instance", str(v.instance), "--wait", "120", timeout=150)
    assert out.returncode == 2, out.stderr
    line, = _errors(out.stderr)
    assert line.startswith(f"fosmc-gcs fly: {plan}: item 1: 22") and "out of the vehicle's " \
        "range (within 10000 m of home, 0..1000 m up)" in line, line
    assert "mission of" not in v.log()


@pytest.mark.parametrize("text, why", [
    ("waypoints:\n  - [1e9, 0, 3]\n", "waypoint 0: 1e+09 m north, 0 m east, 3 m up is out of "
     "the vehicle's range (within 10000 m of home, 0..1000 m up)"),
    ("waypoints:\n  - [0, 0, 1001]\n", "waypoint 0: 0 m north, 0 m east, 1001 m up is out"),
    ("takeoff: -3\nwaypoints: [[1,1,1]]\n", "takeoff: -3 m: use an altitude above home, "
     "0 < takeoff <= 1000 m"),
    ("takeoff: 0\nwaypoints: [[1,1,1]]\n", "takeoff: 0 m: use an altitude above home"),
    ("waypoints:\n  - {lat: 91, lon: 8, alt: 3}\n", "waypoint 0: lat 91, lon 8 is not a point "
     "on the Earth (lat -90..90, lon -180..180)"),
    # was: uploaded, then "mission upload refused: MAV_MISSION_INVALID_PARAM2", exit 1
    ("speed: -7\nwaypoints: [[1, 1, 1]]\n", "speed: -7: use > 0 m/s"),
])
def test_fly_refuses_a_mission_the_vehicle_cannot_fly_before_it_looks_for_one(tmp_path, text,
                                                                             why):
    f = tmp_path / "m.yaml"
    f.write_text(text)
    out = _gcs("fly", str(f), "--instance", str(free_instance()), "--wait", "30", timeout=25)
    assert out.returncode == 2, out.stderr
    line, = out.stderr.strip().splitlines()
    assert line.startswith(f"fosmc-gcs fly: {f}: {why}"), line


def _interrupt(proc: subprocess.Popen, after_line: str, wall: float = 120.0):
    """SIGINT `proc` once its stderr has shown a line containing `after_line`; (rc, stderr)."""
    seen = []
    t_end = time.monotonic() + wall
    for ln in proc.stderr:
        seen.append(ln)
        if after_line in ln:
            break
        assert time.monotonic() < t_end, "".join(seen)
    time.sleep(0.5)
    proc.send_signal(signal.SIGINT)
    rest = proc.communicate(timeout=60)[1]
    return proc.returncode, "".join(seen) + rest


def test_ctrl_c_of_fly_waiting_for_a_heartbeat_is_one_line_and_exit_130():
    rc, err = _interrupt(_gcs_popen("fly", str(SQUARE), "--instance", str(free_instance()),
                                    "--wait", "60"), "waiting for a heartbeat")
    assert rc == 130, err
    assert _errors(err) == ["fosmc-gcs fly: interrupted"], err


def test_ctrl_c_of_demo_is_one_line_exit_130_and_stops_its_vehicle(tmp_path):
    n = free_instance()
    rc, err = _interrupt(_gcs_popen("demo", "--instance", str(n), "--work-dir", str(tmp_path),
                                    "--out", str(tmp_path / "d.png")), "ready after")
    assert rc == 130, err
    assert err.strip().splitlines()[-1] == "fosmc-gcs demo: interrupted", err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    t_end = time.monotonic() + 15
    while not instance_ports_free(n):           # the vehicle is gone, its ports free again
        assert time.monotonic() < t_end, "the demo's vehicle outlived it"
        time.sleep(0.2)


def test_formation_connect_without_a_swarm_says_it_waits_and_fails_after_wait(tmp_path):
    temp = tmp_path / "temp"       # without --work-dir, its own folder goes to TMPDIR
    temp.mkdir()
    t0 = time.monotonic()
    out = _gcs("formation", "--connect", "--instance", str(free_instance()), "--segment", "6",
               "--wait", "2", "--out", str(tmp_path / "f.png"), timeout=60,
               env={"TMPDIR": str(temp)})
    took = time.monotonic() - t0
    assert out.returncode == 1, out.stderr
    assert list(temp.iterdir()) == []         # --connect wrote nothing: no empty folder left
    assert "waiting for a heartbeat on udpin:127.0.0.1:" in out.stderr
    line, = _errors(out.stderr)
    assert line.startswith("fosmc-gcs formation: timed out waiting for an autopilot HEARTBEAT")
    assert took < 15.0, took                           # was: 240 s, silent


@pytest.mark.parametrize("name, content, why", [
    ("p.params", b"MPC_XY_VEL_MAX 12\n", "not a .tlog or an onboard log (.npz, .onboard.json/.f64)"),
    ("empty.tlog", b"", "no LOCAL_POSITION_NED or ATTITUDE in it, nothing to plot")])
def test_plot_refuses_a_file_it_cannot_draw_before_writing(tmp_path, name, content, why):
    p = tmp_path / name
    p.write_bytes(content)
    out = _gcs("plot", str(p))
    assert out.returncode == 2, out.stderr
    line, = out.stderr.strip().splitlines()
    assert line == f"fosmc-gcs plot: {p}: {why}", line
    assert sorted(f.name for f in tmp_path.iterdir()) == [name]


@pytest.mark.parametrize("name, why", [("nonexistent.tlog", "no such file"),
                                       ("folder", "is a directory"),
                                       ("gone.npz", "no such file")])
def test_plot_of_a_path_that_is_not_a_file_is_one_line(tmp_path, name, why):
    # was: pymavlink opened it as a serial port, ModuleNotFoundError: serial, a traceback
    (tmp_path / "folder").mkdir()
    out = _gcs("plot", str(tmp_path / name))
    assert out.returncode == 2, out.stderr
    line, = out.stderr.strip().splitlines()
    assert line == f"fosmc-gcs plot: {tmp_path / name}: {why}", line
    assert sorted(f.name for f in tmp_path.iterdir()) == ["folder"]
    assert list((tmp_path / "folder").iterdir()) == []


def test_demo_refuses_an_output_path_it_cannot_write_before_it_flies(tmp_path):
    t0 = time.monotonic()
    out = _gcs("demo", "--out", "/nonexist/x.png", "--work-dir", str(tmp_path / "w"))
    assert out.returncode == 2, out.stderr
    line, = out.stderr.strip().splitlines()
    assert line == "fosmc-gcs demo: --out /nonexist/x.png: no such directory '/nonexist'", line
    assert time.monotonic() - t0 < 10 and not (tmp_path / "w").exists()


def test_formation_names_only_the_failing_check():
    out = _gcs("formation", "--count", "1")
    assert out.returncode == 2
    assert out.stderr.strip() == "fosmc-gcs formation: count 2..200 (got 1)", out.stderr
    out = _gcs("formation", "--count", "1", "--loss", "100")
    assert out.stderr.strip() == ("fosmc-gcs formation: loss 0..99 % (got 100), count 2..200 "
                                  "(got 1)"), out.stderr


def test_fly_to_a_tcp_address_nobody_listens_on_is_its_own_line_only(tmp_path):
    with socket.socket() as s:          # a port just free: nothing listens there
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    f = tmp_path / "m.yaml"
    f.write_text("waypoints: [[1, 1, 1]]\n")
    out = _gcs("fly", str(f), "--connect", f"tcp:127.0.0.1:{port}")
    assert out.returncode == 1, out.stderr
    assert out.stdout == ""                     # was: "[Errno 111] Connection refused sleeping" x2
    assert out.stderr.strip() == (f"fosmc-gcs fly: --connect tcp:127.0.0.1:{port}: "
                                  "Connection refused: is the vehicle running?"), out.stderr


def test_fly_to_a_signing_vehicle_without_its_key_says_so(start_vehicle, tmp_path):
    key = tmp_path / "key"
    key.write_text("ab" * 32)
    v = start_vehicle("--signing-key", str(key), client=False, wait=False)
    out = _gcs("fly", str(SQUARE), "--instance", str(v.instance), "--wait", "120", timeout=150)
    assert out.returncode == 1, out.stderr
    line, = _errors(out.stderr)
    assert line.endswith("(the vehicle signs its frames: give its key with --signing-key "
                         "FILE)"), line


@pytest.mark.slow
def test_formation_flies_a_signed_swarm_with_its_key_and_says_so_without_it(tmp_path):
    # Was: no --signing-key option, and without a key only "no COMMAND_ACK for command 512
    # after 4 tries".
    from gcs_tools.children import spawn
    from gcs_tools.demo import stop_process
    from gcs_tools.pytest_plugin import reserve_instances
    key = tmp_path / "key"
    key.write_text("ab" * 32)
    hold = reserve_instances(2)
    first = hold.instance
    hold.release()
    with open(tmp_path / "swarm.txt", "wb") as out:
        swarm = spawn([sys.executable, "-m", "vehicle", "--instance", str(first), "--count", "2",
                       "--speedup", "10", "--gcs-remote", "off", "--signing-key", str(key)],
                      stdout=out, stderr=subprocess.STDOUT, cwd=ROOT)
        try:
            fly = ("formation", "--connect", "--instance", str(first), "--count", "2",
                   "--segment", "6", "--rates", "100000", "--wait", "120",
                   "--work-dir", str(tmp_path / "work"), "--out", str(tmp_path / "f.png"))
            unsigned = _gcs(*fly, timeout=200)
            signed = _gcs(*fly, "--signing-key", str(key), timeout=300)
        finally:
            stop_process(swarm)
    assert unsigned.returncode == 1, unsigned.stderr
    line, = _errors(unsigned.stderr)
    # the first request it sends goes unanswered (COMMAND_ACK or PARAM_VALUE, by timing)
    assert line.startswith("fosmc-gcs formation: no ") and line.endswith(
        "(the vehicle signs its frames: give its key with --signing-key FILE)"), line
    assert signed.returncode == 0, signed.stderr
    assert "100000 B/s" in signed.stdout and (tmp_path / "f.png").stat().st_size > 0


def test_fly_with_another_key_than_the_vehicles_says_the_key_may_not_match(start_vehicle,
                                                                           tmp_path):
    key, other = tmp_path / "key", tmp_path / "other"
    key.write_text("ab" * 32)
    other.write_text("cd" * 32)
    v = start_vehicle("--signing-key", str(key), client=False, wait=False)
    from gcs_tools.link import GroundLink, api_address
    from vehicle.signing import load_key
    with GroundLink.connect(api_address(v.instance), signing_key=load_key(key)) as gl:
        gl.wait_heartbeat(timeout=120)        # it heartbeats, signed with its key
    out = _gcs("fly", str(SQUARE), "--instance", str(v.instance), "--wait", "3",
               "--signing-key", str(other), timeout=60)
    assert out.returncode == 1, out.stderr
    line, = _errors(out.stderr)
    # was: the timeout alone, "(last vehicle text: 'no STATUSTEXT')", no word of the key
    assert line == ("fosmc-gcs fly: timed out waiting for an autopilot HEARTBEAT (last vehicle "
                    "text: 'no STATUSTEXT') (a vehicle that signs with another key is not "
                    f"heard: is {other} its --signing-key?)"), line


def test_a_pause_of_the_ground_itself_is_not_taken_for_a_lost_vehicle(start_vehicle):
    from gcs_tools.fly import _watchdog
    from gcs_tools.link import GroundError, GroundLink, api_address

    v = start_vehicle(client=False, wait=False)
    with GroundLink.connect(api_address(v.instance)) as gl:
        gl.wait_heartbeat(timeout=120)
        gl.streaming(_watchdog(gl))
        time.sleep(LOST_AFTER + 1.0)            # not polled: the heartbeats queue up
        t_end = time.monotonic() + 2.0
        while time.monotonic() < t_end:         # read them: the vehicle is there
            gl.poll()
        assert gl.heartbeat_age() < 1.5
        os.killpg(v.proc.pid, signal.SIGKILL)   # and now it is gone
        t0 = time.monotonic()
        with pytest.raises(GroundError, match="lost the vehicle: no HEARTBEAT for 3"):
            while time.monotonic() < t0 + 10:
                gl.poll()
        assert time.monotonic() - t0 <= LOST_AFTER + 0.5

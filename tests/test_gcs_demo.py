"""`fosmc-gcs demo` and the ground tools end to end, against real vehicle processes."""
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import free_instance

from gcs_tools.demo import fly_spirals
from gcs_tools.plot import plot_log
from gcs_tools.record import read_tlog
from vehicle.ports import instance_ports

pytestmark = pytest.mark.serial   # dev.py test runs it alone (see pyproject.toml)


def _metric(text: str, axis: str, key: str) -> float:
    m = re.search(rf"^{axis}\s+{key}\s+(\S+)", text, re.M)
    assert m, f"no {axis} {key} row in:\n{text}"
    return float(m.group(1))


def test_demo_flies_the_spiral_through_mavlink_and_prints_the_metrics(tmp_path):
    # 10 s of spiral: shorter than the 20 s after which a 60 s run is measured, so the metrics
    # start after its first third (before: flown in full, then refused, rc 2)
    fig = tmp_path / "spiral.png"
    n = free_instance()
    out = subprocess.run(
        [sys.executable, "-m", "gcs_tools.cli", "demo", "--duration", "10", "--instance",
         str(n), "--work-dir", str(tmp_path), "--out", str(fig)],
        capture_output=True, text=True, timeout=400)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "metrics over t >= 3.33333 s" in out.stdout
    for axis in ("x", "y", "z"):
        assert _metric(out.stdout, axis, "rmse") < 0.02  # metres, against the analytic spiral
    assert _metric(out.stdout, "u_mu", "energy") > 0.0
    # the hints name this instance's ports (vehicle.ports; n >= 10: not PX4's 14540 + n)
    api = instance_ports(n).api_remote
    # ... and how to install the clients the vehicle does not bring (QA: a fresh demo's
    # .venv has neither, though the hints named them)
    assert f"MAVSDK:         udpin://0.0.0.0:{api}   (.venv/bin/pip install mavsdk)\n" in out.stdout
    assert (f"--master=udpin:127.0.0.1:{api}   (.venv/bin/pip install MAVProxy)\n"
            in out.stdout) and "QGroundControl" in out.stdout
    assert f"fly tests/data/square.plan --instance {n}" in out.stdout
    assert fig.stat().st_size > 50_000


def test_spiral_logs_are_complete_and_agree_with_each_other(tmp_path):
    flight, = fly_spirals(("fosmc",), duration=21.0, work_dir=tmp_path, instance=free_instance())
    r = flight.result
    # The onboard log holds every control period of the spiral.
    assert r.log.shape[0] == pytest.approx(21.0 / 1e-3, abs=2)
    assert np.all(np.diff(r.t) == pytest.approx(1e-3))
    # The .tlog (telemetry, NED) says the same as the onboard log (paper frame, ENU).
    track = read_tlog(flight.tlog)
    k = len(track.t_pos) // 2
    t_boot = track.t_pos[k]
    d = np.load(flight.onboard)
    j = int(np.argmin(np.abs(d["time_boot"] - t_boot)))
    assert track.pos_ned[k] == pytest.approx((d["y"][j], d["x"][j], -d["z"][j]), abs=0.01)
    assert len(track.t_pwm) > 10 and np.all((track.pwm >= 1000) & (track.pwm <= 2000))
    png, = plot_log(flight.tlog, tmp_path / "flight.png")
    assert png.stat().st_size > 50_000
    # Rotor forces and PWM are logged at the control rate: hover is 2.45 N / 1560 us a motor.
    assert np.median(r.column("f_1")) == pytest.approx(2.45, rel=0.05)
    assert np.median(r.column("pwm_3")) == pytest.approx(1560, abs=15)
    panels, motors = plot_log(flight.onboard, tmp_path / "onboard.png")
    assert panels.stat().st_size > 50_000 and motors.stat().st_size > 20_000


def test_compare_of_a_short_spiral_measures_its_last_two_thirds(tmp_path):
    # before: both flights flown, then refused ("late_from=20.0 s leaves fewer than 2 samples")
    out = subprocess.run(
        [sys.executable, "-m", "gcs_tools.cli", "compare", "--duration", "12", "--instance",
         str(free_instance()), "--work-dir", str(tmp_path), "--out", str(tmp_path / "c.png")],
        capture_output=True, text=True, timeout=400)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "metrics over t >= 4 s" in out.stdout
    for axis in ("x", "y", "z"):
        assert _metric(out.stdout, axis, "rmse") < 0.05
    assert (tmp_path / "c-fosmc.png").stat().st_size > 50_000
    assert (tmp_path / "c-twisting.png").stat().st_size > 50_000


def test_compare_switches_the_controller_by_parameter(tmp_path):
    fosmc, twisting = fly_spirals(("fosmc", "twisting"), duration=21.0, work_dir=tmp_path,
                                  instance=free_instance())
    assert fosmc.result.config.controller == "fosmc"
    assert twisting.result.config.controller == "twisting"
    tv = {name: f.result.metrics()["inputs"]["u_phi"]["tv"]
          for name, f in (("fosmc", fosmc), ("twisting", twisting))}
    # The twisting law switches sign(e1), sign(e2) every period: far more variation.
    assert tv["twisting"] > 10 * tv["fosmc"]
    assert all(math.isfinite(v) for v in tv.values())


def test_record_writes_a_tlog_that_mavlogdump_reads(start_vehicle, tmp_path):
    v = start_vehicle(client=False, wait=False)
    out = tmp_path / "rec.tlog"
    rec = subprocess.run(
        [sys.executable, "-m", "gcs_tools.cli", "record", str(out), "--instance",
         str(v.instance), "--sim-seconds", "3", "--wait", "180"],
        capture_output=True, text=True, timeout=300)
    assert rec.returncode == 0, rec.stdout + rec.stderr
    track = read_tlog(out)
    assert track.t_att[-1] - track.t_att[0] == pytest.approx(3.0, abs=0.3)
    dump = subprocess.run([sys.executable, "-m", "pymavlink.tools.mavlogdump", "--types",
                           "HEARTBEAT", str(out)], capture_output=True, text=True, timeout=60)
    beats = [ln for ln in dump.stdout.splitlines() if "HEARTBEAT" in ln]
    assert dump.returncode == 0 and len(beats) >= 3  # 1 Hz for 3 simulated seconds


def _fly_offboard(plan, v):
    """`fosmc-gcs fly PLAN --offboard` against vehicle `v`; the finished process (asserted OK)."""
    out = subprocess.run(
        [sys.executable, "-m", "gcs_tools.cli", "fly", str(plan), "--offboard", "--quiet",
         "--instance", str(v.instance), "--wait", "180"],
        capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr + v.log()
    return out


def test_fly_offboard_streams_a_yaml_mission_and_returns_home(start_vehicle, tmp_path):
    v = start_vehicle(client=False, wait=False)
    plan = tmp_path / "m.yaml"
    plan.write_text("takeoff: 3\nwaypoints:\n  - [4, 0, 3]\n"
                    "  - {north: 4, east: 4, up: 3, hold: 1.0, acceptance: 0.2}\nend: rtl\n")
    out = _fly_offboard(plan, v)
    errors = [float(e) for e in re.findall(r"arrival error\s+(\S+) m", out.stdout)]
    assert len(errors) == 2 and errors[1] <= 0.2 and errors[0] <= 0.1
    # Back at home, on the ground: ask the vehicle where it is.
    from gcs_tools.link import GroundLink, api_address

    with GroundLink.connect(api_address(v.instance)) as gl:
        gl.wait_heartbeat(10.0)
        m = gl.wait_message("LOCAL_POSITION_NED", 5.0)
        assert math.hypot(m.x, m.y) < 0.5 and abs(m.z) < 0.05
        assert not gl.armed


def test_fly_offboard_unrolls_do_jump_loops_and_flies_yaw_in_degrees(start_vehicle, tmp_path):
    # jump.plan: takeoff, waypoints 1 and 2, DO_JUMP back to 1 twice, land at 2; then a YAML
    # waypoint with yaw: 90 (degrees, as MAVLink's param4) on the same vehicle
    v = start_vehicle(client=False, wait=False)
    plan = Path(__file__).parent / "data" / "jump.plan"
    out = _fly_offboard(plan, v)
    visited = [int(s) for s in re.findall(r"item\s+(\d+) arrival error", out.stdout)]
    assert visited == [1, 2, 1, 2, 1, 2]
    east = tmp_path / "east.yaml"
    east.write_text("takeoff: 2\nwaypoints:\n  - {north: 0, east: 2, up: 2, yaw: 90, hold: 2}\n"
                    "end: land\n")
    out = _fly_offboard(east, v)
    from gcs_tools.link import GroundLink, api_address

    with GroundLink.connect(api_address(v.instance)) as gl:
        gl.wait_heartbeat(10.0)
        a = gl.wait_message("ATTITUDE", 5.0)
        assert a.yaw == pytest.approx(math.pi / 2, abs=0.05)  # landed facing east


def _children(pid: int) -> list[int]:
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as f:
            return [int(c) for c in f.read().split()]
    except OSError:
        return []


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_a_killed_demo_leaves_no_vehicle_running(tmp_path):
    """SIGKILL (what a CI timeout ends with) gives a tool no chance to stop its vehicle: the
    vehicle stops itself when the tool dies (children.spawn)."""
    import signal
    import time
    demo = subprocess.Popen(
        [sys.executable, "-m", "gcs_tools.cli", "demo", "--speedup", "1", "--duration", "60",
         "--instance", str(free_instance()), "--work-dir", str(tmp_path)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    vehicle = None
    try:
        end = time.monotonic() + 30.0
        while not (kids := _children(demo.pid)):
            assert time.monotonic() < end and demo.poll() is None, "the demo started no vehicle"
            time.sleep(0.05)
        vehicle = kids[0]
        assert _alive(vehicle)
        demo.send_signal(signal.SIGKILL)
        demo.wait(10.0)
        end = time.monotonic() + 20.0
        while _alive(vehicle):
            assert time.monotonic() < end, f"vehicle {vehicle} outlived the killed demo"
            time.sleep(0.05)
    finally:
        if demo.poll() is None:
            demo.kill()
            demo.wait(10.0)
        if vehicle is not None and _alive(vehicle):
            os.kill(vehicle, signal.SIGKILL)

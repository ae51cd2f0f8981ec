"""`fosmc-gcs` on bad input: one line and exit 2, before anything starts where the tool can
tell; a vehicle that refuses an option ends the wait for it at once, with its line."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import free_instance

from gcs_tools.demo import fly_spirals
from gcs_tools.formation import fly_formation
from gcs_tools.link import VehicleExited
from gcs_tools.pytest_plugin import reserve_instances

ROOT = Path(__file__).resolve().parents[1]


def _gcs(*argv, cwd=None, timeout=60):
    return subprocess.run([sys.executable, "-m", "gcs_tools.cli", *argv], capture_output=True,
                          text=True, timeout=timeout, cwd=cwd,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})


@pytest.mark.parametrize("argv, option", [
    (["demo", "--alpha", "0"], "--alpha"),
    (["demo", "--alpha", "1.5"], "--alpha"),
    (["demo", "--speedup", "0"], "--speedup"),
    (["demo", "--speedup", "max"], "--speedup"),
    (["demo", "--duration", "0"], "--duration"),
    (["compare", "--duration", "nan"], "--duration"),
    (["demo", "--instance", "-1"], "--instance"),
    (["formation", "--speedup", "0"], "--speedup"),
    (["formation", "--alpha", "0"], "--alpha"),
    (["formation", "--spacing", "-1"], "--spacing"),
    (["formation", "--segment", "-1"], "--segment"),
    (["formation", "--segment", "4"], "segment 4 s"),      # not more than the 5 s settling
    (["formation", "--latency", "-5"], "--latency"),
    (["formation", "--signing-key", "no-such-key"], "--signing-key"),
    (["formation", "--count", "1"], "count 2..200"),
    (["formation", "--count", "100000"], "count 2..200"),   # was exit 1 after a port scan
    # was "instance 10000: use 0..9999", an instance the user did not give
    (["formation", "--instance", "9999", "--count", "2"],
     "--instance 9999 --count 2: instances up to 9999 (the last would be 10000)"),
    (["record", "x.tlog", "--seconds", "-1"], "--seconds"),
    (["record", "x.tlog", "--sim-seconds", "0"], "--sim-seconds"),
    (["fly", "m.yaml", "--wait", "0"], "--wait"),
    (["fly", "m.yaml", "--timeout", "-3"], "--timeout"),
    (["fly", "m.yaml", "--instance", "10000"], "--instance"),
])
def test_bad_numbers_are_refused_in_one_line_before_anything_starts(tmp_path, argv, option):
    extra = ["--work-dir", str(tmp_path / "work")] if argv[0] in ("demo", "compare",
                                                                  "formation") else []
    out = _gcs(*argv, *extra, cwd=tmp_path)
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and option in lines[0] and "Traceback" not in out.stderr, out.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == []   # nothing started, nothing written


def test_a_vehicle_that_refuses_an_option_ends_the_demo_at_once_with_its_line(tmp_path):
    # fly_spirals does not check alpha itself: the vehicle it starts refuses it (exit 2).
    # Before, the ground waited for the vehicle's boot until the timeout.
    with pytest.raises(VehicleExited) as info:
        fly_spirals(alpha=0.0, duration=5.0, instance=free_instance(), work_dir=tmp_path,
                    timeout=60.0)
    assert info.value.returncode == 2
    assert "fosmc-sitl:" in str(info.value) and "alpha" in str(info.value)


def test_a_swarm_that_refuses_an_option_ends_the_formation_at_once_with_its_line(tmp_path):
    hold = reserve_instances(2)
    try:
        with pytest.raises(VehicleExited) as info:
            fly_formation(count=2, spacing=-1.0, segment=10.0, instance=hold.instance,
                          work_dir=tmp_path, timeout=60.0)
    finally:
        hold.release()
    assert info.value.returncode == 2
    assert "fosmc-sitl:" in str(info.value) and "spacing" in str(info.value)


@pytest.mark.parametrize("argv, why", [
    (["fly", "PLAN", "--connect", "garbage"],
     "'garbage': not an address: use udpin:HOST:PORT, udpout:HOST:PORT or tcp:HOST:PORT"),
    (["record", "r.tlog", "--seconds", "1", "--connect", "udpin:127.0.0.1:99999"],
     "'udpin:127.0.0.1:99999': port '99999': use 1..65535"),
    (["fly", "PLAN", "--connect", "udpout:127.0.0.1:0"], "port '0': use 1..65535"),
    (["fly", "PLAN", "--connect", "udpin:127.0.0.1"], "expected udpin:HOST:PORT"),
    (["record", "r.tlog", "--connect", "http:127.0.0.1:80"], "unknown scheme 'http'"),
    (["fly", "PLAN", "--connect", "/dev/ttyUSB0"], "serial ports are not supported"),
    (["fly", "PLAN", "--connect", "udp:"], "'udp:': expected udp:HOST:PORT"),
    (["fly", "PLAN", "--connect", "tcp:127.0.0.1:abc"], "port 'abc': use 1..65535"),
])
def test_a_malformed_connect_address_is_one_line_before_pymavlink_opens_it(tmp_path, argv, why):
    # "garbage" was opened as a serial port (ModuleNotFoundError: serial) and port 99999 failed
    # in bind() (OverflowError), both with a traceback and exit 1
    argv = [str(ROOT / "tests" / "data" / "square.plan") if a == "PLAN" else a for a in argv]
    out = _gcs(*argv, cwd=tmp_path, timeout=30)
    assert out.returncode == 2, out.stderr
    line, = out.stderr.strip().splitlines()
    assert line.startswith(f"fosmc-gcs {argv[0]}: error: argument --connect: ") and why in line, \
        line
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def _help(*argv) -> str:
    out = _gcs(*argv, "--help")
    assert out.returncode == 0, out.stderr
    return " ".join(out.stdout.split())     # argparse's line breaks as spaces


def test_formation_help_gives_the_default_of_every_option_that_has_one():
    text = _help("formation")
    for said in ("a leader and followers (default 3)", "(default line)",
                 "(--connect reads the homes; default 3)", "(default 100000,8000,3000)",
                 "(RAD_1_LAT_MS; default 0)", "(RAD_1_LOSS_PCT; default 0)",
                 "the first 5 s are not measured (default 20)", "the swarm's speedup (default 10)",
                 "figure path (default fosmc-formation.png)"):
        assert said in text, said


def test_record_help_says_it_records_until_stopped_without_a_duration():
    text = _help("record")
    assert "wall seconds to record (without it or --sim-seconds: until stopped with Ctrl-C)" \
        in text, text


@pytest.mark.parametrize("address", ["udpin::14550", "udp::14550", "tcpin::5760", "mcast:",
                                     "udpin:0.0.0.0:14550", "tcp:localhost:5760",
                                     "udpout:127.0.0.1:14550"])
def test_the_connect_addresses_pymavlink_opens_are_taken(address):
    """Review: an empty host (pymavlink binds every interface) and mcast: were refused."""
    from gcs_tools import checks
    assert checks.address(address) == address

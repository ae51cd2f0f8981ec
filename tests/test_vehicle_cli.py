"""The command line: `fosmc-sitl --help` documents every option with its default; bad values
are refused with a message saying what is accepted."""
import math
import subprocess
import sys

import pytest

from conftest import ROOT, free_instance


def run(*args, cwd=ROOT, timeout=60):
    return subprocess.run([sys.executable, "-m", "vehicle", *args], cwd=cwd, timeout=timeout,
                          capture_output=True, text=True)


def refused(*args, cwd=ROOT, instance=None):
    """A run of a vehicle that would fly 0.1 s, asserted to be refused in one line, exit 2."""
    n = free_instance() if instance is None else instance
    out = run("--instance", str(n), "--gcs-remote", "off", "--api-remote", "off",
              "--duration", "0.1", "--speedup", "max", *args, cwd=cwd, timeout=30)
    assert out.returncode == 2, out.stderr
    assert len(out.stderr.strip().splitlines()) == 1, out.stderr
    assert "Traceback" not in out.stderr
    return out.stderr


def test_help_documents_options_and_px4_defaults():
    out = run("--help")
    assert out.returncode == 0
    text = " ".join(out.stdout.split())
    for needle in ["--instance", "--speedup", "'max'", "--alpha", "(default: 0.6)", "--home",
                   "47.397742,8.545594,488.0", "18570+N", "14580+N", "14540+N",
                   "127.0.0.1:14550", "--log-dir", "--param", "--duration"]:
        assert needle in text, needle


@pytest.mark.parametrize("args,message", [
    (("--speedup", "fast"), "neither a number nor 'max'"),
    (("--home", "1,2"), "LAT,LON,ALT"),
    (("--gcs-remote", "here"), "HOST:PORT"),
    (("--instance", "10000"), "0..9999"),
    (("--count", "0"), "--count 0"),
    (("--alpha", "0", "--duration", "0.1"), "alpha"),
    (("--param", "NOPE=1", "--duration", "0.1"), "no such parameter"),
    # refused by name, one line, exit 2 (these were tracebacks, or ran with the value)
    (("--gcs-port", "70000"), "--gcs-port: 70000: a UDP port is 1..65535"),
    (("--gcs-remote", "127.0.0.1:0"), "--gcs-remote: 0: a UDP port is 1..65535"),
    (("--api-remote", ":x"), "--api-remote: 'x': expected a UDP port 1..65535"),
    (("--gcs-port", "-5"), "--gcs-port: -5: a UDP port is 1..65535"),
    (("--api-port", "70000"), "--api-port: 70000: a UDP port is 1..65535"),
    (("--duration", "nan"), "--duration: 'nan': simulated seconds, a finite number > 0"),
    (("--duration", "-1"), "--duration: '-1': simulated seconds, a finite number > 0"),
    (("--duration", "0"), "--duration: '0': simulated seconds, a finite number > 0"),
    (("--home", "0,0,1e12"), "altitude 1e+12 m; use -500..9000 m AMSL"),
    (("--tick", "nan"), "tick nan s must be a whole number"),
    # a ZeroDivisionError traceback when --tick's check came first (review)
    (("--dt", "0"), "dt=0.0 s is outside the accepted range (0, 0.02]"),
    (("--dt", "1e-400"), "dt=0.0 s is outside the accepted range (0, 0.02]"),
    (("--dt", "nan"), "dt=nan s is outside the accepted range (0, 0.02]"),
    (("--dt", "0.05"), "dt=0.05 s is outside the accepted range (0, 0.02]"),
    (("--param", "FOS_ALPHA=0.9", "--duration", "0.1"),
     "FOS_ALPHA is fixed at 0.6 for this run (0.9 asked); set it with --alpha"),
    # were taken and ignored: one vehicle started, exit 0
    (("--grid", "--duration", "0.1"), "--grid spreads the homes of a swarm: give --count N"),
    (("--spacing", "3", "--duration", "0.1"), "--spacing spreads the homes of a swarm"),
    # was: "no such file"
    (("--signing-key", str(ROOT), "--duration", "0.1"),
     f"--signing-key {ROOT}: a directory, not a key file"),
])
def test_bad_arguments_are_refused_with_a_reason(args, message):
    out = run("--instance", str(free_instance()), "--gcs-remote", "off", "--api-remote", "off",
              *args)
    assert out.returncode == 2
    assert message in out.stderr
    assert "Traceback" not in out.stderr


def test_a_swarm_refuses_a_spacing_that_stacks_its_vehicles():
    """--count 2 --spacing 0 would start both vehicles on one spot. Refused before any link
    binds, so only the first instance is reserved."""
    base = free_instance()
    for spacing in ("0", "-3", "nan"):
        out = run("--instance", str(base), "--count", "2", "--spacing", spacing,
                  "--gcs-remote", "off", "--duration", "0.1", "--speedup", "max")
        assert out.returncode == 2, spacing
        assert f"--spacing {float(spacing)!r} m: use a finite number > 0" in out.stderr
        assert "Traceback" not in out.stderr


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_a_saved_parameter_files_system_id_is_passed_over(tmp_path, personality):
    """QA: MAVProxy's `param save` of an ArduPilot vehicle holds SYSID_THISMAV; loaded on
    another instance it was refused ("SYSID_THISMAV is fixed at 41"), exit 2, as MAV_SYS_ID is
    passed over."""
    f = tmp_path / "saved.parm"
    f.write_text("SYSID_THISMAV 40\nMAV_SYS_ID 40\nMIS_TAKEOFF_ALT 3.0\n")
    out = run("--instance", str(free_instance()), "--personality", personality, "--params",
              str(f), "--gcs-remote", "off", "--api-remote", "off", "--duration", "0.1",
              "--speedup", "max")
    assert out.returncode == 0, out.stderr
    from vehicle.__main__ import _params_file
    assert _params_file(str(f)) == {"MIS_TAKEOFF_ALT": 3.0}


def test_help_shows_no_empty_default_for_params():
    """QA N4: --params showed "(default: {})"."""
    text = " ".join(run("--help").stdout.split())
    assert "{}" not in text
    assert "(e.g. fosmc-sim tune's best.params)" in text


@pytest.mark.parametrize("args,message", [
    (("--tick", "0.011"), "tick 0.011 s: at most 0.01 s"),
    (("--tick", "60"), "tick 60.0 s: at most 0.01 s"),
    (("--tick", "0.04", "--dt", "0.02"), "tick 0.04 s: at most 0.02 s"),   # one period
])
def test_a_tick_longer_than_10_ms_is_refused(args, message):
    """QA L4: --tick 60 --duration 1 ran to t=60 s (--duration is checked between ticks), and
    streams are checked once per tick (ATTITUDE's 100 Hz needs ticks of 10 ms)."""
    assert message in refused(*args)


def test_the_longest_tick_is_10_ms_and_duration_is_honoured_with_it():
    from vehicle.app import VehicleOptions, tick_steps
    assert tick_steps(VehicleOptions(tick=0.01)) == 10
    assert tick_steps(VehicleOptions(tick=0.02, dt=0.02)) == 1
    with pytest.raises(ValueError, match=r"tick 0.012 s: at most 0.01 s"):
        tick_steps(VehicleOptions(tick=0.012))
    out = run("--instance", str(free_instance()), "--gcs-remote", "off", "--api-remote", "off",
              "--tick", "0.01", "--duration", "0.3", "--speedup", "10")
    assert out.returncode == 0, out.stderr
    assert "stopped at t=0.30 s sim" in out.stderr


def test_an_empty_bind_address_is_refused_and_every_interface_is_spelled_out():
    """QA L5: --bind "" bound every interface (the default is 127.0.0.1); 0.0.0.0 still does."""
    assert "--bind: '': an address of this machine (0.0.0.0 for every interface)" in \
        refused("--bind", "")
    from vehicle.__main__ import parser
    assert parser().parse_args(["--bind", "0.0.0.0"]).bind == "0.0.0.0"
    assert parser().parse_args([]).bind == "127.0.0.1"


def test_an_empty_log_dir_is_refused_and_nothing_is_written(tmp_path):
    """QA L5: --log-dir "" wrote the logs into the current directory."""
    assert "--log-dir: '': a directory (. for this one)" in refused("--log-dir", "", cwd=tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == []


BAD_BINDS = [
    ("notanaddr", "notanaddr:{} (Name or service not known): no such host or address"),
    ("192.0.2.1", "(Cannot assign requested address): 192.0.2.1 is not an address of this "
                  "machine"),                                   # TEST-NET-1 (RFC 5737)
]


@pytest.mark.parametrize("bind,message", BAD_BINDS)
def test_a_bind_address_is_said_to_be_unknown_or_not_of_this_machine(bind, message):
    """QA N5: these ended with "is another instance running?", right only when the port is
    taken (EADDRINUSE)."""
    n = free_instance()
    err = refused("--bind", bind, instance=n)
    assert message.format(18570 + n) in err
    assert "another instance" not in err


@pytest.mark.parametrize("bind,message", BAD_BINDS)
def test_the_tcp_links_say_so_too(bind, message):
    """The ardupilot personality's TCP SERIAL ports (the UDP links bind first, so in-process)."""
    from vehicle.link import LinkConfig
    from vehicle.tcp_link import TcpLink
    with pytest.raises(OSError) as exc:
        TcpLink(LinkConfig("serial0", (bind, 5760), None, tcp=True))
    assert message.format(5760) in str(exc.value)
    assert "ArduPilot SITL running" not in str(exc.value)


def test_a_taken_port_still_asks_for_another_instance():
    import socket
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        err = refused("--gcs-port", str(port))
    assert f"gcs link cannot bind UDP 127.0.0.1:{port} (Address already in use); is another " \
           "instance running? Use --instance N or the port options" in err


@pytest.mark.parametrize("option,remote", [("--gcs-remote", "nosuchhost.invalid:1234"),
                                           ("--api-remote", "nosuchhost.invalid:5")])
def test_a_remote_host_that_does_not_resolve_is_refused(option, remote):
    """QA M1: taken, then every datagram looked the name up again (a 10x run fell to about
    1x). .invalid never resolves (RFC 2606); refused() bounds the run (30 s) should this
    machine have no DNS to ask."""
    assert f"{option}: 'nosuchhost.invalid': no IPv4 address for this host name (" in \
        refused(option, remote)


def test_remote_host_names_are_looked_up_once_into_ipv4_addresses():
    """QA M1: the link sends to the address found at start, never to a name; numeric
    addresses and :PORT stay as they are."""
    from vehicle.__main__ import parser
    from vehicle.link import Link, LinkConfig
    args = parser().parse_args(["--gcs-remote", "localhost:1234", "--api-remote", "127.0.0.1:5"])
    assert args.gcs_remote == ("127.0.0.1", 1234)
    assert args.api_remote == ("127.0.0.1", 5)
    assert parser().parse_args(["--gcs-remote", ":7"]).gcs_remote == ("127.0.0.1", 7)
    link = Link(LinkConfig("gcs", ("127.0.0.1", 0), ("localhost", 14550)))   # the Python API
    try:
        assert link.remote == ("127.0.0.1", 14550)
    finally:
        link.sock.close()


def test_a_binary_params_file_is_named_and_said_not_to_be_text(tmp_path):
    """QA: "'utf-8' codec can't decode byte 0xff..." without the file's name (fosmc-sim's
    read_params_file says it the same way)."""
    f = tmp_path / "blob.params"
    f.write_bytes(b"MIS_TAKEOFF_ALT 2\n\xff\xfe\x00\x01")
    err = refused("--params", str(f))
    assert f"--params {f}: not a text parameter file (byte 0xff at offset 18 is not " \
        "UTF-8)" in err, err


@pytest.mark.parametrize("args,farthest,largest", [
    (("--count", "2", "--spacing", "1e300"), "1e+300", "10000"),
    (("--count", "3", "--spacing", "3e7"), "6e+07", "5000"),
    (("--count", "7", "--grid", "--spacing", "4473"), "10001.9", "4472.135"),
])
def test_a_spacing_that_puts_a_home_out_of_the_vehicles_range_is_refused(args, farthest,
                                                                         largest):
    """QA 44 item 6: --spacing 1e300 put the second home at [32.2, 63.15] and flew (exit 0);
    every home must stay within limits.MAX_HORIZONTAL (10 km) of the first, the vehicle's
    range for any target. One line, exit 2, the largest spacing that fits."""
    err = refused(*args)
    assert f"the farthest home would be {farthest} m from the first" in err
    assert "within 10000 m" in err and f"use --spacing {largest} or less" in err


@pytest.mark.parametrize("count,grid,largest", [(2, False, 10000.0), (7, True, 4472.135),
                                                (100, True, 785.6742), (10000, False, 1.0001)])
def test_the_largest_spacing_named_fits_and_a_millimetre_more_does_not(count, grid, largest):
    from vehicle.limits import MAX_HORIZONTAL
    from vehicle.frames import LocalTangentPlane
    from vehicle.swarm import spread_homes
    home = (47.4, 8.5, 488.0)
    ltp = LocalTangentPlane(*home)
    homes = spread_homes(home, count, largest, grid)
    far = max(math.hypot(*ltp.to_local(*h)[:2]) for h in homes)
    assert MAX_HORIZONTAL - 1.0 < far <= MAX_HORIZONTAL + 1e-6, far
    with pytest.raises(ValueError, match=f"use --spacing {largest:.7g} or less"):
        spread_homes(home, count, largest + 0.001, grid)

"""fosmc-sim sweep/tune's checks before anything runs: the scheduler's address and handshake,
empty paths, a SPEC that cannot fit in memory (QA round 41). No cluster starts here, so these
run beside the other tests (test_sweep.py's Dask clusters run alone: it is `serial`); the
silent-listener cases wait out the 10 s connect timeout idle.
"""
import subprocess
import sys
import time

import pytest

from fosmc_sitl import cli
from test_sweep import TUNE, _write


# sweep and tune share the connection (sweep.cluster): the late reset and an address without
# a protocol are checked on sweep only
@pytest.mark.parametrize("command, listener, reset_after", [
    ("sweep", "silent", None), ("tune", "silent", None), ("sweep", "resets", 1.0),
    ("tune", "resets", 1.0), ("sweep", "resets late", 12.0), ("sweep", "silent, no scheme", None)])
def test_a_listener_that_never_answers_or_resets_is_one_line_and_exit_2(tmp_path, command,
                                                                        listener, reset_after):
    """Something that accepts the TCP connection and never answers (QA: hung forever), or
    closes it with a reset, soon or after the 10 s (QA: a ConnectionResetError traceback at
    25 s from a listener that closed after 24 s): one line and exit 2 within the 10 s connect
    timeout, handshake included, DIR not made."""
    import socket
    import struct
    import threading
    spec = _write(tmp_path, "scenario: hover\nduration: 1\ngrid: {UNC_MASS: [1.0]}\n"
                  if command == "sweep" else TUNE)
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.bind(("127.0.0.1", 0))
    server.listen(8)
    accepted, stop = [], threading.Event()

    def serve():
        server.settimeout(0.2)
        while not stop.is_set():
            try:
                conn, _ = server.accept()
            except OSError:
                continue
            accepted.append(conn)
            if reset_after is not None:   # a reset (SO_LINGER 0) instead of a FIN
                time.sleep(reset_after)
                conn.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
                conn.close()
    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    # distributed reads an address without a protocol as tcp://
    scheme = "" if "no scheme" in listener else "tcp://"
    scheduler = f"{scheme}127.0.0.1:{server.getsockname()[1]}"
    try:
        t0 = time.monotonic()
        done = subprocess.run([sys.executable, "-m", "fosmc_sitl.cli", command, spec, "--out",
                               str(tmp_path / "out"), "--scheduler", scheduler,
                               "--no-progress"], capture_output=True, text=True, timeout=60)
        waited = time.monotonic() - t0
    finally:
        stop.set()
        thread.join()
        for conn in accepted:
            conn.close()
        server.close()
    assert done.returncode == 2 and done.stdout == "", done.stderr
    assert done.stderr.count("\n") == 1 and "Traceback" not in done.stderr, done.stderr
    assert done.stderr.startswith(f"fosmc-sim {command}: error: --scheduler {scheduler}: "
                                  "could not connect to the scheduler: ")
    if listener != "resets":
        assert done.stderr.endswith("no answer within 10 s\n") and 9.5 < waited < 15.0
    else:
        assert "ConnectionResetError" in done.stderr and waited < 8.0
    assert accepted and not (tmp_path / "out").exists()


@pytest.mark.parametrize("command", ["sweep", "tune"])
@pytest.mark.parametrize("option, message", [
    ("--out", "--out '': an empty path; give a directory"),
    ("--scheduler", "--scheduler '': an empty address; give one such as tcp://host:8786, or "
                    "no --scheduler for the embedded cluster")])
def test_an_empty_out_or_scheduler_is_one_line_and_exit_2(tmp_path, monkeypatch, capsys,
                                                          command, option, message):
    """QA: --out "" wrote into the current directory, --scheduler "" quietly started the
    local cluster."""
    spec = _write(tmp_path, "scenario: hover\nduration: 1\ngrid: {UNC_MASS: [1.0]}\n"
                  if command == "sweep" else TUNE)
    run = tmp_path / "cwd"
    run.mkdir()
    monkeypatch.chdir(run)
    argv = [command, spec, "--out", "" if option == "--out" else "out", "--no-progress"]
    if option == "--scheduler":
        argv += ["--scheduler", ""]
    assert cli.main(argv) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err == f"fosmc-sim {command}: error: {message}\n"
    assert list(run.iterdir()) == []


@pytest.mark.parametrize("command", ["sweep", "tune"])
def test_a_spec_whose_flights_cannot_fit_in_memory_is_a_bad_spec(tmp_path, monkeypatch, capsys,
                                                                 command):
    """A SPEC duration whose flight's signals cannot fit where it flies is refused before
    anything runs (the rule of fosmc-sim --duration). SPEC durations stop at 1e5 s, which
    fits a machine of 18 GB, so the machine's memory is made 1 GiB here."""
    from fosmc_sitl import scenarios
    monkeypatch.setattr(scenarios, "_memory", lambda: 2 ** 30)
    text = ("scenario: hover\nduration: 1e4\ngrid: {UNC_MASS: [1.0]}\n" if command == "sweep"
            else TUNE.replace("duration: 2", "duration: 1e4"))
    out = tmp_path / "out"
    assert cli.main([command, _write(tmp_path, text), "--out", str(out), "--no-progress"]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.count("\n") == 1
    assert captured.err.startswith(
        f"fosmc-sim {command}: error: SPEC: duration=10000 s at dt=0.001 s needs 1.68 GiB "
        f"(its metrics' signals) and this machine has 1 GiB: at most {2**30 // 180 * 1e-3:.4g} "
        "s at this dt"), captured.err
    assert not out.exists()


@pytest.mark.parametrize("command", ["sweep", "tune"])
def test_more_workers_than_this_machine_holds_is_one_line_and_exit_2(tmp_path, capsys,
                                                                     command):
    """--workers 100000 started that many processes: a count above this machine's memory /
    the memory a worker process takes is refused before anything starts, and --help says the
    bound; the bound itself passes this check (the bad SPEC after it is what is refused)."""
    import os

    from fosmc_sitl import sweep
    memory = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    most = memory // (200 * 2 ** 20)
    assert sweep.max_workers() == most
    spec = _write(tmp_path, "scenario: hover\nduration: 1\ngrid: {UNC_MASS: [1.0]}\n"
                  if command == "sweep" else TUNE)
    out = tmp_path / "out"
    t0 = time.monotonic()
    for n in (100000, most + 1):
        assert cli.main([command, spec, "--out", str(out), "--workers", str(n)]) == 2
        captured = capsys.readouterr()
        assert captured.out == "" and captured.err == (
            f"fosmc-sim {command}: error: --workers {n}: this machine holds at most {most} "
            f"(its {memory / 2 ** 30:.3g} GiB of memory / 200 MiB, what a worker process "
            "takes)\n")
    assert time.monotonic() - t0 < 5.0 and not out.exists()
    bad = _write(tmp_path, "scenario: hover\n", "bad.yaml")
    assert cli.main([command, bad, "--out", str(out), "--workers", str(most)]) == 2
    assert "--workers" not in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main([command, "--help"])
    assert (f"at most {most}: this machine's memory / 200 MiB a worker takes"
            in " ".join(capsys.readouterr().out.split()))

"""Flight log files: .tlog frames readable by pymavlink, onboard log packed into .npz."""
import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from vehicle.logs import OnboardLog, TlogWriter, load_raw


def test_tlog_frames_read_back_with_their_timestamps(tmp_path):
    packer = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    t = [1_700_000_000_000_000]
    w = TlogWriter(tmp_path / "a.tlog", usec=lambda: t[0])
    for k in range(5):
        t[0] += 250_000
        w.write(packer.attitude_encode(k * 100, 0.1 * k, 0.0, 0.0, 0.0, 0.0, 0.0).pack(packer))
    w.close()
    log = mavutil.mavlink_connection(str(tmp_path / "a.tlog"))
    got = []
    while (m := log.recv_match(type="ATTITUDE")) is not None:
        got.append((m.time_boot_ms, round(m._timestamp, 3)))
    assert got == [(k * 100, 1_700_000_000.0 + 0.25 * (k + 1)) for k in range(5)]


def test_onboard_log_packs_every_row_into_npz_columns(tmp_path):
    log = OnboardLog(tmp_path / "f", ["t", "x", "z"], {"t": "s", "x": "m", "z": "m"},
                     {"alpha": 0.6})
    rows = np.column_stack([np.arange(2500) * 1e-3, np.sin(np.arange(2500)), np.full(2500, 1.25)])
    for block in np.array_split(rows, 7):
        log.append(block)
    out = log.close()
    d = np.load(out)
    assert list(d["columns"]) == ["t", "x", "z"]
    assert np.array_equal(d["x"], rows[:, 1]) and d["t"].shape == (2500,)
    assert json.loads(str(d["meta"]))["alpha"] == 0.6
    assert not (tmp_path / "f.onboard.f64").exists()


def test_raw_onboard_log_survives_a_kill_before_close(tmp_path):
    script = textwrap.dedent(f"""
        import numpy as np, time
        from vehicle.logs import OnboardLog
        log = OnboardLog({str(tmp_path / 'k')!r}, ["t", "x"], {{}}, {{}})
        log.append(np.array([[0.0, 1.0], [0.001, 2.0]]))
        log.flush()
        print("ready", flush=True)
        time.sleep(30)
    """)
    p = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "ready"
        p.send_signal(signal.SIGKILL)
        p.wait(5)
    finally:
        if p.poll() is None:
            p.kill()
    data = load_raw(tmp_path / "k.onboard.json")
    assert data["x"].tolist() == [1.0, 2.0]


def _gcs(*argv, cwd):
    root = Path(__file__).resolve().parents[1]
    return subprocess.run([sys.executable, "-m", "gcs_tools.cli", *argv], capture_output=True,
                          text=True, timeout=60, cwd=cwd,
                          env={**os.environ, "PYTHONPATH": str(root)})


HEADER = {"columns": ["t", "x"], "units": {}, "meta": {}, "dtype": "<f8"}


@pytest.mark.parametrize("header, why", [
    ("{}", "not an onboard log header (no columns, units, meta, dtype)"),     # was: KeyError
    (json.dumps({k: v for k, v in HEADER.items() if k != "dtype"}),
     "not an onboard log header (no dtype)"),
    ("[1, 2]", "not an onboard log header (a JSON object with columns, units, meta, dtype; "
     "got [1, 2])"),
    ("{", "not an onboard log header (not valid JSON: "),
    (json.dumps({**HEADER, "columns": "t"}),
     "columns: expected a list of distinct column names, got 't'"),
    (json.dumps({**HEADER, "meta": [0.6]}), "meta: expected a JSON object, got [0.6]"),
    (json.dumps({**HEADER, "dtype": "<i2"}), "dtype: expected a float type such as \"<f8\", "
     "got '<i2'"),
])
@pytest.mark.parametrize("command", ["pack", "plot"])
def test_a_damaged_raw_header_is_one_line_naming_it_and_nothing_is_touched(tmp_path, command,
                                                                          header, why):
    (tmp_path / "e.onboard.json").write_text(header)
    (tmp_path / "e.onboard.f64").write_bytes(np.zeros(4).tobytes())
    out = _gcs(command, "e.onboard.json", cwd=tmp_path)
    assert out.returncode == 2, out.stderr
    line, = out.stderr.strip().splitlines()
    assert line.startswith(f"fosmc-gcs {command}: e.onboard.json: {why}"), line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["e.onboard.f64", "e.onboard.json"]


def test_pack_without_the_rows_file_says_so_and_deletes_nothing(tmp_path):
    # was: "wrote e.npz" (0 rows), exit 0, and the header deleted
    (tmp_path / "e.onboard.json").write_text(json.dumps(HEADER))
    out = _gcs("pack", "e.onboard.json", cwd=tmp_path)
    assert out.returncode == 2, out.stderr
    assert out.stderr.strip() == ("fosmc-gcs pack: e.onboard.f64: no such file (the rows of "
                                  "e.onboard.json)"), out.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["e.onboard.json"]


def test_pack_of_a_killed_vehicles_log_keeps_its_whole_rows(tmp_path):
    # a kill may cut the last row short (and leave fewer rows than were appended)
    log = OnboardLog(tmp_path / "k", ["t", "x"], {"t": "s", "x": "m"}, {"alpha": 0.6})
    log.append(np.array([[0.0, 1.0], [0.001, 2.0], [0.002, 3.0]]))
    log.flush()
    with open(tmp_path / "k.onboard.f64", "r+b") as f:
        f.truncate(2 * 16 + 5)
    out = _gcs("pack", "k.onboard.json", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "wrote k.npz"
    d = np.load(tmp_path / "k.npz")
    assert d["x"].tolist() == [1.0, 2.0] and d["t"].tolist() == [0.0, 0.001]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["k.npz"]


@pytest.mark.parametrize("reader", ["load_raw", "load_onboard", "pack_raw"])
def test_the_readers_check_a_raw_header_as_the_gcs_commands_do(tmp_path, reader):
    """vehicle.logs is the one place a raw log is opened and checked (read_raw_header): its
    readers refuse a damaged header with the one line fosmc-gcs prints (was: KeyError, or
    pack_raw writing an .npz of no rows and deleting the header), and touch nothing."""
    from vehicle import logs
    (tmp_path / "e.onboard.json").write_text(json.dumps({**HEADER, "dtype": "<i2"}))
    (tmp_path / "e.onboard.f64").write_bytes(np.zeros(4).tobytes())
    with pytest.raises(ValueError) as err:
        getattr(logs, reader)(tmp_path / "e.onboard.f64")
    assert str(err.value) == (f"{tmp_path / 'e.onboard.json'}: dtype: expected a float type "
                              "such as \"<f8\", got '<i2'")
    (tmp_path / "e.onboard.f64").unlink()
    (tmp_path / "e.onboard.json").write_text(json.dumps(HEADER))
    if reader == "pack_raw":
        with pytest.raises(ValueError, match=r"e\.onboard\.f64: no such file \(the rows of "
                                             r"e\.onboard\.json\)$"):
            logs.pack_raw(tmp_path / "e.onboard.json")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["e.onboard.json"]

"""Flight log files: .tlog frames readable by pymavlink, onboard log packed into .npz."""
import json
import signal
import subprocess
import sys
import textwrap

import numpy as np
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

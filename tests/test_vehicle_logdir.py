"""--log-dir: the vehicle leaves an event log, a .tlog of its frames and the onboard .npz."""
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from pymavlink import mavutil

from conftest import ROOT, free_instance


def test_log_dir_holds_tlog_and_onboard_log_of_the_run(tmp_path):
    n = free_instance()
    # The API link sends to 14540+N (nobody listens): the .tlog holds what was sent.
    subprocess.run([sys.executable, "-m", "vehicle", "--instance", str(n), "--gcs-remote", "off",
                    "--speedup", "max", "--duration", "3",
                    "--log-dir", str(tmp_path)], cwd=ROOT, check=True, timeout=60,
                   capture_output=True)
    npz = list(tmp_path.glob("*.npz"))
    tlog = list(tmp_path.glob("*.tlog"))
    assert len(npz) == 1 and len(tlog) == 1 and list(tmp_path.glob("*.log"))
    d = np.load(npz[0])
    # One row per control period, stamped with the vehicle's simulated time since boot.
    assert d["time_boot"].shape == (3000,)
    assert d["time_boot"][0] == 0.001 and abs(d["time_boot"][-1] - 3.0) < 1e-9
    assert {"x", "z", "u_mu", "s_z"} <= set(d["columns"])
    log = mavutil.mavlink_connection(str(tlog[0]))
    times = []
    while (m := log.recv_match(type="ATTITUDE")) is not None:
        times.append(m.time_boot_ms)
    assert len(times) > 250 and times == sorted(times)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_logs_are_complete_after_sigterm_or_ctrl_c(start_vehicle, tmp_path, sig):
    logs = tmp_path / "logs"
    v = start_vehicle("--log-dir", str(logs))
    t_ready = time.monotonic()
    while time.monotonic() - t_ready < 1.0:   # about 10 simulated seconds at 10x
        v.mav.recv_match(blocking=True, timeout=0.1)
    v.proc.send_signal(sig)
    assert v.proc.wait(20) == 0
    npz, = logs.glob("*.npz")
    tlog, = logs.glob("*.tlog")
    assert not list(logs.glob("*.onboard.*"))     # packed, the raw rows removed
    d = np.load(npz)
    t = d["time_boot"]
    assert t.size > 5000 and np.allclose(np.diff(t), 1e-3)
    assert set(d["mode"]) == {50593792.0}   # PX4 AUTO.LOITER, the mode on the ground
    assert np.all(d["armed"] == 0.0)
    log = mavutil.mavlink_connection(str(tlog))
    last = None
    while (m := log.recv_match(type="SYSTEM_TIME")) is not None:
        last = m.time_boot_ms
    assert last is not None and last / 1000.0 > t[-1] - 1.5  # the tlog runs to the end too


def test_a_killed_vehicle_loses_at_most_the_last_second_and_its_log_plots_and_packs(
        start_vehicle, tmp_path):
    logs = tmp_path / "logs"
    v = start_vehicle("--log-dir", str(logs))
    last_seen = 0.0
    end = time.monotonic() + 1.5          # about 15 simulated seconds at 10x
    while time.monotonic() < end:
        m = v.mav.recv_match(type="SYSTEM_TIME", blocking=True, timeout=0.2)
        if m is not None:
            last_seen = max(last_seen, m.time_boot_ms / 1000.0)
    v.proc.send_signal(signal.SIGKILL)
    v.proc.wait(10)
    assert not list(logs.glob("*.npz"))                 # nobody packed it
    header, = logs.glob("*.onboard.json")
    tlog, = logs.glob("*.tlog")

    # Flushed once per simulated second: at most the last second (and one tick) is lost.
    from vehicle.logs import load_raw
    rows = load_raw(header)
    assert last_seen > 10.0
    assert rows["time_boot"][-1] >= last_seen - 1.0 - 0.011
    assert np.allclose(np.diff(rows["time_boot"]), 1e-3)
    log = mavutil.mavlink_connection(str(tlog))
    tlog_last = 0.0
    while (m := log.recv_match(type="SYSTEM_TIME")) is not None:
        tlog_last = m.time_boot_ms / 1000.0
    assert tlog_last >= last_seen - 1.0 - 0.011

    # What it left plots as it is, and packs into the usual .npz with one command.
    gcs = [sys.executable, "-m", "gcs_tools.cli"]
    plot = subprocess.run(gcs + ["plot", str(header), "--out", str(tmp_path / "raw.png")],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert plot.returncode == 0, plot.stderr
    assert (tmp_path / "raw.png").stat().st_size > 10_000
    pack = subprocess.run(gcs + ["pack", str(header)], cwd=ROOT, capture_output=True,
                          text=True, timeout=60)
    assert pack.returncode == 0, pack.stderr
    npz, = logs.glob("*.npz")
    assert str(npz) in pack.stdout and not list(logs.glob("*.onboard.*"))
    d = np.load(npz)
    assert np.array_equal(d["time_boot"], rows["time_boot"]) and "meta" in d.files
    again = subprocess.run(gcs + ["pack", str(header)], cwd=ROOT, capture_output=True,
                           text=True, timeout=60)
    assert again.returncode == 2 and again.stderr.count("\n") == 1   # one clear line


def test_a_vehicle_closed_in_process_leaves_the_root_logger_as_it_found_it(tmp_path):
    import logging

    from vehicle.app import Vehicle, VehicleOptions

    before = list(logging.getLogger().handlers)
    v = Vehicle(VehicleOptions(instance=free_instance(), speedup=None, gcs_remote=None,
                               api_remote_off=True, log_dir=tmp_path))
    assert len(logging.getLogger().handlers) == len(before) + 1
    v.close()
    assert logging.getLogger().handlers == before
    assert len(list(tmp_path.glob("*.log"))) == 1

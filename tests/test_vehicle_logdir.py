"""--log-dir: the vehicle leaves an event log, a .tlog of its frames and the onboard .npz."""
import subprocess
import sys

import numpy as np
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

"""A real MAVSDK client's log_files plugin against a vehicle process (qa46)."""
import time

import pytest

pytest.importorskip("mavsdk")
from mavsdk.plugins import log_files  # noqa: E402


@pytest.mark.parametrize("drone", ["10"], indirect=True)
def test_mavsdk_log_files_sees_no_logs_at_once_not_a_timeout(drone):
    """MAVSDK's log_files plugin on a vehicle process: without an answer get_entries() ends in
    TIMEOUT after about 7.5 s (qa46); with the empty LOG_ENTRY it says NO_LOGFILES at once
    ("No logs available")."""
    _, system = drone
    t0 = time.monotonic()
    try:
        entries, result = log_files.LogFiles(system).get_entries(), None
    except log_files.LogFilesError as exc:
        entries, result = None, exc.result
    wall = time.monotonic() - t0
    print(f"get_entries(): {entries!r} {result!r} in {wall:.2f} s")
    assert (entries, result) == (None, log_files.LogFilesResult.NO_LOGFILES)
    assert wall < 3.0

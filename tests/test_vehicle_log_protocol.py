"""The MAVLink log protocol over real UDP: LOG_REQUEST_LIST answered with no logs (qa46)."""
from pymavlink import mavutil

from served import Served, ground
from vehicle.log_transfer import LogTransfer

mavlink = mavutil.mavlink


def test_log_request_list_is_answered_with_no_logs():
    """One LOG_ENTRY, num_logs 0 (ArduPilot's AP_Logger, PX4's log handler with none): MAVSDK's
    get_entries() an empty list at once, not TIMEOUT."""
    ep = Served(LogTransfer)
    gl = ground(ep)
    try:
        gl.conn.mav.log_request_list_send(*gl.target, 0, 0xFFFF)
        e = gl.wait_message("LOG_ENTRY", 2.0)
        assert (e.id, e.num_logs, e.last_log_num, e.size) == (0, 0, 0, 0)
    finally:
        gl.close()
        ep.close()


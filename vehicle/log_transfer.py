"""The log download microservice (LOG_REQUEST_LIST, LOG_ENTRY): there are no logs to serve.

The vehicle keeps no onboard logs a ground station could download over MAVLink (--log-dir
writes its .tlog and .npz to the local disk, read there). It still answers LOG_REQUEST_LIST as
ArduPilot's AP_Logger and PX4's mavlink_log_handler do with nothing stored: one LOG_ENTRY with
id 0 and num_logs 0, which QGC's Log Download and MAVProxy's `log list` read as an empty
list, and MAVSDK's log_files as NO_LOGFILES, at once rather than after a timeout.
LOG_REQUEST_DATA (there is no log of that id), LOG_ERASE (nothing to erase) and
LOG_REQUEST_END change nothing and get no answer, as the protocol has none for them.
"""
from __future__ import annotations

from .link import Connection, Link

__all__ = ["LogTransfer"]


class LogTransfer:
    """LOG_REQUEST_LIST answered with an empty list over the vehicle's connection."""

    def __init__(self, conn: Connection):
        self.conn = conn
        conn.subscribe("LOG_REQUEST_LIST", self._on_request_list)

    def _on_request_list(self, m, link: Link) -> None:
        if not self.conn.is_for_us(m):
            return
        # id 0, num_logs 0, last_log_num 0, time_utc 0, size 0: no logs
        self.conn.send(self.conn.packer.log_entry_encode(0, 0, 0, 0, 0), link)

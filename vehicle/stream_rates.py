"""ArduPilot's stream rates: the SRn_* parameters and REQUEST_DATA_STREAM (ardupilot personality).

ArduPilot streams by group (personality.StreamGroup: EXT_STAT, POSITION, EXTRA1 ...), one rate
per group and serial port, kept in the parameters SRn_<group> (Hz, integers 0..50, ArduPilot's
range; 0 stops the group). A REQUEST_DATA_STREAM sets the group's rate on the link it came from
and writes it into that link's SRn_<group>, as ArduPilot's handle_request_data_stream does
(MAV_DATA_STREAM_ALL sets every group but PARAMS). Setting SRn_<group> (PARAM_SET, --param)
changes the rate at once on every link of n; a refused value (not an integer, outside 0..50)
is answered as every refused parameter is (PARAM_VALUE of the old value and a STATUSTEXT).
A rate asked above 50 Hz by REQUEST_DATA_STREAM is taken as 50, with a STATUSTEXT.
SET_MESSAGE_INTERVAL stays per link and per message and does not touch SRn (as ArduPilot).

Which links each SRn governs (`SR_OF_LINK`):

    SR0  TCP SERIAL0 (5760+10i), and the UDP links: the GCS link (to 14550) and the API link
         (to 14540+i). In ArduPilot SITL a ground station or MAVSDK on UDP sees MAVProxy's
         forward of SERIAL0, whose rates SR0 sets, and its REQUEST_DATA_STREAM reaches
         SERIAL0 through MAVProxy: a request on any of these links sets SR0 for all of them.
    SR1  TCP SERIAL1 (5762+10i)
    SR2  TCP SERIAL2 (5763+10i)
"""
from __future__ import annotations

import logging

from .link import Connection, Link, mavlink
from .params import INT32, Param, ParamTable
from .personality import StreamGroup

__all__ = ["StreamRates", "SR_OF_LINK", "MAX_HZ"]

log = logging.getLogger("vehicle.stream_rates")

MAX_HZ = 50           # ArduPilot's @Range of every SRn_* parameter
SR_OF_LINK = {"gcs": 0, "api": 0, "serial0": 0, "serial1": 1, "serial2": 2}
_SERIALS = 3


class StreamRates:
    """SRn_* in `table` for each of `groups`, applied through `telemetry.set_rates`, and
    REQUEST_DATA_STREAM on `conn`."""

    def __init__(self, conn: Connection, table: ParamTable, telemetry,
                 groups: tuple[StreamGroup, ...]):
        self.conn = conn
        self.table = table
        self.telemetry = telemetry
        self.groups = groups
        self._by_id = {g.stream_id: g for g in groups if g.stream_id is not None}
        self._links: dict[int, list[Link]] = {n: [] for n in range(_SERIALS)}
        for lk in conn.links:
            n = SR_OF_LINK.get(lk.name)
            if n is not None:
                self._links[n].append(lk)
        for n in range(_SERIALS):
            for g in groups:
                what = ", ".join(g.messages) if g.messages else "none streamed here"
                table.add(Param(f"SR{n}_{g.name}", g.default_hz, 0, MAX_HZ,
                                f"SERIAL{n} {g.name} stream rate ({what})"
                                + (" and the UDP links" if n == 0 else ""), "Hz",
                                type=INT32, apply=self._applier(n, g)))
                self._apply(n, g, g.default_hz)
        conn.subscribe("REQUEST_DATA_STREAM", self._on_request)

    def _applier(self, n: int, group: StreamGroup):
        return lambda hz: self._apply(n, group, hz)

    def _apply(self, n: int, group: StreamGroup, hz: float) -> None:
        if not group.messages:
            return
        for lk in self._links[n]:
            self.telemetry.set_rates(lk, group.messages, float(hz))

    def _on_request(self, msg, link: Link) -> None:
        if not self.conn.is_for_us(msg):
            return
        if msg.start_stop not in (0, 1):    # ArduPilot ignores any other value
            self.conn.statustext(mavlink.MAV_SEVERITY_WARNING,
                                 f"Data stream start_stop {msg.start_stop}: use 0 or 1", link)
            return
        sid = msg.req_stream_id
        if sid == mavlink.MAV_DATA_STREAM_ALL:
            groups = [g for g in self.groups if g.name != "PARAMS"]   # as ArduPilot
        elif sid in self._by_id:
            groups = [self._by_id[sid]]
        else:
            known = ", ".join(str(i) for i in sorted(self._by_id))
            self.conn.statustext(mavlink.MAV_SEVERITY_WARNING,
                                 f"Data stream {sid} unknown; use 0 or {known}", link)
            return
        hz = int(msg.req_message_rate) if msg.start_stop else 0
        if hz > MAX_HZ:
            self.conn.statustext(mavlink.MAV_SEVERITY_WARNING,
                                 f"Data stream rate {hz} Hz: {MAX_HZ} Hz taken", link)
            hz = MAX_HZ
        n = SR_OF_LINK.get(link.name)
        for g in groups:
            if n is None:                   # a link no SRn covers: that link only
                self.telemetry.set_rates(link, g.messages, float(hz))
            else:
                self.table.set(f"SR{n}_{g.name}", hz)

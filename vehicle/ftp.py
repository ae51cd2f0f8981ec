"""MAVLink FTP (FILE_TRANSFER_PROTOCOL), answered as a vehicle that holds no files.

Why answer at all: MAVProxy (and other ground stations) first try to download the parameters
as the file `@PARAM/param.pck` over MAVLink FTP and fall back to PARAM_REQUEST_LIST only when
that fails. A vehicle that ignores FTP makes them wait for the FTP timeout (MAVProxy: about 10
retries, 5-10 s) before any parameter can be set. A NAK says at once that the file is not there.

Nothing is served: every request is answered with the NAK the MAVLink FTP spec
(https://mavlink.io/en/services/ftp.html) gives a server without that file or session, so
AUTOPILOT_VERSION does not claim MAV_PROTOCOL_CAPABILITY_FTP (the personalities leave it clear).

Payload header (little endian, 12 bytes): seq u16, session u8, opcode u8, size u8,
req_opcode u8, burst_complete u8, padding u8, offset u32; then data. A reply carries the
request's seq + 1, its session and, in req_opcode, the request's opcode; a NAK's data[0] is the
MAV_FTP_ERR code (size 1).
"""
from __future__ import annotations

import logging
import struct

from .link import Connection, Link, mavlink

__all__ = ["FtpService", "nak_error"]

log = logging.getLogger("vehicle.ftp")

_HEADER = struct.Struct("<HBBBBBBI")
PAYLOAD_LEN = 251

ACK = mavlink.MAV_FTP_OPCODE_ACK          # 128
NAK = mavlink.MAV_FTP_OPCODE_NAK          # 129

# Requests that name a path: the path does not exist here.
_PATH_OPS = {mavlink.MAV_FTP_OPCODE_LISTDIRECTORY, mavlink.MAV_FTP_OPCODE_OPENFILERO,
             mavlink.MAV_FTP_OPCODE_REMOVEFILE, mavlink.MAV_FTP_OPCODE_REMOVEDIRECTORY,
             mavlink.MAV_FTP_OPCODE_TRUNCATEFILE, mavlink.MAV_FTP_OPCODE_RENAME,
             mavlink.MAV_FTP_OPCODE_CALCFILECRC}
# Requests that would create something: there is no writable file system.
_WRITE_OPS = {mavlink.MAV_FTP_OPCODE_CREATEFILE, mavlink.MAV_FTP_OPCODE_OPENFILEWO,
              mavlink.MAV_FTP_OPCODE_CREATEDIRECTORY}
# Requests within a session: no session is ever open.
_SESSION_OPS = {mavlink.MAV_FTP_OPCODE_TERMINATESESSION, mavlink.MAV_FTP_OPCODE_READFILE,
                mavlink.MAV_FTP_OPCODE_WRITEFILE, mavlink.MAV_FTP_OPCODE_BURSTREADFILE}
# Always acknowledged (spec: None is ignored and ACKed; resetting no sessions succeeds).
_ACK_OPS = {mavlink.MAV_FTP_OPCODE_NONE, mavlink.MAV_FTP_OPCODE_RESETSESSION}


def nak_error(opcode: int) -> int | None:
    """The MAV_FTP_ERR a file-less server answers request `opcode` with (None: an ACK)."""
    if opcode in _ACK_OPS:
        return None
    if opcode in _PATH_OPS:
        return mavlink.MAV_FTP_ERR_FILENOTFOUND
    if opcode in _WRITE_OPS:
        return mavlink.MAV_FTP_ERR_FILEPROTECTED
    if opcode in _SESSION_OPS:
        return mavlink.MAV_FTP_ERR_INVALIDSESSION
    return mavlink.MAV_FTP_ERR_UNKNOWNCOMMAND


class FtpService:
    """Answers every FILE_TRANSFER_PROTOCOL request addressed to us, on the asker's link."""

    def __init__(self, conn: Connection):
        self.conn = conn
        self.naks_sent = 0
        conn.subscribe("FILE_TRANSFER_PROTOCOL", self._on_ftp)

    def _on_ftp(self, m, link: Link) -> None:
        if not self.conn.is_for_us(m):
            return
        payload = bytes(m.payload)
        if len(payload) < _HEADER.size:
            return                            # not a request anyone could expect an answer to
        seq, session, opcode, size, _req, _burst, _pad, _offset = _HEADER.unpack_from(payload)
        if opcode in (ACK, NAK):
            return                            # a reply (another server's): not ours to answer
        error = nak_error(opcode)
        data = b"" if error is None else bytes((error,))
        reply = _HEADER.pack((seq + 1) & 0xFFFF, session, ACK if error is None else NAK,
                             len(data), opcode, 0, 0, 0) + data
        if error is not None:
            self.naks_sent += 1
            log.debug("FTP opcode %d (%r) refused with error %d", opcode,
                      payload[_HEADER.size:_HEADER.size + size], error)
        self.conn.send(self.conn.packer.file_transfer_protocol_encode(
            0, m.get_srcSystem(), m.get_srcComponent(),
            list(reply.ljust(PAYLOAD_LEN, b"\0"))), link)

"""MAVLink FTP over a real loopback UDP socket: the vehicle holds no files and says so at once
with the spec's NAK (https://mavlink.io/en/services/ftp.html), so that a ground station's
`@PARAM/param.pck` download fails fast and it falls back to PARAM_REQUEST_LIST."""
import struct

import pytest
from pymavlink import mavutil

from served import Served
from vehicle.ftp import FtpService

mavlink = mavutil.mavlink
HEADER = struct.Struct("<HBBBBBBI")


@pytest.fixture
def gcs():
    ep = Served(FtpService, heartbeat=False)
    c = mavutil.mavlink_connection(f"udpout:127.0.0.1:{ep.port}", source_system=255,
                                   source_component=190)
    yield ep, c
    c.close()
    ep.close()


def request(c, seq, opcode, data=b"", session=0, target=1):
    payload = HEADER.pack(seq, session, opcode, len(data), 0, 0, 0, 0) + data
    c.mav.file_transfer_protocol_send(0, target, 1, list(payload.ljust(251, b"\0")))


def reply(c, wall=2.0):
    m = c.recv_match(type="FILE_TRANSFER_PROTOCOL", blocking=True, timeout=wall)
    assert m is not None, "no FILE_TRANSFER_PROTOCOL reply"
    assert (m.target_system, m.target_component) == (255, 190)
    seq, session, opcode, size, req, _, _, _ = HEADER.unpack_from(bytes(m.payload))
    return seq, session, opcode, req, bytes(m.payload[12:12 + size])


def test_param_pck_is_answered_file_not_found_with_the_next_seq(gcs):
    _, c = gcs
    request(c, 41, mavlink.MAV_FTP_OPCODE_OPENFILERO, b"@PARAM/param.pck?withdefaults=1")
    assert reply(c) == (42, 0, mavlink.MAV_FTP_OPCODE_NAK, mavlink.MAV_FTP_OPCODE_OPENFILERO,
                        bytes([mavlink.MAV_FTP_ERR_FILENOTFOUND]))


@pytest.mark.parametrize("opcode, error", [
    (mavlink.MAV_FTP_OPCODE_LISTDIRECTORY, mavlink.MAV_FTP_ERR_FILENOTFOUND),
    (mavlink.MAV_FTP_OPCODE_CREATEFILE, mavlink.MAV_FTP_ERR_FILEPROTECTED),
    (mavlink.MAV_FTP_OPCODE_BURSTREADFILE, mavlink.MAV_FTP_ERR_INVALIDSESSION),
    (mavlink.MAV_FTP_OPCODE_TERMINATESESSION, mavlink.MAV_FTP_ERR_INVALIDSESSION),
    (77, mavlink.MAV_FTP_ERR_UNKNOWNCOMMAND),
])
def test_other_requests_get_the_nak_of_a_server_without_files(gcs, opcode, error):
    _, c = gcs
    request(c, 65535, opcode, b"/", session=3)
    assert reply(c) == (0, 3, mavlink.MAV_FTP_OPCODE_NAK, opcode, bytes([error]))


def test_reset_sessions_is_acknowledged(gcs):
    _, c = gcs
    request(c, 7, mavlink.MAV_FTP_OPCODE_RESETSESSION)
    assert reply(c) == (8, 0, mavlink.MAV_FTP_OPCODE_ACK, mavlink.MAV_FTP_OPCODE_RESETSESSION,
                        b"")


def test_requests_for_another_system_get_no_answer(gcs):
    ep, c = gcs
    request(c, 1, mavlink.MAV_FTP_OPCODE_OPENFILERO, b"@PARAM/param.pck", target=2)
    c.mav.file_transfer_protocol_send(0, 1, 1, [0] * 251)   # NONE: answered, marks the end
    seq, _, opcode, req, _ = reply(c)
    assert (seq, opcode, req) == (1, mavlink.MAV_FTP_OPCODE_ACK, mavlink.MAV_FTP_OPCODE_NONE)
    assert ep.service.naks_sent == 0

"""MAVLink 2 framing of outgoing messages without pymavlink's per-frame Python work.

pymavlink builds every frame through a chain of Python objects (a header object, a bytearray
grown three times, a CRC object); at PX4's stream rates that is about 300 frames per vehicle
per simulated second, and most of the vehicle's own time. Here the payload is packed once per
message with the message class's own `struct.Struct` (its fields read in wire order, arrays
expanded, as pymavlink's generated `pack` does), trailing zeros are stripped as MAVLink 2
allows, and each link's frame is the 10-byte header, the payload and the CRC-16/MCRF4XX
(pymavlink's own `mcrf4xx`, C code from `fastcrc`). The bytes are pymavlink's to the last bit;
tests/test_framing.py checks that for every message the vehicle sends. Signed frames and
anything unusual go through pymavlink unchanged.
"""
from __future__ import annotations

import struct

from pymavlink.dialects.v20 import common as _dialect

__all__ = ["payload_of", "frame", "available"]

_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_mcrf4xx = getattr(_dialect, "mcrf4xx", None)     # None when fastcrc is not installed
available = _mcrf4xx is not None

# message class -> its fields in wire order as (attribute, array length) pairs
_PLANS: dict[type, tuple[tuple[str, int], ...]] = {}


def _plan(cls) -> tuple[tuple[str, int], ...]:
    plan = _PLANS.get(cls)
    if plan is None:
        # array_lengths follows ordered_fieldnames (wire order); fieldtypes follows fieldnames.
        # A char array is one 's' item, kept raw by pymavlink in _<name>_raw.
        types = dict(zip(cls.fieldnames, cls.fieldtypes))
        plan = tuple((f"_{name}_raw", 0) if types[name] == "char" else (name, n)
                     for name, n in zip(cls.ordered_fieldnames, cls.array_lengths))
        _PLANS[cls] = plan
    return plan


def payload_of(msg) -> bytes:
    """The message's MAVLink 2 payload: packed in wire order, trailing zeros stripped."""
    values = []
    for name, n in _plan(type(msg)):
        v = getattr(msg, name)
        if n:
            values.extend(v[:n])
        else:
            values.append(v)
    payload = msg.unpacker.pack(*values)
    stripped = payload.rstrip(b"\0")
    return stripped if stripped else payload[:1]


def frame(payload: bytes, msg_id: int, crc_extra: int, seq: int, sysid: int,
          compid: int) -> bytes:
    """An unsigned MAVLink 2 frame of `payload`."""
    head = _HEADER.pack(0xFD, len(payload), 0, 0, seq, sysid, compid, msg_id & 0xFFFF,
                        msg_id >> 16)
    body = head + payload
    crc = _mcrf4xx(bytes((crc_extra,)), _mcrf4xx(body[1:], 0xFFFF))
    return body + _CRC.pack(crc)

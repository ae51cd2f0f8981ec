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

The streams skip pymavlink's message object too: `encode.<name>(...)` takes exactly the
arguments of pymavlink's `<name>_encode` and returns a `Packed` that already holds the
stripped payload (packed by the generated encoder straight from its arguments, in wire order),
which the links frame as any message (a signed link, or a reader of a field, gets pymavlink's
own object from it). tests/test_framing.py checks it against pymavlink for every message of
the dialect.

The dialect is MAVLink's common set; a message only ArduPilot's dialect has (ardupilotmega:
EKF_STATUS_REPORT, AHRS2, which the ArduPilot personality sends) is encoded from that dialect's
class, with its own CRC extra.
"""
from __future__ import annotations

import inspect
import struct

from pymavlink.dialects.v20 import ardupilotmega as _ardupilot
from pymavlink.dialects.v20 import common as _dialect

__all__ = ["payload_of", "frame", "available", "encode", "Packed", "message_class"]

# The header after its magic byte (length, flags, seq, sysid, compid, msgid): the CRC covers
# exactly these bytes and the payload, so no slice of the frame is copied for it.
_HEADER = struct.Struct("<BBBBBBHB")
_MAGIC = b"\xfd"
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
    if type(msg) is Packed:
        return msg._data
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


_EXTRA = [bytes((k,)) for k in range(256)]     # CRC extra bytes, made once


def frame(payload: bytes, msg_id: int, crc_extra: int, seq: int, sysid: int,
          compid: int) -> bytes:
    """An unsigned MAVLink 2 frame of `payload`."""
    body = _HEADER.pack(len(payload), 0, 0, seq, sysid, compid, msg_id & 0xFFFF,
                        msg_id >> 16) + payload
    return _MAGIC + body + _CRC.pack(_mcrf4xx(_EXTRA[crc_extra], _mcrf4xx(body, 0xFFFF)))


class Packed:
    """An outgoing message without pymavlink's object: its class, its `<name>_encode`
    arguments and its MAVLink 2 payload (`_data`, trailing zeros stripped). Links read what
    they read of a pymavlink message (`_payload`, `get_msgId()`, `crc_extra`, `pack`, `_pack`);
    `message()` is pymavlink's object with the same fields, built on first need (signing, a
    field read)."""

    __slots__ = ("_cls", "_args", "_data", "_payload", "_message")

    def __init__(self, cls, args: tuple, data: bytes):
        self._cls = cls
        self._args = args
        self._data = data
        # None until the first link frames it (link.Link.pack, Link.stream): "not sent yet",
        # which is how Connection lets the log see a message once however many links send it
        self._payload = None
        self._message = None

    @property
    def unpacker(self):
        return self._cls.unpacker

    @property
    def crc_extra(self) -> int:
        return self._cls.crc_extra

    def get_msgId(self) -> int:
        return self._cls.id

    def get_type(self) -> str:
        return self._cls.msgname

    def message(self):
        """pymavlink's message object of these arguments."""
        if self._message is None:
            self._message = self._cls(*self._args)
        return self._message

    def pack(self, mav, force_mavlink1: bool = False) -> bytes:
        return self.message().pack(mav, force_mavlink1=force_mavlink1)

    def _pack(self, mav, crc_extra: int, payload: bytes, force_mavlink1: bool = False) -> bytes:
        return self.message()._pack(mav, crc_extra, payload, force_mavlink1=force_mavlink1)

    def __getattr__(self, name: str):
        # any other attribute (a field, to_dict, get_srcSystem ...) is pymavlink's
        if name.startswith("__"):
            raise AttributeError(name)
        return getattr(self.message(), name)


def message_class(name: str):
    """pymavlink's class of message `name` (e.g. "ATTITUDE"): common's, else ArduPilot's."""
    key = f"MAVLINK_MSG_ID_{name.upper()}"
    dialect = _dialect if hasattr(_dialect, key) else _ardupilot
    return dialect.mavlink_map[getattr(dialect, key)]


def _encoder(name: str):
    """`encode.<name>`: pymavlink's `<name>_encode` arguments (and defaults) in, a Packed out.
    Generated once per message: each argument goes straight to its wire position of the
    message's struct (arrays expanded, char arrays as pymavlink packs them: the raw bytes),
    and the payload is packed and stripped there, once."""
    cls = message_class(name)
    dialect = _dialect if hasattr(_dialect.MAVLink, f"{name}_encode") else _ardupilot
    params = list(inspect.signature(getattr(dialect.MAVLink, f"{name}_encode"))
                  .parameters.values())[1:]
    if [p.name for p in params] != list(cls.fieldnames):
        raise ValueError(f"{name}_encode arguments {[p.name for p in params]} are not the "
                         f"fields {cls.fieldnames} of {cls.__name__}")
    ns = {"_Packed": Packed, "_new": object.__new__, "_cls": cls, "_pk": cls.unpacker.pack}
    args = []
    for k, p in enumerate(params):
        if p.default is inspect.Parameter.empty:
            args.append(p.name)
        else:
            ns[f"_d{k}"] = p.default
            args.append(f"{p.name}=_d{k}")
    types = dict(zip(cls.fieldnames, cls.fieldtypes))
    wire = []
    for f, n in zip(cls.ordered_fieldnames, cls.array_lengths):
        if n and types[f] != "char":
            wire.extend(f"{f}[{i}]" for i in range(n))
        else:
            wire.append(f)
    names = ", ".join(cls.fieldnames)
    src = (f"def {name}({', '.join(args)}):\n"
           f"    _p = _pk({', '.join(wire)})\n"
           # Packed(_cls, args, data), without the call of its __init__ (streams: every frame)
           f"    _m = _new(_Packed)\n"
           f"    _m._cls = _cls\n"
           f"    _m._args = ({names},)\n"
           f"    _m._data = _p.rstrip(b'\\0') or _p[:1]\n"
           f"    _m._payload = _m._message = None\n"
           f"    return _m\n")
    exec(src, ns)
    return ns[name]


class _Encoders:
    """`encode.attitude(time_boot_ms, roll, ...)`: each message's encoder, made on first use."""

    def __getattr__(self, name: str):
        if name.startswith("__"):
            raise AttributeError(name)
        fn = _encoder(name)
        setattr(self, name, fn)
        return fn


encode = _Encoders()

"""The parameter microservice over one typed table.

Protocol (MAVLink param protocol, PX4 flavour): PARAM_REQUEST_LIST answers every parameter with
the right param_count and param_index; PARAM_REQUEST_READ by index or by name; PARAM_SET checks
type, finiteness and range, applies the value (an `apply` callback may refuse with ValueError,
e.g. when the science rejects it), and answers PARAM_VALUE with the value now in force. A refused
set is answered with the unchanged value plus a STATUSTEXT saying why. Integer parameters use
PX4's bytewise encoding (the int32's four bytes travel in the float field) or, for the ArduPilot
personality, ArduPilot's C-cast (the float is the integer's value; a fractional one is cut to
an integer as AP_Param::set_float does, 2000.7 to 2000, not refused).

An alias (ParamTable.add_alias) is a second name for a parameter in other units or numbering
(ArduPilot's RTL_ALT in cm for RTL_RETURN_ALT in m): setting either sets both, the target's
range and checks apply (unless the alias has ArduPilot's own range: add_alias), a value set
through the alias reads back as set, and both are listed.
"""
from __future__ import annotations

import logging
import math
import struct
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from fosmc_sitl.parameters import as_sent, check_value

from .link import Connection, Link, mavlink

__all__ = ["Param", "ParamTable", "ParamService", "REAL32", "INT32"]

log = logging.getLogger("vehicle.params")

REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
INT32 = mavlink.MAV_PARAM_TYPE_INT32


@dataclass
class Param:
    """One parameter: a name of at most 16 characters, a type, its range and what it does."""

    name: str
    default: float
    min: float
    max: float
    doc: str
    unit: str = ""
    type: int = REAL32
    apply: Callable[[float], None] | None = None   # raise ValueError to refuse
    value: float = field(init=False)
    # (target name, to_target, from_target, accepted values or None, own range, context) for
    # an alias (ParamTable.add_alias)
    alias: tuple | None = field(default=None, compare=False)
    # for a parameter fixed for the run (min == max): how to set it instead, e.g. "--alpha"
    set_with: str = ""

    def __post_init__(self):
        if not (1 <= len(self.name) <= 16):
            raise ValueError(f"parameter name {self.name!r} must have 1..16 characters")
        if not (self.min <= self.default <= self.max):
            raise ValueError(f"{self.name}: default {self.default} outside [{self.min}, {self.max}]")
        self.value = int(self.default) if self.type == INT32 else float(self.default)


def encode_value(param: Param, c_cast: bool = False) -> float:
    """The float that carries `param` on the wire (integers bytewise as PX4, or C-cast as
    ArduPilot)."""
    if param.type == INT32 and not c_cast:
        return struct.unpack("<f", struct.pack("<i", int(param.value)))[0]
    return float(param.value)


def ardupilot_int(raw: float) -> float:
    """The integer ArduPilot's AP_Param::set_float makes of a PARAM_SET value for an AP_Int32:
    0.01 added away from zero in float32, so that 2.9999999 is 3, clamped to int32, then cut
    toward zero (2000.7 is 2000, -3.995 is -4). Non-finite values pass (refused later)."""
    if not math.isfinite(raw):
        return float(raw)
    v = float(np.float32(raw) + np.float32(-0.01 if raw < 0 else 0.01))
    return float(math.trunc(min(max(v, -2147483648.0), 2147483647.0)))


def decode_value(raw: float, param_type: int, c_cast: bool = False) -> float:
    """Inverse of encode_value for an incoming PARAM_SET; with c_cast an integer parameter
    takes a fractional value as ArduPilot does (ardupilot_int)."""
    if c_cast and param_type == INT32:
        return ardupilot_int(raw)
    if not c_cast and param_type in (INT32, mavlink.MAV_PARAM_TYPE_UINT32, mavlink.MAV_PARAM_TYPE_INT16,
                      mavlink.MAV_PARAM_TYPE_UINT16, mavlink.MAV_PARAM_TYPE_INT8,
                      mavlink.MAV_PARAM_TYPE_UINT8):
        return float(struct.unpack("<i", struct.pack("<f", raw))[0])
    return float(raw)


def _type_name(param_type: int) -> str:
    """MAV_PARAM_TYPE_<NAME> of a PARAM_SET's param_type without the prefix, or the number."""
    entry = mavlink.enums["MAV_PARAM_TYPE"].get(param_type)
    return entry.name.removeprefix("MAV_PARAM_TYPE_") if entry is not None else \
        f"type {param_type}"


class ParamTable:
    """Ordered, typed parameters: the index on the wire is the registration order."""

    def __init__(self):
        self._params: list[Param] = []
        self._by_name: dict[str, int] = {}
        self._aliases: dict[str, list[Param]] = {}     # target name -> its aliases
        self.version = 0    # counts the values set: readers of the table re-read on a change

    def add(self, param: Param) -> Param:
        if param.name in self._by_name:
            raise ValueError(f"parameter {param.name} defined twice")
        self._by_name[param.name] = len(self._params)
        self._params.append(param)
        return param

    def add_alias(self, name: str, target: str, to_target: Callable[..., float | None],
                  from_target: Callable[[float], float | None], doc: str, unit: str = "",
                  integer: bool = False, values: tuple[int, ...] | None = None,
                  range: tuple[float, float] | None = None, context: bool = False,
                  default: float | None = None) -> Param:
        """`name` for parameter `target`: value from_target(target's), set through
        to_target; its range is the target's converted, or `values` when given.

        A value set through the alias reads back as set. With its own `range` (ArduPilot's, wider than PX4's) the alias keeps the value set
        through it and writes to_target(value) into the target without the target's range
        (e.g. 0 where ArduPilot disables what PX4's range cannot); to_target may raise
        ValueError to refuse. `context`: to_target is called (value, table). to_target None:
        the target is left as it is (only the alias changes); from_target None: the alias
        keeps its value when the target changes (`default` when it has none yet)."""
        t = self.param(target)
        conv = (lambda v: int(round(from_target(v)))) if integer else from_target
        keeping = (lambda v: None if (x := from_target(v)) is None else
                   (int(round(x)) if integer else x))
        if range is not None:
            lo, hi = range
        elif values is not None:
            lo, hi = min(values), max(values)
        else:
            lo, hi = sorted((conv(t.min), conv(t.max)))
        first = keeping(t.value)
        p = Param(name, default if first is None else first, lo, hi,
                  f"{doc} (alias of {target})", unit, INT32 if integer else REAL32)
        p.alias = (target, to_target, keeping, values, range is not None, context)
        self.add(p)
        self._aliases.setdefault(target, []).append(p)
        return p

    def linked(self, name: str) -> list[str]:
        """`name` first, then every other name of the same parameter (target and aliases)."""
        p = self.param(name)
        target = p.alias[0] if p.alias is not None else name
        names = [target] + [a.name for a in self._aliases.get(target, ())]
        return [name] + [n for n in names if n != name]

    def __len__(self) -> int:
        return len(self._params)

    def __iter__(self):
        return iter(self._params)

    def __contains__(self, name: str) -> bool:
        return name in self._by_name

    def __getitem__(self, name: str) -> float:
        return self._params[self._by_name[name]].value

    def index(self, name: str) -> int:
        return self._by_name[name]

    def at(self, index: int) -> Param:
        return self._params[index]

    def param(self, name: str) -> Param:
        return self._params[self._by_name[name]]

    def set(self, name: str, value: float) -> Param:
        """Check and apply one value; ValueError (unchanged table) says what is accepted."""
        p = self.param(name)
        if p.type == REAL32:
            value = as_sent(value, (p.value, p.min, p.max))
        if p.min == p.max and value != p.min:
            raise ValueError(f"{name} is fixed at {p.min:g} for this run ({value:g} asked)"
                             + (f"; set it with {p.set_with}" if p.set_with else ""))
        new = check_value(name, value, p.min, p.max, integer=p.type == INT32)
        if p.alias is not None:
            target, to_target, _, values, own, context = p.alias
            if values is not None and int(new) not in values:
                raise ValueError(f"{name} {new:g} not accepted: use one of "
                                 f"{', '.join(map(str, values))}")
            if new == p.value:          # already so: FENCE_ENABLE 1 keeps FENCE_ACTION's
                return p
            x = to_target(new, self) if context else to_target(new)
            if x is not None and own:
                self._store(self.param(target), x)       # ArduPilot's range, not PX4's
            elif x is not None:
                self.set(target, x)     # the target's checks; refreshes p
            # the value asked reads back as asked, also where several map onto one target
            # value (FS_GCS_ENABLE 3 and 1 both return; ArduPilot keeps the 3)
            p.value = new
            self.version += 1
            return p
        self._store(p, new)
        return p

    def _store(self, p: Param, new: float) -> None:
        """`new` into `p` (checked already) and into its aliases."""
        if p.apply is not None:
            p.apply(new)
        p.value = new
        for a in self._aliases.get(p.name, ()):
            v = a.alias[2](new)
            if v is not None:
                a.value = v
        self.version += 1


class ParamService:
    """PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET over a ParamTable."""

    def __init__(self, conn: Connection, table: ParamTable, c_cast: bool = False):
        """c_cast: integers travel C-cast (ArduPilot) rather than bytewise (PX4)."""
        self.conn = conn
        self.table = table
        self.c_cast = c_cast
        conn.subscribe("PARAM_REQUEST_LIST", self._on_list)
        conn.subscribe("PARAM_REQUEST_READ", self._on_read)
        conn.subscribe("PARAM_SET", self._on_set)

    def _value_msg(self, index: int):
        p = self.table.at(index)
        return self.conn.packer.param_value_encode(p.name.encode(), encode_value(p, self.c_cast), p.type,
                                                   len(self.table), index)

    def _on_list(self, msg, link: Link) -> None:
        if not self.conn.is_for_us(msg):
            return
        # Paced within the link's budget: a 14-byte request, perhaps from a spoofed source,
        # must not buy kilobytes at once.
        self.conn.send_paced(map(self._value_msg, range(len(self.table))), link)

    @staticmethod
    def _name(msg) -> str:
        pid = msg.param_id
        if isinstance(pid, bytes):
            pid = pid.decode("ascii", "replace")
        return pid.split("\x00", 1)[0]

    def _on_read(self, msg, link: Link) -> None:
        if not self.conn.is_for_us(msg):
            return
        if msg.param_index >= 0:
            if msg.param_index >= len(self.table):
                self.conn.statustext(mavlink.MAV_SEVERITY_WARNING,
                                     f"Param index {msg.param_index} out of range", link)
                return
            self.conn.send(self._value_msg(msg.param_index), link)
            return
        name = self._name(msg)
        if name not in self.table:
            self.conn.statustext(mavlink.MAV_SEVERITY_WARNING, f"Unknown param {name[:30]}", link)
            return
        self.conn.send(self._value_msg(self.table.index(name)), link)

    def _on_set(self, msg, link: Link) -> None:
        if not self.conn.is_for_us(msg):
            return
        name = self._name(msg)
        if name not in self.table:
            self.conn.statustext(mavlink.MAV_SEVERITY_WARNING, f"Unknown param {name[:30]}", link)
            return
        p = self.table.param(name)
        if not self.c_cast and msg.param_type != p.type:
            # PX4 (mavlink_parameters.cpp) sets an INT32 parameter only from a PARAM_SET typed
            # INT32 and a float one only from REAL32; anything else is a type mismatch and
            # changes nothing (a REAL32 5.0 for NAV_DLL_ACT would be some other integer
            # bytewise). ArduPilot (c_cast) takes any type as a number. The unchanged value
            # goes back, so that a client sees the refusal at once (MAVSDK: WRONG_TYPE).
            self.conn.statustext(mavlink.MAV_SEVERITY_WARNING,
                                 f"Param refused: {name} is {_type_name(p.type)}", link)
            log.info("param %s: PARAM_SET of type %s refused (the parameter is %s)", name,
                     _type_name(msg.param_type), _type_name(p.type))
            self.conn.send(self._value_msg(self.table.index(name)), link)
            return
        try:
            value = decode_value(msg.param_value, p.type, self.c_cast)
            self.table.set(name, value)
            log.info("param %s = %s", name, p.value)
            for n in self.table.linked(name):   # every link learns it, under every name
                self.conn.send(self._value_msg(self.table.index(n)))
        except ValueError as exc:
            self.conn.statustext(mavlink.MAV_SEVERITY_WARNING, f"Param refused: {exc}", link)
            self.conn.send(self._value_msg(self.table.index(name)), link)

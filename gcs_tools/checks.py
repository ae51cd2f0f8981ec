"""argparse type functions for the numeric options of `fosmc-gcs`: every tool refuses a bad
value with one line and exit 2 before it starts or flies anything.

The ranges the vehicle enforces are its own (vehicle.clock.parse_speedup, vehicle.ports
MAX_INSTANCE, the order 0 < alpha <= 1 of fosmc_sitl.sim.LoopConfig): a value the tool accepts
here is one the vehicle it starts accepts too.
"""
from __future__ import annotations

import argparse
import math

from vehicle.clock import parse_speedup
from vehicle.ports import MAX_INSTANCE

__all__ = ["finite", "positive", "non_negative", "alpha", "speedup", "instance", "at_least",
           "address"]


def finite(text: str) -> float:
    """A finite number."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r}: use a finite number")
    return value


def positive(text: str) -> float:
    """A finite number > 0 (seconds, metres)."""
    value = finite(text)
    if not value > 0.0:
        raise argparse.ArgumentTypeError(f"{value:g}: use a number > 0")
    return value


def non_negative(text: str) -> float:
    value = finite(text)
    if value < 0.0:
        raise argparse.ArgumentTypeError(f"{value:g}: use a number >= 0")
    return value


def at_least(low: float, why: str):
    """A type function for a finite number >= low; `why` ends the refusal."""
    def check(text: str) -> float:
        value = finite(text)
        if value < low:
            raise argparse.ArgumentTypeError(f"{value:g}: use at least {low:g} ({why})")
        return value
    return check


def alpha(text: str) -> float:
    """The fractional order as fosmc_sitl.sim.LoopConfig (and so the vehicle) accepts it."""
    from fosmc_sitl.sim import LoopConfig   # the rule's one home; imported only when asked
    value = finite(text)
    try:
        LoopConfig(alpha=value)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return value


def speedup(text: str) -> float:
    """A speedup factor as the vehicle accepts it (parse_speedup), but not 'max': the ground
    streams its setpoints at a fixed wall rate, so it needs a known factor."""
    try:
        value = parse_speedup(text)
    except ValueError as exc:     # its range, without the 'max' that is refused here
        raise argparse.ArgumentTypeError(str(exc).replace(" or 'max'", "")) from None
    if value is None:
        raise argparse.ArgumentTypeError("'max' is not accepted here: use a factor, e.g. 10")
    return value


def instance(text: str) -> int:
    """A vehicle instance number, 0..MAX_INSTANCE (vehicle.ports)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if not 0 <= value <= MAX_INSTANCE:
        raise argparse.ArgumentTypeError(f"{value}: use 0..{MAX_INSTANCE}")
    return value


# The pymavlink schemes a ground link can use (mavutil.mavlink_connection): anything else it
# takes for a serial port (pyserial is not installed) or a log file to replay.
ADDRESS_SCHEMES = ("udpin", "udpout", "udp", "udpbcast", "tcp", "tcpin", "mcast")
_ANY_HOST = ("udpin", "udp", "tcpin")    # ":PORT" binds every interface (pymavlink)


def address(text: str) -> str:
    """A --connect address as pymavlink opens it, SCHEME:HOST:PORT with a scheme of
    ADDRESS_SCHEMES and a port 1..65535 (else pymavlink opens "garbage" as a serial port, or
    fails binding port 99999, with a traceback)."""
    scheme, _, rest = text.partition(":")
    host, _, port = rest.rpartition(":")
    use = "use udpin:HOST:PORT, udpout:HOST:PORT or tcp:HOST:PORT"
    if scheme not in ADDRESS_SCHEMES:
        what = "serial ports are not supported" if "/" in text or text.upper().startswith(
            "COM") else f"unknown scheme {scheme!r}" if rest else "not an address"
        raise argparse.ArgumentTypeError(f"{text!r}: {what}: {use}")
    if scheme == "mcast" and not rest:     # pymavlink's default group and port
        return text
    if ":" not in rest or not (host or scheme in _ANY_HOST):
        raise argparse.ArgumentTypeError(f"{text!r}: expected {scheme}:HOST:PORT")
    if not (port.isdigit() and 1 <= int(port) <= 65535):
        raise argparse.ArgumentTypeError(f"{text!r}: port {port!r}: use 1..65535")
    return text

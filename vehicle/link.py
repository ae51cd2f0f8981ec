"""The connection core: UDP links, MAVLink 2 framing and message dispatch.

Like MAVSDK's connection layer, this is the only module that touches sockets. Microservices
(commands, telemetry, params, offboard, commander) subscribe to message types and send through
it; none of them knows about addresses.

PX4 SITL's ports: the GCS link is bound to 18570+N and sends to 14550, the API (offboard) link
is bound to 14580+N and sends to 14540+N. Each link answers whoever last sent to it, and until
then sends to its default remote, which can be switched off (remote None).

Outgoing messages are packed by pymavlink with each link's own sequence number (as PX4 keeps
one per channel, so a client's loss count stays 0) and queued; `flush()` sends each link's
queue as a few datagrams of whole MAVLink frames (as PX4 does), which keeps system calls per
simulated tick constant. Received bytes go through a per-link pymavlink parser in robust mode: bad CRCs,
truncated frames and garbage are counted and dropped, never raised.
"""
from __future__ import annotations

import errno
import logging
import selectors
import socket
from collections import defaultdict
from dataclasses import dataclass
from typing import Callable

from pymavlink.dialects.v20 import common as mavlink

__all__ = ["Link", "Connection", "LinkConfig", "mavlink"]

log = logging.getLogger("vehicle.link")

_MAX_DATAGRAM = 1400   # bytes of whole frames per datagram: below any Ethernet MTU


@dataclass(frozen=True)
class LinkConfig:
    """One UDP link: where it is bound and where it sends until someone talks to it."""

    name: str
    bind: tuple[str, int]
    remote: tuple[str, int] | None


class Link:
    """One bound UDP socket with its own parser and queue."""

    def __init__(self, config: LinkConfig, sysid: int = 1, compid: int = 1):
        self.name = config.name
        self.packer = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        try:
            self.sock.bind(config.bind)
        except OSError as exc:
            self.sock.close()
            raise OSError(exc.errno, f"{config.name} link cannot bind UDP {config.bind[0]}:"
                          f"{config.bind[1]} ({exc.strerror}); is another instance running? "
                          "Use --instance N or the port options") from None
        self.sock.setblocking(False)
        self.remote = config.remote
        self.heard_from = False
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self._queue: list[bytes] = []
        self._queued = 0
        self.rx_messages = 0
        self.rx_bad = 0
        self.tx_bytes = 0
        self.tx_errors = 0

    def receive(self, max_datagrams: int = 256) -> list:
        """The messages waiting on the socket, from at most `max_datagrams` datagrams (a flood
        is served over several ticks instead of stalling one); garbage is counted, never raised."""
        out = []
        for _ in range(max_datagrams):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError:
                # ICMP port-unreachable from an earlier send surfaces here on some systems.
                return out
            # Over UDP a frame never spans datagrams: start each one with an empty parser, so
            # a truncated frame cannot swallow the valid frames of the next datagram.
            self._reset_parser()
            try:
                msgs = self.parser.parse_buffer(data) or []
            except Exception:   # pymavlink raises on a few malformed inputs even when robust
                self.rx_bad += 1
                continue
            good = 0
            for m in msgs:
                if m.get_type() == "BAD_DATA":
                    self.rx_bad += 1
                else:
                    good += 1
                    out.append(m)
            self.rx_messages += good
            if good:
                # Answer whoever sent the last valid MAVLink: garbage must not steal the link.
                self.remote = addr
                self.heard_from = True
        return out

    def _reset_parser(self) -> None:
        p = self.parser
        if p.buf_len() or p.buf_index:
            if p.buf_len():
                self.rx_bad += 1            # the rest of a truncated frame
            p.buf = bytearray()
            p.buf_index = 0
            p.expected_length = mavlink.HEADER_LEN_V1 + 2
            p.have_prefix_error = False

    def pack(self, msg) -> bytes:
        """`msg` framed with this link's next sequence number. A message already packed for
        another link keeps its payload: pymavlink only redoes the header and CRC."""
        p = self.packer
        frame = msg.pack(p) if msg._payload is None else msg._pack(p, msg.crc_extra, msg._payload)
        p.seq = (p.seq + 1) % 256
        return frame

    def queue(self, frame: bytes) -> None:
        if self.remote is None:
            return
        self._queue.append(frame)
        self._queued += len(frame)
        if self._queued >= _MAX_DATAGRAM:
            self.flush()

    def flush(self) -> None:
        if not self._queue or self.remote is None:
            self._queue.clear()
            self._queued = 0
            return
        data = b"".join(self._queue)
        self._queue.clear()
        self._queued = 0
        try:
            self.tx_bytes += self.sock.sendto(data, self.remote)
        except OSError as exc:
            # Nobody listening (ECONNREFUSED) or a full buffer: drop, as a radio would.
            self.tx_errors += 1
            if exc.errno not in (errno.ECONNREFUSED, errno.EAGAIN, errno.ENOBUFS):
                log.debug("%s link send to %s failed: %s", self.name, self.remote, exc)

    def close(self) -> None:
        self.sock.close()


Handler = Callable[[object, "Link"], None]


class Connection:
    """All links of the vehicle, its MAVLink identity and the message subscriptions."""

    def __init__(self, links: list[LinkConfig], sysid: int, compid: int = 1):
        self.sysid = sysid
        self.compid = compid
        self.packer = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.links: list[Link] = []
        try:
            for cfg in links:
                self.links.append(Link(cfg, sysid, compid))
        except OSError:
            self.close()
            raise
        # selectors (epoll here), not select(): a swarm's process holds thousands of sockets,
        # and select() cannot watch a descriptor above 1023.
        self._selector = selectors.DefaultSelector()
        for lk in self.links:
            self._selector.register(lk.sock, selectors.EVENT_READ, lk)
        self.tap: Callable[[bytes], None] | None = None   # sees every frame sent and received
        self._handlers: dict[str, list[Handler]] = defaultdict(list)
        self.handler_errors = 0

    # -- subscriptions ---------------------------------------------------------------------
    def subscribe(self, msg_type: str, handler: Handler) -> None:
        """Call handler(msg, link) for every received message of this type (e.g. 'COMMAND_LONG')."""
        self._handlers[msg_type].append(handler)

    def is_for_us(self, msg, allow_broadcast: bool = True) -> bool:
        """True when a targeted message names this system (0 = broadcast, if allowed)."""
        target = getattr(msg, "target_system", None)
        if target is None:
            return True
        return target == self.sysid or (allow_broadcast and target == 0)

    # -- sending -----------------------------------------------------------------------------
    def send(self, msg, link: Link | None = None) -> None:
        """Queue `msg` (a pymavlink message object, e.g. from packer.xxx_encode) on `link`, or
        on every link that has a remote."""
        fresh = msg._payload is None      # not sent on any link yet: the log sees it once
        first = None
        for lk in (self.links if link is None else (link,)):
            if lk.remote is None:
                continue
            frame = lk.pack(msg)
            first = first or frame
            lk.queue(frame)
        if self.tap is not None and fresh:
            self.tap(first if first is not None else msg.pack(self.packer))

    def statustext(self, severity: int, text: str, link: Link | None = None) -> None:
        """A STATUSTEXT (PX4 style: at most 50 characters per message, longer text chunked)."""
        data = text.encode("ascii", "replace")
        if len(data) <= 50:
            self.send(self.packer.statustext_encode(severity, data), link)
            return
        self._text_id = getattr(self, "_text_id", 0) % 65535 + 1
        for seq, start in enumerate(range(0, len(data), 50)):
            self.send(self.packer.statustext_encode(severity, data[start:start + 50],
                                                    self._text_id, seq), link)

    def flush(self) -> None:
        for lk in self.links:
            lk.flush()

    # -- receiving ---------------------------------------------------------------------------
    def wait(self, timeout: float) -> None:
        """Sleep up to `timeout` wall seconds, waking as soon as a datagram arrives."""
        if timeout <= 0.0:
            return
        try:
            self._selector.select(timeout)
        except (InterruptedError, ValueError, OSError):
            pass

    @property
    def sockets(self) -> list[socket.socket]:
        return [lk.sock for lk in self.links]

    def poll(self) -> int:
        """Receive and dispatch everything waiting; returns the number of messages handled."""
        n = 0
        for lk in self.links:      # a non-blocking receive costs no more than asking first
            for msg in lk.receive():
                n += 1
                if self.tap is not None:
                    self.tap(bytes(msg.get_msgbuf()))
                for handler in self._handlers.get(msg.get_type(), ()):
                    try:
                        handler(msg, lk)
                    except Exception:
                        # A malformed but CRC-valid message must never stop the vehicle.
                        self.handler_errors += 1
                        log.exception("handler for %s failed", msg.get_type())
        return n

    def close(self) -> None:
        if hasattr(self, "_selector"):      # not yet there when a bind failed
            self._selector.close()
        for lk in self.links:
            lk.close()

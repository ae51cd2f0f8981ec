"""The connection core: UDP links, MAVLink 2 framing, peers, the bandwidth budget and dispatch.

Like MAVSDK's connection layer, this is the only module that touches sockets (with
vehicle/tcp_link.py, the TCP server Link of the ardupilot personality's SERIAL ports). Microservices
(commands, telemetry, params, offboard, commander, missions) subscribe to message types and send
through it; none of them knows about addresses.

PX4 SITL's ports: the GCS link is bound to 18570+N and sends to 14550, the API (offboard) link
is bound to 14580+N and sends to 14540+N.

Who the link talks to (PX4 locks its UDP partner to the first sender; we serve a GCS and a
script on one link, so we keep a small set instead):

- A *peer* is a source address that sent a CRC-checked frame of a message id we know (and, with
  signing on, a validly signed one). pymavlink returns UNKNOWN_<id> for unknown ids without any
  CRC check, so those are counted as bad and make nobody a peer. A peer is never displaced by
  someone else speaking; it expires when it has been silent for COM_DL_LOSS_T simulated seconds
  (and at least `WALL_HOLD` wall seconds, so that a client heartbeating at 1 Hz of wall time
  stays a peer at any speedup). At most `MAX_PEERS` at once: a further address is still answered
  (its replies go to it) but gets no streams until a peer expires.
- Streams (`send(msg, link)` outside dispatch) go to every live peer, or to the link's default
  remote while there is none (which can be switched off: remote None).
- Replies go to the peer that asked: while a handler runs, `send(msg, link)` on the link being
  served goes to the asker only, and `reply_route(link)` gives a `Route` a service can keep for
  replies it sends later (mission retries, timeouts).

The budget (PX4's MAV_x_RATE): each link may send `budget` bytes per simulated second.
Telemetry scales its streams to `STREAM_SHARE` of it (see Telemetry); what input causes (every
frame sent while a handler runs, or to a Route) is paid from a credit refilled at the budget and
is dropped, counted, when the credit is spent; long replies (a PARAM_REQUEST_LIST) are queued
with `send_paced` and drained as the credit allows, leaving half of its burst to other replies
(a MISSION_COUNT asked for while the parameters drain is not dropped). A spoofed request can
so never make the link send more than its budget.

Outgoing messages are packed by pymavlink with each link's own sequence number (as PX4 keeps one
per channel, so a client's loss count stays 0) and queued per destination; `flush()` sends each
queue as a few datagrams of whole MAVLink frames (as PX4 does). Above 10x the vehicle's loop lets
stream frames wait up to a millisecond of wall time for a fuller datagram (`flush(hold)`); a
reply or a STATUSTEXT never waits. Received bytes go through a
per-link pymavlink parser in robust mode: bad CRCs, truncated frames and garbage are counted and
dropped, never raised. MAVLink 2 signing (vehicle/signing.py) plugs into the same parser.

The radio (`Radio`, parameters RAD_<i>_LAT_MS, RAD_<i>_LOSS_PCT, RAD_SEED): what a telemetry
radio does to a link's MAVLink, in simulated time and both ways. Its data rate is the budget
above, MAV_<i>_RATE: one knob (streams scaled to fit, replies from the credit). On top of it the
radio delays every frame the link sends and every datagram it takes in by the latency, and loses
each with the loss rate. It is a layer the link consults in `flush` and `receive`; with latency
and loss 0 it is not consulted at all.
"""
from __future__ import annotations

import errno
import hashlib
import logging
import math
import select
import selectors
import socket
import heapq
import random
import time
from collections import OrderedDict, defaultdict
from dataclasses import dataclass
from typing import Callable, Iterator

from pymavlink.dialects.v20 import common as mavlink

from . import framing
from .framing import Packed as _Packed

__all__ = ["Link", "Connection", "LinkConfig", "Route", "Radio", "mavlink", "is_for_us",
           "BROADCAST_COMMANDS", "MAX_PEERS"]

log = logging.getLogger("vehicle.link")

_MAX_DATAGRAM = 1400   # bytes of whole frames per datagram: below any Ethernet MTU
MAX_PEERS = 8          # live peers per link
WALL_HOLD = 3.0        # s of wall time a silent peer is kept at least (MAVSDK/QGC heartbeat 1 Hz)
DEFAULT_BUDGET = 100_000.0   # bytes per simulated second per link (MAV_0_RATE, MAV_1_RATE)
STREAM_SHARE = 0.7     # of the budget planned for streams; the rest pays for replies
_BURST = 0.2           # s of budget the reply credit may save up
_PACED_MAX = 4 * MAX_PEERS   # addresses with a queued long reply at once
_PACED_RESERVE = 0.5   # of the burst a long reply leaves to other replies
_MAGIC = (mavlink.PROTOCOL_MARKER_V2, mavlink.PROTOCOL_MARKER_V1)

# PX4's evaluate_target_ok: the only commands taken when sent to every system (target 0).
BROADCAST_COMMANDS = frozenset({mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                                mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION})
# Messages that only read may be broadcast (target_system 0), and the offboard setpoints, which
# PX4's receiver (handle_message_set_position_target_*, _set_attitude_target,
# _set_actuator_control_target) and ArduPilot take at target 0;
# everything else that changes the vehicle (PARAM_SET, as PX4's parameter manager, SET_MODE,
# mission uploads, SETUP_SIGNING) must name us.
_BROADCAST_READS = frozenset({"PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "MISSION_REQUEST_LIST",
                              "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "PING",
                              "TIMESYNC", "SET_POSITION_TARGET_LOCAL_NED",
                              "SET_POSITION_TARGET_GLOBAL_INT", "SET_ATTITUDE_TARGET",
                              "SET_ACTUATOR_CONTROL_TARGET"})


def is_for_us(msg, sysid: int, compid: int) -> bool:
    """The one rule for "is this message for this vehicle?".

    A message without a target is for everyone. Otherwise target_system must be `sysid`, or 0
    (broadcast) for messages that only read and for the commands PX4 takes broadcast
    (`BROADCAST_COMMANDS`); target_component must be 0 or `compid` when the message has one.
    """
    target = getattr(msg, "target_system", None)
    if target is None:
        return True
    if target == 0:
        kind = msg.get_type()
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            if msg.command not in BROADCAST_COMMANDS:
                return False
        elif kind not in _BROADCAST_READS:
            return False
    elif target != sysid:
        return False
    comp = getattr(msg, "target_component", 0)
    return comp in (0, compid)


def ipv4_remote(remote: tuple[str, int] | None) -> tuple[str, int] | None:
    """remote with its host looked up once, as an IPv4 address (sendto would look a name up
    again for every datagram; the sockets are AF_INET); ValueError when it does not resolve."""
    if remote is None:
        return None
    host, port = remote
    try:
        return socket.gethostbyname(host), port
    except OSError as exc:       # socket.gaierror; gethostbyname has no timeout of its own
        raise ValueError(f"{host!r}: no IPv4 address for this host name "
                         f"({exc.strerror})") from None


def bind_error(exc: OSError, what: str, host: str, in_use: str) -> OSError:
    """The one-line error of a link that could not bind `host` (`what`: "gcs link cannot bind
    UDP h:p"): `in_use` says what to do when the port is taken (EADDRINUSE); a host name that
    does not resolve and an address not of this machine (EADDRNOTAVAIL) say that instead."""
    if isinstance(exc, socket.gaierror):
        hint = ": no such host or address"
    elif exc.errno == errno.EADDRNOTAVAIL:
        hint = f": {host} is not an address of this machine"
    elif exc.errno == errno.EADDRINUSE:
        hint = f"; {in_use}"
    else:
        hint = ""
    return OSError(exc.errno, f"{what} ({exc.strerror}){hint}")


@dataclass(frozen=True)
class LinkConfig:
    """One link: where it is bound and (UDP) where it sends until someone talks to it."""

    name: str
    bind: tuple[str, int]
    remote: tuple[str, int] | None
    tcp: bool = False      # a TCP server instead (vehicle/tcp_link.py; remote unused)


@dataclass(frozen=True)
class Route:
    """One peer of one link: where a reply goes."""

    link: "Link"
    addr: tuple[str, int]


class _Parser(mavlink.MAVLink):
    """pymavlink's parser with the signature checked before the stream timestamp is stored.

    pymavlink's check_signature records a frame's timestamp for its (link id, sysid, compid)
    stream before it compares the signature, so one frame signed with a wrong key and a far
    future timestamp would lock the real sender out. Here a refused frame changes nothing.
    """

    refused_key = 0       # signed with another key
    refused_replay = 0    # a timestamp not newer than the stream's, or a new stream too old

    def check_signature(self, msgbuf, srcSystem, srcComponent) -> bool:
        s = self.signing
        h = hashlib.sha256(s.secret_key)
        h.update(msgbuf[:-6])
        if h.digest()[:6] != msgbuf[-6:]:
            self.refused_key += 1
            return False
        tlow, thigh = self.mav_sign_unpacker.unpack(msgbuf[-12:-6])
        timestamp = tlow + (thigh << 32)
        key = (msgbuf[-13], srcSystem, srcComponent)
        last = s.stream_timestamps.get(key)
        if (timestamp <= last) if last is not None else (timestamp + 6_000_000 < s.timestamp):
            self.refused_replay += 1     # replayed, or a new stream over a minute behind us
            return False
        s.stream_timestamps[key] = timestamp
        s.timestamp = max(s.timestamp, timestamp)
        return True


def frame_msgid(frame: bytes) -> int:
    """The message id of the MAVLink frame that `frame` starts with (-1 if it is none)."""
    if len(frame) >= 10 and frame[0] == mavlink.PROTOCOL_MARKER_V2:
        return frame[7] | frame[8] << 8 | frame[9] << 16
    if len(frame) >= 6 and frame[0] == mavlink.PROTOCOL_MARKER_V1:
        return frame[5]
    return -1


class Radio:
    """A telemetry radio on one link: latency and loss in simulated seconds, both directions.

    Outgoing, each frame is lost or not, then held for `latency` and sent by the first flush
    at or after its due time (so a delay is the latency rounded up to the vehicle's tick).
    Incoming, each datagram (a client sends one frame per datagram) is lost or not when the
    vehicle reads it from the socket, then handed to the parser `latency` later.

    Deterministic for a seed: the k-th frame of a message id in a direction always has the same
    fate, whatever else the link carries in between (one random stream per link, direction and
    message id, seeded from RAD_SEED), so telemetry timing does not change which replies die.
    """

    def __init__(self, link_id: int = 0):
        self.link_id = link_id
        self.latency = 0.0        # s (simulated)
        self.loss = 0.0           # probability a frame (datagram incoming) is lost
        self.seed = 0
        self._streams: dict[tuple[str, int], random.Random] = {}
        self._out: list = []      # heap of (due, n, addr, frames)
        self._in: list = []       # heap of (due, n, data, addr)
        self._n = 0
        self.lost_out = 0
        self.lost_in = 0

    @property
    def active(self) -> bool:
        """Whether the link must consult the radio (something set, or something still held)."""
        return self.latency > 0.0 or self.loss > 0.0 or bool(self._out) or bool(self._in)

    @property
    def holding_in(self) -> bool:
        return bool(self._in)

    def configure(self, latency: float, loss: float, seed: int) -> None:
        """Latency in s, loss as a fraction in [0, 1), the seed. A new seed restarts the random
        streams; frames already held keep their due times (a radio's buffer)."""
        if not (0.0 <= latency and 0.0 <= loss < 1.0):
            raise ValueError(f"radio latency {latency!r} s and loss {loss!r}: latency >= 0, "
                             "loss in [0, 1)")
        self.latency, self.loss = float(latency), float(loss)
        if seed != self.seed:
            self.seed = int(seed)
            self._streams.clear()

    def _lost(self, direction: str, msgid: int) -> bool:
        if self.loss <= 0.0:
            return False
        key = (direction, msgid)
        rng = self._streams.get(key)
        if rng is None:
            rng = self._streams[key] = random.Random(
                f"{self.seed}/{self.link_id}/{direction}/{msgid}")
        return rng.random() < self.loss

    def outgoing(self, queues: dict, now: float) -> dict:
        """From the frames a flush would send now (address -> frames), what goes out now:
        the survivors without latency, else whatever earlier flushes held that is due."""
        for addr, frames in queues.items():
            kept = [f for f in frames if not self._lost("out", frame_msgid(f))]
            self.lost_out += len(frames) - len(kept)
            if kept:
                self._n += 1
                heapq.heappush(self._out, (now + self.latency, self._n, addr, kept))
        due: dict = {}
        while self._out and self._out[0][0] <= now + 1e-9:
            _, _, addr, frames = heapq.heappop(self._out)
            due.setdefault(addr, []).extend(frames)
        return due

    def incoming(self, data: bytes, addr, now: float) -> None:
        """Take one datagram off the socket at simulated `now`: lost, or held until due."""
        if self._lost("in", frame_msgid(data)):
            self.lost_in += 1
            return
        self._n += 1
        heapq.heappush(self._in, (now + self.latency, self._n, data, addr))

    def delivered(self, now: float):
        """Yields the held datagrams (data, address) that are due at simulated `now`."""
        while self._in and self._in[0][0] <= now + 1e-9:
            _, _, data, addr = heapq.heappop(self._in)
            yield data, addr


class Link:
    """One bound UDP socket with its own parser, peers, budget and queues."""

    def __init__(self, config: LinkConfig, sysid: int = 1, compid: int = 1, link_id: int = 0):
        self.name = config.name
        self.packer = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        # the default remote, used while no peer is live: an address, looked up once
        self.remote = ipv4_remote(config.remote)
        self.sock = self._open(config)
        self.link_id = link_id
        self.parser = _Parser(None)
        self.parser.robust_parsing = True
        self.parser.signing = self.packer.signing   # one signing state: keys, our timestamp
        self.peers: OrderedDict[tuple[str, int], tuple[float, float]] = OrderedDict()
        self._heard_min = (math.inf, math.inf, 0)   # see expire()
        self.budget = DEFAULT_BUDGET
        self.credit = DEFAULT_BUDGET * _BURST
        self._credit_at: float | None = None
        self._queues: dict[tuple[str, int], list[bytes]] = {}
        self._queued = 0
        self._queued_at = 0.0      # wall s when the oldest queued frame was queued
        self._urgent = False       # more than streams queued: the next flush sends, whatever `hold`
        self._paced: OrderedDict[tuple[str, int], Iterator] = OrderedDict()
        self.rx_messages = 0
        self.rx_bad = 0
        self.rx_unsigned = 0       # unsigned frames let in by the allow-list (no peer)
        self.tx_bytes = 0
        self.tx_errors = 0
        self.tx_over_budget = 0    # reply frames dropped because the credit was spent
        self.peers_refused = 0     # frames from an address that found MAX_PEERS peers live
        self.radio = Radio(link_id)   # latency and loss (RAD_<i>_*); off until set

    @staticmethod
    def _open(config: LinkConfig):
        """The bound, non-blocking socket (what Connection's selector waits on)."""
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        try:
            sock.bind(config.bind)
        except OSError as exc:
            sock.close()
            raise bind_error(exc, f"{config.name} link cannot bind UDP {config.bind[0]}:"
                             f"{config.bind[1]}", config.bind[0], "is another instance "
                             "running? Use --instance N or the port options") from None
        sock.setblocking(False)
        return sock

    # -- peers ---------------------------------------------------------------------------------
    @property
    def signing_on(self) -> bool:
        return self.packer.signing.secret_key is not None

    @property
    def rx_refused(self) -> int:
        """Frames refused by signing: unsigned, another key, replayed or too old."""
        return self.parser.signing.reject_count

    def _heard(self, addr, now: float, wall: float, loss: float) -> None:
        if addr in self.peers:
            self.peers[addr] = (now, wall)
            t0, w0, n = self._heard_min
            if now < t0 or wall < w0:      # a new clock (boot to flying) starts lower
                self._heard_min = (min(t0, now), min(w0, wall), n)
            return
        self.expire(now, wall, loss)
        if len(self.peers) >= MAX_PEERS:
            self.peers_refused += 1
            return
        self.peers[addr] = (now, wall)
        t0, w0, n = self._heard_min
        self._heard_min = (min(t0, now), min(w0, wall), n + 1)
        log.info("%s link: new peer %s:%d (%d live)", self.name, addr[0], addr[1], len(self.peers))

    def expire(self, now: float, wall: float | None, loss: float) -> None:
        """Forget peers silent for `loss` simulated seconds and WALL_HOLD wall seconds (`wall`:
        time.monotonic(), or None to read the clock only if the simulated test leaves it open)."""
        peers = self.peers
        if not peers:
            return
        # The oldest times any peer was heard at (lower bounds: hearing a peer only makes its
        # times newer): while even they are recent, no peer can expire. Telemetry asks every
        # tick; a scan of the peers happens only when one may be due.
        t0, w0, n = self._heard_min
        if n == len(peers) and now - t0 <= loss:
            return
        if wall is None:
            wall = time.monotonic()
        if n == len(peers) and wall - w0 <= WALL_HOLD:
            return
        for addr, (t, w) in list(peers.items()):
            if now - t > loss and wall - w > WALL_HOLD:
                del peers[addr]
                log.info("%s link: peer %s:%d silent for %.1f s, dropped", self.name, addr[0],
                         addr[1], now - t)
        self._heard_min = (min((t for t, _ in peers.values()), default=math.inf),
                           min((w for _, w in peers.values()), default=math.inf), len(peers))

    def destinations(self) -> list[tuple[str, int]]:
        """Where streams go: every live peer, or the default remote while there is none."""
        if self.peers:
            return list(self.peers)
        return [] if self.remote is None else [self.remote]

    # -- receiving -------------------------------------------------------------------------------
    def receive(self, max_datagrams: int = 256, now: float = 0.0, loss: float = 10.0):
        """Yields (message, source address) for what waits on the socket, from at most
        `max_datagrams` datagrams (a flood is served over several ticks instead of stalling
        one); garbage and refused frames are counted, never raised. `now`: simulated s; `loss`:
        COM_DL_LOSS_T. A generator, so that each datagram is checked after the messages before
        it were handled (a SETUP_SIGNING changes the key for the very next frame)."""
        wall = time.monotonic()
        for data, addr in self._datagrams(max_datagrams, now):
            # Every MAVLink sender puts whole frames in a datagram, so one that does not start
            # with a frame is garbage: dropped before pymavlink's byte-by-byte resync (most of
            # a flood's cost).
            if not data or data[0] not in _MAGIC:
                self.rx_bad += 1
                continue
            # Over UDP a frame never spans datagrams: start each one with an empty parser, so
            # a truncated frame cannot swallow the valid frames of the next datagram.
            self._reset_parser()
            try:
                msgs = self.parser.parse_buffer(data) or []
            except Exception:   # pymavlink raises on a few malformed inputs even when robust
                self.rx_bad += 1
                continue
            peer, out = self._take(msgs, addr)
            if peer:
                self._heard(addr, now, wall, loss)
            yield from out

    def _take(self, msgs, addr) -> tuple[bool, list]:
        """The parsed messages a sender's frames may deliver, as (message, addr), and whether
        they make the sender a peer; the rest counted (the one rule for UDP and TCP)."""
        peer, out = False, []
        for m in msgs:
            kind = m.get_type()
            if kind == "BAD_DATA":
                if getattr(m, "reason", "") != "Invalid signature":
                    self.rx_bad += 1        # refusals are counted by the parser
                continue
            if kind.startswith("UNKNOWN_"):
                self.rx_bad += 1            # no CRC check is possible: never trusted
                continue
            self.rx_messages += 1
            if self.signing_on and not m._signed:
                self.rx_unsigned += 1       # the allow-list (HEARTBEAT, RADIO_STATUS)
            else:
                peer = True
            out.append((m, addr))
        return peer, out

    def _datagrams(self, max_datagrams: int, now: float):
        """What the socket holds (at most `max_datagrams`), through the radio when it is on."""
        radio = self.radio if self.radio.active else None
        for _ in range(max_datagrams):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                # ICMP port-unreachable from an earlier send surfaces here on some systems.
                break
            if radio is None:
                yield data, addr
            else:
                radio.incoming(data, addr, now)
        if radio is not None:
            yield from radio.delivered(now)

    def _reset_parser(self) -> None:
        p = self.parser
        if p.buf_len() or p.buf_index:
            if p.buf_len():
                self.rx_bad += 1            # the rest of a truncated frame
            p.buf = bytearray()
            p.buf_index = 0
            p.expected_length = mavlink.HEADER_LEN_V1 + 2
            p.have_prefix_error = False

    # -- sending ---------------------------------------------------------------------------------
    def pack(self, msg) -> bytes:
        """`msg` framed with this link's next sequence number (and signed when signing is on).
        A message already packed for another link keeps its payload: pymavlink only redoes the
        header, CRC and signature."""
        p = self.packer
        if framing.available and not p.signing.sign_outgoing:    # the common case, fast
            payload = msg._payload
            if payload is None:
                payload = msg._payload = framing.payload_of(msg)
            frame = framing.frame(payload, msg.get_msgId(), msg.crc_extra, p.seq, p.srcSystem,
                                  p.srcComponent)
        elif msg._payload is None:
            frame = msg.pack(p)
        else:
            frame = msg._pack(p, msg.crc_extra, msg._payload)
        p.seq = (p.seq + 1) % 256
        return frame

    def refill(self, now: float) -> None:
        """Add the budget earned since the last call (`now`: simulated s) to the reply credit."""
        at = self._credit_at
        if at is not None and now > at:
            budget = self.budget
            self.credit = min(budget * _BURST, self.credit + budget * (now - at))
        self._credit_at = now     # also when time went back: a new clock (boot to flying)

    def put(self, msg, addrs, paid: bool = False, stream: bool = False) -> bytes:
        """Pack `msg` with this link's sequence number and queue it for `addrs` (queue's rules);
        a frame not queued gives its number back, so a receiver sees no gap. Returns the
        frame."""
        frame = self.pack(msg)
        if not self.queue(frame, addrs, paid, stream):
            self.packer.seq = (self.packer.seq - 1) % 256
        return frame

    def stream(self, msgs, addrs) -> list[bytes]:
        """Stream frames of `msgs`, in order, for `addrs` (put(msg, addrs, stream=True) for
        each); returns the frames. On an unsigned link, framing.Packed messages (nearly every
        stream message) are framed here and the tick's frames queued in one step, without
        put's and pack's layers per frame."""
        p = self.packer
        if not addrs or not framing.available or p.signing.sign_outgoing:
            return [self.put(msg, addrs, stream=True) for msg in msgs]
        frames = []
        frame_of, sysid, compid = framing.frame, p.srcSystem, p.srcComponent
        seq = p.seq
        for msg in msgs:
            if type(msg) is _Packed:
                cls = msg._cls
                msg._payload = data = msg._data
                frames.append(frame_of(data, cls.id, cls.crc_extra, seq, sysid, compid))
                seq = (seq + 1) % 256
                p.seq = seq
            else:                # a pymavlink message (MISSION_CURRENT)
                frames.append(self.pack(msg))
                seq = p.seq
        self._enqueue(frames, addrs)
        return frames

    def queue(self, frame: bytes, addrs, paid: bool = False, stream: bool = False) -> bool:
        """Queue `frame` for each address. A `paid` frame (caused by input) needs the credit:
        without it the frame is dropped and counted. Only a `stream` frame may wait for a
        later flush (flush's `hold`). Returns whether it was queued."""
        cost = len(frame) * len(addrs)
        if not cost:
            return False
        if paid and self.credit < cost:
            self.tx_over_budget += 1
            return False
        self._enqueue((frame,), addrs, not stream)
        return True

    def _enqueue(self, frames, addrs, urgent: bool = False) -> None:
        """Queue each of `frames`, in order, for each of `addrs`."""
        n = len(addrs)
        floor = -self.budget * _BURST
        # credit and _queued in locals, written back before a flush (which drains paced
        # replies from the credit) and at the end
        credit, queued, queues = self.credit, self._queued, self._queues
        for frame in frames:
            cost = len(frame) * n
            # Streams are planned within the budget and never dropped here, but they use it up.
            credit -= cost
            if not credit > floor:
                credit = floor
            if not queues:
                self._queued_at = time.monotonic()
            elif queued + cost > _MAX_DATAGRAM:
                # What is queued fills a datagram: send it before this frame, not a full
                # datagram and a short one with this frame after it (one send, each a wake-up
                # of the client, instead of two).
                self.credit, self._queued = credit, queued
                self.flush()
                credit, queued, queues = self.credit, self._queued, self._queues
                self._queued_at = time.monotonic()
            if n == 1:
                q = queues.get(addrs[0])
                if q is None:
                    queues[addrs[0]] = [frame]
                else:
                    q.append(frame)
            else:
                for addr in addrs:
                    q = queues.get(addr)
                    if q is None:
                        queues[addr] = [frame]
                    else:
                        q.append(frame)
            queued += cost
        self.credit, self._queued = credit, queued
        if urgent:
            self._urgent = True

    def queue_paced(self, msgs, addr) -> None:
        """Queue a long reply for `addr`, drained as the credit allows; a new one from the same
        address replaces the old (a client retrying its PARAM_REQUEST_LIST). `msgs` may be a
        lazy iterable: nothing is built before it can be sent, so a flood of requests costs
        no more CPU than the budget lets out."""
        self._paced.pop(addr, None)
        while len(self._paced) >= _PACED_MAX:
            self._paced.popitem(last=False)     # the oldest asker loses its queued rest
            self.tx_over_budget += 1
        self._paced[addr] = iter(msgs)

    def _drain_paced(self) -> None:
        # A long reply leaves half the credit's burst to the other requests: a
        # MISSION_REQUEST_LIST sent with a PARAM_REQUEST_LIST (QGC at connect) is answered
        # while the list drains, instead of finding the credit spent and its reply dropped.
        reserve = self.budget * _BURST * _PACED_RESERVE
        while self._paced and self.credit > reserve:
            addr, pending = next(iter(self._paced.items()))
            msg = next(pending, None)
            if msg is None:
                del self._paced[addr]
                continue
            frame = self.pack(msg)
            self.credit -= len(frame)
            self._queues.setdefault(addr, []).append(frame)
            self._queued += len(frame)
            self._urgent = True
            self._paced.move_to_end(addr)         # round robin between askers

    def flush(self, hold: float = 0.0) -> None:
        """Send what is queued, as few datagrams of whole frames as fit. `hold` > 0 (wall s):
        streams may wait until the oldest has waited that long, unless anything else (a reply,
        a STATUSTEXT) is queued or the radio is on (it times frames by the flush); a full
        datagram never waits (queue).
        At --speedup max a tick takes a few hundredths of a millisecond, so one datagram
        then carries many ticks' frames: fewer sends, fewer wake-ups of the client."""
        if self._paced:
            self._drain_paced()
        r = self.radio
        radio = r.active
        if not self._queues:
            if not radio:
                return
        elif (hold > 0.0 and not self._urgent and not radio
              and time.monotonic() - self._queued_at < hold):
            return
        queues, queued = self._queues, self._queued
        self._queues, self._queued, self._urgent = {}, 0, False
        if radio:     # time: the simulated now of the last refill
            queues = r.outgoing(queues, self._credit_at or 0.0)
        elif queued <= _MAX_DATAGRAM:
            # All queued frames, for all addresses, fit one datagram (what the radio does not
            # hold, _queued counts every frame queued for each address): one send each.
            for addr, frames in queues.items():
                self._send(b"".join(frames), addr)
            return
        for addr, frames in queues.items():
            start, size = 0, 0
            for i, f in enumerate(frames):
                if size + len(f) > _MAX_DATAGRAM and i > start:
                    self._send(b"".join(frames[start:i]), addr)
                    start, size = i, 0
                size += len(f)
            self._send(b"".join(frames[start:]), addr)

    def _send(self, data: bytes, addr) -> None:
        try:
            self.tx_bytes += self.sock.sendto(data, addr)
        except OSError as exc:
            # Nobody listening (ECONNREFUSED) or a full buffer: drop, as a radio would.
            self.tx_errors += 1
            if exc.errno not in (errno.ECONNREFUSED, errno.EAGAIN, errno.ENOBUFS):
                log.debug("%s link send to %s failed: %s", self.name, addr, exc)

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
            for i, cfg in enumerate(links):
                if cfg.tcp:     # imported here: tcp_link builds on this module's Link
                    from .tcp_link import TcpLink
                    self.links.append(TcpLink(cfg, sysid, compid, link_id=i))
                else:
                    self.links.append(Link(cfg, sysid, compid, link_id=i))
        except OSError:
            self.close()
            raise
        # selectors (epoll here), not select(): a swarm's process holds thousands of sockets,
        # and select() cannot watch a descriptor above 1023.
        self._selector = selectors.DefaultSelector()
        for lk in self.links:
            self._selector.register(lk.sock, selectors.EVENT_READ, lk)
        # _waiting asks every tick: on Linux the epoll object itself, without the selectors
        # layer's key objects (a quarter of poll()'s cost at --speedup max).
        self._epoll = None
        if hasattr(select, "epoll"):
            self._epoll = select.epoll()
            for lk in self.links:
                self._epoll.register(lk.sock.fileno(), select.EPOLLIN)
        self._by_fd = {lk.sock.fileno(): lk for lk in self.links}
        self.tap: Callable[[bytes], None] | None = None   # sees every frame sent and received
        self._handlers: dict[str, list[Handler]] = defaultdict(list)
        self.handler_errors = 0
        self.serving: Route | None = None   # the peer whose message is being dispatched
        self.now: Callable[[], float] = time.monotonic     # simulated s (the vehicle sets it)
        self.loss_timeout: Callable[[], float] = lambda: 10.0   # COM_DL_LOSS_T
        self.on_flush: Callable[[], None] | None = None    # signing keeps its clock here
        self.on_poll: Callable[[], None] | None = None     # signing reports refusals here
        self._table = self._table_version = None            # use_params

    def use_params(self, table, now: Callable[[], float]) -> None:
        """Read COM_DL_LOSS_T and the budgets MAV_<i>_RATE (bytes per simulated s) from `table`
        (a params.ParamTable) and simulated time from `now`."""
        self.now = now
        self._loss_version = None
        self.loss_timeout = self._table_loss
        self._budgets = [(lk, f"MAV_{i}_RATE") for i, lk in enumerate(self.links)
                         if f"MAV_{i}_RATE" in table]
        self._table = table
        self._radios = [(lk, f"RAD_{i}_LAT_MS", f"RAD_{i}_LOSS_PCT") for i, lk in
                        enumerate(self.links) if f"RAD_{i}_LAT_MS" in table]
        self._apply_budgets()

    def _apply_budgets(self) -> None:
        """The budgets and the radios as the table says now (a PARAM_SET takes effect here):
        by use_params, then by poll when the table's version moved."""
        self._table_version = self._table.version
        for lk, name in self._budgets:
            lk.budget = float(self._table[name])
        for lk, lat, loss in self._radios:
            lk.radio.configure(self._table[lat] / 1000.0, self._table[loss] / 100.0,
                               int(self._table["RAD_SEED"]))

    def _table_loss(self) -> float:
        """COM_DL_LOSS_T, read again from the table only when one of its values changed
        (expire_peers asks every tick)."""
        table = self._table
        if table.version != self._loss_version:
            self._loss = table["COM_DL_LOSS_T"]
            self._loss_version = table.version
        return self._loss

    @property
    def radio_holding(self) -> bool:
        """Whether a radio holds received datagrams that a poll will deliver when due."""
        for lk in self.links:        # a swarm asks for every vehicle every tick
            if lk.radio.holding_in:
                return True
        return False

    # -- subscriptions ---------------------------------------------------------------------
    def subscribe(self, msg_type: str, handler: Handler) -> None:
        """Call handler(msg, link) for every received message of this type (e.g. 'COMMAND_LONG')."""
        self._handlers[msg_type].append(handler)

    def is_for_us(self, msg) -> bool:
        """True when `msg` is addressed to this vehicle (see `is_for_us`, the one rule)."""
        return is_for_us(msg, self.sysid, self.compid)

    def reply_route(self, link: Link | None = None) -> Route | Link | None:
        """Where a later reply to the message being dispatched must go: the asker, if there is
        one on `link` (or on any link when None); else `link` itself (all its peers)."""
        s = self.serving
        if s is not None and (link is None or s.link is link):
            return s
        return link

    # -- sending -----------------------------------------------------------------------------
    def send(self, msg, to: Link | Route | None = None) -> None:
        """Queue `msg` (a pymavlink message object, e.g. from packer.xxx_encode).

        to: a Route (that peer), a Link (the asker while its message is dispatched, otherwise
        every live peer of the link) or None (every link, every live peer). Whatever is sent
        while a handler runs, or to a Route, is paid from the link's reply credit.
        """
        fresh = msg._payload is None      # not sent on any link yet: the log sees it once
        first = None
        serving = self.serving
        paid = serving is not None or type(to) is Route
        if serving is None and type(to) is Link:        # a stream: the common case
            targets = ((to, to.destinations()),)
        elif type(to) is Route:
            targets = ((to.link, (to.addr,)),)
        else:
            targets = []
            for lk in (self.links if to is None else (to,)):
                if serving is not None and serving.link is lk and to is lk:
                    targets.append((lk, (serving.addr,)))
                else:
                    targets.append((lk, lk.destinations()))
        for lk, addrs in targets:
            if not addrs:
                continue
            frame = lk.put(msg, addrs, paid)
            first = first or frame
        if self.tap is not None and fresh:
            self.tap(first if first is not None else msg.pack(self.packer))

    def stream(self, msgs, link: Link, addrs) -> None:
        """Queue stream messages, in order, for `addrs` (the link's destinations() now):
        send(msg, link) outside dispatch for each, for telemetry's loop, which takes the
        destinations once per tick and streams a tick's messages of a link at once."""
        tap = self.tap
        if tap is None:
            link.stream(msgs, addrs)
            return
        fresh = [msg._payload is None for msg in msgs]   # the log sees each message once
        for new, frame in zip(fresh, link.stream(msgs, addrs)):
            if new:
                tap(frame)

    def send_paced(self, msgs, to: Link | Route) -> None:
        """Queue a long reply (many messages) to one peer, sent as the link's budget allows."""
        route = to if isinstance(to, Route) else self.reply_route(to)
        if isinstance(route, Route):
            route.link.queue_paced(msgs, route.addr)
        else:
            msgs = list(msgs)
            for addr in route.destinations():
                route.queue_paced(msgs, addr)

    def statustext(self, severity: int, text: str, link: Link | Route | None = None) -> None:
        """A STATUSTEXT (PX4 style: at most 50 characters per message, longer text chunked;
        a chunk shorter than 50, empty after a text of whole chunks, is the last of its id)."""
        data = text.encode("ascii", "replace")
        if len(data) <= 50:
            self.send(self.packer.statustext_encode(severity, data), link)
            return
        self._text_id = getattr(self, "_text_id", 0) % 65535 + 1
        for seq, start in enumerate(range(0, len(data) + 1, 50)):
            self.send(self.packer.statustext_encode(severity, data[start:start + 50],
                                                    self._text_id, seq), link)

    def flush(self, hold: float = 0.0) -> None:
        """Send what every link queued (`hold`: see Link.flush)."""
        if self.on_flush is not None:
            self.on_flush()
        now = self.now()
        for lk in self.links:
            lk.refill(now)
            lk.flush(hold)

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

    def _waiting(self) -> list[Link]:
        """The links with datagrams on their socket or due from their radio, in link order.
        One select() of all sockets costs a quarter of a failed receive per link (measured),
        and at --speedup max the loop asks every tick."""
        try:
            if self._epoll is not None:
                events = self._epoll.poll(0)
                ready = {self._by_fd[fd] for fd, _ in events} if events else ()
            else:
                ready = {key.data for key, _ in self._selector.select(0)}
        except (InterruptedError, ValueError, OSError, KeyError):
            return self.links
        return [lk for lk in self.links if lk in ready or lk.radio.holding_in]

    def poll(self) -> int:
        """Receive and dispatch everything waiting; returns the number of messages handled."""
        n = 0
        table = self._table
        if table is not None and table.version != self._table_version:
            self._apply_budgets()       # a PARAM_SET since: one comparison a tick otherwise
        waiting = self._waiting()
        if waiting:
            now, loss = self.now(), self.loss_timeout()
        for lk in waiting:
            lk.refill(now)
            for msg, addr in lk.receive(now=now, loss=loss):
                n += 1
                if self.tap is not None:
                    self.tap(bytes(msg.get_msgbuf()))
                handlers = self._handlers.get(msg.get_type())
                if not handlers:
                    continue
                self.serving = Route(lk, addr)
                try:
                    for handler in handlers:
                        try:
                            handler(msg, lk)
                        except Exception:
                            # A malformed but CRC-valid message must never stop the vehicle.
                            self.handler_errors += 1
                            log.exception("handler for %s failed", msg.get_type())
                finally:
                    self.serving = None
        if self.on_poll is not None:
            self.on_poll()
        return n

    def expire_peers(self) -> None:
        """Forget silent peers on every link (telemetry calls this before it plans streams).
        The simulated clock and COM_DL_LOSS_T are read only for a link with peers (every
        tick), the wall clock only by a link that needs it (Link.expire)."""
        now = None
        for lk in self.links:
            if lk.peers:
                if now is None:
                    now, loss = self.now(), self.loss_timeout()
                lk.expire(now, None, loss)

    def close(self) -> None:
        if hasattr(self, "_selector"):      # not yet there when a bind failed
            self._selector.close()
        if getattr(self, "_epoll", None) is not None:
            self._epoll.close()
        for lk in self.links:
            lk.close()

"""A TCP server link, as ArduPilot SITL's SERIALn ports (`mavproxy.py --master tcp:...:5760`).

A TcpLink is a Link (vehicle/link.py) whose peers are TCP connections instead of UDP source
addresses; everything above the bytes is Link's: the packer and its sequence numbers, the
queues, the budget and reply credit, paced replies, dispatch through Connection, signing.

What differs from UDP, and why:

- A peer is a connection, from accept to disconnect. The TCP handshake proves the address (no
  one can speak from an address they cannot receive at), so a client gets the streams at once,
  as ArduPilot's do (a pymavlink script waits for a HEARTBEAT before it sends anything). It is
  not expired by silence; it ends when the client closes, resets, or stops reading. At most
  `MAX_PEERS` connections per port: a further one gets one STATUSTEXT saying so and is closed
  at once (counted in `peers_refused`, logged). ArduPilot takes one client per port; a new one after a disconnect is
  always taken.
- The trust rules are UDP's, per frame: the message-id and CRC checks, UNKNOWN_<id> never
  counted as valid, signing (the link's one signing state, shared by every client's parser),
  is_for_us in the services, and the link's budget for replies.
- Framing: a byte stream, so each connection has its own pymavlink parser in robust mode: a
  frame split over reads is completed by the next read, several frames in one read all come
  out, and garbage between frames is skipped up to the next magic byte (counted in `rx_bad`);
  a stray magic byte costs at most the length its bogus header claims, as with MAVLink's C
  parser.
- Sending never blocks the loop: sockets are non-blocking, each connection keeps what the
  kernel did not take in a buffer of at most `OUT_MAX` bytes; the whole frames that do not fit
  are dropped (counted in `tx_dropped`, as a radio loses them), and a client that has taken no
  byte for `STALL_S` wall seconds while frames wait is disconnected. A client that resets or
  vanishes mid-frame is closed on the error; its half-sent or half-received frame dies with it.
- Waking up: the link's `sock` (what Connection and the swarm wait on) is the link's own
  selector over the listening socket and its connections, readable when any of them is.
"""
from __future__ import annotations

import logging
import selectors
import socket
import time

from .link import MAX_PEERS, Link, LinkConfig, _Parser, bind_error, mavlink

__all__ = ["TcpLink", "OUT_MAX", "STALL_S"]

log = logging.getLogger("vehicle.link")

OUT_MAX = 256 * 1024   # bytes a connection may have waiting (a few wall seconds of streams)
STALL_S = 3.0          # wall s a connection may take nothing while frames wait for it
_SNDBUF = 64 * 1024    # the kernel's share: small, so a client that stops reading shows soon
_RECV = 65536
_READS = 8             # reads per connection per poll: a flood is served over several ticks


class _Client:
    """One accepted connection: its socket, parser and outgoing bytes."""

    __slots__ = ("sock", "addr", "parser", "out", "progress")

    def __init__(self, sock: socket.socket, addr, parser: _Parser):
        self.sock = sock
        self.addr = addr
        self.parser = parser
        self.out = bytearray()
        self.progress = time.monotonic()    # wall time the kernel last took bytes (or none waited)


class TcpLink(Link):
    """A listening TCP socket and its connections, as one Link (see the module docstring)."""

    def __init__(self, config: LinkConfig, sysid: int = 1, compid: int = 1, link_id: int = 0):
        super().__init__(config, sysid, compid, link_id)
        self.remote = None            # no default remote: streams go to connections only
        self.tx_dropped = 0           # frames dropped for a client whose buffer was full
        self.accepted = 0
        self.dropped_clients = 0

    def _open(self, config: LinkConfig):
        server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        # A restarted vehicle must get its port back while the last run's sockets linger.
        server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            server.bind(config.bind)
            server.listen(MAX_PEERS)
        except OSError as exc:
            server.close()
            raise bind_error(exc, f"{config.name} link cannot listen on TCP "
                             f"{config.bind[0]}:{config.bind[1]}", config.bind[0], "is another "
                             "instance or an ArduPilot SITL running? Use --instance N") from None
        server.setblocking(False)
        self._server = server
        self._clients: dict[tuple[str, int], _Client] = {}
        self._sel = selectors.DefaultSelector()
        self._sel.register(server, selectors.EVENT_READ)
        # epoll and kqueue can be waited on from another selector; select() cannot.
        return self._sel if hasattr(self._sel, "fileno") else server

    @property
    def port(self) -> int:
        return self._server.getsockname()[1]

    @property
    def clients(self) -> list[tuple[str, int]]:
        return list(self._clients)

    # -- peers: connections ------------------------------------------------------------------
    def destinations(self) -> list[tuple[str, int]]:
        return list(self._clients)

    def expire(self, now: float, wall: float | None, loss: float) -> None:
        """Connections end by disconnecting, not by silence."""

    def _accept(self, now: float) -> None:
        while True:
            try:
                sock, addr = self._server.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:          # ECONNABORTED, EMFILE: try again next poll
                log.debug("%s link: accept failed: %s", self.name, exc)
                return
            if len(self._clients) >= MAX_PEERS:
                self._refuse(sock, addr)
                continue
            sock.setblocking(False)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, _SNDBUF)
            parser = _Parser(None)
            parser.robust_parsing = True
            parser.signing = self.packer.signing
            client = self._clients[addr] = _Client(sock, addr, parser)
            self.peers[addr] = (now, time.monotonic())
            self._sel.register(sock, selectors.EVENT_READ, client)
            self.accepted += 1
            log.info("%s link: TCP client %s:%d connected (%d live)", self.name, addr[0],
                     addr[1], len(self._clients))

    def _refuse(self, sock: socket.socket, addr) -> None:
        """A connection past MAX_PEERS: one STATUSTEXT saying why, then closed. A closed
        socket alone looks like silence to pymavlink's tcp: (it reads b"" and waits on), so
        the client is told in MAVLink, and the vehicle's log says it too."""
        self.peers_refused += 1
        text = f"{self.name}: {MAX_PEERS} clients connected, refused"
        log.warning("%s link: TCP client %s:%d refused: %d clients already connected",
                    self.name, addr[0], addr[1], MAX_PEERS)
        frame = self.pack(self.packer.statustext_encode(mavlink.MAV_SEVERITY_WARNING,
                                                        text.encode()[:50]))
        self.packer.seq = (self.packer.seq - 1) % 256   # the live clients see no gap
        try:
            sock.setblocking(False)
            sock.send(frame)                 # a fresh socket's buffer takes 60 bytes
        except OSError:
            pass
        sock.close()

    def _drop(self, client: _Client, why: str) -> None:
        if self._clients.get(client.addr) is not client:
            return
        # counted before it leaves the list: a reader in another thread (a test) that no
        # longer sees the client also sees it counted
        self.dropped_clients += 1
        del self._clients[client.addr]
        self.peers.pop(client.addr, None)
        self._queues.pop(client.addr, None)
        self._paced.pop(client.addr, None)
        try:
            self._sel.unregister(client.sock)
        except (KeyError, ValueError):
            pass
        client.sock.close()
        log.info("%s link: TCP client %s:%d %s", self.name, client.addr[0], client.addr[1], why)

    # -- receiving ---------------------------------------------------------------------------
    def receive(self, max_datagrams: int = 256, now: float = 0.0, loss: float = 10.0):
        """Yields (message, client address) for what the connections hold, after taking new
        connections; a generator as Link.receive (each frame is checked after the messages
        before it were handled)."""
        # One epoll_wait says what is ready: an idle port costs one syscall per poll.
        ready = self._sel.select(0)
        if not ready:
            return
        readable = []
        for key, _ in ready:
            if key.data is None:
                self._accept(now)
            else:
                readable.append(key.data)
        for client in readable:
            for _ in range(_READS):
                if client.addr not in self._clients:
                    break                   # dropped by a handler's send
                try:
                    data = client.sock.recv(_RECV)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError as exc:      # ECONNRESET mid-frame and the like
                    self._drop(client, f"lost ({exc.strerror or exc})")
                    break
                if not data:
                    self._drop(client, "disconnected")
                    break
                try:
                    msgs = client.parser.parse_buffer(data) or []
                except Exception:           # pymavlink raises on a few inputs even when robust
                    self.rx_bad += 1
                    client.parser = self._fresh_parser()
                    continue
                peer, out = self._take(msgs, client.addr)
                if peer:
                    self.peers[client.addr] = (now, time.monotonic())
                yield from out
                if len(data) < _RECV:
                    break

    def _fresh_parser(self) -> _Parser:
        p = _Parser(None)
        p.robust_parsing = True
        p.signing = self.packer.signing
        return p

    # -- sending -----------------------------------------------------------------------------
    def _send(self, data: bytes, addr) -> None:
        """Whole frames for one connection: to the kernel now if it takes them, else into the
        connection's buffer, else (buffer full) dropped."""
        client = self._clients.get(addr)
        if client is None:
            return
        if len(client.out) + len(data) > OUT_MAX:
            self.tx_dropped += 1
            return
        client.out += data
        self._push(client)

    def _push(self, client: _Client) -> None:
        try:
            n = client.sock.send(client.out)
        except (BlockingIOError, InterruptedError):
            n = 0
        except OSError as exc:             # EPIPE, ECONNRESET: the client went away
            self._drop(client, f"lost ({exc.strerror or exc})")
            return
        if n:
            del client.out[:n]
            self.tx_bytes += n
            client.progress = time.monotonic()

    def flush(self, hold: float = 0.0) -> None:
        if not self._clients:        # nobody to send to: an idle port costs nothing here
            return
        super().flush(hold)
        wall = time.monotonic()
        for client in list(self._clients.values()):
            if not client.out:
                client.progress = wall
                continue
            self._push(client)
            if client.out and wall - client.progress > STALL_S:
                self._drop(client, f"took nothing for {STALL_S:g} s: disconnected")

    def close(self) -> None:
        for client in list(self._clients.values()):
            client.sock.close()
        self._clients.clear()
        self._sel.close()
        self._server.close()

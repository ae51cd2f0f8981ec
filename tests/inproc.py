"""An in-process vehicle (vehicle.app.Vehicle on real loopback sockets) and raw UDP peers.

Building the vehicle in the test process lets a test read its counters (peers, bytes sent,
refusals, handler errors) and lets the fuzz tests dispatch thousands of datagrams a second
through `conn.poll()` without a process per example. Peers are plain UDP sockets on 127.0.0.1
with ephemeral source ports, each with its own pymavlink packer (and optionally a signing key).
"""
from __future__ import annotations

import socket
import threading
import time

from conftest import free_instance
from vehicle.app import Vehicle, VehicleOptions
from vehicle.link import mavlink
from vehicle.ports import instance_ports


class InProcVehicle:
    """A Vehicle on a free instance's ports, flying in a thread when `run` is true."""

    def __init__(self, *, speedup: float | None = 10.0, params: dict | None = None,
                 signing_key=None, api_remote_off: bool = True, run: bool = True,
                 api_remote: tuple[str, int] | None = None, personality: str = "px4"):
        for attempt in range(3):    # another run may take the probed ports in between
            self.instance = free_instance()
            try:
                self.v = Vehicle(VehicleOptions(
                    instance=self.instance, speedup=speedup, gcs_remote=None,
                    api_remote_off=api_remote_off and api_remote is None,
                    api_remote=api_remote, params=dict(params or {}),
                    signing_key=signing_key, personality=personality))
                break
            except OSError:
                if attempt == 2:
                    raise
        self.addr = ("127.0.0.1", instance_ports(self.instance).api_bind)
        self.sysid = self.v.opts.sysid
        self.link = self.v.conn.links[1]          # the API link
        self._thread = None
        if run:
            self._thread = threading.Thread(target=self.v.run, name="vehicle", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        if self._thread is not None:
            self.v.stop()
            self._thread.join(20.0)
            assert not self._thread.is_alive(), "vehicle thread did not stop"
        else:
            self.v.signing.close()
            self.v.conn.close()

    @property
    def t(self) -> float:
        return self.v.clock.t


class Listener:
    """A socket bound before the vehicle exists, to be its default remote (it never speaks)."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.addr = self.sock.getsockname()


class Receiver:
    """What a test's MAVLink client does with what it receives: `sock` and a robust `parser`
    set by the subclass; counts in got, datagrams, bytes and bad."""

    def pump(self, wall: float) -> list:
        """Everything received within `wall` seconds (also kept in `got`)."""
        out = []
        end = time.monotonic() + wall
        while True:
            left = end - time.monotonic()
            if left <= 0:
                break
            self.sock.settimeout(min(left, 0.05))
            try:
                data = self._recv()
            except (socket.timeout, BlockingIOError):
                continue
            out += self._messages(data)
        self.got += out
        return out

    def _messages(self, data: bytes) -> list:
        """The messages of one received datagram, counted."""
        self.datagrams += 1
        self.bytes += len(data)
        out = []
        for m in self.parser.parse_buffer(data) or []:
            if m.get_type() == "BAD_DATA":
                self.bad += 1        # with a key: also every frame not signed with it
            else:
                out.append(m)
        return out

    def arrived(self) -> list:
        """What has already arrived, read without waiting (also kept in `got`): a reply the
        vehicle flushed before this call is here even when a loaded machine kept this thread
        from reading within a pump's window."""
        out = []
        timeout = self.sock.gettimeout()
        self.sock.settimeout(0.0)
        try:
            for _ in range(10_000):
                try:
                    data = self._recv()
                except (socket.timeout, BlockingIOError):
                    break
                out += self._messages(data)
        finally:
            self.sock.settimeout(timeout)
        self.got += out
        return out

    def _recv(self) -> bytes:
        return self.sock.recv(65535)

    def wait(self, cond, wall: float = 20.0, what: str = "a message"):
        """Receive until cond(msg) for a received message; returns it."""
        end = time.monotonic() + wall
        while time.monotonic() < end:
            for m in self.pump(0.05):
                if cond(m):
                    return m
        raise AssertionError(f"peer {self.addr} timed out waiting for {what}")

    def close(self) -> None:
        self.sock.close()


class Peer(Receiver):
    """One UDP source port talking MAVLink to the vehicle's API link."""

    def __init__(self, vehicle: InProcVehicle, sysid: int = 245, compid: int = 190,
                 key: bytes | None = None, link_id: int = 0, port: int = 0):
        self.vehicle = vehicle
        if isinstance(port, Listener):       # take over a socket bound before the vehicle
            self.sock = port.sock
        else:
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.bind(("127.0.0.1", port))
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.addr = self.sock.getsockname()
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        if key is not None:
            from vehicle.signing import wall_timestamp
            for m in (self.mav, self.parser):
                m.signing.secret_key = key
                m.signing.link_id = link_id
                m.signing.timestamp = wall_timestamp()
            self.mav.signing.sign_outgoing = True
            self.parser.signing = self.mav.signing
        self.got: list = []
        self.datagrams = 0
        self.bytes = 0
        self.bad = 0

    def frame(self, msg) -> bytes:
        return msg.pack(self.mav)

    def send(self, msg) -> bytes:
        data = msg.pack(self.mav)
        self.sock.sendto(data, self.vehicle.addr)
        self.mav.seq = (self.mav.seq + 1) % 256
        return data

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.vehicle.addr)

    def heartbeat(self) -> None:
        self.send(self.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                                            0, 0, 0))

    def command(self, cmd: int, *params: float, target: int | None = None) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.send(self.mav.command_long_encode(
            self.vehicle.sysid if target is None else target, 1, cmd, 0, *p))

    def drain(self) -> None:
        """Forget everything received so far, including what waits in the socket."""
        self.sock.setblocking(False)
        try:
            while True:
                self.sock.recv(65535)
        except (BlockingIOError, InterruptedError):
            pass
        self.got.clear()


def of_type(msgs, typ: str) -> list:
    return [m for m in msgs if m.get_type() == typ]

"""Fixtures that start real vehicle processes on loopback and stop them afterwards.

Each vehicle gets an instance number whose three ports (GCS bind 18570+N, API bind 14580+N,
client 14540+N) are free at start, probed from a per-process offset so parallel test runs do
not collide. The GCS link is switched off (no traffic to 14550 from tests).
"""
from __future__ import annotations

import os
import random
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from gcs_tools.demo import stop_process
from gcs_tools.link import instance_ports_free
from vehicle.limits import FORCE_ARM_MAGIC

ROOT = Path(__file__).resolve().parents[1]
mavlink = mavutil.mavlink


_used: set[int] = set()


def free_instance() -> int:
    """An instance N in 10..199 whose ports are free now (and not handed out before here)."""
    rng = random.Random(os.getpid() ^ int(time.time() * 1000))
    candidates = list(range(10, 200))
    rng.shuffle(candidates)
    for n in candidates:
        if n in _used:
            continue
        if instance_ports_free(n):
            _used.add(n)
            return n
    raise RuntimeError("no free instance number (ports 18580..18769 / 14550..14739 in use)")


class VehicleProcess:
    """One `python -m vehicle` process and a pymavlink client on its API link."""

    def __init__(self, log_path: Path, *args: str, speedup: str = "10", client: bool = True):
        self.instance = free_instance()
        self.sysid = 1 + self.instance
        self.client_port = 14540 + self.instance
        self.api_port = 14580 + self.instance
        self.log_path = log_path
        self.mav = None
        if client:
            # Listen before the vehicle starts, so its first heartbeat is not lost.
            self.mav = mavutil.mavlink_connection(f"udpin:127.0.0.1:{self.client_port}",
                                                  source_system=245, source_component=190)
        self._log = open(log_path, "wb")
        self.started = time.monotonic()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "vehicle", "--instance", str(self.instance),
             "--speedup", speedup, "--gcs-remote", "off", *args],
            cwd=ROOT, stdout=self._log, stderr=subprocess.STDOUT)

    def wait_ready(self, timeout: float = 180.0):
        """The first heartbeat of the flying loop (after MAV_STATE_BOOT). Generous: with cold
        numba caches (a fresh clone, or the science just changed) the first start compiles."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            hb = self.mav.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if hb is not None and hb.get_srcSystem() == self.sysid and \
                    hb.system_status != mavlink.MAV_STATE_BOOT:
                return hb
            if self.proc.poll() is not None:
                break
        raise AssertionError(f"vehicle {self.instance} not ready; log:\n{self.log()}")

    def log(self) -> str:
        self._log.flush()
        return self.log_path.read_text(errors="replace")[-4000:]

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self) -> None:
        stop_process(self.proc, grace=10.0)
        self._log.close()
        if self.mav is not None:
            self.mav.close()


@pytest.fixture
def start_vehicle(tmp_path):
    """start_vehicle(*args, speedup='10', client=True) -> a ready VehicleProcess."""
    procs: list[VehicleProcess] = []

    def start(*args: str, speedup: str = "10", client: bool = True, wait: bool = True):
        for attempt in range(3):   # another run may take the probed ports in between
            try:
                v = VehicleProcess(tmp_path / f"vehicle-{len(procs)}.log", *args,
                                   speedup=speedup, client=client)
            except OSError:
                continue
            procs.append(v)
            if wait and client:
                try:
                    v.wait_ready()
                except AssertionError:
                    if v.alive() or "cannot bind" not in v.log() or attempt == 2:
                        raise
                    v.stop()
                    continue
            return v
        raise RuntimeError("could not start a vehicle on free ports")

    yield start
    for v in procs:
        v.stop()


class Client:
    """A pymavlink ground station on a vehicle's API link, keeping the vehicle's sim clock.

    `t` is the vehicle's simulated time (s) from the newest time_boot_ms seen; every wait is
    bounded in wall seconds only as a safety net, the conditions are about simulated time.
    """

    def __init__(self, vehicle: VehicleProcess):
        self.v = vehicle
        self.mav = vehicle.mav
        self.sysid = vehicle.sysid
        self.t = 0.0
        self.last: dict[str, object] = {}
        self.texts: list[str] = []
        self.acks: list[object] = []
        self.heartbeats: list[tuple[float, object]] = []

    def _note(self, m) -> None:
        if m.get_srcSystem() != self.sysid:
            return
        typ = m.get_type()
        tb = getattr(m, "time_boot_ms", None)
        if tb is not None:
            self.t = max(self.t, tb / 1000.0)
        self.last[typ] = m
        if typ == "STATUSTEXT":
            self.texts.append(m.text)
        elif typ == "COMMAND_ACK":
            self.acks.append(m)
        elif typ == "HEARTBEAT":
            self.heartbeats.append((self.t, m))

    def recv(self, timeout: float = 0.5):
        m = self.mav.recv_match(blocking=True, timeout=timeout)
        if m is not None and m.get_type() != "BAD_DATA":
            self._note(m)
        return m

    def pump(self, wall: float) -> None:
        """Receive everything for `wall` seconds."""
        end = time.monotonic() + wall
        while time.monotonic() < end:
            self.recv(max(0.0, min(0.2, end - time.monotonic())))

    def wait(self, cond, wall: float = 30.0, what: str = "condition"):
        """Receive until cond(msg) is true for a received message; returns that message."""
        end = time.monotonic() + wall
        while time.monotonic() < end:
            m = self.recv(0.2)
            if m is not None and m.get_srcSystem() == self.sysid and cond(m):
                return m
        raise AssertionError(f"timed out waiting for {what} (sim t={self.t:.2f}); "
                             f"last texts {self.texts[-5:]}")

    def wait_type(self, typ: str, cond=lambda m: True, wall: float = 30.0):
        return self.wait(lambda m: m.get_type() == typ and cond(m), wall, typ)

    def sim_sleep(self, seconds: float, wall: float = 60.0) -> None:
        """Receive until `seconds` of simulated time have passed."""
        target = self.t + seconds
        self.wait(lambda m: self.t >= target, wall, f"sim t >= {target:.2f}")

    def heartbeat(self) -> None:
        self.mav.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def command(self, cmd: int, *params: float, target: int | None = None, wall: float = 5.0):
        """COMMAND_LONG; returns its COMMAND_ACK."""
        p = list(params) + [0.0] * (7 - len(params))
        self.acks.clear()
        self.mav.mav.command_long_send(self.sysid if target is None else target, 1, cmd, 0, *p)
        return self.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd, wall,
                         f"COMMAND_ACK {cmd}")

    def set_mode(self, main: int, sub: int = 0):
        return self.command(mavlink.MAV_CMD_DO_SET_MODE, 1, main, sub)

    def mode(self) -> int:
        return self.wait_type("HEARTBEAT").custom_mode

    def arm(self, force: bool = False):
        return self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, FORCE_ARM_MAGIC if force else 0)

    def position(self):
        m = self.wait_type("LOCAL_POSITION_NED")
        return m.x, m.y, m.z

    def takeoff(self, wall: float = 30.0):
        """Arm, NAV_TAKEOFF with NaN altitude, wait for AUTO.LOITER."""
        assert self.arm().result == mavlink.MAV_RESULT_ACCEPTED
        nan = float("nan")
        ack = self.command(mavlink.MAV_CMD_NAV_TAKEOFF, nan, nan, nan, nan, nan, nan, nan)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED, ack
        self.wait_type("HEARTBEAT", lambda m: m.custom_mode == LOITER, wall)

    def setpoint(self, x=0.0, y=0.0, z=0.0, yaw=0.0, vx=0.0, vy=0.0, vz=0.0, yaw_rate=0.0,
                 mask=2552, frame=None):
        self.mav.mav.set_position_target_local_ned_send(
            int(self.t * 1000) & 0xFFFFFFFF, self.sysid, 1,
            mavlink.MAV_FRAME_LOCAL_NED if frame is None else frame, mask, x, y, z, vx, vy, vz,
            0.0, 0.0, 0.0, yaw, yaw_rate)


# PX4 custom_mode numbers (main << 16 | sub << 24).
POSCTL, OFFBOARD = 3 << 16, 6 << 16
TAKEOFF, LOITER, MISSION, RTL, LAND = [(4 << 16) | (s << 24) for s in (2, 3, 4, 5, 6)]


@pytest.fixture
def client(start_vehicle):
    """A ready vehicle at --speedup 10 and a pymavlink Client on its API link."""
    v = start_vehicle()
    c = Client(v)
    c.heartbeat()
    return c


def poll(cond, wall, what):
    """cond()'s first truthy value, checked every 50 ms for `wall` seconds (MAVSDK's calls
    are synchronous and their timeouts are wall time)."""
    end = time.monotonic() + wall
    while time.monotonic() < end:
        value = cond()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture(params=["5"])
def drone(start_vehicle, request):
    """(VehicleProcess, mavsdk System) of a vehicle at --speedup request.param (alpha 0.6),
    discovered by a real MAVSDK ground station on its API link."""
    from mavsdk import ComponentType, Configuration, Mavsdk

    v = start_vehicle("--alpha", "0.6", speedup=request.param, client=False)
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    m.add_any_connection(f"udpin://127.0.0.1:{v.client_port}")
    system = m.first_autopilot(20.0)
    assert system is not None, v.log()
    yield v, system
    m.destroy()

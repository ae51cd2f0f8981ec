"""Fixtures that start real vehicle processes on loopback and stop them afterwards, built on
the pytest plugin's launcher (gcs_tools.pytest_plugin, also loaded here by its entry point).

Each vehicle is an instance whose three ports (GCS bind, API bind and API client, as
vehicle/ports.py lays them out) are free at start and locked by this process (see reserve_instance), so
parallel runs, other developers' included, do not collide. The GCS link is switched off (no
traffic to 14550 from tests).
"""
from __future__ import annotations

import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from gcs_tools.pytest_plugin import Reservation, Sitl, SitlError, attach, reserve_instance
from vehicle.limits import FORCE_ARM_MAGIC

ROOT = Path(__file__).resolve().parents[1]
mavlink = mavutil.mavlink

pytest_plugins = ["pytester"]   # tests/test_pytest_plugin.py runs generated suites


_held: list[Reservation] = []


def free_instance() -> int:
    """An instance N whose ports are free now, reserved until the end of the current test
    (for tests that start `python -m vehicle` themselves, and stop it before they end)."""
    r = reserve_instance()
    _held.append(r)
    return r.instance


@pytest.fixture(autouse=True)
def _release_instances():
    """Hand the test's reserved instances back when it ends: held for the whole session,
    they scatter until no block of consecutive instances (a --count swarm) is left."""
    yield
    while _held:
        _held.pop().release()


class VehicleProcess(Sitl):
    """One `python -m vehicle` process (the plugin's Sitl) and, unless client=False, a
    pymavlink client `mav` on its API link, listening before the vehicle starts so its first
    heartbeat is not lost."""

    def __init__(self, log_path: Path, *args: str, speedup: str = "10", client: bool = True):
        super().__init__(speedup=speedup, args=args, console=log_path)
        self.log_path = log_path
        self.mav = None
        if client:
            try:
                self.mav = mavutil.mavlink_connection(self.pymavlink_url,
                                                      source_system=245, source_component=190)
            except OSError:
                self._reservation.release()
                raise
        self.start()

    def wait_ready(self, timeout: float = 180.0):
        """The first heartbeat of the flying loop (after MAV_STATE_BOOT), on `mav`."""
        try:
            return super().wait_ready(
                lambda t: self.mav.recv_match(type="HEARTBEAT", blocking=True, timeout=t),
                wall=timeout)
        except SitlError as exc:
            raise AssertionError(str(exc)) from None

    def log(self) -> str:
        return self.console_text()

    def stop(self) -> None:
        super().stop(grace=10.0)
        if self.mav is not None:
            self.mav.close()
            self.mav = None


@pytest.fixture
def start_vehicle(request, tmp_path):
    """start_vehicle(*args, speedup='10', client=True, wait=True) -> a VehicleProcess, ready
    (first flying-loop heartbeat on its client) when it has a client and wait is true."""
    procs: list[VehicleProcess] = []

    def start(*args: str, speedup: str = "10", client: bool = True, wait: bool = True):
        for attempt in range(3):   # another program may bind the probed ports in between
            try:
                v = VehicleProcess(tmp_path / f"vehicle-{len(procs)}.log", *args,
                                   speedup=speedup, client=client)
            except (OSError, SitlError):
                if attempt == 2:
                    raise
                continue
            procs.append(v)
            attach(request.node, v)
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

    Kept beside GroundLink on purpose: it heartbeats only when told (the data-link-loss tests
    need a silent client) and sends each COMMAND_LONG once, returning the raw ACK (the command
    tests check exactly what the vehicle answered to one request); GroundLink retries as MAVSDK
    does and heartbeats by itself. New tests that only need to fly use the plugin's `sitl`.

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

    def drain(self) -> None:
        """Receive what is already queued, so that `t` is the vehicle's time now, not the time
        of a backlog a loaded machine left in the socket."""
        while (m := self.mav.recv_match(blocking=False)) is not None:
            if m.get_type() != "BAD_DATA":
                self._note(m)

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

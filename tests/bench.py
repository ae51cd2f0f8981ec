"""An in-process vehicle on a test bench: the real vehicle (plant, commander, services, UDP
links on 127.0.0.1) ticked by hand at no pacing, and a pymavlink client on its API link.

State-machine tests run here without spawning a process: every message crosses a real socket,
and simulated time advances only when the test says, so timings are exact and repeatable.
"""
from __future__ import annotations

import math
import time

from pymavlink import mavutil

from conftest import free_instance
from gcs_tools.link import api_address
from vehicle.app import Vehicle, VehicleOptions

mavlink = mavutil.mavlink


class Bench:
    def __init__(self, personality: str = "px4", **params: float):
        self.instance = free_instance()
        self.mav = mavutil.mavlink_connection(api_address(self.instance),
                                              source_system=245, source_component=190)
        self.v = Vehicle(VehicleOptions(instance=self.instance, speedup=None, gcs_remote=None,
                                        params=dict(params), personality=personality))
        self.sysid = self.v.opts.sysid
        self.texts: list[tuple[float, str]] = []      # (simulated s, STATUSTEXT)
        self.received: list[object] = []
        self.tick_steps = self.v.tick_steps
        self.v.begin()
        # A udpin client learns where to send from the first datagram it reads (the boot beat).
        if self.mav.recv_match(type="HEARTBEAT", blocking=True, timeout=5.0) is None:
            self.close()
            raise AssertionError(f"no heartbeat from the in-process vehicle {self.instance}")

    @property
    def t(self) -> float:
        return self.v.clock.t

    @property
    def commander(self):
        return self.v.commander

    def close(self) -> None:
        self.v.close()
        self.mav.close()

    # -- time --------------------------------------------------------------------------------
    def tick(self) -> None:
        """One iteration of Vehicle.run's loop, unpaced: the same two halves a swarm runs."""
        self.v.control(self.tick_steps)
        self.v.clock.advance(self.tick_steps)
        self.v.publish()
        self._drain()

    def run(self, seconds: float) -> None:
        end = self.t + seconds
        while self.t < end - 1e-9:
            self.tick()

    def run_until(self, cond, seconds: float, what: str = "condition") -> float:
        """Tick until cond() holds; the simulated time then. AssertionError after `seconds`."""
        end = self.t + seconds
        while self.t < end:
            self.tick()
            if cond():
                return self.t
        raise AssertionError(f"no {what} within {seconds} s (t={self.t:.2f}); "
                             f"texts {self.texts[-6:]}")

    # -- messages ----------------------------------------------------------------------------
    def _drain(self) -> None:
        while (m := self.mav.recv_match(blocking=False)) is not None:
            if m.get_srcSystem() != self.sysid:
                continue
            self.received.append(m)
            if m.get_type() == "STATUSTEXT":
                self.texts.append((round(self.t, 3), m.text))

    def exchange(self) -> None:
        """Let datagrams cross both ways without advancing simulated time."""
        for _ in range(10):
            time.sleep(0.001)
            self.v.conn.poll()
            self.v.conn.flush()
            self._drain()

    def command(self, cmd: int, *params: float, use_int: bool = False, frame: int = 0):
        """COMMAND_LONG (or COMMAND_INT, x/y in degE7) over UDP; returns its COMMAND_ACK."""
        p = list(params) + [0.0] * (7 - len(params))
        self.received.clear()
        if use_int:
            x = 0x7FFFFFFF if math.isnan(p[4]) else round(p[4] * 1e7)
            y = 0x7FFFFFFF if math.isnan(p[5]) else round(p[5] * 1e7)
            self.mav.mav.command_int_send(self.sysid, 1, frame, cmd, 0, 0, *p[:4], x, y, p[6])
        else:
            self.mav.mav.command_long_send(self.sysid, 1, cmd, 0, *p)
        for _ in range(50):
            self.exchange()
            acks = [m for m in self.received if m.get_type() == "COMMAND_ACK"
                    and m.command == cmd]
            if acks:
                return acks[0]
        raise AssertionError(f"no COMMAND_ACK for {cmd}")

    def upload(self, items, mission_type: int = 0) -> int:
        """Upload MISSION_ITEM_INT field tuples (frame, command, current, autocontinue, p1..p4,
        x, y, z) by the mission protocol; the MISSION_ACK result."""
        self.received.clear()
        self.mav.mav.mission_count_send(self.sysid, 1, len(items), mission_type)
        answered = 0
        for _ in range(200):
            self.exchange()
            asks = [m for m in self.received if m.get_type() == "MISSION_REQUEST_INT"]
            for m in asks[answered:]:
                self.mav.mav.mission_item_int_send(self.sysid, 1, m.seq, *items[m.seq],
                                                   mission_type)
            answered = len(asks)
            ack = self.last("MISSION_ACK")
            if ack is not None:
                return ack.type
        raise AssertionError("mission upload stalled")

    def last(self, typ: str):
        """The newest message of this type received, or None."""
        return next((m for m in reversed(self.received) if m.get_type() == typ), None)

    def arm(self, force: bool = False):
        from vehicle.limits import FORCE_ARM_MAGIC
        return self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1,
                            FORCE_ARM_MAGIC if force else 0)

    def takeoff(self, altitude: float = math.nan):
        return self.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan,
                            altitude)

    def fly_to_hover(self, altitude: float = 2.5) -> None:
        """Armed, taken off and holding at MIS_TAKEOFF_ALT (default 2.5 m)."""
        assert self.arm().result == mavlink.MAV_RESULT_ACCEPTED
        assert self.takeoff().result == mavlink.MAV_RESULT_ACCEPTED
        self.run_until(lambda: self.commander.nav.name == "AUTO_LOITER", 20, "takeoff complete")
        self.run(2.0)

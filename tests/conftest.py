"""Fixtures that start real vehicle processes on loopback and stop them afterwards.

Each vehicle gets an instance number whose three ports (GCS bind 18570+N, API bind 14580+N,
client 14540+N) are free at start, probed from a per-process offset so parallel test runs do
not collide. The GCS link is switched off (no traffic to 14550 from tests).
"""
from __future__ import annotations

import os
import random
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

ROOT = Path(__file__).resolve().parents[1]
mavlink = mavutil.mavlink


def _udp_free(port: int) -> bool:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", port))
        return True
    except OSError:
        return False
    finally:
        s.close()


_used: set[int] = set()


def free_instance() -> int:
    """An instance N in 10..199 whose ports are free now (and not handed out before here)."""
    rng = random.Random(os.getpid() ^ int(time.time() * 1000))
    candidates = list(range(10, 200))
    rng.shuffle(candidates)
    for n in candidates:
        if n in _used:
            continue
        if all(_udp_free(p) for p in (18570 + n, 14580 + n, 14540 + n)):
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

    def wait_ready(self, timeout: float = 30.0):
        """The first heartbeat of the flying loop (after MAV_STATE_BOOT)."""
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
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self._log.close()
        if self.mav is not None:
            self.mav.close()


@pytest.fixture
def start_vehicle(tmp_path):
    """start_vehicle(*args, speedup='10', client=True) -> a ready VehicleProcess."""
    procs: list[VehicleProcess] = []

    def start(*args: str, speedup: str = "10", client: bool = True, wait: bool = True):
        v = VehicleProcess(tmp_path / f"vehicle-{len(procs)}.log", *args, speedup=speedup,
                           client=client)
        procs.append(v)
        if wait and client:
            v.wait_ready()
        return v

    yield start
    for v in procs:
        v.stop()

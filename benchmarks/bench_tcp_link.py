"""What ArduPilot's TCP ports cost the vehicle: CPU per simulated second, side by side in one run.

An in-process vehicle (vehicle.app.Vehicle on loopback) flies --duration simulated seconds at
--speedup max on the ground with default streams, in four set-ups, each --runs times:

    px4           the UDP links only, no client
    ardupilot     plus TCP SERIAL0..2 listening, no client
    ardupilot+udp one client on the UDP API link, reading every datagram in a thread
    ardupilot+tcp one client on TCP SERIAL0, reading every byte in a thread

and prints the best thread CPU (the vehicle's own: time.thread_time) per simulated second and
the ratios to px4. The machine is shared: compare within one run only.
Not a test: nothing here asserts.
"""
from __future__ import annotations

import argparse
import socket
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gcs_tools.link import free_instance  # noqa: E402
from vehicle.app import Vehicle, VehicleOptions  # noqa: E402
from vehicle.ports import instance_ports  # noqa: E402


class _Reader(threading.Thread):
    """Reads a socket until it closes, counting bytes."""

    def __init__(self, sock: socket.socket):
        super().__init__(daemon=True)
        self.sock, self.bytes = sock, 0

    def run(self):
        self.sock.settimeout(0.2)
        while True:
            try:
                data = self.sock.recv(1 << 16)
            except socket.timeout:
                continue
            except OSError:
                return
            if not data:
                return
            self.bytes += len(data)


def one(setup: str, duration: float) -> tuple[float, int]:
    """(vehicle thread CPU s per simulated s, bytes the client got)."""
    n = free_instance(150, 249)
    ports = instance_ports(n)
    udp = None
    if setup == "ardupilot+udp":
        udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        udp.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        udp.bind(("127.0.0.1", ports.api_remote))
    v = Vehicle(VehicleOptions(instance=n, speedup=None, gcs_remote=None,
                               api_remote_off=udp is None, duration=duration,
                               personality="px4" if setup == "px4" else "ardupilot"))
    reader = None
    if udp is not None:
        reader = _Reader(udp)
    elif setup == "ardupilot+tcp":
        tcp = socket.create_connection(("127.0.0.1", ports.serial[0]))
        reader = _Reader(tcp)
    if reader is not None:
        reader.start()
    cpu = {}

    def fly():
        t0 = time.thread_time()
        v.run()
        cpu["s"] = time.thread_time() - t0

    t = threading.Thread(target=fly)
    t.start()
    t.join()
    got = 0
    if reader is not None:
        time.sleep(0.3)
        reader.sock.close()
        reader.join(2)
        got = reader.bytes
    return cpu["s"] / duration, got


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=30.0, help="simulated s per run")
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    setups = ("px4", "ardupilot", "ardupilot+udp", "ardupilot+tcp")
    best = {s: (float("inf"), 0) for s in setups}
    for _ in range(args.runs):                 # interleaved: the load is shared alike
        for s in setups:
            cpu, got = one(s, args.duration)
            if cpu < best[s][0]:
                best[s] = (cpu, got)
    base = best["px4"][0]
    print(f"{args.duration:g} simulated s at --speedup max, best of {args.runs} (shared machine)")
    for s in setups:
        cpu, got = best[s]
        print(f"  {s:14s} {cpu * 1e3:6.2f} ms CPU per simulated s  {cpu / base:5.2f}x px4"
              + (f"  client got {got / args.duration / 1e3:.1f} kB per simulated s" if got
                 else ""))


if __name__ == "__main__":
    main()

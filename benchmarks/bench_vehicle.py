"""The vehicle process as a client sees it: startup, pacing, and speed at --speedup max.

1. Startup: wall seconds from spawning `python -m vehicle` to its first HEARTBEAT and to the
   first heartbeat of the flying loop (compiled caches warm), a few runs.
2. Pacing at --speedup 1 and 10: the vehicle's simulated clock (SYSTEM_TIME.time_boot_ms and
   ATTITUDE) against speedup x wall time seen by the client, after the first message.
3. --speedup max, default streams to a connected client (this script: it heartbeats, receives
   and parses every frame): arm, take off, hover for --hover simulated seconds (default 600);
   prints the achieved speedup and the wall time per simulated second early vs late as a ratio,
   and the vehicle process's CPU per simulated second (user + sys: what a loaded machine
   changes least).
4. With `--base DIR` (another checkout, e.g. `git worktree` or `git archive` of main): only 3,
   for this tree and DIR alternately (`--repeats` rounds), side by side with the ratio. Both run
   with this interpreter; `python -m vehicle` is imported from each tree's own directory.

Not a test: nothing here asserts; it prints figures to compare side by side.
"""
from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from gcs_tools.link import free_instance as _free_instance
from vehicle.ports import instance_ports, sysid_of

ROOT = Path(__file__).resolve().parents[1]


def free_instance() -> int:
    return _free_instance(150, 249)


class RawClient:
    """A minimal ground station: one UDP socket, pymavlink parsing of every frame.

    Kept beside GroundLink on purpose: the benchmark measures the vehicle, so its client does
    only what every client must (parse each frame, heartbeat), with no retries or threads of
    its own competing for the 2 cores."""

    def __init__(self, instance: int):
        self.sysid = sysid_of(instance)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.sock.bind(("127.0.0.1", instance_ports(instance).api_remote))
        self.sock.settimeout(0.2)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.packer = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
        self.vehicle_addr = None
        self.frames = 0
        self.bytes = 0
        self.sim_t = None       # s, newest time_boot_ms
        self.last_hb = None

    def poll(self):
        """One datagram's messages (may be empty)."""
        try:
            data, addr = self.sock.recvfrom(65535)
        except socket.timeout:
            return []
        self.vehicle_addr = addr
        self.bytes += len(data)
        msgs = [m for m in self.parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]
        self.frames += len(msgs)
        for m in msgs:
            tb = getattr(m, "time_boot_ms", None)
            if tb is not None:
                self.sim_t = tb / 1000.0
            if m.get_type() == "HEARTBEAT":
                self.last_hb = m
        return msgs

    def send(self, msg):
        if self.vehicle_addr is not None:
            self.sock.sendto(msg.pack(self.packer), self.vehicle_addr)

    def heartbeat(self):
        self.send(self.packer.heartbeat_encode(mavlink.MAV_TYPE_GCS,
                                               mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0))

    def command(self, cmd, *p):
        p = list(p) + [0.0] * (7 - len(p))
        self.send(self.packer.command_long_encode(self.sysid, 1, cmd, 0, *p))

    def close(self):
        self.sock.close()


def spawn(instance: int, *args: str, gcs: bool = False, root: Path = ROOT) -> subprocess.Popen:
    """The vehicle; its GCS link sends nowhere unless `gcs` (then to 14550, PX4's default)."""
    return subprocess.Popen([sys.executable, "-m", "vehicle", "--instance", str(instance),
                             *([] if gcs else ["--gcs-remote", "off"]), *args], cwd=root,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of a running process (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def stop(proc: subprocess.Popen) -> list[str]:
    """Stop the vehicle; its log lines about pacing and falling behind."""
    proc.terminate()
    try:
        _, err = proc.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
    return [ln.split(" INFO ", 1)[-1].split(" WARNING ", 1)[-1] for ln in err.splitlines()
            if "pacing" in ln or "keep up" in ln]


def startup(runs: int) -> None:
    print("== startup (wall s from spawn): first HEARTBEAT / first flying-loop HEARTBEAT")
    for _ in range(runs):
        n = free_instance()
        c = RawClient(n)
        t0 = time.perf_counter()
        proc = spawn(n)
        first = ready = None
        while ready is None and time.perf_counter() - t0 < 60:
            for m in c.poll():
                if m.get_type() == "HEARTBEAT":
                    now = time.perf_counter() - t0
                    first = first or now
                    if m.system_status != mavlink.MAV_STATE_BOOT:
                        ready = now
        stop(proc)
        c.close()
        print(f"   {first:.3f} s / {ready:.3f} s")


def pacing(speedup: float, wall: float) -> None:
    n = free_instance()
    c = RawClient(n)
    proc = spawn(n, "--speedup", f"{speedup:g}")
    while c.sim_t is None:
        c.poll()
    c.heartbeat()
    t0_wall, t0_sim = time.perf_counter(), c.sim_t
    worst = 0.0
    while time.perf_counter() - t0_wall < wall:
        for m in c.poll():
            if m.get_type() in ("ATTITUDE", "SYSTEM_TIME"):
                ideal = t0_sim + speedup * (time.perf_counter() - t0_wall)
                worst = max(worst, abs(c.sim_t - ideal))
    sim = c.sim_t - t0_sim
    lines = stop(proc)
    c.close()
    print(f"== pacing at --speedup {speedup:g}: {sim:.3f} sim s in {wall:.1f} wall s "
          f"(achieved {sim / wall:.3f}x); worst |sim - speedup*wall| seen by the client "
          f"{worst * 1000:.2f} ms (incl. the client's own delays)")
    for ln in lines:
        print(f"   vehicle: {ln}")


def hover_max(hover: float, gcs: bool = False, root: Path = ROOT,
              quiet: bool = False) -> tuple[float, float]:
    """(real-time factor, vehicle CPU ms per simulated second) of a hover at --speedup max."""
    n = free_instance()
    c = RawClient(n)
    proc = spawn(n, "--speedup", "max", gcs=gcs, root=root)
    while c.last_hb is None or c.last_hb.system_status == mavlink.MAV_STATE_BOOT:
        c.poll()
    c.heartbeat()
    c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    nan = float("nan")
    c.command(mavlink.MAV_CMD_NAV_TAKEOFF, nan, nan, nan, nan, nan, nan, nan)
    # Sim-second marks: wall time at which each whole simulated second was first seen.
    marks = {}
    t0_sim = None
    last_beat = time.perf_counter()
    wall0 = time.perf_counter()
    cpu0 = cpu_seconds(proc.pid)
    while True:
        c.poll()
        now = time.perf_counter()
        if now - last_beat > 1.0:
            c.heartbeat()
            last_beat = now
        if c.sim_t is None:
            continue
        if t0_sim is None:
            t0_sim = c.sim_t
        sec = int(c.sim_t - t0_sim)
        if sec not in marks:
            marks[sec] = now
        if sec >= hover:
            break
    wall = time.perf_counter() - wall0
    cpu = cpu_seconds(proc.pid) - cpu0
    armed = bool(c.last_hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    lines = stop(proc)
    c.close()
    secs = sorted(marks)
    per = {s: marks[s + 1] - marks[s] for s in secs[:-1] if s + 1 in marks}
    early = [per[s] for s in per if 10 <= s < 70]
    late = [per[s] for s in per if s >= hover - 60]
    e = sum(early) / len(early)
    lt = sum(late) / len(late)
    if quiet:
        return hover / wall, 1000.0 * cpu / hover
    print(f"== --speedup max, hover {hover:.0f} sim s, default streams to this client "
          f"{'and to 14550 (GCS link default) ' if gcs else ''}"
          f"(armed={armed}, {c.frames} frames, {c.bytes / 1e6:.1f} MB received)")
    print(f"   {hover:.0f} sim s in {wall:.1f} wall s: {hover / wall:.1f}x real time")
    print(f"   wall per sim second: early (s 10-70) {e * 1000:.2f} ms, late (last 60 s) "
          f"{lt * 1000:.2f} ms, late/early = {lt / e:.3f}")
    print(f"   frames per wall second: {c.frames / wall:.0f}; vehicle CPU "
          f"{1000.0 * cpu / hover:.2f} ms per sim second")
    minutes = [[per[s] for s in per if 60 * k <= s < 60 * (k + 1)] for k in range(int(hover // 60))]
    print("   wall ms per sim second, minute by minute: "
          + " ".join(f"{1000 * sum(m) / len(m):.2f}" for m in minutes if m))
    for ln in lines:
        print(f"   vehicle: {ln}")
    return hover / wall, 1000.0 * cpu / hover


def compare(base: Path, hover: float, repeats: int) -> None:
    """This tree against `base`, alternately, at --speedup max with the API client."""
    print(f"== --speedup max, hover {hover:.0f} sim s, default streams to this client: "
          f"{base} (old) vs {ROOT} (new), alternately")
    print(f"{'round':>5s} {'old x':>8s} {'new x':>8s} {'new/old':>8s} {'old CPU ms/s':>13s} "
          f"{'new CPU ms/s':>13s} {'old/new':>8s}")
    olds, news = [], []
    for k in range(repeats):
        old = hover_max(hover, root=base, quiet=True)
        new = hover_max(hover, quiet=True)
        olds.append(old)
        news.append(new)
        print(f"{k + 1:5d} {old[0]:8.1f} {new[0]:8.1f} {new[0] / old[0]:8.2f} {old[1]:13.2f} "
              f"{new[1]:13.2f} {old[1] / new[1]:8.2f}", flush=True)
    bo, bn = max(olds), max(news)
    co, cn = min(o[1] for o in olds), min(n[1] for n in news)
    print(f" best {bo[0]:8.1f} {bn[0]:8.1f} {bn[0] / bo[0]:8.2f} {co:13.2f} {cn:13.2f} "
          f"{co / cn:8.2f}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hover", type=float, default=600.0, help="simulated seconds of hover")
    ap.add_argument("--startup-runs", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="60 s hover, 1 startup run")
    ap.add_argument("--base", type=Path, default=None,
                    help="another checkout to compare with at --speedup max (only that part)")
    ap.add_argument("--repeats", type=int, default=3, help="rounds of the --base comparison")
    args = ap.parse_args()
    if args.quick:
        args.hover, args.startup_runs = 60.0, 1
    print(f"machine: {os.cpu_count()} CPUs, python {sys.version.split()[0]}")
    if args.base is not None:
        compare(args.base.resolve(), args.hover, args.repeats)
        return 0
    startup(args.startup_runs)
    pacing(1.0, 5.0)
    pacing(10.0, 5.0)
    api_only, _ = hover_max(args.hover)
    both, _ = hover_max(args.hover, gcs=True)
    print(f"== real-time factor with the GCS link also sending / API link only: "
          f"{both:.1f}x / {api_only:.1f}x = {both / api_only:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

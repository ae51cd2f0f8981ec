"""The link under attack, with MAVLink 2 signing off and on, side by side in one run.

1. Flood: a vehicle process at --speedup 2 hovers at 2.5 m for its client (this script, on the
   API link, heartbeating at 5 Hz of wall time). Another process sends --datagrams mixed
   datagrams (default 100,000) at --rate per wall second (default 20,000) from 8 other UDP
   ports: garbage, MAVLink 1 frames, unknown ids with a zero CRC, frames signed with a random
   key, broadcast DO_SET_MODE and force-disarm, valid HEARTBEATs, PARAM_REQUEST_LISTs and
   REQUEST_MESSAGEs addressed to the vehicle, and, with signing on, also commands addressed to it
   (a force disarm among them). Without signing anyone may command the vehicle by address, so
   the unsigned run sends no addressed command that moves it. Prints the client's worst
   heartbeat gap (wall s), the largest distance from the hover point (LOCAL_POSITION_NED), the
   bytes the vehicle sent to the attacker's ports, and the vehicle's own counters.
   Goals (issue 8): gap <= 1.5 s, deviation < 5 cm, 0 bytes to the attacker with signing on.
2. Cost per received frame: an in-process Connection takes N frames of each kind (valid,
   signed, refused by signing, garbage) over loopback; wall us per frame, poll included.
3. Rate bomb: SET_MESSAGE_INTERVAL 1 us for every streamed message; the API link's bytes per
   simulated second before and after, against its budget MAV_1_RATE.

With `--base DIR` (another checkout) part 2 also runs on DIR's vehicle package, --rounds times
alternately with this tree's, each in a fresh interpreter; the thread CPU time per frame is the
figure a shared machine changes least.

Loopback only; every process started here is stopped here. Not a test: nothing asserts. The
machine is shared: figures vary by tens of per cent from run to run.
"""
from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import os
import random
import select
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from gcs_tools.demo import stop_process
from gcs_tools.link import free_instance as _free_instance
from vehicle.ports import instance_ports, sysid_of

ROOT = Path(__file__).resolve().parents[1]
KEY = bytes(range(40, 72))
LOITER = (4 << 16) | (3 << 24)


def wall_ts() -> int:
    return int((time.time() - 1420070400) * 100_000)


def signer(sysid: int, compid: int, key: bytes | None, link_id: int = 0):
    m = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        m.signing.secret_key, m.signing.sign_outgoing = key, True
        m.signing.link_id, m.signing.timestamp = link_id, wall_ts()
    return m


class Client:
    """The legitimate ground station: one socket, every frame parsed, heartbeats at 5 Hz.

    Kept beside GroundLink on purpose: it times the gap between the vehicle's heartbeats as
    they arrive, frame by frame and signed or not, which a client with its own threads and
    retries would blur."""

    def __init__(self, instance: int, key: bytes | None):
        self.sysid = sysid_of(instance)
        self.addr = ("127.0.0.1", instance_ports(instance).api_bind)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.sock.bind(("127.0.0.1", instance_ports(instance).api_remote))
        self.mav = signer(245, 190, key)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        if key is not None:
            self.parser.signing = self.mav.signing
        self.last_hb_sent = 0.0
        self.hb_wall: list[float] = []
        self.positions: list[tuple[float, float, float, float]] = []   # (wall, x, y, z)
        self.mode = None
        self.t_sim = 0.0
        self.bytes = 0

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.addr)
        self.mav.seq = (self.mav.seq + 1) % 256

    def command(self, cmd, *p) -> None:
        p = list(p) + [0.0] * (7 - len(p))
        self.send(self.mav.command_long_encode(self.sysid, 1, cmd, 0, *p))

    def pump(self, wall: float) -> list:
        out = []
        end = time.monotonic() + wall
        while True:
            now = time.monotonic()
            if now - self.last_hb_sent >= 0.2:
                self.last_hb_sent = now
                self.send(self.mav.heartbeat_encode(6, 8, 0, 0, 0))
            if now >= end:
                return out
            self.sock.settimeout(min(0.02, end - now))
            try:
                data = self.sock.recv(65535)
            except socket.timeout:
                continue
            self.bytes += len(data)
            for m in self.parser.parse_buffer(data) or []:
                t = m.get_type()
                if t == "BAD_DATA" or m.get_srcSystem() != self.sysid:
                    continue
                out.append(m)
                if t == "HEARTBEAT":
                    self.hb_wall.append(time.monotonic())
                    self.mode = m.custom_mode
                elif t == "LOCAL_POSITION_NED":
                    self.positions.append((time.monotonic(), m.x, m.y, m.z))
                if hasattr(m, "time_boot_ms"):
                    self.t_sim = max(self.t_sim, m.time_boot_ms / 1000)

    def wait(self, cond, wall: float, what: str):
        end = time.monotonic() + wall
        while time.monotonic() < end:
            for m in self.pump(0.05):
                if cond(m):
                    return m
        raise SystemExit(f"bench_link: timed out waiting for {what}")

    def close(self) -> None:
        self.sock.close()


def attack_frames(sysid: int, signed_run: bool) -> list[bytes]:
    """The attacker's repertoire, sent in random order."""
    rng = random.Random(8)
    a = signer(77, 1, None)
    rogue = signer(77, 1, bytes(rng.randrange(256) for _ in range(32)))
    # Without signing a frame signed with any key is just a frame: only the signed run gets
    # the rogue-keyed force disarm (an addressed command anyone may send when signing is off).
    rogue_frame = (rogue.command_long_encode(sysid, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0)
                   if signed_run else rogue.heartbeat_encode(6, 8, 0, 0, 0)).pack(rogue)
    v1 = mavlink.MAVLink(None, srcSystem=77, srcComponent=1)
    frames = [
        bytes(rng.randrange(256) for _ in range(rng.randrange(8, 280))) for _ in range(30)]
    frames += [
        a.heartbeat_encode(6, 8, 0, 0, 0).pack(a),
        a.heartbeat_encode(6, 8, 0, 0, 0).pack(v1, force_mavlink1=True),
        bytes([0xFD, 1, 0, 0, 0, 77, 1]) + (60000).to_bytes(3, "little") + b"\0\0\0",
        rogue_frame,
        a.command_long_encode(0, 0, 176, 0, 1, 6, 0, 0, 0, 0, 0).pack(a),          # broadcast
        a.command_long_encode(0, 0, 400, 0, 0, 21196, 0, 0, 0, 0, 0).pack(a),      # broadcast
        a.param_request_list_encode(sysid, 1).pack(a),
        a.command_long_encode(sysid, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0).pack(a),
        a.command_long_encode(sysid, 1, 511, 0, 30, 1, 0, 0, 0, 0, 0).pack(a),
    ]
    if signed_run:   # unsigned, so refused: commands that would move or disarm it
        frames += [a.command_long_encode(sysid, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0).pack(a),
                   a.set_position_target_local_ned_encode(0, sysid, 1, 1, 3576, 5, 5, -5, 0,
                                                          0, 0, 0, 0, 0, 0, 0).pack(a),
                   a.setup_signing_encode(sysid, 1, [1] * 32, wall_ts()).pack(a)]
    return frames


def _drain(socks) -> int:
    """Bytes waiting on the attacker's sockets (what the vehicle sent it), read and dropped."""
    got = 0
    for s in socks:
        try:
            while True:
                got += len(s.recv(65535))
        except (BlockingIOError, OSError):
            pass
    return got


def attacker(target, n: int, rate: float, sysid: int, signed_run: bool, out) -> None:
    socks = []
    for _ in range(8):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        s.setblocking(False)
        socks.append(s)
    frames = attack_frames(sysid, signed_run)
    rng = random.Random(1)
    received = 0
    t0 = time.monotonic()
    burst = max(1, int(rate / 100))
    sent = 0
    while sent < n:
        for _ in range(min(burst, n - sent)):
            try:
                socks[sent % 8].sendto(rng.choice(frames), target)
            except BlockingIOError:
                pass
            sent += 1
        received += _drain(socks)
        delay = t0 + sent / rate - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    elapsed = time.monotonic() - t0
    time.sleep(1.0)
    received += _drain(socks)
    for s in socks:
        s.close()
    out.put((received, elapsed))


def start_vehicle(instance: int, log: Path, *args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "vehicle", "--instance", str(instance),
                             "--speedup", "2", "--gcs-remote", "off", *args],
                            cwd=ROOT, stdout=open(log, "wb"), stderr=subprocess.STDOUT)


def flood(signed_run: bool, n: int, rate: float, tmp: Path) -> dict:
    instance = _free_instance(150, 249)
    args = []
    key = None
    if signed_run:
        key = KEY
        (tmp / "key").write_text(KEY.hex())
        args = ["--signing-key", str(tmp / "key")]
    client = Client(instance, key)
    log = tmp / f"vehicle-{'signed' if signed_run else 'unsigned'}.log"
    proc = start_vehicle(instance, log, *args)
    try:
        client.wait(lambda m: m.get_type() == "HEARTBEAT" and m.system_status != 0, 180,
                    "the vehicle")
        client.command(400, 1)
        nan = math.nan
        client.command(22, nan, nan, nan, nan, nan, nan, nan)
        client.wait(lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == LOITER, 60,
                    "LOITER after takeoff")
        client.pump(3.0)                         # settle in the hover
        _, x0, y0, z0 = client.positions[-1]
        client.hb_wall.clear()
        client.positions.clear()
        q = mp.Queue()
        atk = mp.Process(target=attacker, args=(("127.0.0.1", instance_ports(instance).api_bind), n, rate,
                                                sysid_of(instance), signed_run, q))
        t_start = time.monotonic()
        atk.start()
        while atk.is_alive():
            client.pump(0.2)
        client.pump(1.5)
        atk.join()
        to_attacker, elapsed = q.get(timeout=5)
        beats = [t_start] + client.hb_wall
        gap = max(b - a for a, b in zip(beats, beats[1:]))
        dev = max(math.dist((x, y, z), (x0, y0, z0)) for _, x, y, z in client.positions)
        return {"gap": gap, "dev": dev, "to_attacker": to_attacker, "elapsed": elapsed,
                "mode_kept": client.mode == LOITER, "log": log}
    finally:
        stop_process(proc, grace=10.0)
        client.close()


def frame_cost(n: int) -> dict:
    """(wall us, thread CPU us) per received frame through an in-process Connection (poll and
    dispatch). The CPU figure is what a shared machine's other jobs change least."""
    from vehicle.link import Connection, LinkConfig
    from vehicle.signing import configure_link

    out = {}
    kinds = {
        "valid, signing off": (None, signer(245, 190, None)),
        "signed, signing on": (KEY, signer(245, 190, KEY)),
        "unsigned, refused": (KEY, signer(245, 190, None)),
        "other key, refused": (KEY, signer(245, 190, bytes(32 * [9]))),
        "garbage": (None, None),
    }
    for name, (key, mav) in kinds.items():
        conn = Connection([LinkConfig("bench", ("127.0.0.1", 0), None)], sysid=1)
        conn.subscribe("COMMAND_LONG", lambda msg, link: None)
        link = conn.links[0]
        configure_link(link, key, wall_ts())
        addr = link.sock.getsockname()
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        rng = random.Random(3)
        done = 0
        total = cpu = 0.0
        for _ in range(n // 200):
            for _ in range(200):
                if mav is None:
                    data = bytes(rng.randrange(256) for _ in range(40))
                else:
                    data = mav.command_long_encode(1, 1, 512, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav)
                    mav.seq = (mav.seq + 1) % 256
                tx.sendto(data, addr)
            t0, c0 = time.perf_counter(), time.thread_time()
            while select.select([link.sock], [], [], 0)[0]:    # until all 200 are taken
                conn.poll()
            total += time.perf_counter() - t0
            cpu += time.thread_time() - c0
            done += 200
        out[name] = (total / max(done, 1) * 1e6, cpu / max(done, 1) * 1e6)
        tx.close()
        conn.close()
    return out


def rate_bomb(tmp: Path, sim_seconds: float, budget: int) -> dict:
    instance = _free_instance(150, 249)
    client = Client(instance, None)
    proc = start_vehicle(instance, tmp / "vehicle-bomb.log", "--speedup", "10",
                         "--param", f"MAV_1_RATE={budget}")
    try:
        client.wait(lambda m: m.get_type() == "HEARTBEAT" and m.system_status != 0, 180,
                    "the vehicle")

        def rate() -> float:
            client.pump(0.5)
            b0, t0 = client.bytes, client.t_sim
            while client.t_sim < t0 + sim_seconds:
                client.pump(0.2)
            return (client.bytes - b0) / (client.t_sim - t0)

        before = rate()
        for msg_id in (0, 1, 30, 31, 32, 33, 24, 242, 245, 230, 147, 105, 83, 111, 36, 375, 74,
                       2, 42):
            client.command(511, msg_id, 1)
        after = rate()
        return {"before": before, "after": after, "budget": budget}
    finally:
        stop_process(proc, grace=10.0)
        client.close()


def frame_cost_in(tree: Path, n: int) -> dict:
    """frame_cost run by a fresh interpreter on `tree`'s vehicle package."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    out = subprocess.run([sys.executable, __file__, "--frame-cost-only", "--frames", str(n)],
                         env=env, cwd=tree, capture_output=True, text=True, check=True).stdout
    return json.loads(out.splitlines()[-1])


def _span(values: list[float]) -> str:
    lo, hi = min(values), max(values)
    return f"{lo:.1f}" if f"{lo:.1f}" == f"{hi:.1f}" else f"{lo:.1f}-{hi:.1f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--datagrams", type=int, default=100_000)
    ap.add_argument("--rate", type=float, default=20_000.0, help="datagrams per wall second")
    ap.add_argument("--frames", type=int, default=20_000, help="frames per kind for the cost")
    ap.add_argument("--bomb-seconds", type=float, default=10.0,
                    help="simulated seconds measured before and after the rate bomb")
    ap.add_argument("--base", type=Path, default=None,
                    help="another checkout: its cost per frame is measured beside this tree's")
    ap.add_argument("--rounds", type=int, default=3, help="alternating rounds with --base")
    ap.add_argument("--frame-cost-only", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.frame_cost_only:        # the child of frame_cost_in: one JSON line
        import vehicle
        assert Path(vehicle.__file__).resolve().is_relative_to(Path.cwd().resolve()), \
            f"{vehicle.__file__} is not the tree's own vehicle package"
        print(json.dumps(frame_cost(args.frames)))
        return 0
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        print(f"1. {args.datagrams} mixed datagrams at {args.rate:.0f}/s from 8 other ports, "
              "vehicle hovering at --speedup 2")
        print(f"   {'signing':8} {'worst hb gap':>13} {'deviation':>10} {'to attacker':>12} "
              f"{'sent in':>8}  mode kept")
        for signed_run in (False, True):
            r = flood(signed_run, args.datagrams, args.rate, tmp)
            print(f"   {'on' if signed_run else 'off':8} {r['gap']:11.2f} s {r['dev'] * 1000:7.3f} mm"
                  f" {r['to_attacker']:10d} B {r['elapsed']:6.1f} s  {r['mode_kept']}")
            tail = [ln for ln in r["log"].read_text(errors="replace").splitlines()
                    if "stopped at" in ln or "refused" in ln][-1:]
            for ln in tail:
                print("     vehicle:", ln.split("INFO ")[-1][:300])
        print(f"\n2. cost per received frame (in-process Connection, {args.frames} per kind)"
              ", wall / thread CPU us, poll included")
        trees = [("this tree", ROOT)] + ([("base", args.base.resolve())] if args.base else [])
        costs = {label: [] for label, _ in trees}
        for _ in range(args.rounds if args.base else 1):    # alternately, side by side
            for label, tree in trees:
                costs[label].append(frame_cost_in(tree, args.frames))
        for name in costs["this tree"][0]:
            cells = []
            for label, _ in trees:
                wall = [r[name][0] for r in costs[label]]
                cpu = [r[name][1] for r in costs[label]]
                cells.append(f"{label} {_span(wall)} / {_span(cpu)}")
            print(f"   {name:22} " + "   ".join(cells))
        print("\n3. rate bomb: SET_MESSAGE_INTERVAL 1 us for every stream (--speedup 10)")
        for budget in (100_000, 20_000):     # the default, and one the bomb would exceed
            r = rate_bomb(tmp, args.bomb_seconds, budget)
            print(f"   MAV_1_RATE {r['budget']:6d} B/s: API link before {r['before']:7.0f} B/s, "
                  f"after {r['after']:7.0f} B/s (simulated s), "
                  f"{r['after'] / r['budget'] * 100:.0f}% of the budget")
    return 0


if __name__ == "__main__":
    sys.exit(main())

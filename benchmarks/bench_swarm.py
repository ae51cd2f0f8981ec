"""How many vehicles one `fosmc-sitl --count N` process holds in real time.

For each N: start N vehicles at --speedup 1 with default telemetry; a client on every API link
(this script: one UDP socket per vehicle, all of them drained by one selector loop) also
heartbeats to each vehicle, so every vehicle streams as it would to MAVSDK. The client reads
every frame: each datagram is walked frame by frame through the MAVLink 2 headers (magic 0xFD,
payload length, the signed flag: each frame's extent) and every frame is counted; a datagram
that does not split into whole frames is counted bad. CRCs are not checked here (a Python CRC
per frame would make the client the bottleneck on 2 cores; the vehicle's framing is checked
against pymavlink by tests/test_framing.py). Over the measuring window it prints, side by side
for each N:

- the achieved rate (simulated s per wall s, from ATTITUDE.time_boot_ms of every vehicle, the
  slowest vehicle's figure), and the worst pacing error (sim time behind wall time, s; the
  clock is sampled from one datagram per vehicle every 0.2 s);
- frames, datagrams and kB per second received over all links, bad datagrams, and how often
  the vehicle's own clock fell behind (its closing log line);
- the process's CPU share (user + sys over wall, 2 cores = 200 %), and this client's; and the
  process's CPU per simulated vehicle-second (CPU s / (N x slowest rate x wall s)): what a
  loaded machine changes least, and 1000 ms over it is how many vehicles one core would hold;
- late %: the share of ticks the vehicle's clock released more than 10 control periods (10 ms
  of simulated time) behind its schedule (its closing log line's histogram).

With `--base DIR` (another checkout, e.g. a `git archive` of main) each N runs from DIR and
from this tree, one after the other, printed side by side.

N is held in real time when the slowest rate is at least 0.99, the worst lag below 0.1 s
and the vehicle's clock never fell behind.
Not a test: nothing here asserts.

    python benchmarks/bench_swarm.py [--sizes 1,10,25,50,100] [--seconds 20] [--base DIR]
"""
from __future__ import annotations

import argparse
import os
import re
import random
import selectors
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from gcs_tools.demo import stop_process
from gcs_tools.link import instance_ports_free
from vehicle.ports import instance_ports

ROOT = Path(__file__).resolve().parents[1]
ATTITUDE = mavlink.MAVLINK_MSG_ID_ATTITUDE


def free_block(count: int) -> int:
    # GCS links are off here, so repeated sysids from instance 254 on do not matter.
    rng = random.Random(os.getpid())
    for _ in range(100):
        i0 = rng.randrange(1000, 9999 - count)
        if all(instance_ports_free(i0 + k) for k in range(count)):
            return i0
    raise RuntimeError(f"no block of {count} free instances")


def frames_of(data: bytes):
    """(msgid, payload) of each MAVLink 2 frame in a datagram (no CRC check: counting only)."""
    i, n = 0, len(data)
    while i + 12 <= n:
        if data[i] != 0xFD:
            i += 1
            continue
        length, incompat = data[i + 1], data[i + 2]
        msgid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
        end = i + 10 + length + 2 + (13 if incompat & 1 else 0)
        yield msgid, data[i + 10:i + 10 + length]
        i = end


def count_frames(data: bytes) -> tuple[int, bool]:
    """(frames, whole): the MAVLink 2 frames a datagram holds, walked by their headers, and
    whether it is exactly whole frames."""
    i, n, end = 0, 0, len(data)
    while i + 12 <= end and data[i] == 0xFD:
        i += 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
        n += 1
    return n, i == end


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def measure(count: int, seconds: float, warmup: float = 5.0, root: Path = ROOT) -> dict:
    i0 = free_block(count)
    sel = selectors.DefaultSelector()
    socks = []
    for k in range(count):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        s.bind(("127.0.0.1", instance_ports(i0 + k).api_remote))
        s.setblocking(False)
        sel.register(s, selectors.EVENT_READ, k)
        socks.append(s)
    log = open(f"/tmp/bench_swarm_{count}.log", "wb")
    proc = subprocess.Popen([sys.executable, "-m", "vehicle", "--instance", str(i0), "--count",
                             str(count), "--speedup", "1", "--gcs-remote", "off"], cwd=root,
                            stdout=log, stderr=subprocess.STDOUT)
    packer = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    hb = packer.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                 0).pack(packer)
    first: dict[int, tuple[float, float]] = {}
    last: dict[int, tuple[float, float]] = {}
    worst_lag = 0.0
    datagrams = nbytes = frames = bad = 0
    sampled: dict[int, float] = {}
    addrs: dict[int, tuple] = {}
    t_start = time.monotonic()
    t_hb = 0.0
    cpu0 = None
    measured, own0 = False, 0.0
    try:
        while True:
            now = time.monotonic()
            if now - t_hb >= 1.0:
                t_hb = now
                for k, addr in addrs.items():
                    socks[k].sendto(hb, addr)
            ready = len(first) == count
            if ready and cpu0 is None:
                t_ready, cpu0 = now, cpu_seconds(proc.pid)
            if cpu0 is not None and now - t_ready >= warmup + seconds:
                break
            if now - t_start > 300 or proc.poll() is not None:
                raise RuntimeError(f"swarm of {count} did not come up; see {log.name}")
            for key, _ in sel.select(0.05):
                k, s = key.data, key.fileobj
                while True:
                    try:
                        data, addr = s.recvfrom(65535)
                    except BlockingIOError:
                        break
                    addrs[k] = addr
                    measuring = cpu0 is not None and now - t_ready >= warmup
                    n_frames, whole = count_frames(data)
                    if measuring:
                        if not measured:
                            measured, own0 = True, time.process_time()
                        nbytes += len(data)
                        datagrams += 1
                        frames += n_frames
                        bad += not whole
                    # The clock is sampled from one datagram per vehicle every 0.2 s: walking
                    # every frame in Python would make this client the bottleneck.
                    if k in sampled and now - sampled[k] < 0.2:
                        continue
                    sampled[k] = now
                    for msgid, payload in frames_of(data):
                        if msgid != ATTITUDE or len(payload) < 4:
                            continue
                        sim = struct.unpack_from("<I", payload)[0] / 1000.0
                        wall = time.monotonic()
                        if k not in first or not measuring:
                            first[k] = (wall, sim)
                        else:
                            w0, s0 = first[k]
                            worst_lag = max(worst_lag, (wall - w0) - (sim - s0))
                        last[k] = (wall, sim)
        cpu = cpu_seconds(proc.pid) - cpu0
        own = time.process_time() - own0
    finally:
        stop_process(proc)
        log.close()
        for s in socks:
            s.close()
    rates = [(last[k][1] - first[k][1]) / (last[k][0] - first[k][0]) for k in range(count)]
    text = Path(log.name).read_text(errors="replace")
    fell = sum(int(m) for m in re.findall(r"fell behind (\d+) times", text[:]))
    # the ticks released more than 10 control periods (10 ms) late, from the first vehicle's
    # closing line (one clock: every vehicle's line is the same)
    bins = re.search(r"by control periods <=1: (\d+), <=2: (\d+), <=5: (\d+), <=10: (\d+), "
                     r"<=100: (\d+), more: (\d+)", text)
    counts = [int(b) for b in bins.groups()] if bins else [0] * 6
    late = 100.0 * sum(counts[4:]) / max(sum(counts), 1)
    return {"n": count, "rate": min(rates), "lag": worst_lag, "dgrams_s": datagrams / seconds,
            "frames_s": frames / seconds, "bad": bad, "fell": fell // max(count, 1),
            "kB_s": nbytes / seconds / 1e3, "cpu": 100.0 * cpu / (warmup + seconds),
            "client": 100.0 * own / seconds, "late": late}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="1,10,25,50,100")
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--base", type=Path, default=None,
                    help="another checkout: each N from there too, printed beside this tree's")
    args = ap.parse_args()
    trees = [("new", ROOT)] if args.base is None else [("old", args.base.resolve()),
                                                       ("new", ROOT)]
    print(f"{'tree':>4s} {'N':>5s} {'slowest rate':>13s} {'worst lag s':>12s} "
          f"{'fell behind':>11s} {'frames/s':>9s} {'datagrams/s':>11s} {'bad':>4s} {'kB/s':>6s} "
          f"{'CPU %':>6s} {'client %':>8s} {'ms/veh-s':>8s} {'late %':>6s}  held")
    for n in (int(v) for v in args.sizes.split(",")):
        for name, root in trees:
            r = measure(n, args.seconds, root=root)
            held = r["rate"] >= 0.99 and r["lag"] < 0.1 and r["fell"] == 0
            print(f"{name:>4s} {r['n']:5d} {r['rate']:13.3f} {r['lag']:12.3f} {r['fell']:11d} "
                  f"{r['frames_s']:9.0f} {r['dgrams_s']:11.0f} {r['bad']:4d} {r['kB_s']:6.0f} "
                  f"{r['cpu']:6.0f} {r['client']:8.0f} {10.0 * r['cpu'] / (n * r['rate']):8.2f} "
                  f"{r['late']:6.1f}  "
                  f"{'yes' if held else 'no'}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

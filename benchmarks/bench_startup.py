"""Start-up speed: cold and warm time to the first flying-loop heartbeat of `fosmc-sitl`, and
the whole-process wall time of a warm `fosmc-sim spiral --duration 600 --json`.

1. `python -m vehicle` (what `fosmc-sitl` runs) with an empty NUMBA_CACHE_DIR (cold: the
   flying loop compiles), then again with that cache filled (warm, best of --repeat). A
   pymavlink client listens on the API client port (vehicle/ports.py) before the process is
   spawned; the time is from spawn to the first HEARTBEAT of its sysid whose system_status is not
   MAV_STATE_BOOT (the first heartbeat of any kind is printed too).
   Goals (issue 8): cold <= 10 s, warm <= 0.7 s.
2. `fosmc-sim spiral --duration 600 --json` as a whole process, warm, beside the loop's own
   figure (ClosedLoop.run of the same 600k periods) and the process's parts (import, loop
   set-up, loop, metrics timed inside one process; each the best of --repeat).
   Goal: >= 400x real time for the whole process.

    .venv/bin/python benchmarks/bench_startup.py [--repeat 3] [--skip-cold]
"""
from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_PARTS = r"""
import time
t0 = time.perf_counter()
from fosmc_sitl.cli import result_json
from fosmc_sitl.references import spiral_trajectory
from fosmc_sitl.scenarios import ScenarioResult
from fosmc_sitl.sim import ClosedLoop, LoopConfig
t1 = time.perf_counter()
cfg = LoopConfig(alpha=0.6, horizon=600.6)
loop = ClosedLoop(cfg)
loop.reset((0.0, 0.0, 0.0))
loop.set_trajectory(spiral_trajectory())
loop.armed = True
t2 = time.perf_counter()
status, log = loop.run(600000)
t3 = time.perf_counter()
result_json(ScenarioResult("spiral", cfg, status, log), None)
t4 = time.perf_counter()
print(f"{t1 - t0:.3f} {t2 - t1:.3f} {t3 - t2:.3f} {t4 - t3:.3f}")
"""


def _instance() -> int:
    """An instance whose ports are free: 300..309, else 1..9 (the tests take 10..253)."""
    from gcs_tools.link import instance_ports_free
    for n in (*range(300, 310), *range(1, 10)):
        if instance_ports_free(n):
            return n
    raise SystemExit("no free instance among 300..309 and 1..9")


def vehicle_start(cache: str, timeout: float = 300.0) -> tuple[float, float, float]:
    """Seconds from spawn to the first heartbeat and to the first flying-loop heartbeat, and
    the CPU seconds the process used in all (a figure the machine's load disturbs less)."""
    from pymavlink import mavutil
    n = _instance()
    from gcs_tools.link import api_address
    from vehicle.ports import sysid_of
    mav = mavutil.mavlink_connection(api_address(n), source_system=245,
                                     source_component=190)
    env = dict(os.environ, NUMBA_CACHE_DIR=cache)
    cpu0 = _children_cpu()
    with tempfile.TemporaryDirectory() as logs:
        t0 = time.monotonic()
        proc = subprocess.Popen(
            [sys.executable, "-m", "vehicle", "--instance", str(n), "--gcs-remote", "off",
             "--log-dir", logs], cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL)
        first = ready = None
        try:
            while time.monotonic() - t0 < timeout and proc.poll() is None:
                hb = mav.recv_match(type="HEARTBEAT", blocking=True, timeout=0.05)
                if hb is None or hb.get_srcSystem() != sysid_of(n):
                    continue
                now = time.monotonic() - t0
                first = now if first is None else first
                if hb.system_status != mavutil.mavlink.MAV_STATE_BOOT:
                    ready = now
                    break
        finally:
            proc.terminate()
            try:
                proc.wait(10.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            mav.close()
    if ready is None:
        raise SystemExit(f"vehicle instance {n} never sent a flying-loop heartbeat")
    return first, ready, _children_cpu() - cpu0


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--skip-cold", action="store_true", help="only the warm figures")
    args = ap.parse_args()
    print("(a shared 2-core machine: figures of one run compare; runs vary)")
    with tempfile.TemporaryDirectory(prefix="numba-cache-") as cache:
        print("1. fosmc-sitl: spawn -> first heartbeat / first flying-loop heartbeat (s)")
        if not args.skip_cold:
            first, ready, cpu = vehicle_start(cache)
            print(f"   cold (empty NUMBA_CACHE_DIR): {first:6.2f} / {ready:6.2f}   goal <= 10"
                  f"   (process CPU {cpu:.2f} s)")
        else:
            vehicle_start(cache)
        warm = [vehicle_start(cache) for _ in range(args.repeat)]
        best = min(warm, key=lambda w: w[1])
        print(f"   warm, best of {args.repeat}:           {best[0]:6.2f} / {best[1]:6.2f}   "
              f"goal <= 0.7   (process CPU {best[2]:.2f} s)")

        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        cmd = [sys.executable, "-m", "fosmc_sitl.cli", "spiral", "--duration", "600", "--json"]
        subprocess.run(cmd, cwd=ROOT, env=env, check=True, stdout=subprocess.DEVNULL)
        walls = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            subprocess.run(cmd, cwd=ROOT, env=env, check=True, stdout=subprocess.DEVNULL)
            walls.append(time.perf_counter() - t0)
        runs = [[float(p) for p in subprocess.run(
            [sys.executable, "-c", _PARTS], cwd=ROOT, env=env, check=True,
            capture_output=True, text=True).stdout.split()] for _ in range(args.repeat)]
        imp, build, loop, metrics = (min(r[i] for r in runs) for i in range(4))
        wall = min(walls)
        print("2. fosmc-sim spiral --duration 600 --json, warm (600 s simulated)")
        print(f"   whole process, best of {args.repeat}: {wall:6.2f} s = {600 / wall:5.0f}x real "
              f"time   goal >= 400x")
        print(f"   the loop's own figure:     {loop:6.2f} s = {600 / loop:5.0f}x")
        print(f"   parts in one process: import {imp:.2f} s, loop set-up (tables, first "
              f"compiled call) {build:.2f} s, loop {loop:.2f} s, metrics {metrics:.2f} s; "
              f"interpreter start and exit: the rest")


if __name__ == "__main__":
    main()

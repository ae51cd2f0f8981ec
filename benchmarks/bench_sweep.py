"""Sweep throughput: N ten-minute hover flights on Dask against serial fosmc-sim processes.

    python benchmarks/bench_sweep.py                    # the issue's 1,000 flights, 20 serial
    python benchmarks/bench_sweep.py --flights 40 --serial 5   # a reduced run, extrapolated

Prints, measured side by side in one run:
  - the wall time of the sweep (cluster start-up, flights, results.nc) and its aggregate
    real-time factor (flights x duration / wall);
  - the wall time of the same flights as serial `fosmc-sim hover --json` processes,
    extrapolated from --serial of them, and the ratio;
  - the scheduler's overhead per task (empty tasks on the same cluster) and per flight.
Goal of issue 11: 1,000 ten-minute flights in <= 5 min on 2 cores (2,000x aggregate).
The figures are noisy on a shared machine; say so when quoting them.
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

from fosmc_sitl.sweep import _flight_dict, chunk_size, cluster, load_sweep_spec, run_chunk, \
    run_sweep

GOAL_S = 300.0


def _spec(flights: int, duration: float) -> str:
    # distinct flights (the mass is drawn) so no result can be a cached copy of another
    return (f"scenario: hover\nduration: {duration}\nlate_from: {duration / 2}\n"
            f"random:\n  samples: {flights}\n  seed: 1\n"
            f"  UNC_MASS: {{uniform: [0.95, 1.05]}}\n")


def serial(n: int, duration: float) -> tuple[float, float]:
    """Mean wall and CPU seconds of one `fosmc-sim hover --json --duration D` process."""
    exe = [sys.executable, "-m", "fosmc_sitl.cli", "hover", "--json", "--duration",
           str(duration), "--late-from", str(duration / 2), "--param"]
    walls = []
    cpu0 = _children_cpu()
    for k in range(n):
        t = time.perf_counter()
        subprocess.run(exe + [f"UNC_MASS={0.95 + 0.1 * k / max(1, n - 1)!r}"], check=True,
                       stdout=subprocess.DEVNULL)
        walls.append(time.perf_counter() - t)
    return sum(walls) / n, (_children_cpu() - cpu0) / n


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _workers_cpu(client) -> float:
    """CPU seconds the cluster's worker processes have used so far."""
    return sum(client.run(time.process_time).values())


def overhead_per_task(client, n: int = 400) -> float:
    """Wall seconds per empty task (submit, schedule, run, gather) on `client`."""
    fl = _flight_dict(load_sweep_spec(_spec(1, 1.0)).flight)
    client.gather(client.map(run_chunk, [fl] * 8, [[]] * 8, pure=False))   # warm
    t = time.perf_counter()
    client.gather(client.map(run_chunk, [fl] * n, [[]] * n, pure=False))
    return (time.perf_counter() - t) / n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--flights", type=int, default=1000)
    ap.add_argument("--duration", type=float, default=600.0, help="s per flight")
    ap.add_argument("--serial", type=int, default=20, help="serial processes measured")
    ap.add_argument("--workers", type=int, default=os.cpu_count())
    args = ap.parse_args()
    n, d = args.flights, args.duration
    print(f"{n} hover flights of {d:g} s ({n * d / 1e-3 / 1e6:.0f} M control periods), "
          f"{args.workers} workers on {os.cpu_count()} cores")

    spec = load_sweep_spec(_spec(n, d))
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        with cluster(workers=args.workers) as client:
            t1 = time.perf_counter()
            c1 = _workers_cpu(client)
            ds = run_sweep(spec, Path(tmp), client, progress=False)
            t2 = time.perf_counter()
            cpu_flight = (_workers_cpu(client) - c1) / n
            ds.to_netcdf(Path(tmp) / "results.nc", engine="scipy")
            t3 = time.perf_counter()
            per_task = overhead_per_task(client)
        ok = int((ds["exit_status"] == "OK").sum())
    sweep_wall = t3 - t0
    print(f"sweep: {sweep_wall:.1f} s wall (cluster start {t1 - t0:.1f} s, flights "
          f"{t2 - t1:.1f} s, results.nc {t3 - t2:.2f} s), {ok}/{n} OK; aggregate "
          f"{n * d / sweep_wall:.0f}x real time ({n * d / (t2 - t1):.0f}x over the flights)")
    one, one_cpu = serial(args.serial, d)
    serial_total = one * n
    print(f"serial fosmc-sim: {one:.2f} s per process ({args.serial} measured) -> "
          f"{serial_total:.0f} s for {n}; sweep / serial = 1 / {serial_total / sweep_wall:.2f}")
    idle_s = cpu_flight * n / args.workers
    print(f"CPU per flight: {cpu_flight:.2f} s in the sweep's workers, {one_cpu:.2f} s per "
          f"serial process (a busy machine stretches wall time, not these); on "
          f"{args.workers} idle cores the flights would take {idle_s:.0f} s")
    chunks = -(-n // chunk_size(n, args.workers))
    print(f"scheduler overhead: {per_task * 1e3:.2f} ms per task (empty tasks); "
          f"{chunks} tasks in this sweep -> {per_task * chunks:.2f} s in all, "
          f"{per_task * chunks / n * 1e3:.2f} ms per flight")
    if n != 1000 or d != 600.0:
        scale = 1000 * 600.0 / (n * d)
        est = t1 - t0 + (t2 - t1) * scale
        idle = t1 - t0 + cpu_flight * 1000 * (600.0 / d) / args.workers
        print(f"extrapolated to 1,000 x 600 s: about {est:.0f} s (flights phase x "
              f"{scale:g}, plus the cluster start); {idle:.0f} s from the CPU per flight on "
              f"{args.workers} idle cores")
    else:
        est = sweep_wall
    print(f"goal: 1,000 x 600 s in <= {GOAL_S:.0f} s (2,000x aggregate): "
          f"{'met' if est <= GOAL_S else 'not met'} ({est / GOAL_S:.2f} of the budget)")


if __name__ == "__main__":
    main()

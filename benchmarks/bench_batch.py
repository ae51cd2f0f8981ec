"""Batched closed loop speed: aggregate real-time factor per core against the batch size.

Every vehicle flies the paper's spiral at alpha = 0.6, dt = 1 ms, with the 10-minute run's
tables (horizon 600 s), all in one BatchLoop stepped by one compiled call per chunk on one
core. A vehicle-step costs the same at any time of the run (the SOE history is O(1) per step,
see bench_closed_loop.py), so large batches fly a shorter part of the 10 minutes: each batch
size gets about the same number of vehicle-steps (--budget), and the figure is

    aggregate real-time factor = vehicles * simulated seconds / wall seconds (one core).

Each row also prints the thread's CPU time per vehicle-step and the real-time factor on it
("cpu RTF"): on a shared machine the wall figures count the other processes' turns too,
the CPU figures far less (caches and the sibling hyperthread still are shared).

Printed side by side in one run: the same loop stepped alone (ClosedLoop) as the reference,
then each batch size, and the cost per call of short chunks (a swarm steps a few periods
per tick).

    .venv/bin/python benchmarks/bench_batch.py [--sizes 1 8 64 512 4096] [--budget 3e6]
"""
from __future__ import annotations

import argparse
import time

from fosmc_sitl.references import spiral_trajectory
from fosmc_sitl.sim import BatchLoop, ClosedLoop, LoopConfig

CONFIG = LoopConfig(alpha=0.6, dt=1e-3, horizon=601.0)


def start(loop: ClosedLoop) -> None:
    loop.reset((0.0, 0.0, 0.0))
    loop.set_trajectory(spiral_trajectory())
    loop.armed = True


def timed(step, n_steps: int, chunk: int) -> tuple[float, float]:
    """Wall and CPU (this thread's) seconds of n_steps periods in chunks."""
    t0 = time.perf_counter()
    c0 = time.thread_time()
    left = n_steps
    while left > 0:
        k = min(chunk, left)
        statuses = step(k)
        bad = [s for s in (statuses if isinstance(statuses, list) else [statuses])
               if s.name != "OK"]
        if bad:
            raise SystemExit(f"a vehicle stopped: {bad[0].name}")
        left -= k
    return time.perf_counter() - t0, time.thread_time() - c0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 8, 64, 512, 4096])
    ap.add_argument("--budget", type=float, default=3e6,
                    help="vehicle-steps per batch size (default 3e6)")
    ap.add_argument("--chunk", type=int, default=1000, help="periods per compiled call")
    args = ap.parse_args()

    warm = BatchLoop([CONFIG])  # compile (or load the cache) outside the timing
    start(warm[0])
    warm.step(10)
    ref = ClosedLoop(CONFIG)
    start(ref)
    ref.step(10)

    n_ref = int(min(600_000, args.budget))
    ref = ClosedLoop(CONFIG)
    start(ref)
    wall, cpu = timed(ref.step, n_ref, args.chunk)
    ref_rtf = n_ref * 1e-3 / wall
    ref_cpu_rtf = n_ref * 1e-3 / cpu
    print(f"spiral, alpha = 0.6, dt = 1 ms, tables for 600 s, one core, chunks of "
          f"{args.chunk} periods")
    print(f"{'vehicles':>9s}{'sim s each':>12s}{'build s':>9s}{'wall s':>9s}"
          f"{'us/veh-step':>13s}{'aggregate RTF':>15s}{'vs alone':>10s}"
          f"{'cpu us/v-s':>12s}{'cpu RTF':>9s}{'vs alone':>10s}")
    print(f"{'alone':>9s}{n_ref * 1e-3:12.1f}{'':>9s}{wall:9.2f}{wall / n_ref * 1e6:13.2f}"
          f"{ref_rtf:14.0f}x{1.0:10.2f}{cpu / n_ref * 1e6:12.2f}{ref_cpu_rtf:8.0f}x{1.0:10.2f}")
    for size in args.sizes:
        n = int(max(2000, min(600_000, args.budget / size)))
        t0 = time.perf_counter()
        batch = BatchLoop([CONFIG] * size)
        for loop in batch:
            start(loop)
        build = time.perf_counter() - t0
        wall, cpu = timed(batch.step, n, args.chunk)
        rtf = size * n * 1e-3 / wall
        cpu_rtf = size * n * 1e-3 / cpu
        print(f"{size:9d}{n * 1e-3:12.1f}{build:9.2f}{wall:9.2f}{wall / (size * n) * 1e6:13.2f}"
              f"{rtf:14.0f}x{rtf / ref_rtf:10.2f}{cpu / (size * n) * 1e6:12.2f}"
              f"{cpu_rtf:8.0f}x{cpu_rtf / ref_cpu_rtf:10.2f}")
        del batch

    print("\nshort chunks (a swarm ticking): 64 vehicles")
    batch = BatchLoop([CONFIG] * 64)
    for loop in batch:
        start(loop)
    for chunk in (1, 10, 100):
        n = 2000
        wall, cpu = timed(batch.step, n, chunk)
        print(f"   {chunk:4d} periods per call: {wall / (n / chunk) * 1e6:9.1f} us per call, "
              f"{wall / (64 * n) * 1e6:6.2f} us/veh-step, aggregate {64 * n * 1e-3 / wall:.0f}x "
              f"(cpu {cpu / (64 * n) * 1e6:.2f} us/veh-step, {64 * n * 1e-3 / cpu:.0f}x)")
    print("(figures from a shared 2-core machine: compare the rows of one run, not runs)")


if __name__ == "__main__":
    main()

"""Headless closed loop speed: plant + FO-SMC + filters + mixer, alpha = 0.6 (--alpha), 1 kHz.

Prints, measured side by side in one run:
  1. the 10-minute spiral (600k steps) with the fast (SOE) history: total wall time, real-time
     factor, and the per-step cost in each minute (flat means O(1) per step);
  2. the same loop with exact (full) history over a shorter run, against the fast loop over
     the same run: per-step cost early and late, and the largest position difference.

    .venv/bin/python benchmarks/bench_closed_loop.py [--minutes 10] [--exact-seconds 20] [--alpha 0.6]
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from fosmc_sitl.references import spiral_trajectory
from fosmc_sitl.sim import ClosedLoop, LoopConfig


ALPHA = 0.6


def spiral_loop(**cfg) -> ClosedLoop:
    loop = ClosedLoop(LoopConfig(alpha=ALPHA, dt=1e-3, **cfg))
    loop.reset((0.0, 0.0, 0.0))
    loop.set_trajectory(spiral_trajectory())
    loop.armed = True
    return loop


def timed_chunks(loop: ClosedLoop, n_chunks: int, chunk: int):
    """Wall seconds of each chunk of `chunk` steps, the status at the end, and the thread's
    CPU seconds in all (on a shared machine the wall time counts other processes' turns)."""
    times = []
    status = None
    c0 = time.thread_time()
    for _ in range(n_chunks):
        t0 = time.perf_counter()
        status = loop.step(chunk)
        times.append(time.perf_counter() - t0)
    return np.array(times), status, time.thread_time() - c0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--exact-seconds", type=float, default=20.0)
    ap.add_argument("--alpha", type=float, default=0.6)
    args = ap.parse_args()
    global ALPHA
    ALPHA = args.alpha

    warm = spiral_loop(horizon=10.0)  # compile (or load the cache) outside the timing
    warm.step(100)

    n_min = int(round(args.minutes))
    print(f"1. {n_min}-minute spiral, alpha = {ALPHA:g}, dt = 1 ms, fast history")
    for label, cfg in (("horizon 1e6 s (LoopConfig default)", {}),
                       (f"horizon {60 * n_min} s (the run)", {"horizon": 60.0 * n_min + 1})):
        loop = spiral_loop(**cfg)
        times, status, cpu = timed_chunks(loop, n_min, 60000)
        total = times.sum()
        per_step = times / 60000 * 1e6
        print(f"   {label}: {total:.2f} s wall for {60 * n_min} s simulated = "
              f"{60 * n_min / total:.0f}x real time, status {status.name}; CPU {cpu:.2f} s = "
              f"{60 * n_min / cpu:.0f}x, {cpu / (n_min * 60000) * 1e9:.0f} ns per period")
        print("   us/step per minute: " + " ".join(f"{v:.2f}" for v in per_step)
              + f"   (last/first {per_step[-1] / per_step[0]:.2f})")

    secs = args.exact_seconds
    n = int(round(secs * 1000))
    chunk = 1000
    print(f"\n2. fast vs exact history, first {secs:g} s of the same spiral")
    rows = {}
    for mode in ("fast", "exact"):
        loop = spiral_loop(horizon=secs + 1.0, exact=(mode == "exact"))
        times, status, _ = timed_chunks(loop, n // chunk, chunk)
        rows[mode] = (times, loop.state.position, status)
    ft, fp, _ = rows["fast"]
    et, ep, _ = rows["exact"]
    print(f"   {'':22s}{'fast':>12s}{'exact':>12s}{'exact/fast':>12s}")
    for what, f, e in (("total wall (s)", ft.sum(), et.sum()),
                       ("us/step, 1st second", ft[0] / chunk * 1e6, et[0] / chunk * 1e6),
                       ("us/step, last second", ft[-1] / chunk * 1e6, et[-1] / chunk * 1e6)):
        print(f"   {what:22s}{f:12.3f}{e:12.3f}{e / f:12.1f}")
    print(f"   final position difference fast - exact: {np.max(np.abs(fp - ep)):.2e} m")


if __name__ == "__main__":
    main()

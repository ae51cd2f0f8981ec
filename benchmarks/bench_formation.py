"""Formation error against the link's rate, delay and loss (docs/formation.md), for FO-SMC at
alpha 0.6 and 1: one `--count 3` swarm per alpha, a line 3 m apart, the leader on the paper's
spiral, one segment per link condition set at run time (12 s simulated each, the first 5 s not
measured: at alpha 0.6 the catch-up after a 500 ms -> 0 ms change of the latency took 4 s),
speedup 10. Prints a markdown table of the worst follower's RMS and max errors and
the leader's distance from its spiral.

    .venv/bin/python benchmarks/bench_formation.py [--alphas 0.6,1] [--segment 12] [--settle 5]
"""
from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from gcs_tools.formation import LinkCondition, fly_formation

CONDITIONS = [LinkCondition(100_000, 0, 0), LinkCondition(8_000, 0, 0), LinkCondition(3_000, 0, 0),
              LinkCondition(100_000, 100, 0), LinkCondition(100_000, 250, 0),
              LinkCondition(100_000, 500, 0), LinkCondition(100_000, 0, 10),
              LinkCondition(100_000, 0, 30), LinkCondition(100_000, 0, 50),
              LinkCondition(3_000, 250, 30)]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--alphas", default="0.6,1")
    ap.add_argument("--segment", type=float, default=12.0)
    ap.add_argument("--settle", type=float, default=5.0)
    ap.add_argument("--shape", default="line")
    args = ap.parse_args()
    rows = {}
    for alpha in (float(a) for a in args.alphas.split(",")):
        work = Path(tempfile.mkdtemp(prefix="fosmc-formation-bench-"))
        f = fly_formation(count=3, shape=args.shape, spacing=3.0, conditions=CONDITIONS,
                          segment=args.segment, settle=args.settle, alpha=alpha, speedup=10.0,
                          work_dir=work)
        for s in f.segments:
            rows.setdefault(s.condition, {})[alpha] = (s.errors, s.leader)
        # the machine's load shows as the swarm falling behind 10x and the spiral pausing
        behind = sum(out.read_text(errors="replace").count("cannot keep up")
                     for out in work.glob("swarm-*.txt"))
        print(f"alpha {alpha:g}: {f.wall_seconds:.0f} s of wall time; the swarm reported "
              f"falling behind {behind} times; the leader's spiral paused {f.paused:.1f} s "
              "(the ground had lost its clock)", flush=True)
    alphas = sorted({a for r in rows.values() for a in r})
    print("| rate B/s | latency ms | loss % | " + " | ".join(
        f"alpha {a:g} RMS / max, m | leader {a:g} RMS / max, m" for a in alphas) + " |")
    print("|---|---|---|" + "---|---|" * len(alphas))
    for c, by in rows.items():
        cells = []
        for a in alphas:
            errs, lead = by[a]
            rms = max(e.rms for e in errs)
            mx = max(e.max for e in errs)
            cells.append(f"{rms:.3f} / {mx:.3f} | {lead.rms:.3f} / {lead.max:.3f}")
        print(f"| {c.rate:.0f} | {c.latency_ms:g} | {c.loss_pct:g} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()

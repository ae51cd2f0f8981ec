"""Start-up speed: cold and warm time to the first flying-loop heartbeat of `fosmc-sitl`, and
the whole-process wall time of a warm `fosmc-sim spiral --duration 600 --json`.

1. `python -m vehicle` (what `fosmc-sitl` runs) with an empty NUMBA_CACHE_DIR (cold: the
   flying loop compiles), then again with that cache filled (warm, best of --repeat). A
   pymavlink client listens on the API client port (vehicle/ports.py) before the process is
   spawned; the time is from spawn to the first HEARTBEAT of its sysid whose system_status is not
   MAV_STATE_BOOT (the first heartbeat of any kind is printed too).
   Goals (issue 8): cold <= 10 s, warm <= 0.7 s.
2. `fosmc-sim spiral --duration 600 --json` as a whole process, warm, for this tree and a
   baseline tree side by side (--baseline REF, default the merge-base with main: extracted by
   `git archive` into the temp directory, run with PYTHONPATH, caches warmed once), with the
   process's parts timed inside one process (each the best of --repeat): interpreter start
   (`python -c pass`), import of fosmc_sitl.cli, loop set-up (ClosedLoop: SOE tables, the
   first compiled-cache load), run_loop's cache load (a 0-period step), the flight (loop and
   what it records for the metrics), the metrics, and the rest (argument parsing, JSON, exit).
   The loop's own figure (600k periods stepped without a record) is printed beside it.
   Goal: >= 400x real time (<= 1.5 s) for the whole process.

    .venv/bin/python benchmarks/bench_startup.py [--repeat 3] [--skip-cold] [--skip-vehicle]
                                                 [--baseline REF|none] [--no-bytecode]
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

# Parts of one `fosmc-sim spiral --duration 600 --json` process, through what both trees
# have (a tree before run_scenario_metrics flies run_scenario, as its fosmc-sim did).
_PARTS = r"""
import time
W, C = time.perf_counter, time.process_time
marks = [(W(), C())]
import gc
from fosmc_sitl import cli
fast = hasattr(cli, "_fast_start")  # as the tree's fosmc-sim flight does (cli.console)
if fast:
    gc.disable()
    cli._fast_start()
from fosmc_sitl import scenarios
from fosmc_sitl.sim import ClosedLoop
if hasattr(cli, "console") and not fast:  # as an older tree's fosmc-sim does
    gc.freeze()
marks.append((W(), C()))
loop = ClosedLoop(scenarios.scenario_config("spiral", duration=600.0))
loop.reset((0.0, 0.0, 0.0))
marks.append((W(), C()))
loop.step(0)
marks.append((W(), C()))
fly = getattr(scenarios, "run_scenario_metrics", scenarios.run_scenario)
result = fly("spiral", duration=600.0)
marks.append((W(), C()))
cli.result_json(result, None)
marks.append((W(), C()))
print(*[b[k] - a[k] for k in (0, 1) for a, b in zip(marks, marks[1:])])
"""

# The loop's own figure: 600k periods of the spiral in one compiled call, nothing recorded.
_LOOP = r"""
import time
from fosmc_sitl import scenarios
from fosmc_sitl.references import spiral_trajectory
from fosmc_sitl.sim import ClosedLoop
loop = ClosedLoop(scenarios.scenario_config("spiral", duration=600.0))
loop.reset((0.0, 0.0, 0.0))
loop.set_trajectory(spiral_trajectory())
loop.armed = True
loop.step(0)
w, c = time.perf_counter(), time.process_time()
loop.step(600000)
print(time.perf_counter() - w, time.process_time() - c)
"""

_PART_NAMES = ("interpreter start", "import fosmc_sitl.cli", "loop set-up (tables, 1st load)",
               "run_loop cache load", "flight (loop + record)", "metrics",
               "args, JSON, exit (rest)")


def _instance() -> int:
    """An instance whose ports are free: 300..309, else 1..9 (the tests take 10..253)."""
    from gcs_tools.link import instance_ports_free
    for n in (*range(300, 310), *range(1, 10)):
        if instance_ports_free(n):
            return n
    raise SystemExit("no free instance among 300..309 and 1..9")


def vehicle_start(cache: str, tree: Path = ROOT,
                  timeout: float = 300.0) -> tuple[float, float, float]:
    """Seconds from spawn to the first heartbeat and to the first flying-loop heartbeat, and
    the CPU seconds the process used in all (a figure the machine's load disturbs less), of
    the vehicle of `tree`."""
    from pymavlink import mavutil
    n = _instance()
    from gcs_tools.link import api_address
    from vehicle.ports import sysid_of
    mav = mavutil.mavlink_connection(api_address(n), source_system=245,
                                     source_component=190)
    env = _env(cache, tree)
    cpu0 = _children_cpu()
    with tempfile.TemporaryDirectory() as logs:
        t0 = time.monotonic()
        proc = subprocess.Popen(
            [sys.executable, "-m", "vehicle", "--instance", str(n),
             "--gcs-remote", "off", "--log-dir", logs], cwd=tree, env=env,
            stdout=subprocess.DEVNULL,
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


# Whether the children may write .pyc files (main() sets it from --no-bytecode).
_BYTECODE = [True]


def _env(cache: str, tree: Path) -> dict:
    """The environment of a timed child running `tree` with the numba cache `cache`. Python
    writes and reuses bytecode (.pyc) as it does for a user unless --no-bytecode: without
    it (PYTHONDONTWRITEBYTECODE=1, as in some shells) every process compiles fosmc_sitl's
    sources again, about 0.05 s."""
    env = dict(os.environ, NUMBA_CACHE_DIR=cache, PYTHONPATH=str(tree))
    if _BYTECODE[0]:
        env.pop("PYTHONDONTWRITEBYTECODE", None)
    else:
        env["PYTHONDONTWRITEBYTECODE"] = "1"
    return env


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _baseline_tree(ref: str) -> tuple[str, Path]:
    """(short sha, directory) of `ref` extracted by git archive; "main" means the merge-base
    of HEAD and main (what this branch started from). Kept in the temp directory, so its
    numba cache stays warm between runs of the benchmark."""
    if ref == "main":
        ref = subprocess.run(["git", "merge-base", "HEAD", "main"], cwd=ROOT, check=True,
                             capture_output=True, text=True).stdout.strip()
    sha = subprocess.run(["git", "rev-parse", "--short=10", ref], cwd=ROOT, check=True,
                         capture_output=True, text=True).stdout.strip()
    tree = Path(tempfile.gettempdir()) / f"fosmc-bench-baseline-{sha}"
    if not (tree / "fosmc_sitl" / "cli.py").exists():
        tree.mkdir(parents=True, exist_ok=True)
        archive = subprocess.run(["git", "archive", sha], cwd=ROOT, check=True,
                                 capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(tree)], input=archive, check=True)
    return sha, tree


def _wall_cpu(cmd, cwd, env) -> tuple[float, float]:
    """Wall and CPU seconds of one process."""
    cpu0, t0 = _children_cpu(), time.perf_counter()
    subprocess.run(cmd, cwd=cwd, env=env, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0, _children_cpu() - cpu0


def _out(code, cwd, env) -> list[float]:
    return [float(v) for v in subprocess.run([sys.executable, "-c", code], cwd=cwd, env=env,
                                             check=True, capture_output=True,
                                             text=True).stdout.split()]


def whole_process(trees: list[Path], cache: str, repeat: int) -> list[dict]:
    """Figures of `fosmc-sim spiral --duration 600 --json` run from each tree (warm), the
    trees taking turns in every round so that the machine's load falls on all alike. Each
    figure is a (wall, CPU) pair of seconds, the best of `repeat`."""
    cmd = [sys.executable, "-m", "fosmc_sitl.cli", "spiral", "--duration", "600", "--json"]
    envs = [_env(cache, tree) for tree in trees]
    runs = []
    for tree, env in zip(trees, envs):  # the first run of a tree may fill its cache
        out = subprocess.run(cmd, cwd=tree, env=env, check=True, capture_output=True).stdout
        runs.append({"json": out, "whole": [], "start": [], "parts": [], "loop": []})
    for _ in range(repeat):
        for tree, env, r in zip(trees, envs, runs):
            r["whole"].append(_wall_cpu(cmd, tree, env))
            r["start"].append(_wall_cpu([sys.executable, "-c", "pass"], tree, env))
            r["parts"].append(_out(_PARTS, tree, env))
            r["loop"].append(_out(_LOOP, tree, env))
    figs = []
    for r in runs:
        best = [min(v[k] for v in r["whole"]) for k in (0, 1)]
        parts = [[min(v[k] for v in r["start"])] + [min(p[5 * k + i] for p in r["parts"])
                                                    for i in range(5)] for k in (0, 1)]
        for k in (0, 1):
            parts[k].append(best[k] - sum(parts[k]))
        figs.append({"json": r["json"], "whole": best,
                     "parts": list(zip(*parts)),
                     "loop": [min(v[k] for v in r["loop"]) for k in (0, 1)]})
    return figs


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--skip-cold", action="store_true", help="only the warm figures")
    ap.add_argument("--skip-vehicle", action="store_true", help="only the fosmc-sim figures")
    ap.add_argument("--baseline", default="main",
                    help="git ref to compare with (default: the merge-base with main), or none")
    ap.add_argument("--no-bytecode", action="store_true",
                    help="children compile every source again (PYTHONDONTWRITEBYTECODE=1)")
    args = ap.parse_args()
    _BYTECODE[0] = not args.no_bytecode
    print("(a shared 2-core machine: figures of one run compare; runs vary)")
    print(f"(bytecode caching {'off' if args.no_bytecode else 'on, as for a user'})")
    with tempfile.TemporaryDirectory(prefix="numba-cache-") as cache:
        trees = [("this tree", ROOT)]
        if args.baseline != "none":
            sha, tree = _baseline_tree(args.baseline)
            trees.insert(0, (f"base {sha}", tree))
        if not args.skip_vehicle:
            print("1. fosmc-sitl: spawn -> first heartbeat / first flying-loop heartbeat (s)")
            for name, tree in trees:
                if not args.skip_cold:
                    first, ready, cpu = vehicle_start(cache, tree)
                    print(f"   {name}, cold (empty NUMBA_CACHE_DIR): {first:6.2f} / {ready:6.2f}"
                          f"   goal <= 10   (process CPU {cpu:.2f} s)")
                else:
                    vehicle_start(cache, tree)
            warm = {name: [] for name, _ in trees}
            for _ in range(args.repeat):  # the trees take turns
                for name, tree in trees:
                    warm[name].append(vehicle_start(cache, tree))
            for name in warm:
                best = min(warm[name], key=lambda w: w[1])
                print(f"   {name}, warm, best of {args.repeat}: {best[0]:6.2f} / {best[1]:6.2f}   "
                      f"goal <= 0.7   (process CPU {best[2]:.2f} s)")

        figs = whole_process([tree for _, tree in trees], cache, args.repeat)
        print(f"2. fosmc-sim spiral --duration 600 --json, warm (600 s simulated), best of "
              f"{args.repeat}; seconds of wall / CPU time")
        print(f"   {'':31s}" + "".join(f"{name:>17s}" for name, _ in trees)
              + ("    new/old" if len(trees) == 2 else ""))

        def row(label, pairs):
            cells = "".join(f"{w:9.3f} /{c:6.3f}" for w, c in pairs)
            ratio = (f"   {pairs[1][0] / pairs[0][0]:4.2f} /{pairs[1][1] / pairs[0][1]:5.2f}"
                     if len(pairs) == 2 and min(pairs[0]) > 0 else "")
            print(f"   {label:31s}{cells}{ratio}")

        for i, name in enumerate(_PART_NAMES):
            row(name, [f["parts"][i] for f in figs])
        row("whole process", [f["whole"] for f in figs])
        print(f"   {'real-time factor (goal >= 400x)':31s}"
              + "".join(f"{600 / f['whole'][0]:16.0f}x" for f in figs))
        row("the loop's own figure", [f["loop"] for f in figs])
        row("whole process minus the loop",
            [[f["whole"][k] - f["loop"][k] for k in (0, 1)] for f in figs])
        new = figs[-1]
        rest = new["whole"][0] - new["loop"][0]
        print(f"   for 1.5 s with this tree's parts ({rest:.2f} s wall besides the loop) the "
              f"loop may take {1.5 - rest:.2f} s (now {new['loop'][0]:.2f} s)")
        if len(figs) == 2:
            same = figs[0]["json"] == figs[1]["json"]
            print(f"   JSON output identical to the baseline's: {'yes' if same else 'NO'}")


if __name__ == "__main__":
    main()

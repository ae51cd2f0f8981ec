#!/usr/bin/env python3
"""One entry point for a fresh clone: `python3 dev.py demo` and `python3 dev.py test`.

Creates (once) and reuses a virtual environment in .venv, installs the project with its test
extras into it when pyproject.toml changed, then runs the job inside it. Needs only Python 3.11+
and pip.
"""
from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
STAMP = VENV / ".dev-stamp"
BIN = VENV / ("Scripts" if os.name == "nt" else "bin")
PY = BIN / "python"

JOBS = {
    "demo": "start a vehicle, fly the paper's spiral through MAVLink, print its metrics",
    "test": "run the whole test suite",
    "bench": "run every benchmark in benchmarks/",
}


def _ensure_venv(extras: str) -> None:
    """Install the project (editable) with `extras` unless the same install is already there."""
    if not PY.exists():
        subprocess.check_call([sys.executable, "-m", "venv", str(VENV)])
    digest = hashlib.sha256((ROOT / "pyproject.toml").read_bytes()).hexdigest()
    done = set(STAMP.read_text().split()) if STAMP.exists() else set()
    wanted = f"{digest}:{extras}"
    need = set(filter(None, extras.split(",")))
    # an install with more extras serves a job that needs fewer (test,bench serves the demo)
    if any(d.startswith(f"{digest}:") and need <= set(filter(None, d.split(":", 1)[1].split(",")))
           for d in done):
        return
    pip = [str(PY), "-m", "pip", "install", "--disable-pip-version-check", "-q"]
    subprocess.check_call(pip + ["-e", f"{ROOT}[{extras}]" if extras else str(ROOT)])
    done = {d for d in done if d.startswith(digest)} | {wanted}
    STAMP.write_text(" ".join(sorted(done)))


def _drop_stale_numba_caches() -> None:
    """Delete numba's cached machine code next to the sources when any compiled-package source
    changed since the last job. Numba checks only the file of the function it loads: run_loop
    in stages.py inlines kernels from fractional/bank.py, so after an edit of bank.py alone it
    would load the old code. A fresh clone has no cache, so this only guards a working tree."""
    sources = sorted(p for d in ("fosmc_sitl", "vehicle") for p in (ROOT / d).rglob("*.py"))
    digest = hashlib.sha256(b"".join(p.read_bytes() for p in sources)).hexdigest()
    stamp = VENV / ".numba-src-stamp"
    if stamp.exists() and stamp.read_text() == digest:
        return
    for d in ("fosmc_sitl", "vehicle"):
        for f in (ROOT / d).rglob("__pycache__/*.nb[ic]"):
            f.unlink(missing_ok=True)
    stamp.write_text(digest)


def _whole_suite() -> int:
    """Every test: those not marked `serial` on two pytest-xdist workers, then the `serial`
    ones in one process. Serial tests measure wall-time behaviour (pacing, timeouts,
    setpoints streamed on wall time, MAVProxy parsing at 10x) or load both cores themselves
    (cold compiles, the Dask cluster, swarms): beside another test they failed now and then,
    while the rest does not care and takes half the time on two workers."""
    pytest = [str(PY), "-m", "pytest"]
    print("dev.py test: the tests not marked serial, on two workers", flush=True)
    rc = subprocess.call(pytest + ["-n", "2", "-m", "not serial"], cwd=ROOT)
    print("dev.py test: the serial tests, one at a time", flush=True)
    rc_serial = subprocess.call(pytest + ["-m", "serial"], cwd=ROOT)
    return rc or rc_serial


def main(argv: list[str]) -> int:
    if not argv or argv[0] not in JOBS:
        print("usage: python3 dev.py JOB [ARGS...]\n")
        for name, what in JOBS.items():
            print(f"  {name:6s} {what}")
        return 2
    job, rest = argv[0], argv[1:]
    _ensure_venv("" if job == "demo" else "test,bench")
    _drop_stale_numba_caches()
    if job == "test":
        if rest:     # the developer's own selection and options, as pytest takes them
            return subprocess.call([str(PY), "-m", "pytest", *rest], cwd=ROOT)
        return _whole_suite()
    if job == "bench":
        rc = 0
        for script in sorted((ROOT / "benchmarks").glob("bench_*.py")):
            print(f"== {script.name}", flush=True)
            rc |= subprocess.call([str(PY), str(script), *rest], cwd=ROOT)
        return rc
    return subprocess.call([str(BIN / "fosmc-gcs"), "demo", *rest], cwd=ROOT)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

"""An on-disk memo of built numerical tables (the SOE tables of soe.py), beside numba's cache.

Building the four SOE tables of a closed loop costs 0.02-0.05 s, and their Gauss step needs
scipy.linalg, whose import costs another 0.1 s: together about a tenth of a warm 10-minute
`fosmc-sim` run, paid again by every process (each vehicle, each sweep worker). A table is
a pure function of its arguments, of the code that builds it and of the numerical libraries
underneath, so it is stored once under a key naming all of them and read back by the next
process: the same bits as a fresh build, because a file is used only when every part of its
key matches (a changed source, numpy, scipy, Python, libc or CPU makes another key).

Transparent: any failure (no writable folder, a truncated, corrupt or foreign file) means the
table is built as if there were no cache, and a bad file is replaced by the fresh build. A
file is written to a temporary name and renamed, so a reader never sees half of one and
parallel writers (sweep workers) only replace a file with the same bits.

Where (as numba places its cache): NUMBA_CACHE_DIR/fosmc_sitl_tables when that is set, else
the package's own __pycache__/fosmc_sitl_tables when writable, else the user's cache folder
($XDG_CACHE_HOME or ~/.cache)/fosmc_sitl/tables.
"""
from __future__ import annotations

import hashlib
import json
import os
import sys
import threading
from pathlib import Path

import numpy as np

__all__ = ["environment", "cache_dirs", "load", "store"]

_MAGIC = b"fosmc-sitl table cache 1\n"
_DIGEST = 32  # sha256 of everything before it, at the end of a file


def environment() -> dict:
    """What a table's bits may depend on besides its arguments and its code: the versions of
    Python, numpy, scipy and libc, and the CPU (numpy and OpenBLAS choose their kernels by
    it, as numba keys its own cache by it)."""
    import scipy  # numba imports it already: only the top-level package, not scipy.linalg

    try:
        from numpy._core._multiarray_umath import __cpu_features__ as feats
    except ImportError:  # pragma: no cover - numpy < 2 names the module differently
        feats = {}
    try:
        import llvmlite.binding as llvm  # numba's: the name numba keys its cache by
        cpu = llvm.get_host_cpu_name()
    except Exception:  # pragma: no cover - without llvmlite the features still name it
        cpu = ""
    try:
        libc = os.confstr("CS_GNU_LIBC_VERSION")
    except (AttributeError, ValueError, OSError):  # pragma: no cover - not glibc
        libc = ""
    return {"python": sys.version, "numpy": np.__version__, "scipy": scipy.__version__,
            "libc": libc, "machine": os.uname().machine, "cpu": cpu,
            "cpu_features": sorted(k for k, on in feats.items() if on)}


def cache_dirs() -> list[Path]:
    """The folders tried, in order (see the module docstring)."""
    env = os.environ.get("NUMBA_CACHE_DIR")
    if env:
        return [Path(env) / "fosmc_sitl_tables"]
    user = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return [Path(__file__).resolve().parent / "__pycache__" / "fosmc_sitl_tables",
            Path(user) / "fosmc_sitl" / "tables"]


def _encode_key(key: dict) -> bytes:
    return json.dumps(key, sort_keys=True, separators=(",", ":")).encode()


def _name(key_bytes: bytes) -> str:
    return hashlib.sha256(key_bytes).hexdigest()[:40] + ".tbl"


def load(key: dict, dirs: list[Path] | None = None) -> list[np.ndarray] | None:
    """The float64 arrays stored under `key` (a JSON-able dict), or None when no folder holds
    a sound file of exactly that key."""
    kb = _encode_key(key)
    for d in cache_dirs() if dirs is None else dirs:
        try:
            data = (d / _name(kb)).read_bytes()
        except OSError:
            continue
        arrays = _decode(data, kb)
        if arrays is not None:
            return arrays
    return None


def _decode(data: bytes, kb: bytes) -> list[np.ndarray] | None:
    """The arrays of one file, or None when it is not a whole file of key kb."""
    body, digest = data[:-_DIGEST], data[-_DIGEST:]
    if len(data) <= _DIGEST or hashlib.sha256(body).digest() != digest:
        return None  # truncated or corrupt
    head = _MAGIC + len(kb).to_bytes(8, "little") + kb
    if not body.startswith(head):
        return None  # another format, or another key under the same name
    pos, arrays = len(head), []
    while pos < len(body):
        n = int.from_bytes(body[pos:pos + 8], "little")
        pos += 8
        if pos + 8 * n > len(body):
            return None
        a = np.frombuffer(body, dtype="<f8", count=n, offset=pos).astype(float)
        a.setflags(write=False)
        arrays.append(a)
        pos += 8 * n
    return arrays


def store(key: dict, arrays, dirs: list[Path] | None = None) -> Path | None:
    """Write `arrays` (1-d float64) under `key` into the first folder that takes it; the path
    written, or None when none does (nothing is raised: the cache is only a shortcut)."""
    kb = _encode_key(key)
    body = bytearray(_MAGIC + len(kb).to_bytes(8, "little") + kb)
    for a in arrays:
        a = np.ascontiguousarray(a, dtype="<f8").reshape(-1)
        body += a.size.to_bytes(8, "little") + a.tobytes()
    data = bytes(body) + hashlib.sha256(body).digest()
    for d in cache_dirs() if dirs is None else dirs:
        path = d / _name(kb)
        tmp = d / f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp"
        try:
            d.mkdir(parents=True, exist_ok=True)
            tmp.write_bytes(data)
            os.replace(tmp, path)
            return path
        except OSError:
            try:
                tmp.unlink()
            except OSError:
                pass
    return None

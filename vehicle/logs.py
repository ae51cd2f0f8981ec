"""Flight logs written with --log-dir: the link's .tlog and the full-rate onboard log.

- `<stem>.tlog`: every MAVLink frame the vehicle sent or received, each preceded by a 64-bit
  big-endian timestamp in microseconds (pymavlink's telemetry-log format, which mavlogdump.py,
  MAVExplorer and QGroundControl replay). Timestamps are the vehicle's simulated Unix time, so a
  log written at --speedup 10 replays on the simulated clock.
- `<stem>.npz`: one float64 array per column at the control rate (numpy.load gives a mapping
  name -> array), plus `columns` (names in order), `units` and `meta` (JSON text: alpha, dt,
  controller, surface, speedup, instance). While the vehicle runs the rows go to
  `<stem>.onboard.f64` (raw little-endian float64 rows, column list in `<stem>.onboard.json`);
  `close()` packs them into the .npz and removes both. A vehicle killed without a chance to
  close (SIGKILL, a crash) leaves the raw file and its header: `fosmc-gcs plot` draws them as
  they are, and `fosmc-gcs pack STEM.onboard.json` (`pack_raw`) turns them into the usual .npz.
Both files are flushed at least once per simulated second and once per wall second while
flying, so a SIGKILL loses at most the last second; they are closed on normal exit, Ctrl-C and
SIGTERM (the process's handlers call close()).
"""
from __future__ import annotations

import json
import struct
import time
from pathlib import Path

import numpy as np

# Large write buffers (few system calls at --speedup max); the vehicle flushes them every
# second (vehicle.app.LOG_FLUSH_PERIOD), which bounds what a kill can lose.
_BUFFER = 1 << 20

__all__ = ["TlogWriter", "OnboardLog", "load_raw", "load_onboard", "pack_raw", "log_stem",
           "read_raw_header", "check_file", "RAW_SUFFIXES"]

RAW_SUFFIXES = (".onboard.json", ".onboard.f64")


def log_stem(log_dir: str | Path, instance: int) -> Path:
    """A new, sortable file stem in log_dir: YYYY-MM-DD_HH-MM-SS_iN."""
    log_dir = Path(log_dir)
    log_dir.mkdir(parents=True, exist_ok=True)
    base = time.strftime("%Y-%m-%d_%H-%M-%S", time.localtime())
    stem = log_dir / f"{base}_i{instance}"
    k = 1
    while stem.with_suffix(".tlog").exists() or stem.with_suffix(".npz").exists():
        k += 1
        stem = log_dir / f"{base}_i{instance}_{k}"
    return stem


class TlogWriter:
    """Appends timestamped MAVLink frames to a .tlog; `usec()` gives the timestamp to use."""

    def __init__(self, path: str | Path, usec):
        self.path = Path(path)
        self._f = open(self.path, "wb", buffering=_BUFFER)
        self._usec = usec
        self.frames = 0

    def write(self, frame: bytes) -> None:
        if self._f.closed:
            return
        self._f.write(struct.pack(">Q", int(self._usec())) + frame)
        self.frames += 1

    def flush(self) -> None:
        if not self._f.closed:
            self._f.flush()

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()


class OnboardLog:
    """Full-rate onboard log: append (k, n_columns) blocks, close() into an .npz."""

    def __init__(self, stem: str | Path, columns: list[str], units: dict[str, str],
                 meta: dict):
        self.stem = Path(stem)
        self.columns = list(columns)
        self.units = dict(units)
        self.meta = dict(meta)
        self.raw_path = self.stem.with_suffix(".onboard.f64")
        self.header_path = self.stem.with_suffix(".onboard.json")
        self.header_path.write_text(json.dumps({"columns": self.columns, "units": self.units,
                                                "meta": self.meta, "dtype": "<f8"}))
        self._f = open(self.raw_path, "wb", buffering=_BUFFER)
        self.rows = 0

    def append(self, block: np.ndarray) -> None:
        if self._f.closed or block.size == 0:
            return
        if block.ndim != 2 or block.shape[1] != len(self.columns):
            raise ValueError(f"onboard log block of shape {block.shape}; expected "
                             f"(k, {len(self.columns)})")
        self._f.write(np.ascontiguousarray(block, dtype="<f8").tobytes())
        self.rows += block.shape[0]

    def flush(self) -> None:
        if not self._f.closed:
            self._f.flush()

    def close(self) -> Path | None:
        """Pack the rows into <stem>.npz and remove the raw files; returns the .npz path."""
        if self._f.closed:
            return None
        self._f.close()
        return pack_raw(self.header_path)


def _header_of(path: str | Path) -> Path:
    """The `<stem>.onboard.json` of an unpacked log named by its header or its .f64 file."""
    path = Path(path)
    if path.name.endswith(".onboard.f64"):
        return path.with_name(path.name[: -len(".f64")] + ".json")
    if not path.name.endswith(".onboard.json"):
        raise ValueError(f"{path}: not an unpacked onboard log (expected STEM.onboard.json or "
                         "STEM.onboard.f64)")
    return path


def check_file(path: str | Path, what: str = "") -> None:
    """ValueError, in one line naming `path`, unless it is a file there is (pymavlink opens
    any other path as a serial port). `what` follows the path: what the file is for."""
    path = Path(path)
    why = "is a directory" if path.is_dir() else None if path.is_file() else \
        "no such file" if not path.exists() else "not a regular file"
    if why is not None:
        raise ValueError(f"{path}: {why}{f' ({what})' if what else ''}")


def read_raw_header(path: str | Path, data: bool = False) -> tuple[Path, dict]:
    """Open and check the header of the raw onboard log a killed vehicle leaves (OnboardLog:
    a JSON header STEM.onboard.json with columns, units, meta and dtype, and the rows in
    STEM.onboard.f64), named by either file: the one place a raw log is opened, before it is
    read, plotted or packed. Returns (the header's path, the header). ValueError in one line
    naming the file and what is wrong with it. data: the .f64 must be there too (pack would
    write an empty .npz and delete the header); a short file or a partial last row, what a
    kill leaves, is accepted (load_raw drops the partial row)."""
    header = _header_of(path)
    rows = header.with_name(header.name[: -len(".json")] + ".f64")
    check_file(header, f"the header of {rows.name}" if Path(path) == rows else "")
    try:
        head = json.loads(header.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{header}: not an onboard log header (not valid JSON: {exc})") from None
    keys = ("columns", "units", "meta", "dtype")
    if not isinstance(head, dict):
        raise ValueError(f"{header}: not an onboard log header (a JSON object with "
                         f"{', '.join(keys)}; got {_short(head)})")
    missing = [k for k in keys if k not in head]
    if missing:
        raise ValueError(f"{header}: not an onboard log header (no {', '.join(missing)})")
    columns = head["columns"]
    if not (isinstance(columns, list) and columns and all(isinstance(c, str) for c in columns)
            and len(set(columns)) == len(columns)
            and not set(columns) & {"columns", "units", "meta"}):
        raise ValueError(f"{header}: columns: expected a list of distinct column names, got "
                         f"{_short(columns)}")
    for key in ("units", "meta"):
        if not isinstance(head[key], dict):
            raise ValueError(f"{header}: {key}: expected a JSON object, got {_short(head[key])}")
    try:
        ok = np.dtype(head["dtype"]).kind == "f"
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(f"{header}: dtype: expected a float type such as \"<f8\", got "
                         f"{_short(head['dtype'])}")
    if data:
        check_file(rows, f"the rows of {header.name}")
    return header, head


def _short(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def load_raw(header_path: str | Path) -> dict[str, np.ndarray]:
    """Read an unpacked onboard log (`<stem>.onboard.json` + `.f64`, or either path) into
    column -> array, its header checked (read_raw_header). A row cut short by a kill is
    dropped."""
    header_path, head = read_raw_header(header_path)
    raw = header_path.with_name(header_path.name[: -len(".json")] + ".f64")
    dtype = np.dtype(head["dtype"])
    n = len(head["columns"])
    data = raw.read_bytes() if raw.exists() else b""
    row = n * dtype.itemsize
    rows = np.frombuffer(data[: len(data) - len(data) % row], dtype=dtype).astype(float)
    rows = rows.reshape(-1, n)
    return {c: rows[:, k] for k, c in enumerate(head["columns"])}


def pack_raw(header_path: str | Path) -> Path:
    """Turn an unpacked onboard log (what a killed vehicle leaves) into `<stem>.npz`, the same
    file a normal stop writes, and remove the raw files; returns the .npz path. The header
    and the rows file are checked first (read_raw_header): nothing is written or removed
    for a log that is not one."""
    header_path, head = read_raw_header(header_path, data=True)
    data = load_raw(header_path)
    stem = header_path.with_name(header_path.name[: -len(".onboard.json")])
    out = stem.with_suffix(".npz")
    np.savez(out, columns=np.array(head["columns"]), units=json.dumps(head["units"]),
             meta=json.dumps(head["meta"]), **{c: data[c] for c in head["columns"]})
    header_path.with_name(header_path.name[: -len(".json")] + ".f64").unlink(missing_ok=True)
    header_path.unlink(missing_ok=True)
    return out


def load_onboard(path: str | Path) -> tuple[dict[str, np.ndarray], dict]:
    """An onboard log as (column -> array, meta), from its .npz or, unpacked, its raw files."""
    path = Path(path)
    if path.suffix == ".npz":
        d = np.load(path)
        return ({c: d[c] for c in d.files if c not in ("columns", "units", "meta")},
                json.loads(str(d["meta"])))
    _, head = read_raw_header(path)
    return load_raw(path), head["meta"]

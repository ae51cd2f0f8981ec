"""MAVLink 2 message signing, as PX4 and ArduPilot do it.

The key file (`fosmc-sitl --signing-key FILE`) holds the 32-byte secret: raw, as 64 hex
characters, or as PX4's 40-byte file (key, then the uint64 timestamp). An empty file means "no
key yet": the first SETUP_SIGNING (any link, unsigned) sets one and writes it there. Once a key
is set, a change must come signed with it, and none is taken while armed. The file is the key
of every vehicle given it (a swarm, or several processes): one still without a key reads the
file again at each SETUP_SIGNING, and if another vehicle wrote a key there, takes it and judges
the SETUP_SIGNING as a change to it (signed with it, or refused). A signed change is written
to the file too; the other vehicles take it at their next start. SETUP_SIGNING with an
all-zero key and timestamp 0 switches signing off (ArduPilot's rule; pymavlink documents it).

With a key, every link signs every frame and drops every unsigned frame except HEARTBEAT and
RADIO_STATUS (PX4's allow-list less the ADS-B/collision messages we never use); an unsigned
frame let in makes nobody a peer (vehicle/link.py). Frames with another key, replayed or older
timestamps are refused per (link id, sysid, compid), whatever port they come from, and a refused
frame changes no stored timestamp (link._Parser). Refusals are counted, logged and reported
by STATUSTEXT at most once per `REPORT_PERIOD` simulated seconds.

Timestamps are 10 us units since 2015-01-01 (pymavlink's and the spec's). Outgoing ones follow
the wall clock, whatever the speedup, and never go back: pymavlink adds one per frame, and we
raise it to the wall clock at every flush. The timestamp is saved beside the key file
(`FILE.timestamp`) every `SAVE_PERIOD` wall seconds and at exit; the next start begins at least
`SAVE_PERIOD` past the saved one (as ArduPilot), so a restart never reuses a timestamp even if the
wall clock went back.
"""
from __future__ import annotations

import contextlib
import logging
import os
import secrets
import tempfile
import time
from pathlib import Path
from typing import Callable

from .link import Connection, Link, mavlink

__all__ = ["load_key", "write_new_key", "wall_timestamp", "Signing", "UNSIGNED_ALLOWED"]

log = logging.getLogger("vehicle.signing")

EPOCH_2015 = 1420070400          # Unix time of 2015-01-01 00:00 UTC
UNITS = 100_000                  # timestamp units per second (10 us)
SAVE_PERIOD = 10.0               # wall s between saves of the timestamp
REPORT_PERIOD = 10.0             # simulated s between STATUSTEXTs about refused frames
UNSIGNED_ALLOWED = frozenset({mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_RADIO_STATUS})


def wall_timestamp() -> int:
    """Now, as a MAVLink signing timestamp."""
    return int((time.time() - EPOCH_2015) * UNITS)


def _allow_unsigned(mav, msg_id: int) -> bool:
    return msg_id in UNSIGNED_ALLOWED


def load_key(path: Path) -> bytes | None:
    """The 32-byte secret in `path`, or None for an empty file or an all-zero key.
    ValueError says what the file holds and what is accepted."""
    data = Path(path).read_bytes()
    text = data.strip()
    if len(data) == 0:
        return None
    if len(data) in (32, 40):
        key = data[:32]
    elif len(text) == 64:
        try:
            key = bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            raise ValueError(f"signing key file {path}: 64 characters but not hex") from None
    else:
        raise ValueError(f"signing key file {path}: {len(data)} bytes; expected 32 raw bytes, "
                         "64 hex characters or PX4's 40-byte key+timestamp file "
                         "(make one with --new-signing-key FILE)")
    return None if key == bytes(32) else key


def _saved_timestamp(path: Path) -> int:
    """The timestamp saved beside the key (or in PX4's 40-byte file), 0 if none."""
    best = 0
    data = path.read_bytes() if path.exists() else b""
    if len(data) == 40:
        best = int.from_bytes(data[32:], "little")
    try:
        best = max(best, int(_ts_path(path).read_text().strip()))
    except (OSError, ValueError):
        pass
    return best


def _ts_path(path: Path) -> Path:
    return path.with_name(path.name + ".timestamp")


def _write_private(path: Path, data: bytes) -> None:
    """Write `data` to `path` atomically, readable by the owner only. The temporary file is
    new and this process's own (mkstemp: O_EXCL, mode 0600), so vehicles sharing the file
    never write into each other's, nor into one another user left there."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    try:
        try:
            os.write(fd, data)
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def write_new_key(path: Path) -> bytes:
    """A fresh random key written to `path` as 64 hex characters, mode 0600. Refuses (OSError)
    to overwrite an existing file: that would lock out every ground station holding it."""
    path = Path(path)
    if path.exists():
        raise FileExistsError(f"{path} exists; remove it first to replace the signing key")
    key = secrets.token_bytes(32)
    _write_private(path, key.hex().encode() + b"\n")
    return key


def configure_link(link: Link, key: bytes | None, timestamp: int) -> None:
    """Sign and check every frame of `link` with `key` (None: signing off)."""
    s = link.packer.signing
    s.secret_key = key
    s.sign_outgoing = key is not None
    s.link_id = link.link_id
    s.allow_unsigned_callback = _allow_unsigned if key is not None else None
    s.timestamp = max(s.timestamp, timestamp)


class Signing:
    """The vehicle's signing state: the key, SETUP_SIGNING, the timestamp and the refusals."""

    def __init__(self, conn: Connection, key_file: Path | None, armed: Callable[[], bool],
                 now: Callable[[], float]):
        self.conn = conn
        self.key_file = None if key_file is None else Path(key_file)
        self.armed = armed
        self.now = now
        self.key: bytes | None = None
        start = wall_timestamp()
        if self.key_file is not None:
            if self.key_file.is_dir():
                raise ValueError(f"--signing-key {self.key_file}: a directory, not a key file "
                                 "(create one with --new-signing-key FILE, or an empty file for "
                                 "SETUP_SIGNING)")
            if not self.key_file.is_file():
                raise ValueError(f"--signing-key {self.key_file}: no such file (create one with "
                                 "--new-signing-key FILE, or an empty file for SETUP_SIGNING)")
            self.key = load_key(self.key_file)
            saved = _saved_timestamp(self.key_file)
            if saved:
                start = max(start, saved + int(SAVE_PERIOD * UNITS) + 1)
        for lk in conn.links:
            configure_link(lk, self.key, start)
        self._saved_at = time.monotonic()
        self._reported = 0
        self._last_text = -float("inf")
        self.changes_refused = 0
        conn.subscribe("SETUP_SIGNING", self._on_setup)
        conn.on_flush = self.tick
        conn.on_poll = self.report_refusals
        if self.key is not None:
            log.info("signing on (key from %s): unsigned frames other than HEARTBEAT and "
                     "RADIO_STATUS are dropped", self.key_file)

    @property
    def timestamp(self) -> int:
        """The newest timestamp any link has used or seen."""
        return max(lk.packer.signing.timestamp for lk in self.conn.links)

    @property
    def refused(self) -> int:
        n = 0
        for lk in self.conn.links:      # no generator: read after every poll
            n += lk.rx_refused
        return n

    # -- the clock -----------------------------------------------------------------------------
    def tick(self) -> None:
        """Keep outgoing timestamps at the wall clock; save the timestamp now and then."""
        if self.key is None:
            return
        wall = wall_timestamp()
        for lk in self.conn.links:
            s = lk.packer.signing
            if s.timestamp < wall:
                s.timestamp = wall
        if time.monotonic() - self._saved_at >= SAVE_PERIOD:
            self.save_timestamp()

    def save_timestamp(self) -> None:
        self._saved_at = time.monotonic()
        if self.key_file is None or self.key is None:
            return
        try:
            _write_private(_ts_path(self.key_file), f"{self.timestamp}\n".encode())
        except OSError as exc:
            log.warning("cannot save the signing timestamp beside %s: %s", self.key_file, exc)

    # -- refusals --------------------------------------------------------------------------------
    def report_refusals(self) -> None:
        n = self.refused
        if n == self._reported:
            return
        t = self.now()
        if t - self._last_text < REPORT_PERIOD:
            return
        self._last_text = t
        new, self._reported = n - self._reported, n
        log.warning("signing: refused %d frames (unsigned, another key, replayed or too old); "
                    "%d in all", new, n)
        self.conn.statustext(mavlink.MAV_SEVERITY_WARNING,
                             f"Signing: refused {new} frames ({n} in all)")

    # -- SETUP_SIGNING -----------------------------------------------------------------------------
    def _on_setup(self, msg, link: Link) -> None:
        if not self.conn.is_for_us(msg):
            return
        # The file is the key: vehicles sharing one (a swarm, several processes) agree on it.
        # One without a key reads it again, so that a key another vehicle took from it is
        # this one's too, and this SETUP_SIGNING is a change to it: signed with it, or refused.
        # Armed, nothing is taken (a key now would cut an unsigned ground station off in
        # flight): the refusal comes first.
        reason = "no key change while armed" if self.armed() else None
        if reason is None:
            adopted = self.key is None and self._adopt_file_key()
            if self.key is not None and not (self._signed_now(msg, link) if adopted
                                             else msg.get_signed()):
                reason = "a key change must be signed with the current key"
        if reason is not None:
            self.changes_refused += 1
            log.warning("SETUP_SIGNING from %d/%d refused: %s", msg.get_srcSystem(),
                        msg.get_srcComponent(), reason)
            self.conn.statustext(mavlink.MAV_SEVERITY_WARNING, f"Signing: {reason}", link)
            return
        key = bytes(msg.secret_key)[:32].ljust(32, b"\0")
        off = key == bytes(32) and msg.initial_timestamp == 0
        self.set_key(None if off else key, msg.initial_timestamp)
        self._forget_peers()
        self.conn.statustext(mavlink.MAV_SEVERITY_INFO,
                             "Signing off" if off else "Signing key set", link)

    def _forget_peers(self) -> None:
        """Peers that spoke under the old key (or unsigned) must prove the new one again; the
        one asking now keeps its place, to hear the answer."""
        asker = self.conn.serving
        for lk in self.conn.links:
            kept = lk.peers.get(asker.addr) if asker is not None and asker.link is lk else None
            lk.peers.clear()
            if kept is not None:
                lk.peers[asker.addr] = kept

    @staticmethod
    def _signed_now(msg, link: Link) -> bool:
        """Whether `msg`, parsed while this vehicle had no key (pymavlink then checks no
        signature: get_signed() is False), is signed with the key the link has now, with a
        timestamp it takes (link._Parser.check_signature: a refusal is counted)."""
        frame = msg.get_msgbuf()
        if not (frame[0] == mavlink.PROTOCOL_MARKER_V2 and frame[2] & mavlink.MAVLINK_IFLAG_SIGNED):
            return False
        return link.parser.check_signature(frame, msg.get_srcSystem(), msg.get_srcComponent())

    def _adopt_file_key(self) -> bool:
        """Take the key now in the key file, if another vehicle sharing it wrote one there
        since this one started; whether it did. `msg` came in unchecked (no key then): the
        caller checks its signature against the key taken (_signed_now)."""
        if self.key_file is None:
            return False
        try:
            key = load_key(self.key_file)
        except (OSError, ValueError) as exc:
            log.warning("SETUP_SIGNING: cannot read %s again (%s); judged without a key",
                        self.key_file, exc)
            return False
        if key is None:
            return False
        self.key = key
        start = max(self.timestamp, wall_timestamp())
        for lk in self.conn.links:
            configure_link(lk, key, start)
        self._forget_peers()
        log.info("signing key taken from %s (another vehicle sharing the file set it): "
                 "unsigned frames other than HEARTBEAT and RADIO_STATUS are dropped",
                 self.key_file)
        return True

    def set_key(self, key: bytes | None, timestamp: int = 0) -> None:
        """Use `key` (None: signing off) on every link from now, and keep it in the key file."""
        self.key = key
        start = max(self.timestamp, wall_timestamp(), int(timestamp))
        for lk in self.conn.links:
            configure_link(lk, key, start)
        if self.key_file is None:
            log.warning("signing %s for this run only: start with --signing-key FILE to keep "
                        "the key", "off" if key is None else "key set")
            return
        _write_private(self.key_file, b"" if key is None else key.hex().encode() + b"\n")
        self.save_timestamp()
        log.info("signing %s; written to %s", "off" if key is None else "key set", self.key_file)

    def close(self) -> None:
        self.save_timestamp()

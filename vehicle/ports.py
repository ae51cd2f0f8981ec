"""Where instance N of the vehicle listens and sends: the one port layout everything uses.

PX4's `sitl_multiple_run.sh` gives instance N a GCS link bound to 18570+N that sends to 14550,
and an API (offboard) link bound to 14580+N that sends to 14540+N. Uncapped, that layout runs
into itself: instance 10's API link would send to QGroundControl's 14550, and from N = 40 on
14540+N is another instance's API bind port 14580+(N-40). PX4 caps the API remote at 14549 from
N = 10, so its instances from 10 on share one port.

Here, instances 0..9 are PX4's exactly (MAVSDK's `udpin://0.0.0.0:14540+N` works as with PX4);
from N = 10 on the API link moves to a block of its own, bound to 30000+N and sending to
40000+N. The GCS link stays PX4's (18570+N, to 14550) for every instance. Up to MAX_INSTANCE
no two ports of any two instances are the same, and none is 14550.

MAVLink system ids are 8 bits: instance N is sysid 1 + N mod 254, so one ground station tells
254 vehicles apart. Instances from 254 on repeat sysids; their GCS links are off unless a
remote is given (`--gcs-remote HOST:PORT`, for one vehicle or for every vehicle of a swarm
alike: gcs_remote() is that rule), and each keeps its own API link.

With `--personality ardupilot` the vehicle also listens as ArduPilot SITL's `-I i` does, on TCP:
SERIAL0 5760+10i, SERIAL1 5762+10i, SERIAL2 5763+10i (`mavproxy.py --master
tcp:127.0.0.1:5760` for instance 0). The three differ modulo 10, so no two instances ever share
a TCP port; TCP and UDP are separate port spaces, so these never meet the UDP layout above
(5760+10i is a number the UDP layout also uses for a few i, e.g. 14540..14589 at i 878..882,
which is harmless). ArduPilot's layout runs out of 16-bit ports at i = 5978 (5763+10i > 65535,
where ArduPilot itself would wrap): from there an instance has no TCP ports (`serial` is
empty) and keeps its UDP links. The PX4 personality opens no TCP port: PX4 SITL has none, and a
user running a real ArduPilot SITL alongside keeps its 5760.
"""
from __future__ import annotations

import errno
import os
import socket
import stat
import tempfile
from dataclasses import dataclass
from pathlib import Path

__all__ = ["InstancePorts", "instance_ports", "sysid_of", "gcs_remote", "LAYOUT",
           "GCS_REMOTE_PORT", "MAX_INSTANCE", "DISTINCT_SYSIDS", "SERIAL_BASE",
           "MAX_SERIAL_INSTANCE", "bind_error", "lock_dir", "lock_port"]

GCS_REMOTE_PORT = 14550      # QGroundControl listens here
PX4_INSTANCES = 10           # 0..9 keep PX4's API ports
HIGH_API_BIND, HIGH_API_REMOTE = 30000, 40000
MAX_INSTANCE = 9999
DISTINCT_SYSIDS = 254        # 1..254; 255 is the usual ground station
SERIAL_BASE = 5760           # ArduPilot SITL: SERIAL0 TCP 5760+10i, SERIAL1/2 5762/5763+10i
_SERIAL_OFFSETS = (0, 2, 3)
MAX_SERIAL_INSTANCE = (65535 - SERIAL_BASE - _SERIAL_OFFSETS[-1]) // 10     # 5977


@dataclass(frozen=True)
class InstancePorts:
    """UDP ports of one instance on loopback: its two bind ports and its API client's port."""

    gcs_bind: int
    api_bind: int
    api_remote: int        # where a MAVSDK/pymavlink client of this instance listens
    gcs_remote: int = GCS_REMOTE_PORT
    # TCP SERIAL0..2 as ArduPilot SITL (opened by the ardupilot personality only); () when
    # the instance is past MAX_SERIAL_INSTANCE
    serial: tuple[int, ...] = ()

    @property
    def own(self) -> tuple[int, int, int]:
        """The ports this instance and its API client bind (what must be free to start it)."""
        return self.gcs_bind, self.api_bind, self.api_remote


def instance_ports(n: int) -> InstancePorts:
    """The ports of instance n (0 <= n <= MAX_INSTANCE)."""
    if not 0 <= n <= MAX_INSTANCE:
        raise ValueError(f"instance {n}: use 0..{MAX_INSTANCE}")
    serial = tuple(SERIAL_BASE + 10 * n + k for k in _SERIAL_OFFSETS) \
        if n <= MAX_SERIAL_INSTANCE else ()
    if n < PX4_INSTANCES:
        return InstancePorts(18570 + n, 14580 + n, 14540 + n, serial=serial)
    return InstancePorts(18570 + n, HIGH_API_BIND + n, HIGH_API_REMOTE + n, serial=serial)


def sysid_of(n: int) -> int:
    """MAVLink system id of instance n: 1 + n for the first 254, then repeating."""
    return 1 + n % DISTINCT_SYSIDS


class _Layout:
    """The GCS remote no one gave: the layout's (see gcs_remote)."""

    def __repr__(self) -> str:
        return f"127.0.0.1:{GCS_REMOTE_PORT}, off from instance {DISTINCT_SYSIDS}"


LAYOUT = _Layout()


def gcs_remote(n: int, given=LAYOUT) -> tuple[str, int] | None:
    """Where instance n's GCS link sends until a client talks to it: `given` when one was
    given (None: off), else QGroundControl's 127.0.0.1:14550 for the instances with a sysid
    of their own, and off from DISTINCT_SYSIDS on (a second vehicle of the same sysid on one
    ground station would be read as the first)."""
    if given is not LAYOUT:
        return given
    return ("127.0.0.1", GCS_REMOTE_PORT) if n < DISTINCT_SYSIDS else None


# --- bind probe ----------------------------------------------------------------------------

def bind_error(kind: int, host: str, port: int) -> OSError | None:
    """Why a socket of `kind` (socket.SOCK_DGRAM for the UDP links, SOCK_STREAM for the TCP
    SERIAL ports) cannot bind (host, port) now, or None if it can; the socket is closed again.
    A TCP socket sets SO_REUSEADDR first, as the vehicle's TCP server does (tcp_link.py), so a
    closed connection's TIME_WAIT does not hold the port. The one probe the swarm's taken-port
    check and the ground tools' free_instance use."""
    with socket.socket(socket.AF_INET, kind) as sock:
        try:
            if kind == socket.SOCK_STREAM:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.bind((host, port))
        except OSError as exc:
            return exc
    return None


# --- port locks ----------------------------------------------------------------------------
# Processes that pick instances (the pytest plugin's reserve_instance) hold a flock on a file
# per port, so that two never pick the same one. The files are per user: one directory shared
# by every user was made 0755 by the first, whose 0644 files no other user could open, so for
# them every instance counted as taken; a world-writable one would let any user hold, replace
# or pre-create another's locks. Between users the bind probe alone decides, as it does for
# any vehicle not started by a picker.

def lock_dir() -> Path:
    """This user's directory of port lock files: <tmp>/fosmc-sitl-ports-<uid> (mode 0700)."""
    uid = os.getuid() if hasattr(os, "getuid") else 0
    return Path(tempfile.gettempdir()) / f"fosmc-sitl-ports-{uid}"


def lock_port(name: str, directory: str | Path | None = None):
    """An open, exclusively flock-ed file for port `name` ("udp-14541") in `directory` (default
    lock_dir()), or None if another process holds it. PermissionError, in one line, if this user
    cannot make or open the lock file (the directory is not its own, not writable, or another
    user made a file of its name in a shared /tmp)."""
    try:
        import fcntl
    except ImportError:         # no flock (Windows): the bind probe alone decides
        return open(os.devnull, "rb")
    d = lock_dir() if directory is None else Path(directory)
    uid = os.getuid()
    try:
        d.mkdir(mode=0o700, parents=True, exist_ok=True)
        st = os.lstat(d)
        if directory is None and (not stat.S_ISDIR(st.st_mode) or st.st_uid != uid):
            raise PermissionError(errno.EACCES, f"not a directory of uid {uid} (owner "
                                  f"{st.st_uid}, mode {stat.filemode(st.st_mode)})")
        fd = os.open(d / f"{name}.lock", os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0),
                     0o600)
    except OSError as exc:      # not ours, not writable, or a file where it should be
        raise PermissionError(f"cannot lock port {name} in {d}: {exc.strerror or exc} (this "
                              f"process is uid {uid}); each user locks in a directory of "
                              f"their own, {lock_dir()}: remove or fix that one, or set "
                              "TMPDIR to a directory of yours") from None
    f = os.fdopen(fd, "r+b")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:             # held by another process: the port is taken
        f.close()
        return None
    return f

"""pytest plugin `fosmc` (installed with the package): simulated vehicles for your own tests.

    def test_takeoff(sitl):
        v = sitl(params={"MIS_TAKEOFF_ALT": 3.0}, state="hovering")
        north, east, down = v.link.position_ned()      # v.link: a connected GroundLink
        assert abs(-down - 3.0) < 0.3

`sitl(...)` starts a `python -m vehicle` process and returns it ready (a `Sitl`); `sitl_vehicle`
is one ready vehicle with the command-line defaults (`--sitl-speedup`, `--sitl-alpha`,
`--sitl-personality`, `--sitl-keep-logs DIR`). Every vehicle a test started is stopped when the
test ends, whether it passed, failed or was interrupted; a failed test's report names the
vehicle's .tlog and onboard log.

Ports: each vehicle is an instance N in 10..253, its ports laid out by vehicle/ports.py (GCS
link 18570+N, API link 30000+N sending to 40000+N: PX4's layout is kept for 0..9; TCP 5760/5762/5763+10N for the
ardupilot personality). N is taken only when all these ports can be bound now (so a vehicle you
left running, or an ArduPilot SITL started with -I N, is avoided) and after this process holds
a lock file for each port (so parallel pytest processes, pytest-xdist
workers included, never pick the same one).
"""
from __future__ import annotations

import atexit
import os
import random
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pymavlink import mavutil

from vehicle.logs import RAW_SUFFIXES
from vehicle.personality import PERSONALITIES as _VEHICLE_PERSONALITIES
from vehicle.ports import DISTINCT_SYSIDS, sysid_of
from vehicle.ports import instance_ports as _layout
from vehicle.ports import lock_port as _port_lock

from .children import spawn
from .link import (GroundError, GroundLink, PX4_MODES, VehicleExited, instance_ports_free,
                   mavlink)

__all__ = ["Sitl", "SitlError", "Reservation", "reserve_instance", "reserve_instances",
           "check_personality",
           "launch", "attach", "PERSONALITIES", "STATES"]

PERSONALITIES = tuple(_VEHICLE_PERSONALITIES)    # fosmc-sitl --personality: px4, ardupilot
STATES = ("landed", "hovering")

# Instance numbers handed out: 10..253 (sysid 11..254, distinct; 0..9 are left to the user's
# own PX4-style vehicles).
INSTANCES = range(10, DISTINCT_SYSIDS)

# Wall-clock safety limits; the conditions themselves are about the vehicle's own clock.
READY_WALL_S = 180.0        # the first start after a change to the science compiles for 10-20 s
HOVER_SIM_S = 60.0          # simulated seconds from the takeoff command to a steady hover
HOVER_WALL_S = 300.0
HOVER_TOL_M = 0.1           # |altitude - MIS_TAKEOFF_ALT| (m) and |vz| (m/s) for "holding"
CONSOLE_LINES = 5           # of a vehicle's console in the error when its process exited

_LOCK_DIR: Path | None = None      # the lock files' directory: None for vehicle.ports.lock_dir()


class SitlError(RuntimeError):
    """A simulated vehicle could not be started or brought to the state asked for."""


def check_personality(name: str) -> str:
    """`name` if the vehicle can take that personality, else ValueError saying what can."""
    if name in PERSONALITIES:
        return name
    raise ValueError(f"personality {name!r} unknown; available: {', '.join(PERSONALITIES)}")


# --- ports ------------------------------------------------------------------------------

def instance_ports(instance: int) -> tuple[int, int, int]:
    """The three loopback UDP ports of instance N: GCS bind, API bind, API client."""
    return _layout(instance).own


def _locked_ports(instance: int) -> list[str]:
    """The lock names of every port instance N may listen on: its UDP ports and the TCP SERIAL
    ports of the ardupilot personality."""
    p = _layout(instance)
    return [f"udp-{port}" for port in p.own] + [f"tcp-{port}" for port in p.serial]


class Reservation:
    """Lock files on the three ports of one instance, held until release() (or process exit:
    the kernel drops flock locks with the process, so a crashed run leaves nothing held)."""

    def __init__(self, instance: int, files: list):
        self.instance = instance
        self._files = files

    def release(self) -> None:
        for f in self._files:
            f.close()
        self._files = []


def _lock_port(name: str):
    """An open, exclusively flock-ed file for port `name` ("udp-14541"), or None if another
    process holds it; SitlError if this user cannot lock at all (vehicle.ports.lock_port: the
    files are per user)."""
    try:
        return _port_lock(name, _LOCK_DIR)
    except PermissionError as exc:
        raise SitlError(str(exc)) from None


def reserve_instance(candidates=None) -> Reservation:
    """Reserve an instance N (from `candidates`, default 11..199, tried in an order of this
    process's own) whose three ports no pytest process holds and that can be bound now.

    Locks are per port, so that a user's own layout (explicit ports) is respected too."""
    return reserve_instances(1, candidates)


def reserve_instances(count: int, candidates=None) -> Reservation:
    """Reserve `count` consecutive instances N..N+count-1 (for a `--count` swarm), N from
    `candidates`; `.instance` is the first."""
    order = list(INSTANCES if candidates is None else candidates)
    if count > 1:
        order = [n for n in order if n + count - 1 <= INSTANCES[-1] or candidates is not None]
    random.Random(os.getpid() ^ time.monotonic_ns()).shuffle(order)
    for n in order:
        files = []
        ports = [p for k in range(count) for p in _locked_ports(n + k)]
        for port in ports:
            f = _lock_port(port)
            if f is None:
                break
            files.append(f)
        res = Reservation(n, files)
        if len(files) == len(ports) and all(instance_ports_free(n + k) for k in range(count)):
            return res
        res.release()
    what = "free vehicle instance" if count == 1 else f"{count} free consecutive instances"
    raise SitlError(f"no {what} among {len(order)} candidates (their ports in use or locked)")


# --- one vehicle process ----------------------------------------------------------------

_live: list["Sitl"] = []


@atexit.register
def _stop_all() -> None:
    for v in list(_live):
        v.stop()


class Sitl:
    """One simulated vehicle process on loopback, PX4-style instance `instance`.

    Connect your own client to `pymavlink_url`, `mavsdk_url` or `mavproxy_master` (its API
    link, as for PX4 SITL); `link` is a GroundLink of the plugin's own on the vehicle's GCS
    link, so it never competes with yours for the API port.
    """

    def __init__(self, *, speedup: float | str = 10, alpha: float | None = None,
                 params: dict[str, float] | None = None, personality: str = "px4",
                 log_dir: str | Path | None = None, args: tuple[str, ...] = (),
                 console: str | Path | None = None, reservation: Reservation | None = None):
        check_personality(personality)
        self.personality = personality
        self.speedup = str(speedup)
        self.alpha = alpha
        self.params = {}
        for name, value in (params or {}).items():
            try:
                self.params[str(name)] = float(value)
            except (TypeError, ValueError):
                raise ValueError(f"params[{name!r}] = {value!r}: expected a number") from None
        self.log_dir = Path(log_dir) if log_dir is not None else None
        self.args = tuple(str(a) for a in args)
        self._reservation = reservation or reserve_instance()
        self.instance = self._reservation.instance
        self.sysid = sysid_of(self.instance)
        self.gcs_port, self.api_port, self.client_port = instance_ports(self.instance)
        self.console = Path(console) if console is not None else None
        self.proc: subprocess.Popen | None = None
        self._link: GroundLink | None = None
        self._listener = None
        self._out = None
        self._stopped = False

    # --- addresses a user's own client takes ---
    @property
    def pymavlink_url(self) -> str:
        return f"udpin:127.0.0.1:{self.client_port}"

    @property
    def mavproxy_master(self) -> str:
        return f"udpin:127.0.0.1:{self.client_port}"

    @property
    def mavsdk_url(self) -> str:
        return f"udpin://0.0.0.0:{self.client_port}"

    def command_line(self) -> list[str]:
        cmd = [sys.executable, "-m", "vehicle", "--instance", str(self.instance),
               "--speedup", self.speedup, "--gcs-remote", "off",
               "--personality", self.personality]
        if self.alpha is not None:
            cmd += ["--alpha", str(self.alpha)]
        for name, value in self.params.items():
            cmd += ["--param", f"{name}={value!r}"]
        if self.log_dir is not None:
            cmd += ["--log-dir", str(self.log_dir)]
        return cmd + list(self.args)

    def start(self, listen: bool = False) -> "Sitl":
        """Spawn the process (not yet ready: see wait_ready). listen: first bind a listener on
        the API client port for wait_ready, so the vehicle's first heartbeats are not lost."""
        if listen:
            self._listener = mavutil.mavlink_connection(self.pymavlink_url)
        if self.console is not None:
            self.console.parent.mkdir(parents=True, exist_ok=True)
            self._out = open(self.console, "wb")
        self.started = time.monotonic()
        # Its own session keeps a terminal's Ctrl-C for pytest, which then stops the vehicle
        # itself (logs packed); children.spawn: even a SIGKILLed pytest leaves none behind.
        self.proc = spawn(self.command_line(), stdout=self._out or subprocess.DEVNULL,
                          stderr=subprocess.STDOUT, start_new_session=True)
        _live.append(self)
        return self

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def console_text(self, tail: int = 4000) -> str:
        if self.console is None or not self.console.exists():
            return ""
        if self._out is not None and not self._out.closed:
            self._out.flush()
        return self.console.read_text(errors="replace")[-tail:]

    def wait_ready(self, recv=None, wall: float = READY_WALL_S):
        """Return the vehicle's first HEARTBEAT whose system_status is past MAV_STATE_BOOT (its
        flying loop runs). `recv(timeout)` gives the next message from a client of the caller;
        by default the listener of start(listen=True), closed afterwards to leave the API port
        to the user, and then `link` is connected. Wall-bounded: nothing simulated runs yet."""
        own = recv is None
        if own:
            if self._listener is None:
                raise SitlError("wait_ready() without recv needs start(listen=True)")
            recv = lambda t: self._listener.recv_match(type="HEARTBEAT", blocking=True, timeout=t)
        try:
            hb = self._wait_heartbeat(recv, wall, lambda m: m.system_status != mavlink.MAV_STATE_BOOT)
        finally:
            if own:
                self._listener.close()
                self._listener = None
        if own:     # the GCS link answers once our first heartbeat reached it
            self._wait_heartbeat(self.link.poll, 10.0, lambda m: True)
        return hb

    def _wait_heartbeat(self, recv, wall: float, ok):
        deadline = time.monotonic() + wall
        while time.monotonic() < deadline:
            m = recv(0.5)
            if m is not None and m.get_type() == "HEARTBEAT" and m.get_srcSystem() == self.sysid \
                    and ok(m):
                return m
            if not self.alive():
                break
        what = "exited" if not self.alive() else f"not ready after {wall:.0f} s"
        raise SitlError(f"vehicle instance {self.instance} {what}; console:\n{self.console_text()}")

    @property
    def link(self) -> GroundLink:
        """A GroundLink (sysid 255, heartbeating) on this vehicle's GCS link, opened on first use.
        Every wait on it fails at once (VehicleExited: "vehicle instance N exited (signal 9)"
        and the console's last lines) when the vehicle process has exited."""
        if self._link is None:
            self._link = GroundLink.connect(f"udpout:127.0.0.1:{self.gcs_port}")
            if self.proc is not None:
                self._link.watch(self.proc, self.console, f"vehicle instance {self.instance}",
                                 lines=CONSOLE_LINES)
            # Answer to this vehicle only, even before its first heartbeat arrives.
            self._link.target = (self.sysid, 1)
            self._link.conn.target_system, self._link.conn.target_component = self._link.target
        return self._link

    # --- states ---
    def hover(self, sim_timeout: float = HOVER_SIM_S, wall: float = HOVER_WALL_S) -> None:
        """Arm, take off to MIS_TAKEOFF_ALT and return once the vehicle holds there (LOITER,
        altitude within HOVER_TOL_M, vertical speed below HOVER_TOL_M per s), by its telemetry."""
        gl = self.link
        gl.wait_health(timeout=wall)
        alt = self.params.get("MIS_TAKEOFF_ALT")
        if alt is None:
            alt = gl.param_get("MIS_TAKEOFF_ALT", timeout=10.0)
        gl.arm()
        gl.takeoff()
        loiter = PX4_MODES["LOITER"]
        ardupilot = self.personality == "ardupilot"

        def in_loiter(custom_mode: int) -> bool:
            if ardupilot:       # ArduCopter's LOITER (vehicle/personality.py)
                return custom_mode == 5
            return ((custom_mode >> 16) & 0xFF, custom_mode >> 24) == loiter

        def holding() -> bool:
            hb, pos = gl.msg("HEARTBEAT"), gl.msg("LOCAL_POSITION_NED")
            return (hb is not None and pos is not None and gl.armed
                    and in_loiter(hb.custom_mode)
                    and abs(-pos.z - alt) < HOVER_TOL_M and abs(pos.vz) < HOVER_TOL_M)

        try:
            gl.wait(holding, wall, f"a hover at {alt} m (LOITER, armed)", sim_timeout=sim_timeout)
        except VehicleExited:
            raise
        except GroundError as exc:
            pos = gl.position_ned()
            raise SitlError(f"vehicle instance {self.instance}: {exc}; mode {gl.mode}, "
                            f"position NED {pos}") from None

    # --- logs ---
    def log_files(self) -> dict[str, Path]:
        """Where this vehicle's logs are: tlog, onboard, events, console. Only those that exist
        are given, and the onboard .npz while the vehicle runs (it packs it when stopped). A
        vehicle that was killed leaves its onboard log unpacked: "onboard" is then its
        STEM.onboard.json and "onboard-data" its .f64 (`fosmc-gcs pack STEM.onboard.json`)."""
        files: dict[str, Path] = {}
        if self.log_dir is not None:
            tlogs = sorted(self.log_dir.glob(f"*_i{self.instance}*.tlog"))
            if tlogs:
                stem = tlogs[-1].with_suffix("")
                files["tlog"] = tlogs[-1]
                npz = stem.with_suffix(".npz")
                raw = [stem.with_name(stem.name + suffix) for suffix in RAW_SUFFIXES]
                if npz.exists() or self.alive():
                    files["onboard"] = npz
                elif raw[0].exists():
                    files["onboard"], files["onboard-data"] = raw
                events = stem.with_suffix(".log")
                if events.exists():
                    files["events"] = events
        if self.console is not None:
            files["console"] = self.console
        return files

    def stop(self, grace: float = 10.0) -> None:
        """SIGTERM the vehicle's process group (the vehicle packs its logs), SIGKILL after
        `grace` s; close the link and free the ports. Safe to call more than once."""
        for conn in (self._link, self._listener):
            if conn is not None:
                conn.close()
        self._link = self._listener = None
        self._stopped = True
        if self.proc is not None:
            _signal_group(self.proc, signal.SIGTERM)
            try:
                self.proc.wait(grace)
            except subprocess.TimeoutExpired:
                _signal_group(self.proc, signal.SIGKILL)
                self.proc.wait(5)
        if self._out is not None:
            self._out.close()
        self._reservation.release()
        if self in _live:
            _live.remove(self)

    def __repr__(self) -> str:
        return f"<Sitl instance {self.instance} sysid {self.sysid} {self.pymavlink_url}>"


def _signal_group(proc: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(proc.pid, sig)        # its own session: the group id is its pid
    except (ProcessLookupError, PermissionError):
        pass
    except AttributeError:              # no process groups (Windows)
        if proc.poll() is None:
            proc.terminate() if sig == signal.SIGTERM else proc.kill()


def launch(*, state: str = "landed", attempts: int = 3, **kw) -> Sitl:
    """Start a vehicle and bring it to `state`; see Sitl for the keywords. Retries on other
    ports if another program bound the probed ones between the probe and the vehicle's bind."""
    if state not in STATES:
        raise ValueError(f"state {state!r}: expected one of {', '.join(STATES)}")
    check_personality(kw.get("personality", "px4"))
    for attempt in range(attempts):
        v = Sitl(**kw)
        try:
            v.start(listen=True)
            v.wait_ready()
            if state == "hovering":
                v.hover()
            return v
        except BaseException as exc:
            # our listener's bind failed, or the vehicle's (it exits saying "cannot bind")
            lost_port = isinstance(exc, OSError) or (isinstance(exc, (SitlError, GroundError)) and
                                                     not v.alive() and
                                                     "cannot bind" in v.console_text())
            v.stop()
            if not lost_port or attempt == attempts - 1:
                raise
    raise AssertionError("unreachable")


# --- pytest hooks and fixtures ----------------------------------------------------------

def pytest_addoption(parser) -> None:
    g = parser.getgroup("fosmc", "fosmc-sitl simulated vehicles (fixtures sitl, sitl_vehicle)")
    g.addoption("--sitl-speedup", default="10", metavar="X|max",
                help="simulated seconds per wall second of every vehicle (default 10)")
    g.addoption("--sitl-alpha", type=float, default=None,
                help="fractional order of the vehicles' plant and controller (vehicle default 0.6)")
    g.addoption("--sitl-personality", default="px4",
                help="autopilot the vehicles act as: px4 (default) or ardupilot")
    g.addoption("--sitl-keep-logs", default=None, metavar="DIR",
                help="write every vehicle's .tlog, onboard log and console to DIR/<test>/ "
                     "(default: the test's tmp_path)")


def pytest_configure(config) -> None:
    try:
        check_personality(config.getoption("sitl_personality"))
    except ValueError as exc:
        raise pytest.UsageError(f"--sitl-personality: {exc}") from None
    alpha = config.getoption("sitl_alpha")
    if alpha is not None and not 0.0 < alpha <= 1.0:
        raise pytest.UsageError(f"--sitl-alpha {alpha}: expected 0 < alpha <= 1")
    speedup = config.getoption("sitl_speedup")
    try:
        ok = speedup == "max" or float(speedup) > 0
    except ValueError:
        ok = False
    if not ok:
        raise pytest.UsageError(f"--sitl-speedup {speedup!r}: expected a number > 0 or 'max'")
    keep = config.getoption("sitl_keep_logs")
    if keep is not None:        # checked once here, not as a traceback in every test
        try:
            Path(keep).mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise pytest.UsageError(f"--sitl-keep-logs {keep}: "
                                    f"{exc.strerror or exc}: expected a directory") from None


_VEHICLES = pytest.StashKey[list]()


def attach(node, vehicle: Sitl) -> None:
    """Name `vehicle`'s logs in the report of test `node` (a pytest item) if it fails."""
    node.stash.setdefault(_VEHICLES, []).append(vehicle)


def _test_dir(request, tmp_path: Path) -> Path:
    keep = request.config.getoption("sitl_keep_logs")
    if keep is None:
        return tmp_path
    name = re.sub(r"[^\w.-]+", "_", request.node.nodeid).strip("_")[:150]
    return Path(keep).resolve() / name


@pytest.fixture
def sitl(request, tmp_path):
    """Factory of started vehicles: `sitl(speedup=10, params={...}, personality="px4",
    state="landed", log_dir=None, alpha=None, args=())` returns a ready `Sitl`. Defaults come
    from --sitl-speedup / --sitl-alpha / --sitl-personality; logs go to log_dir, else to
    --sitl-keep-logs DIR/<test>/sitl-K, else tmp_path/sitl-K. All are stopped after the test."""
    cfg = request.config
    vehicles: list[Sitl] = []
    base = _test_dir(request, tmp_path)

    def start(speedup=None, params=None, personality=None, state="landed", log_dir=None,
              alpha=None, args=()):
        k = len(vehicles)
        log_dir = Path(log_dir) if log_dir is not None else base / f"sitl-{k}"
        v = launch(speedup=cfg.getoption("sitl_speedup") if speedup is None else speedup,
                   alpha=cfg.getoption("sitl_alpha") if alpha is None else alpha,
                   params=params, state=state, log_dir=log_dir, args=args,
                   personality=cfg.getoption("sitl_personality") if personality is None
                   else personality,
                   console=log_dir / "console.txt")
        vehicles.append(v)
        attach(request.node, v)
        return v

    try:
        yield start
    finally:
        for v in vehicles:
            v.stop()


@pytest.fixture
def sitl_vehicle(sitl) -> Sitl:
    """One ready vehicle on the ground, with the --sitl-* options' defaults."""
    return sitl()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    vehicles = item.stash.get(_VEHICLES, None)
    if not vehicles or not report.failed:
        return
    lines = []
    for v in vehicles:
        rc = v.proc.poll() if v.proc is not None else None
        how = "" if rc is None or v._stopped else (f", exited (signal {-rc})" if rc < 0
                                                    else f", exited with code {rc}")
        lines.append(f"vehicle instance {v.instance} (sysid {v.sysid}, {v.pymavlink_url}{how}):")
        files = v.log_files()
        if "tlog" not in files:
            lines.append(f"  no .tlog in {v.log_dir}")
        for what, path in files.items():
            note = "" if path.exists() else "  (written when the vehicle stops)"
            if what == "onboard" and path.name.endswith(RAW_SUFFIXES[0]):
                note = f"  (unpacked: `fosmc-gcs pack {path}` writes the .npz)"
            lines.append(f"  {what:12s} {path}{note}")
            # junitxml reads the report's copy of the item's properties
            report.user_properties.append((f"sitl-{v.instance}-{what}", str(path)))
    report.sections.append(("fosmc-sitl logs", "\n".join(lines)))

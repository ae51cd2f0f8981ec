"""A leader and followers in formation, controlled from the ground through the vehicles' links.

    fly_formation(count=3, shape="line", links=[Radio(100_000), Radio(3_000)]) -> Formation

The leader flies the paper's spiral (shifted to start where it hovers) as OFFBOARD position
setpoints with velocity and acceleration feed-forward, as `fosmc-gcs demo` does, on a clock
that pauses while the ground has not heard the leader (LeaderSchedule). Each follower's
setpoint is the leader's newest LOCAL_POSITION_NED, as received by the ground, moved into the
follower's frame plus its offset in the formation, with the leader's velocity as feed-forward:
what a ground-side formation controller does. So everything the links do (the rate, which
scales the streams; the latency; the loss) lies between the leader's motion and the followers'
setpoints, twice: the leader's telemetry comes down one radio link, the setpoint goes up another.

All vehicles run in one `fosmc-sitl --count N` process (started here, or already running);
each is served on its own API link. The link conditions are changed at run time, one segment
after another in one flight, by PARAM_SET of MAV_1_RATE, RAD_1_LAT_MS and RAD_1_LOSS_PCT on
every vehicle (vehicle/link.py Radio). The errors are measured afterwards from the onboard logs
(every control period, on the swarm's one clock), not from the telemetry the links degraded.
"""
from __future__ import annotations

import math
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fosmc_sitl.references import spiral_trajectory

from .children import spawn
from .demo import stop_process
from .link import (GroundError, GroundLink, VehicleExited, api_address, instance_ports_free,
                   mavlink)

__all__ = ["SHAPES", "LinkCondition", "FollowerError", "PathError", "Segment", "Formation",
           "formation_offsets", "formation_errors", "leader_clock", "LeaderSchedule",
           "leader_error", "spiral_distance", "fly_formation", "free_block"]

SHAPES = ("line", "v", "circle")
SPIRAL = spiral_trajectory()
ALTITUDE = 1.5         # m, takeoff and the spiral's start height
SETPOINT_WALL = 0.02   # s of wall time between the leader's setpoints (50 Hz, as the demo)
KEEPALIVE_WALL = 0.05  # s of wall time after which a follower's setpoint is sent again
# GCS heartbeats at 10 Hz of wall time: at speedup 10 PX4's 1 Hz would be 0.1 Hz simulated,
# and COM_DL_LOSS_T (10 s simulated) would see a lossy link as lost.
HEARTBEAT_WALL = 0.1
# The leader's spiral runs on the ground's estimate of its clock, held within this many
# simulated s ahead of the newest timestamp received from it (LeaderSchedule). At 3000 B/s and
# 30 % loss ATTITUDE arrives at about 5 Hz simulated: a 1 s gap is 5 losses in a row.
CLOCK_AHEAD = 1.0
HOME_TOLERANCE = 0.05   # m: a home read this close to fosmc-sitl's line layout is on it


@dataclass(frozen=True)
class LinkCondition:
    """What every API link is set to for one segment: rate (B/s), latency (ms), loss (%)."""

    rate: float = 100_000.0
    latency_ms: float = 0.0
    loss_pct: float = 0.0

    @property
    def label(self) -> str:
        return f"{self.rate:.0f} B/s, {self.latency_ms:g} ms, {self.loss_pct:g} %"


@dataclass(frozen=True)
class PathError:
    """A follower's 3-D distance from its formation point, or the leader's from its spiral,
    over a segment's measured part."""

    rms: float    # m
    max: float


FollowerError = PathError


@dataclass
class Segment:
    condition: LinkCondition
    t0: float     # s of simulated time (time_boot), the measured window
    t1: float
    errors: list[FollowerError] = field(default_factory=list)
    leader: PathError | None = None   # from its spiral; None when it flies a plan


@dataclass
class Formation:
    shape: str
    spacing: float
    alpha: float
    offsets: list[tuple[float, float, float]]   # ENU, m, of each follower from the leader
    segments: list[Segment]
    paths: list[np.ndarray]                     # (t, east, north, up) per vehicle, common frame
    wall_seconds: float
    schedule: np.ndarray | None = None          # (clock s, spiral tau s) of each setpoint sent
    paused: float = 0.0                         # s the spiral waited for the ground's clock
    unmeasured: list[LinkCondition] = field(default_factory=list)   # after the plan ended
    ended: str = ""                             # why they were not measured


def formation_offsets(shape: str, followers: int, spacing: float) -> list[tuple[float, float, float]]:
    """ENU offsets from the leader: `line` eastwards (where the swarm's homes are, so it starts
    in formation), `v` behind the leader on both sides, `circle` around it at radius spacing."""
    if shape == "line":
        return [(spacing * k, 0.0, 0.0) for k in range(1, followers + 1)]
    if shape == "v":
        return [((1 if k % 2 else -1) * spacing * ((k + 1) // 2), -spacing * ((k + 1) // 2), 0.0)
                for k in range(1, followers + 1)]
    if shape == "circle":
        return [(spacing * math.cos(2 * math.pi * k / followers),
                 spacing * math.sin(2 * math.pi * k / followers), 0.0) for k in range(followers)]
    raise GroundError(f"formation {shape!r}: use one of {', '.join(SHAPES)}")


MAX_VEHICLES = 200   # a formation's instances are looked for in 0..199


def free_block(count: int, first: int = 0, last: int = MAX_VEHICLES - 1) -> int:
    """The lowest instance N with N..N+count-1 all free (gcs_tools.link.instance_ports_free)."""
    for n in range(first, last - count + 2):
        if all(instance_ports_free(n + k) for k in range(count)):
            return n
    raise GroundError(f"no {count} consecutive free vehicle instances in {first}..{last}")


def _leader_enu(tau: float):
    """The spiral moved to start at (0, 0, ALTITUDE): position, velocity and acceleration, ENU
    (the acceleration as feed-forward, as `fosmc-gcs demo` sends it: with the velocity alone
    the vehicle's setpoint filter trails the curve by about a / w^2, 9 mm)."""
    p0 = SPIRAL.position(0.0)
    p = SPIRAL.position(tau)
    ax = (SPIRAL.x, SPIRAL.y, SPIRAL.z)
    vel = tuple(a.slope + a.amplitude * a.omega * math.cos(a.omega * tau + a.phase) for a in ax)
    acc = tuple(-a.amplitude * a.omega**2 * math.sin(a.omega * tau + a.phase) for a in ax)
    pos = (float(p[0] - p0[0]), float(p[1] - p0[1]), float(p[2] - p0[2]) + ALTITUDE)
    return pos, vel, acc


def _ned(v):
    return (v[1], v[0], -v[2])


def leader_clock(estimate: float, newest: float, sent: float, ahead: float = CLOCK_AHEAD) -> float:
    """The ground's clock for the leader's next setpoint (simulated s): its estimate of the
    vehicle's clock now (GroundLink.sim_now: the newest timestamp carried forward at the
    measured speedup), kept within [newest, newest + ahead] of the newest timestamp received,
    and never before the last one used (`sent`)."""
    return max(min(max(estimate, newest), newest + ahead), sent)


class LeaderSchedule:
    """Where on the spiral the leader's next setpoint is: tau (s of spiral) from the ground's
    clock, paused where the leader cannot have flown on.

    Unbounded, the ground's estimate of the leader's clock ran up to 16 s ahead of the vehicle
    and fell 14 s behind it (a loaded machine: the vehicle fell to 4x while the ground carried
    its clock at about 10x, and the ground read no telemetry for seconds, then a backlog), and
    the setpoints jumped metres along the spiral (bench_formation, 2026-12-15). So:
    - held (the estimate more than `ahead` beyond the newest timestamp: the ground has not
      heard the leader for that long), the setpoint stays where the spiral was and is sent
      without feed-forward: the leader waits on its path instead of extrapolating its last
      velocity and acceleration off it;
    - the spiral advances by at most 1.5 x speedup x the wall time since the last setpoint
      (the vehicle cannot have run further), and not at all for the first setpoint after a
      hold; the rest is a pause (`paused`), so the spiral resumes where the leader is."""

    def __init__(self, t0: float, speedup: float, ahead: float = CLOCK_AHEAD):
        self.t0, self.speedup, self.ahead = t0, speedup, ahead   # t0: clock at the start
        self.clock = t0                   # the clock of the last setpoint
        self.wall: float | None = None    # wall s of the last setpoint
        self.paused = 0.0                 # s the spiral waited
        self.held = False
        self.sent: list[tuple[float, float]] = []   # (clock, tau) of every setpoint

    def next(self, estimate: float, newest: float, wall: float) -> tuple[float, bool]:
        """(tau, held) for a setpoint sent now: the ground's estimate of the vehicle's clock,
        the newest timestamp it received from it, and the wall clock (s)."""
        c = leader_clock(estimate, newest, self.clock, self.ahead)
        step = c - self.clock
        if self.held:
            self.paused += step
        elif self.wall is not None:
            self.paused += max(0.0, step - 1.5 * self.speedup * (wall - self.wall))
        self.held = estimate > newest + self.ahead
        self.clock, self.wall = c, wall
        tau = max(c - self.t0 - self.paused, 0.0)
        self.sent.append((c, tau))
        return tau, self.held


class _Ground:
    """The ground controller: every link polled, the leader's and followers' setpoints sent
    from one tick that every link's poll runs (so a wait on one vehicle keeps all flying)."""

    def __init__(self, links: list[GroundLink], homes: list[tuple[float, float]], offsets):
        self.links, self.homes, self.offsets = links, homes, offsets   # homes: (east, north)
        self.leader: LeaderSchedule | None = None   # the spiral's; None: hover
        self.following = False
        self.leader_offboard = True              # False: the leader flies its own mission
        self._busy = False
        self._last_leader = 0.0
        self._last_follow = [0.0] * (len(links) - 1)
        self._relayed = [None] * (len(links) - 1)
        self._last_hb = [0.0] * len(links)
        self.seen: list[list] = [[] for _ in links]   # (t, east, north, up) as received
        for gl in links:
            gl.streaming(self.tick)

    def tick(self) -> None:
        # Sends only: a link waiting for a COMMAND_ACK or PARAM_VALUE reads its own messages
        # (polling it here would swallow them); the others are read by `wait`.
        if not self._busy:
            self._busy = True
            try:
                self._send()
            finally:
                self._busy = False

    def _send(self) -> None:
        now = time.monotonic()
        for k, gl in enumerate(self.links):
            # every link's GCS heartbeat, also while another link waits for an answer
            if now - self._last_hb[k] >= HEARTBEAT_WALL:
                self._last_hb[k] = now
                gl.conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                                           0, 0, mavlink.MAV_STATE_ACTIVE)
        leader = self.links[0]
        if self.leader_offboard and now - self._last_leader >= SETPOINT_WALL and \
                leader.target is not None:
            self._last_leader = now
            still = (0.0, 0.0, 0.0)
            if self.leader is None:
                pos, vel, acc = (0.0, 0.0, ALTITUDE), still, still
            else:
                tau, held = self.leader.next(leader.sim_now(), leader.sim_time(), now)
                pos, vel, acc = _leader_enu(tau)
                if held:
                    vel = acc = still
            leader.send_position_target(*_ned(pos), math.pi / 2, _ned(vel), _ned(acc))
        seen = leader.msg("LOCAL_POSITION_NED", fresh=False)    # a tick only sends
        for k, gl in enumerate(self.links[1:]):
            if gl.target is None:
                continue
            fresh = seen is not None and seen is not self._relayed[k]
            if not fresh and now - self._last_follow[k] < KEEPALIVE_WALL:
                continue
            self._last_follow[k] = now
            self._relayed[k] = seen
            de = self.homes[0][0] - self.homes[k + 1][0]   # leader's frame -> follower's
            dn = self.homes[0][1] - self.homes[k + 1][1]
            oe, on, ou = self.offsets[k]
            vel = (0.0, 0.0, 0.0)
            if not self.following:
                n, e, d = 0.0, 0.0, -ALTITUDE        # hover over its own home
            elif seen is None:
                n, e, d = on + dn, oe + de, -ALTITUDE - ou   # the formation point of a hover
            else:
                n, e, d = seen.x + dn + on, seen.y + de + oe, seen.z - ou
                if fresh:       # a repeated old sample with its velocity would pull away
                    vel = (seen.vx, seen.vy, seen.vz)
            gl.send_position_target(n, e, d, math.pi / 2, vel)

    def wait(self, predicate, timeout: float, what: str) -> None:
        end = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > end:
                raise GroundError(f"timed out waiting for {what}")
            for k, gl in enumerate(self.links):   # what waits on every link, briefly each
                for _ in range(64):
                    m = gl.poll(timeout=2e-4)
                    if m is None:
                        break
                    if m.get_type() == "LOCAL_POSITION_NED":
                        self.seen[k].append((m.time_boot_ms / 1000.0, m.y + self.homes[k][0],
                                             m.x + self.homes[k][1], -m.z))

    def sim_now(self) -> float:
        return self.links[0].sim_now()


def _airborne(gl: GroundLink) -> bool:
    gl.msg("HEARTBEAT")     # take in what is queued
    return gl.armed and gl.landed_state != mavlink.MAV_LANDED_STATE_ON_GROUND


def connected_homes(links: list[GroundLink], spacing: float,
                    tolerance: float = HOME_TOLERANCE) -> list[tuple[float, float]]:
    """(east, north) m of each vehicle's home from the leader's (links[0]), read from their
    HOME_POSITION: a swarm started with another --spacing, or with --grid, is flown and
    measured where it is. Homes within `tolerance` of fosmc-sitl's line `spacing` apart are
    taken as that line: HOME_POSITION's 1e-7 degrees are up to 1.1 cm."""
    from .fly import global_to_ned, home_of
    read = [home_of(gl) for gl in links]
    homes = []
    for k, (lat, lon, _) in enumerate(read):
        n, e, _ = global_to_ned(read[0], lat, lon, 0.0)
        line = (spacing * k, 0.0)
        homes.append(line if math.dist((e, n), line) <= tolerance else (e, n))
    return homes


def _start_swarm(first: int, count: int, speedup: float, alpha: float, spacing: float,
                 log_dir: Path, out, of_loss: float, key_file=None):
    cmd = [sys.executable, "-m", "vehicle", "--instance", str(first), "--count", str(count),
           "--speedup", str(speedup), "--alpha", str(alpha), "--spacing", str(spacing),
           "--gcs-remote", "off", "--log-dir", str(log_dir),
           "--param", f"COM_OF_LOSS_T={of_loss}", "--param", f"MIS_TAKEOFF_ALT={ALTITUDE}"]
    if key_file is not None:
        cmd += ["--signing-key", str(key_file)]
    return spawn(cmd, stdout=out, stderr=subprocess.STDOUT)


_INT_PARAMS = {"MAV_1_RATE"}     # INT32 on the vehicle: encoded by GroundLink.param_encode


def _set_links(links: list[GroundLink], c: LinkCondition) -> None:
    """PARAM_SET on every vehicle, sent again until its PARAM_VALUE shows the value: on a lossy
    link a set or its answer may be lost (at 50 % each way 3 of 4 tries fail)."""
    for gl in links:
        for name, value in (("MAV_1_RATE", c.rate), ("RAD_1_LAT_MS", c.latency_ms),
                            ("RAD_1_LOSS_PCT", c.loss_pct)):
            kind = mavlink.MAV_PARAM_TYPE_INT32 if name in _INT_PARAMS \
                else mavlink.MAV_PARAM_TYPE_REAL32
            raw = gl.param_encode(value, kind)
            for _ in range(200):
                gl.drain()
                gl.conn.mav.param_set_send(*gl.target, name.encode(), raw, kind)
                try:
                    m = gl.wait_message("PARAM_VALUE", 0.1, condition=lambda m, n=name:
                                        m.param_id == n)
                except GroundError:
                    continue
                if gl.param_value(m) == float(int(value) if name in _INT_PARAMS else value):
                    break
            else:
                raise GroundError(f"{name} = {value:g} was not confirmed by sysid "
                                  f"{gl.target[0]} after 200 tries")


def _load_paths(log_dir: Path, first: int, count: int, homes: list[tuple[float, float]]):
    paths = []
    for k in range(count):
        files = sorted(log_dir.glob(f"*_i{first + k}.npz"))
        if not files:
            raise GroundError(f"vehicle instance {first + k} left no onboard log in {log_dir}")
        d = np.load(files[-1])
        paths.append(np.column_stack([d["time_boot"], d["x"] + homes[k][0], d["y"] + homes[k][1],
                                      d["z"]]))
    return paths


def spiral_distance(path: np.ndarray, schedule: np.ndarray, behind: float = 2.5,
                    ahead: float = 0.5) -> np.ndarray:
    """The leader's distance (m) from the spiral's path at each sample of path (t, east,
    north, up): from the nearest point of the curve within `behind`..`ahead` s of where the
    setpoints sent at that time were on it (schedule: (clock, tau) rows, LeaderSchedule.sent),
    sampled every ms (0.45 mm apart at its top speed). A path error, not a schedule error: a
    leader running late on the curve (its setpoints delayed by the link) is on it."""
    taus = np.arange(-behind, ahead + 5e-4, 1e-3)
    p0 = SPIRAL.position(0.0) - np.array([0.0, 0.0, ALTITUDE])
    centre = np.interp(path[:, 0], schedule[:, 0], schedule[:, 1])
    out = np.empty(len(path))
    for i in range(0, len(path), 256):    # 256 x 3001 points at a time
        tau = np.maximum(centre[i:i + 256, None] + taus, 0.0)
        curve = SPIRAL.position(tau) - p0
        out[i:i + 256] = np.linalg.norm(curve - path[i:i + 256, None, 1:], axis=2).min(axis=1)
    return out


def leader_error(path: np.ndarray, schedule: np.ndarray, t0: float, t1: float) -> PathError:
    """RMS and max of the leader's distance from its spiral's path (spiral_distance) over
    [t0, t1]."""
    sel = (path[:, 0] >= t0) & (path[:, 0] <= t1)
    err = spiral_distance(path[sel], schedule)
    return PathError(float(np.sqrt(np.mean(err**2))), float(err.max()))


def formation_errors(paths, offsets, t0: float, t1: float) -> list[FollowerError]:
    """RMS and max distance of each follower from its formation point over [t0, t1]."""
    lead = paths[0]
    sel = (lead[:, 0] >= t0) & (lead[:, 0] <= t1)
    t = lead[sel, 0]
    out = []
    for k, path in enumerate(paths[1:]):
        want = lead[sel, 1:] + np.asarray(offsets[k])
        have = np.column_stack([np.interp(t, path[:, 0], path[:, j]) for j in (1, 2, 3)])
        err = np.linalg.norm(have - want, axis=1)
        out.append(FollowerError(float(np.sqrt(np.mean(err**2))), float(err.max())))
    return out


def fly_formation(count: int = 3, shape: str = "line", spacing: float = 3.0,
                  conditions=(LinkCondition(),), segment: float = 20.0, settle: float = 5.0,
                  alpha: float = 0.6, speedup: float = 10.0, instance: int | None = None,
                  connect: bool = False, work_dir=None, timeout: float = 240.0,
                  progress=None, plan: str | Path | None = None,
                  wait: float = 10.0, signing_key: bytes | None = None,
                  key_file: str | Path | None = None, links_out: list | None = None) -> Formation:
    """Fly one formation; for each link condition a segment of `segment` simulated s whose
    first `settle` s are not measured (the followers take up the new condition).

    connect: use a running `fosmc-sitl --count count --instance instance --spacing spacing`;
    its onboard logs are not at hand, so the errors are then computed from the positions the
    ground received (LOCAL_POSITION_NED, stamped by the vehicles), which the links thin out.
    Otherwise the swarm is started here and the errors come from its onboard logs.
    wait: with connect, wall s for each vehicle's first heartbeat (`fly --wait`); a swarm
    started here is waited for up to `timeout` (a first run compiles its loop).
    plan: the leader flies this mission (.plan, .yaml, .json) in AUTO.MISSION instead of the
    spiral; the segments run while it flies (a mission that lands early ends the measurement:
    give it enough waypoints for len(conditions) x segment simulated seconds).
    signing_key: the swarm's 32-byte MAVLink 2 key (every link signs with it); key_file: the
    file it came from, the --signing-key of a swarm started here. links_out: a list the
    GroundLinks are put in (a caller's error hint reads them)."""
    if count < 2:
        raise GroundError(f"--count {count}: a formation needs a leader and a follower (2+)")
    if not (math.isfinite(segment) and segment > settle >= 0.0):
        # checked before any vehicle starts: an empty measured window fails only at the end
        raise ValueError(f"segment {segment:g} s: its first {settle:g} s are not measured; "
                         f"use more than {settle:g} s")
    offsets = formation_offsets(shape, count - 1, spacing)
    say = progress or (lambda s: None)
    wall0 = time.monotonic()
    work = Path(work_dir) if work_dir else Path(tempfile.mkdtemp(prefix="fosmc-formation-"))
    work.mkdir(parents=True, exist_ok=True)
    first = (instance if instance is not None else 0) if connect else (
        free_block(count) if instance is None else instance)
    log_dir = work / f"logs-i{first}"
    homes = [(spacing * k, 0.0) for k in range(count)]    # (east, north) as started here
    links = [GroundLink.connect(api_address(first + k), boot_timeout=timeout,
                                heartbeat_period=HEARTBEAT_WALL, signing_key=signing_key)
             for k in range(count)]
    if links_out is not None:
        links_out.extend(links)
    proc, out = None, None
    of_loss = max(2.0, 0.5 * speedup)   # README "At speedup": a wall hiccup is speedup x longer
    if not connect:
        out = open(work / f"swarm-i{first}.txt", "wb")
        proc = _start_swarm(first, count, speedup, alpha, spacing, log_dir, out, of_loss,
                            key_file)
        for gl in links:
            gl.watch(proc, out.name)
    segments = []
    try:
        for k, gl in enumerate(links):
            if connect:
                say(f"waiting for a heartbeat on {api_address(first + k)} "
                    f"(up to --wait {wait:g} s)...")
            gl.wait_heartbeat(timeout=wait if connect else timeout)
        for gl in links:
            gl.wait_health(timeout=timeout)
        if connect:
            homes = connected_homes(links, spacing)
        ground = _Ground(links, homes, offsets)
        for gl in links:
            gl.param_set("COM_OF_LOSS_T", of_loss)
        if plan is not None:
            from .fly import home_of
            from .mission import load_mission, upload
            upload(links[0], load_mission(plan, home_of(links[0])))
            ground.leader_offboard = False
        say(f"{count} vehicles ready (instances {first}..{first + count - 1}); taking off")
        for gl in links:
            gl.arm()
            gl.takeoff()
        ground.wait(lambda: all((gl.position_ned() or (0, 0, 0))[2] < -0.9 * ALTITUDE
                                for gl in links), timeout, "takeoff of every vehicle")
        ground.following = True
        start = ground.sim_now()
        ground.wait(lambda: ground.sim_now() > start + 1.0, timeout, "setpoints streaming")
        for gl in (links if plan is None else links[1:]):
            gl.set_mode("OFFBOARD")
        start = ground.sim_now()
        ground.wait(lambda: ground.sim_now() > start + 3.0, timeout, "the formation to form")
        ground.leader = LeaderSchedule(ground.sim_now() + 0.2, speedup)
        if plan is not None:
            links[0].set_mode("MISSION")
        unmeasured, ended = [], ""
        for i, c in enumerate(conditions):
            _set_links(links, c)
            t_set = ground.sim_now()
            ground.wait(lambda: ground.sim_now() >= t_set + segment, timeout, f"segment {c.label}")
            if plan is not None and not _airborne(links[0]):
                unmeasured = list(conditions[i:])
                ended = (f"the leader's mission ended (it is on the ground) before segment "
                         f"{c.label} did, at t {t_set + segment:.0f} s")
                say(ended)
                break
            segments.append(Segment(c, t_set + settle, t_set + segment))
            say(f"flew {segment:g} s at {c.label}")
        _set_links(links, LinkCondition())
        for gl in links:
            try:
                gl.land()
            except GroundError:     # a retry after a lost ACK finds it landed: judged below
                pass
        ground.wait(lambda: all(not gl.armed for gl in links), timeout, "landing")
    except VehicleExited:
        raise
    except GroundError as e:
        where = f"; vehicle output in {out.name}" if out is not None else ""
        raise GroundError(f"{e}{where}") from None
    finally:
        for gl in links:
            gl.close()
        if proc is not None:
            stop_process(proc)
            out.close()
        if not work_dir and not any(work.iterdir()):
            work.rmdir()        # --connect writes nothing here: leave no empty folder behind
    if connect:     # no onboard logs to read: the positions the ground received instead
        paths = [np.asarray(p, float).reshape(-1, 4) for p in ground.seen]
    else:
        paths = _load_paths(log_dir, first, count, homes)
    schedule = np.asarray(ground.leader.sent, float).reshape(-1, 2) if plan is None else None
    for s in segments:
        s.errors = formation_errors(paths, offsets, s.t0, s.t1)
        if schedule is not None and len(schedule):
            s.leader = leader_error(paths[0], schedule, s.t0, s.t1)
    return Formation(shape, spacing, alpha, offsets, segments, paths, time.monotonic() - wall0,
                     schedule, ground.leader.paused if plan is None else 0.0, unmeasured, ended)


def report(f: Formation) -> str:
    lines = [f"formation {f.shape}, {len(f.paths)} vehicles, spacing {f.spacing:g} m, FO-SMC "
             f"alpha {f.alpha:g}; errors: 3-D distance of each follower from its point"]
    for s in f.segments:
        cells = "  ".join(f"F{k + 1} rms {e.rms:.3f} max {e.max:.3f}" for k, e in enumerate(s.errors))
        if s.leader is not None:
            cells += f"  leader off its spiral rms {s.leader.rms:.3f} max {s.leader.max:.3f}"
        lines.append(f"  {s.condition.label:<28} {cells}   (m, t {s.t0:.0f}..{s.t1:.0f} s)")
    for c in f.unmeasured:
        lines.append(f"  {c.label:<28} not measured: {f.ended}")
    return "\n".join(lines)


def plot(f: Formation, path: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.5))
    t_first = f.segments[0].t0 if f.segments else 0.0
    for k, p in enumerate(f.paths):
        sel = p[:, 0] >= t_first - 1
        a.plot(p[sel, 1], p[sel, 2], lw=0.8, label="leader" if k == 0 else f"follower {k}")
    a.set_xlabel("east, m"); a.set_ylabel("north, m"); a.axis("equal"); a.legend(fontsize=8)
    a.set_title(f"paths ({f.shape})")
    rates = [s.condition.rate for s in f.segments]
    for k in range(len(f.paths) - 1):
        b.plot(rates, [s.errors[k].rms for s in f.segments], "o-", label=f"F{k + 1} RMS")
        b.plot(rates, [s.errors[k].max for s in f.segments], "x--", label=f"F{k + 1} max")
    b.set_xscale("log"); b.set_xlabel("link rate MAV_1_RATE, B/s (simulated)")
    b.set_ylabel("formation error, m"); b.legend(fontsize=8); b.grid(alpha=0.3)
    extra = {(s.condition.latency_ms, s.condition.loss_pct) for s in f.segments}
    b.set_title("error against the link's rate" + ("" if len(extra) > 1 else
                f" ({next(iter(extra))[0]:g} ms, {next(iter(extra))[1]:g} % loss)"))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
